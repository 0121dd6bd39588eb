"""D3IL's Avoiding task on ``Avoiding-v0``: scripted demonstrations and D3IL's metrics.

Its demonstrations (:mod:`.demonstrations`: a path through the gaps of each of the 24 modes,
followed by a proportional controller) go into a `gps.DemoDataset`; its metrics
(:mod:`.metrics`: success rate and behaviour entropy, with intervals, test rollouts of an SB3
policy and a figure of their paths) are D3IL's.
"""

from snnpc.tasks.avoiding.demonstrations import (
    DemoSettings,
    ScriptedDemonstrator,
    ScriptedPolicy,
    collect_demonstrations,
    gap_centres,
    reference_path,
)
from snnpc.tasks.avoiding.metrics import (
    D3IL_ROLLOUTS,
    AvoidingEvaluation,
    Predictor,
    behaviour_entropy,
    entropy_interval,
    evaluate_policy,
    plot_paths,
)

__all__ = [
    "D3IL_ROLLOUTS",
    "AvoidingEvaluation",
    "DemoSettings",
    "Predictor",
    "ScriptedDemonstrator",
    "ScriptedPolicy",
    "behaviour_entropy",
    "collect_demonstrations",
    "entropy_interval",
    "evaluate_policy",
    "gap_centres",
    "plot_paths",
    "reference_path",
]
