"""PointMaze test rollouts: success (the goal reached in time) and route entropy.

A rollout succeeds when the ball comes within 0.45 m of the goal before the time limit (the
env's own ``info["success"]``, which ends the episode). Its mode is the shortest route it took
(`snnpc.tasks.pointmaze.maze.route_of_path`: the route sharing the most cells with its path; -1
when it never committed to one). The route entropy is D3IL's behaviour entropy over the six
routes, of the successful rollouts (`snnpc.imitation.evaluation`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from snnpc.imitation import EpisodeOutcome, ModeEvaluation, Predictor, evaluate_in_lockstep
from snnpc.imitation.figure import plot_paths_figure
from snnpc.tasks.pointmaze.maze import (
    CELL_SIZE,
    ENV_ID,
    MAX_EPISODE_STEPS,
    N_ROUTES,
    ROUTE_NAMES,
    ROUTES,
    ROUTES_MAZE,
    SUCCESS_RADIUS,
    cell_centre,
    marked_cell,
    route_of_path,
)

TEST_ROLLOUTS = 480  # as D3IL's Avoiding
# This process's test envs, kept across evaluations: MuJoCo compiles each env's model in about
# 0.1 s, and `evaluate_in_lockstep` resets every env with its own seed, which fixes its episode.
_TEST_ENVS: list[gym.Env[np.ndarray, np.ndarray]] = []


def test_envs(n: int) -> list[gym.Env[np.ndarray, np.ndarray]]:
    """``n`` envs of ``PointMazeRoutes-v0``, made once per process and reused."""
    while len(_TEST_ENVS) < n:
        _TEST_ENVS.append(gym.make(ENV_ID))
    return _TEST_ENVS[:n]


def outcome(info: dict[str, Any], path: np.ndarray) -> EpisodeOutcome:
    """A rollout's outcome from its last ``info`` and its path ``(T + 1, 2)``, m."""
    success = bool(info["success"])
    return EpisodeOutcome(success, route_of_path(path, ROUTES) if success else -1, None)


def evaluate_policy(policy: Predictor, n_rollouts: int = TEST_ROLLOUTS, seed: int | None = 0,
                    deterministic: bool = False, bootstrap: int = 2000) -> ModeEvaluation:
    """Run ``policy`` for ``n_rollouts`` test episodes of ``PointMazeRoutes-v0`` in lockstep.

    Args:
        policy: anything with SB3's ``predict(obs, state, episode_start, deterministic)``.
        n_rollouts: test episodes, >= 1.
        seed: seeds the starts and goals, the policy's torch draws and the bootstrap
            (`snnpc.imitation.evaluate_in_lockstep`).
        deterministic: passed to ``predict``.
        bootstrap: resamples for the entropy interval.

    Returns:
        The metrics and the rollouts' paths (the ball's positions, m).

    Raises:
        ValueError: if ``n_rollouts`` is not a positive integer.
    """
    if isinstance(n_rollouts, bool) or not isinstance(n_rollouts, int) or n_rollouts < 1:
        raise ValueError(f"n_rollouts must be a positive integer, got {n_rollouts!r}")
    return evaluate_in_lockstep(
        policy, test_envs(n_rollouts), seed, MAX_EPISODE_STEPS,
        position=lambda obs, info: obs[2:4], outcome=outcome, n_modes=N_ROUTES,
        deterministic=deterministic, bootstrap=bootstrap)


def plot_paths(evaluations: Mapping[str, ModeEvaluation], path: str | Path,
               max_paths: int | None = None) -> None:
    """A PNG of each method's rollouts in the maze, one panel per method (`plot_paths_figure`).

    Walls in grey, the start cell's centre and the goal's radius; successful paths coloured by
    route, failed ones in black. Titles give the success rate and the route entropy.

    Raises:
        ValueError: if ``evaluations`` is empty.
    """
    from matplotlib import colormaps
    from matplotlib.patches import Circle, Rectangle

    half = CELL_SIZE / 2

    def scene(ax: Any) -> None:
        for r, row in enumerate(ROUTES_MAZE):
            for c, value in enumerate(row):
                if value == 1:
                    x, y = cell_centre((r, c))
                    ax.add_patch(Rectangle((x - half, y - half), CELL_SIZE, CELL_SIZE,
                                           color="0.6"))
        ax.add_patch(Circle(tuple(cell_centre(marked_cell(ROUTES_MAZE, "g"))), SUCCESS_RADIUS,
                            fill=False, color="tab:green"))
        ax.plot(*cell_centre(marked_cell(ROUTES_MAZE, "r")), "o", color="tab:blue", ms=4)

    cmap = colormaps["tab10"]
    extent = len(ROUTES_MAZE) * half
    plot_paths_figure(evaluations, path, max_paths, scene, cmap,
                      ((-extent, extent), (-extent, extent)), "route entropy",
                      legend={name: cmap(m) for m, name in enumerate(ROUTE_NAMES)})


__all__ = ["TEST_ROLLOUTS", "evaluate_policy", "outcome", "plot_paths", "test_envs"]
