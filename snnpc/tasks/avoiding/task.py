"""D3IL's Avoiding task as the grid runs it: `AVOIDING`."""

from __future__ import annotations

from avoiding_gym import ENV_ID
from snnpc.imitation import ImitationTask
from snnpc.tasks.avoiding.demonstrations import MODE_NAMES, collect_demonstrations
from snnpc.tasks.avoiding.metrics import evaluate_policy, plot_paths

#: ``Avoiding-v0``: 24 modes (a gap per row), scripted demonstrations, D3IL's metrics; its
#: settings are `snnpc.imitation.BenchmarkSettings`' defaults, chosen on this task.
AVOIDING = ImitationTask(
    name="avoiding", env_id=ENV_ID, mode_names=MODE_NAMES,
    demonstrator=collect_demonstrations, evaluator=evaluate_policy, painter=plot_paths)

__all__ = ["AVOIDING"]
