"""PointMaze's six routes as the grid runs them: `POINTMAZE`."""

from __future__ import annotations

from snnpc.imitation import ImitationTask
from snnpc.tasks.pointmaze.demonstrations import collect_demonstrations
from snnpc.tasks.pointmaze.maze import ENV_ID, ROUTE_NAMES
from snnpc.tasks.pointmaze.metrics import evaluate_policy, plot_paths

#: ``PointMazeRoutes-v0``: six equally short routes, D4RL-style demonstrations. Its settings:
#: the imitation benchmark's defaults (chosen on D3IL's Avoiding, not on this task) with 16
#: demonstrations per route (96 in all, as Avoiding's 4 x 24); quick runs 2 per route and 24
#: test rollouts. The walls stop the ball: nothing crashes.
POINTMAZE = ImitationTask(
    name="pointmaze", env_id=ENV_ID, mode_names=ROUTE_NAMES,
    demonstrator=collect_demonstrations, evaluator=evaluate_policy, painter=plot_paths,
    entropy_name="route entropy", crash_reason="none", defaults={"n_per_mode": 16},
    quick_defaults={"n_per_mode": 2, "test_rollouts": 24})

__all__ = ["POINTMAZE"]
