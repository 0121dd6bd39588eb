"""D3IL's Avoiding task on ``Avoiding-v0``: scripted demonstrations and D3IL's metrics.

Its demonstrations (:mod:`.demonstrations`: a path through the gaps of each of the 24 modes,
followed by a proportional controller) go into a `gps.DemoDataset`; its metrics
(:mod:`.metrics`: success rate and behaviour entropy, with intervals, test rollouts of an SB3
policy and a figure of their paths) are D3IL's. :mod:`.task` is the task as
`snnpc benchmark` runs it (`snnpc.imitation`).
"""

from snnpc.tasks.avoiding.demonstrations import (
    MODE_NAMES,
    DemoSettings,
    ScriptedDemonstrator,
    ScriptedPolicy,
    collect_demonstrations,
    gap_centres,
    reference_path,
)
from snnpc.tasks.avoiding.metrics import (
    D3IL_ROLLOUTS,
    behaviour_entropy,
    evaluate_policy,
    plot_paths,
)

__all__ = [
    "D3IL_ROLLOUTS",
    "MODE_NAMES",
    "DemoSettings",
    "ScriptedDemonstrator",
    "ScriptedPolicy",
    "behaviour_entropy",
    "collect_demonstrations",
    "evaluate_policy",
    "gap_centres",
    "plot_paths",
    "reference_path",
]
