"""D3IL's Avoiding metrics: success rate and behaviour entropy over the 24 modes.

As D3IL's ``simulation/avoiding_sim.py`` (``Avoiding_Sim.test_agent``) computes them: the
success rate is the fraction of test rollouts that reached the goal line without touching an
obstacle; the behaviour entropy is that of the modes of the *successful* rollouts,

    H = -sum_m p(m) log p(m) / log 24,    p(m) = (successful rollouts in mode m) / (successful),

in [0, 1] (1: all 24 modes equally often; 0: one mode, or no success, where D3IL's sum is
empty). D3IL tests 480 rollouts per seed here by default (its ``avoiding_config.yaml`` sets
``n_trajectories: 100``) and reports ``0.8 success + 0.2 entropy`` as its score.

Intervals (95%): Wilson's score interval for the success rate; for the entropy a basic
bootstrap (`entropy_interval`) that resamples all rollouts (so the number of successes varies
as it would in a new test), seeded.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from avoiding_gym import (
    GOAL_Y,
    MAX_EPISODE_STEPS,
    N_MODES,
    OBSTACLES,
    ROD_RADIUS,
    START_POSITION,
    AvoidingEnv,
)
from snnpc.imitation.evaluation import (
    EpisodeOutcome,
    ModeEvaluation,
    Predictor,
    evaluate_in_lockstep,
)
from snnpc.imitation.figure import plot_paths_figure
from snnpc.tasks.base import normalized_entropy

D3IL_ROLLOUTS = 480


def behaviour_entropy(modes: Sequence[int] | np.ndarray, n_modes: int = N_MODES) -> float:
    """D3IL's normalized behaviour entropy ``-sum_m p(m) log p(m) / log n_modes``.

    `snnpc.tasks.base.normalized_entropy` with Avoiding's 24 modes by default.
    """
    return normalized_entropy(modes, n_modes)


def evaluate_policy(policy: Predictor, n_rollouts: int = D3IL_ROLLOUTS,
                    seed: int | None = 0, deterministic: bool = False,
                    env_kwargs: dict[str, Any] | None = None, bootstrap: int = 2000,
                    max_steps: int = MAX_EPISODE_STEPS) -> ModeEvaluation:
    """Run ``policy`` for ``n_rollouts`` test episodes in lockstep and score them.

    `snnpc.imitation.evaluate_in_lockstep` in ``AvoidingEnv``: the tracked position is the
    rod's (``info["position"]``), the outcome the env's success, mode and crash reason.

    Args:
        policy: anything with SB3's ``predict(obs, state, episode_start, deterministic)``.
        n_rollouts: test episodes, >= 1 (D3IL: 480).
        seed: seeds the starts, the policy's torch draws and the bootstrap
            (`snnpc.imitation.evaluate_in_lockstep`).
        deterministic: passed to ``predict``.
        env_kwargs: `avoiding_gym.AvoidingEnv`'s constructor arguments.
        bootstrap: resamples for the entropy interval.
        max_steps: the time limit (the registered env's 150).

    Returns:
        The metrics and the rollouts' paths (the rod's positions, m).

    Raises:
        ValueError: if ``n_rollouts`` or ``max_steps`` is not a positive integer.
    """
    if isinstance(n_rollouts, bool) or not isinstance(n_rollouts, int) or n_rollouts < 1:
        raise ValueError(f"n_rollouts must be a positive integer, got {n_rollouts!r}")
    envs = [AvoidingEnv(**(env_kwargs or {})) for _ in range(n_rollouts)]
    return evaluate_in_lockstep(
        policy, envs, seed, max_steps, position=lambda obs, info: info["position"],
        outcome=lambda info, path: EpisodeOutcome(
            bool(info["success"]), -1 if info["mode"] is None else int(info["mode"]),
            info["crash_reason"]),
        n_modes=N_MODES, deterministic=deterministic, bootstrap=bootstrap)


def plot_paths(evaluations: Mapping[str, ModeEvaluation], path: str | Path,
               max_paths: int | None = None) -> None:
    """A PNG of each method's rollouts, one panel per method (`plot_paths_figure`).

    Obstacles (with the rod's radius added, dashed), the goal line and the start; successful
    paths coloured by mode, failed ones in black. Titles give the success rate and entropy.

    Args:
        evaluations: method name -> its evaluation.
        path: the PNG file to write.
        max_paths: draw at most this many paths per method (the first ones); default all.

    Raises:
        ValueError: if ``evaluations`` is empty.
    """
    from matplotlib import colormaps
    from matplotlib.patches import Circle

    def scene(ax: Any) -> None:
        for x, y, radius in OBSTACLES:
            ax.add_patch(Circle((x, y), radius, color="tab:red"))
            ax.add_patch(Circle((x, y), radius + ROD_RADIUS, fill=False, ls="--", lw=0.5,
                                color="tab:red"))
        ax.axhline(GOAL_Y, color="tab:green", lw=1.5)
        ax.plot(*START_POSITION, "o", color="tab:blue", ms=4)

    cmap = colormaps["turbo"]
    plot_paths_figure(evaluations, path, max_paths, scene, lambda mode: cmap(mode / N_MODES),
                      ((0.15, 0.85), (-0.32, 0.42)))
