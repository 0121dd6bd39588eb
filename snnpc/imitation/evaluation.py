"""Test rollouts of a policy in an imitation task, scored by success and mode entropy.

As D3IL's simulations score their agents: the success rate is the fraction of test rollouts
that reached the goal; the entropy is that of the modes of the *successful* rollouts,

    H = -sum_m p(m) log p(m) / log K,    p(m) = (successful rollouts in mode m) / (successful),

in [0, 1] (1: all K modes equally often; 0: one mode, or no success, where D3IL's sum is
empty), `snnpc.tasks.base.normalized_entropy`. Intervals (95%): Wilson's score interval for
the success rate; for the entropy a basic bootstrap (`entropy_interval`) that resamples all
rollouts (so the number of successes varies as it would in a new test), seeded.

`evaluate_in_lockstep` runs every test episode together, one ``predict`` call per step, one env
per episode; the task says what an episode's outcome is (`EpisodeOutcome`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from snnpc.evaluation import wilson_interval
from snnpc.tasks.base import normalized_entropy


class Predictor(Protocol):
    """What evaluation needs of a policy: SB3's ``predict``."""

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """Actions ``(n, action_dim)`` for observations ``(n, obs_dim)``, and the next state."""


@dataclass(frozen=True)
class EpisodeOutcome:
    """How one test episode ended, as its task reads it."""

    success: bool
    mode: int  # the mode it took, -1 where none is recorded
    crash_reason: str | None


def entropy_interval(modes: Sequence[int] | np.ndarray, successes: Sequence[bool] | np.ndarray,
                     n_modes: int, bootstrap: int = 2000,
                     seed: int | np.random.SeedSequence | None = 0) -> tuple[float, float]:
    """95% basic-bootstrap interval of the mode entropy, clipped to [0, 1].

    Each resample draws all ``n`` rollouts with replacement; with ``q_lo, q_hi`` the 2.5% and
    97.5% percentiles of the resampled entropies and ``H`` the entropy of the rollouts, the
    interval is ``(2 H - q_hi, 2 H - q_lo)``. The plug-in entropy is biased low, and its
    resamples lower still, so the basic interval corrects by the bias that the percentile
    interval ``(q_lo, q_hi)`` would double: for 480 rollouts of a uniform policy over 24
    modes (true H = 1, estimate about 0.985) the percentile interval lies wholly below 1, the
    basic one reaches it.

    Args:
        modes: each rollout's mode ``(n,)``; read only where ``successes`` is True (there a
            mode of -1, one the task could not label, counts as no mode).
        successes: ``(n,)`` bool.
        n_modes: the number of modes.
        bootstrap: resamples, >= 1.
        seed: seeds the resampling.

    Returns:
        ``(low, high)``; (nan, nan) for no rollouts.
    """
    success = np.asarray(successes, dtype=bool)
    if success.size == 0:
        return (math.nan, math.nan)
    # Failed (and unlabelled) rollouts count as mode n_modes, which is then dropped: one
    # bincount per resample.
    raw = np.asarray(modes, dtype=np.int64)
    labelled = success & (raw >= 0)
    labels = np.where(labelled, raw, n_modes)
    estimate = normalized_entropy(labels[labelled], n_modes)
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
class ModeEvaluation:
    """Test rollouts of a policy in an imitation task and their metrics.

    Attributes:
        success_rate: fraction of rollouts that succeeded.
        success_interval: its 95% Wilson interval.
        entropy: the normalized entropy of the successful rollouts' modes.
        entropy_interval: its 95% bootstrap interval (`entropy_interval`).
        mode_counts: ``(K,)`` successful rollouts per mode.
        successes: ``(n,)`` bool.
        modes: ``(n,)`` int, each rollout's mode, -1 where none is recorded.
        crash_reasons: per rollout, None or the task's reason.
        paths: per rollout, the positions the task tracks ``(T_i + 1, 2)``, m.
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

    @classmethod
    def of(cls, outcomes: Sequence[EpisodeOutcome], paths: Sequence[np.ndarray], n_modes: int,
           bootstrap: int = 2000, seed: int | np.random.SeedSequence | None = 0
           ) -> ModeEvaluation:
        """The metrics of episodes ``outcomes`` with their ``paths``."""
        successes = np.array([o.success for o in outcomes])
        modes = np.array([o.mode for o in outcomes])
        labelled = modes[successes & (modes >= 0)]
        return cls(success_rate=float(successes.mean()),
                   success_interval=wilson_interval(int(successes.sum()), len(outcomes)),
                   entropy=normalized_entropy(labelled, n_modes),
                   entropy_interval=entropy_interval(modes, successes, n_modes, bootstrap,
                                                     seed),
                   mode_counts=np.bincount(labelled, minlength=n_modes), successes=successes,
                   modes=modes, crash_reasons=[o.crash_reason for o in outcomes],
                   paths=[np.asarray(p) for p in paths])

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


def evaluate_in_lockstep(policy: Predictor, envs: Sequence[gym.Env[Any, Any]], seed: int | None,
                         max_steps: int,
                         position: Callable[[np.ndarray, dict[str, Any]], np.ndarray],
                         outcome: Callable[[dict[str, Any], np.ndarray], EpisodeOutcome],
                         n_modes: int, deterministic: bool = False, bootstrap: int = 2000
                         ) -> ModeEvaluation:
    """Run ``policy`` for one test episode per env of ``envs`` in lockstep and score them.

    All episodes run together, one ``predict`` call per step on the batch ``(len(envs),
    obs_dim)`` (``episode_start`` True at the first step only; an episode that ended keeps its
    last observation, and its actions are ignored), for at most ``max_steps`` steps. Each env
    is reset with its own seed first, so an env that ran episodes before gives the same
    episode as a new one (the caller owns the envs, and may reuse them).

    Args:
        policy: anything with SB3's ``predict(obs, state, episode_start, deterministic)``.
        envs: one env per test episode, at least one.
        seed: ``np.random.SeedSequence(seed).spawn(3)``: child 0 seeds each env's reset (the
            start draws), child 1 torch's generator during the rollouts (the draws of an SB3
            policy; the caller's torch state is restored after), child 2 the bootstrap.
        max_steps: the time limit, >= 1.
        position: the tracked position ``(2,)`` (m) from an observation and its info.
        outcome: an episode's outcome from its last info and its path ``(T + 1, 2)``.
        n_modes: the task's number of modes.
        deterministic: passed to ``predict``.
        bootstrap: resamples for the entropy interval.

    Returns:
        The metrics and the rollouts' paths.

    Raises:
        ValueError: if ``envs`` is empty or ``max_steps`` is not a positive integer.
    """
    import torch  # an SB3 policy draws from torch's generator; not needed to import the module

    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    n_rollouts = len(envs)
    if n_rollouts < 1:
        raise ValueError("evaluate_in_lockstep needs at least one env (one per test episode)")
    reset_seed, policy_seed, bootstrap_seed = np.random.SeedSequence(seed).spawn(3)
    starts = [env.reset(seed=int(s)) for env, s in
              zip(envs, reset_seed.generate_state(n_rollouts), strict=True)]
    observations = np.stack([obs for obs, _ in starts])
    infos = [info for _, info in starts]
    # copies: ``position`` may return a view of an observation, which the next step overwrites
    paths = [[np.array(position(obs, info), dtype=float)] for obs, info in starts]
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
                observations[i], _, terminated, truncated, infos[i] = envs[int(i)].step(
                    actions[i])
                paths[i].append(np.array(position(observations[i], infos[i]), dtype=float))
                active[i] = not (terminated or truncated)
            if not active.any():
                break
    arrays = [np.array(path) for path in paths]
    outcomes = [outcome(info, path) for info, path in zip(infos, arrays, strict=True)]
    return ModeEvaluation.of(outcomes, arrays, n_modes, bootstrap, bootstrap_seed)


__all__ = ["EpisodeOutcome", "ModeEvaluation", "Predictor", "entropy_interval",
           "evaluate_in_lockstep"]
