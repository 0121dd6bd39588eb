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

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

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
from snnpc.evaluation import wilson_interval

D3IL_ROLLOUTS = 480


class Predictor(Protocol):
    """What `evaluate_policy` needs of a policy: SB3's ``predict``."""

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """Actions ``(n, 2)`` for observations ``(n, 4)``, and the next recurrent state."""


def behaviour_entropy(modes: Sequence[int] | np.ndarray, n_modes: int = N_MODES) -> float:
    """D3IL's normalized behaviour entropy ``-sum_m p(m) log p(m) / log n_modes``.

    Args:
        modes: the mode of each successful rollout, integers in [0, n_modes).
        n_modes: the number of modes (24 in Avoiding), >= 2.

    Returns:
        The entropy in [0, 1]; 0 for no rollouts (D3IL's empty sum).

    Raises:
        ValueError: on a mode out of range or ``n_modes < 2``.
    """
    if n_modes < 2:
        raise ValueError(f"n_modes must be >= 2, got {n_modes}")
    values = np.asarray(modes, dtype=np.int64).reshape(-1)
    if values.size == 0:
        return 0.0
    if values.min() < 0 or values.max() >= n_modes:
        raise ValueError(f"modes must lie in [0, {n_modes}), got {sorted(set(values.tolist()))}")
    p = np.bincount(values, minlength=n_modes) / values.size
    p = p[p > 0]
    return float(max(0.0, -(p * np.log(p)).sum() / math.log(n_modes)))


def entropy_interval(modes: Sequence[int] | np.ndarray, successes: Sequence[bool] | np.ndarray,
                     bootstrap: int = 2000, seed: int | np.random.SeedSequence | None = 0,
                     n_modes: int = N_MODES) -> tuple[float, float]:
    """95% basic-bootstrap interval of the behaviour entropy, clipped to [0, 1].

    Each resample draws all ``n`` rollouts with replacement; with ``q_lo, q_hi`` the 2.5% and
    97.5% percentiles of the resampled entropies and ``H`` the entropy of the rollouts, the
    interval is ``(2 H - q_hi, 2 H - q_lo)``. The plug-in entropy is biased low, and its
    resamples lower still, so the basic interval corrects by the bias that the percentile
    interval ``(q_lo, q_hi)`` would double: for 480 rollouts of a uniform policy (true H = 1,
    estimate about 0.985) the percentile interval lies wholly below 1, the basic one reaches it.

    Args:
        modes: each rollout's mode ``(n,)``; read only where ``successes`` is True.
        successes: ``(n,)`` bool.
        bootstrap: resamples, >= 1.
        seed: seeds the resampling.
        n_modes: the number of modes.

    Returns:
        ``(low, high)``; (nan, nan) for no rollouts.
    """
    success = np.asarray(successes, dtype=bool)
    if success.size == 0:
        return (math.nan, math.nan)
    # Failed rollouts count as mode n_modes, which is then dropped: one bincount per resample.
    labels = np.where(success, np.asarray(modes, dtype=np.int64), n_modes)
    estimate = behaviour_entropy(labels[success], n_modes)
    draws = np.random.default_rng(seed).integers(0, labels.size, (bootstrap, labels.size))
    counts = np.stack([np.bincount(row, minlength=n_modes + 1)[:n_modes]
                       for row in labels[draws]]).astype(float)
    totals = counts.sum(axis=1, keepdims=True)
    p = np.divide(counts, totals, out=np.zeros_like(counts), where=totals > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.where(p > 0, p * np.log(p), 0.0).sum(axis=1) / math.log(n_modes)
    low, high = np.percentile(h, [2.5, 97.5])
    return (float(np.clip(2 * estimate - high, 0.0, 1.0)),
            float(np.clip(2 * estimate - low, 0.0, 1.0)))


@dataclass
class AvoidingEvaluation:
    """Test rollouts of a policy in ``Avoiding-v0`` and their D3IL metrics.

    Attributes:
        success_rate: fraction of rollouts that succeeded.
        success_interval: its 95% Wilson interval.
        entropy: `behaviour_entropy` of the successful rollouts' modes.
        entropy_interval: its 95% bootstrap interval (`entropy_interval`).
        mode_counts: ``(24,)`` successful rollouts per mode.
        successes: ``(n,)`` bool.
        modes: ``(n,)`` int, the mode the env recorded, -1 where it recorded none.
        crash_reasons: per rollout, None or ``"obstacle"``.
        paths: per rollout, the rod's positions ``(T_i + 1, 2)``, m.
    """

    success_rate: float
    success_interval: tuple[float, float]
    entropy: float
    entropy_interval: tuple[float, float]
    mode_counts: np.ndarray
    successes: np.ndarray
    modes: np.ndarray
    crash_reasons: list[str | None]
    paths: list[np.ndarray]

    @property
    def n_rollouts(self) -> int:
        """The number of test rollouts."""
        return len(self.paths)

    def summary(self) -> dict[str, Any]:
        """The metrics as a JSON-ready dict, with D3IL's score ``0.8 success + 0.2 entropy``."""
        return {"n_rollouts": self.n_rollouts, "success_rate": self.success_rate,
                "success_interval": list(self.success_interval), "entropy": self.entropy,
                "entropy_interval": list(self.entropy_interval),
                "score": 0.8 * self.success_rate + 0.2 * self.entropy,
                "mode_counts": self.mode_counts.tolist(),
                "crashes": sum(reason is not None for reason in self.crash_reasons)}


def evaluate_policy(policy: Predictor, n_rollouts: int = D3IL_ROLLOUTS,
                    seed: int | None = 0, deterministic: bool = False,
                    env_kwargs: dict[str, Any] | None = None, bootstrap: int = 2000,
                    max_steps: int = MAX_EPISODE_STEPS) -> AvoidingEvaluation:
    """Run ``policy`` for ``n_rollouts`` test episodes in lockstep and score them.

    All episodes run together, one ``predict`` call per step on the batch ``(n_rollouts, 4)``
    (``episode_start`` True at the first step only; an episode that ended keeps its last
    observation, and its actions are ignored), for at most ``max_steps`` steps.

    Args:
        policy: anything with SB3's ``predict(obs, state, episode_start, deterministic)``.
        n_rollouts: test episodes, >= 1 (D3IL: 480).
        seed: ``np.random.SeedSequence(seed).spawn(3)``: child 0 seeds each env's reset (the
            start draws), child 1 torch's generator during the rollouts (the draws of an SB3
            policy; the caller's torch state is restored after), child 2 the bootstrap.
        deterministic: passed to ``predict``.
        env_kwargs: `avoiding_gym.AvoidingEnv`'s constructor arguments.
        bootstrap: resamples for the entropy interval.
        max_steps: the time limit (the registered env's 150).

    Returns:
        The metrics and the rollouts' paths.

    Raises:
        ValueError: if ``n_rollouts`` or ``max_steps`` is not a positive integer.
    """
    import torch  # an SB3 policy draws from torch's generator; not needed to import the module

    for name, value in (("n_rollouts", n_rollouts), ("max_steps", max_steps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    reset_seed, policy_seed, bootstrap_seed = np.random.SeedSequence(seed).spawn(3)
    envs = [AvoidingEnv(**(env_kwargs or {})) for _ in range(n_rollouts)]
    starts = [env.reset(seed=int(s)) for env, s in
              zip(envs, reset_seed.generate_state(n_rollouts), strict=True)]
    observations = np.stack([obs for obs, _ in starts])
    infos = [info for _, info in starts]
    paths = [[info["position"]] for info in infos]
    active = np.ones(n_rollouts, dtype=bool)
    state = None
    episode_start = np.ones(n_rollouts, dtype=bool)
    with torch.random.fork_rng():
        torch.manual_seed(int(policy_seed.generate_state(1)[0]))
        for _ in range(max_steps):
            actions, state = policy.predict(observations, state=state,
                                            episode_start=episode_start,
                                            deterministic=deterministic)
            episode_start = np.zeros(n_rollouts, dtype=bool)
            for i in np.flatnonzero(active):
                observations[i], _, terminated, _, infos[i] = envs[i].step(actions[i])
                paths[i].append(infos[i]["position"])
                active[i] = not terminated
            if not active.any():
                break
    successes = np.array([info["success"] for info in infos])
    modes = np.array([-1 if info["mode"] is None else info["mode"] for info in infos])
    return AvoidingEvaluation(
        success_rate=float(successes.mean()),
        success_interval=wilson_interval(int(successes.sum()), n_rollouts),
        entropy=behaviour_entropy(modes[successes]),
        entropy_interval=entropy_interval(modes, successes, bootstrap, bootstrap_seed),
        mode_counts=np.bincount(modes[successes], minlength=N_MODES),
        successes=successes, modes=modes,
        crash_reasons=[info["crash_reason"] for info in infos],
        paths=[np.array(path) for path in paths])


def plot_paths(evaluations: Mapping[str, AvoidingEvaluation], path: str | Path,
               max_paths: int | None = None) -> None:
    """A PNG of each method's rollouts, one panel per method, drawn with matplotlib's Agg.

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
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    if not evaluations:
        raise ValueError("plot_paths needs at least one evaluation")
    figure = Figure(figsize=(3.2 * len(evaluations), 3.6))
    FigureCanvasAgg(figure)
    cmap = colormaps["turbo"]
    axes = figure.subplots(1, len(evaluations), squeeze=False)[0]
    for ax, (name, evaluation) in zip(axes, evaluations.items(), strict=True):
        for x, y, radius in OBSTACLES:
            ax.add_patch(Circle((x, y), radius, color="tab:red"))
            ax.add_patch(Circle((x, y), radius + ROD_RADIUS, fill=False, ls="--", lw=0.5,
                                color="tab:red"))
        ax.axhline(GOAL_Y, color="tab:green", lw=1.5)
        count = evaluation.n_rollouts if max_paths is None else min(max_paths,
                                                                   evaluation.n_rollouts)
        for i in range(count):
            points = evaluation.paths[i]
            success = bool(evaluation.successes[i])
            colour = cmap(evaluation.modes[i] / N_MODES) if success else "black"
            ax.plot(points[:, 0], points[:, 1], color=colour, lw=0.6,
                    alpha=0.5 if success else 0.8)
        ax.plot(*START_POSITION, "o", color="tab:blue", ms=4)
        ax.set(xlim=(0.15, 0.85), ylim=(-0.32, 0.42), aspect="equal", xlabel="x (m)",
               title=f"{name}\nsuccess {evaluation.success_rate:.2f}, "
                     f"entropy {evaluation.entropy:.2f}")
        ax.title.set_fontsize(9)
    axes[0].set_ylabel("y (m)")
    figure.tight_layout()
    figure.savefig(Path(path), dpi=120)
