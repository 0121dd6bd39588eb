"""Evaluate a policy in QuadrotorObstacle-v0 from given initial states, and score the rollouts.

Rollouts run in lockstep: one `quadrotor_gym.vector_env.PyBulletVectorEnv` (all vehicles of a
group in one PyBullet world, each flown exactly as a single env flies it), one batched policy
call per control step for every vehicle still flying; or, with ``backend="analytic"``, one
`quadrotor_gym.analytic_twin.AnalyticVectorEnv` (the same task on the analytic model, see
docs/analytic_twin.md), for comparison: Table 1 is PyBullet's. The metrics are those of the
paper's Table 1 and the ones a reviewer asks for today: crash, left, right and success rates,
the normalized side entropy over successful rollouts, time to goal, and lateral oscillation
before the obstacle, each with a 95% interval over rollouts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from gymnasium.vector import AutoresetMode
from tqdm.auto import tqdm

from quadrotor_gym.vector_entry import BACKENDS, make_vector_env
from quadrotor_gym.vector_env import QuadrotorVectorEnvBase

# Lateral speed below which the sign of v_y is not counted (m/s): hover noise is not a swerve.
OSCILLATION_DEADBAND = 0.05


class BatchActor(Protocol):
    """What evaluation needs from a policy: batched actions, and a reset for recurrent state."""

    def reset(self, episode_ids: Sequence[int]) -> None:
        """Start one new episode per env, identified by ``episode_ids``.

        The actor may seed its draws by them; recurrent policies clear their state.
        """

    def act(self, observations: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Actions (n_envs, 4) for observations (n_envs, obs_dim).

        Rows where ``active`` (n_envs,) is False belong to finished episodes and are ignored.
        """


@dataclass
class PolicyRollout:
    """One test episode: outcome and the path the vehicle flew."""

    condition: int  # episode id: the index of its initial state in the test set
    success: bool
    crash_reason: str | None
    side: str | None
    steps: int
    time_to_goal: float | None  # s, successful rollouts only
    oscillation: int  # sign changes of v_y (beyond the deadband) before the first obstacle
    positions: np.ndarray  # (steps + 1, 3) m

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the fields, ``positions`` as nested lists rounded to 0.1 mm."""
        out = asdict(self)
        out["positions"] = self.positions.round(4).tolist()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyRollout:
        """Inverse of `to_dict` (positions rounded to 0.1 mm)."""
        return cls(**{**data, "positions": np.asarray(data["positions"], dtype=float)})


def count_sign_changes(values: np.ndarray, deadband: float = OSCILLATION_DEADBAND) -> int:
    """Sign changes in ``values`` (T,), ignoring entries with ``|v| <= deadband``."""
    signs = np.sign(values[np.abs(values) > deadband])
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def run_rollouts(
    actor: BatchActor,
    initial_states: np.ndarray,
    env_kwargs: dict[str, Any] | None = None,
    max_steps: int = 300,
    episode_ids: Sequence[int] | None = None,
    batch_size: int = 32,
    progress: bool = False,
    desc: str = "evaluate",
    backend: str = "pybullet",
) -> list[PolicyRollout]:
    """Fly ``actor`` from each of ``initial_states`` (n, 12) until success, crash or ``max_steps``.

    Episodes run in consecutive groups of ``batch_size``, in lockstep, each group in one
    `quadrotor_gym.vector_env.PyBulletVectorEnv` (its vehicles in one PyBullet world; a
    vehicle whose episode ended waits, parked clear of every contact, for the group to finish),
    so memory stays bounded and every episode meets the same batch, whatever else runs. Each
    vehicle flies exactly as a `quadrotor_gym.QuadrotorObstacleEnv` of its own would (with
    ``backend="analytic"``: as the analytic twin flies it). ``episode_ids`` (default 0..n-1)
    name the rollouts; the actor seeds its own draws from them.

    Args:
        actor: the policy.
        initial_states: (n, 12) start states (`quadrotor_gym.dynamics` convention).
        env_kwargs: the env's constructor arguments.
        max_steps: the longest episode, control steps.
        episode_ids: (n,) the rollouts' ids.
        batch_size: vehicles flown together, >= 1.
        progress: show a progress bar.
        desc: the progress bar's label.
        backend: the simulator, ``"pybullet"`` (PyBullet) or ``"analytic"`` (the
            analytic twin, `quadrotor_gym.analytic_twin.AnalyticVectorEnv`, built with the
            same ``env_kwargs``).

    Returns:
        One `PolicyRollout` per initial state, in their order.

    Raises:
        ValueError: for initial states not of shape (n, 12), ``episode_ids`` not of length n,
            ``batch_size`` < 1 or an unknown ``backend``.
    """
    initial_states = np.asarray(initial_states, dtype=float)
    if initial_states.ndim != 2 or initial_states.shape[1] != 12:
        raise ValueError(f"initial_states must have shape (n, 12), got {initial_states.shape}")
    n = len(initial_states)
    episode_ids = list(range(n)) if episode_ids is None else [int(i) for i in episode_ids]
    if len(episode_ids) != n:
        raise ValueError(f"need {n} episode_ids, got {len(episode_ids)}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}: expected one of {BACKENDS}")
    rollouts: list[PolicyRollout] = []
    bar = tqdm(total=n, desc=desc, disable=not progress, leave=False)
    for start in range(0, n, batch_size):
        group = slice(start, min(n, start + batch_size))
        env = make_vector_env(group.stop - group.start, backend=backend,
                              max_episode_steps=None, autoreset_mode=AutoresetMode.DISABLED,
                              **(env_kwargs or {}))
        try:
            rollouts += _run_group(actor, env, initial_states[group], episode_ids[group],
                                   max_steps)
        finally:
            env.close()
        bar.update(group.stop - group.start)
    bar.close()
    return rollouts


def _run_group(actor: BatchActor, env: QuadrotorVectorEnvBase, initial_states: np.ndarray,
               episode_ids: list[int], max_steps: int) -> list[PolicyRollout]:
    """One lockstep group: an episode per vehicle of ``env`` from ``initial_states``."""
    n = len(initial_states)
    observations, info = env.reset(options={"initial_state": initial_states})
    paths: list[list[np.ndarray]] = [[position] for position in info["position"]]
    lateral: list[list[float]] = [[float(v)] for v in info["velocity"][:, 1]]
    outcomes = [(False, None, None)] * n  # success, crash reason, side of the last step
    active = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=int)
    actor.reset(episode_ids)
    for _ in range(max_steps):
        actions = np.asarray(actor.act(observations, active), dtype=np.float32)
        # Rows of finished episodes are ignored, whatever the actor put there.
        actions = np.where(active[:, None], np.clip(actions, -1, 1), 0).astype(np.float32)
        observations, _, terminated, _, info = env.step(actions)
        for j in np.flatnonzero(active):
            paths[j].append(info["position"][j])
            lateral[j].append(float(info["velocity"][j, 1]))
            outcomes[j] = (bool(info["success"][j]), info["crash_reason"][j], info["side"][j])
        steps[active] += 1
        active &= ~terminated
        if not active.any():
            break
    first_obstacle_x = env.obstacles[0][0] if env.obstacles else math.inf
    rollouts = []
    for i in range(n):
        path = np.array(paths[i])
        before = path[:, 0] < first_obstacle_x
        success, crash_reason, side = outcomes[i]
        rollouts.append(
            PolicyRollout(
                condition=episode_ids[i],
                success=success,
                crash_reason=crash_reason,
                side=side,
                steps=int(steps[i]),
                time_to_goal=steps[i] / env.control_hz if success else None,
                oscillation=count_sign_changes(np.array(lateral[i])[before]),
                positions=path,
            )
        )
    return rollouts


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_interval(values: Sequence[float], z: float = 1.96) -> tuple[float, float, float]:
    """Mean and its normal-approximation 95% interval; NaNs when empty."""
    array = np.asarray(values, dtype=float)
    if len(array) == 0:
        return (math.nan, math.nan, math.nan)
    mean = float(array.mean())
    half = z * float(array.std(ddof=1)) / math.sqrt(len(array)) if len(array) > 1 else 0.0
    return (mean, mean - half, mean + half)


def side_entropy(sides: Sequence[str]) -> float:
    """Normalized entropy of left/right choices, ``-sum p log p / log 2``; NaN when empty."""
    if len(sides) == 0:
        return math.nan
    p = np.array([sides.count("left"), sides.count("right")], dtype=float) / len(sides)
    p = p[p > 0]
    return float(0.0 - (p * np.log(p)).sum() / math.log(2))  # 0.0 -: one side is +0.0


def summarize(rollouts: Sequence[PolicyRollout], bootstrap: int = 1000,
              seed: int = 0) -> dict[str, Any]:
    """Table-1 metrics of ``rollouts``, rates as fractions of all rollouts, with 95% intervals.

    ``crash_rate + left_rate + right_rate <= 1``: left and right count the rollouts that
    passed the first cylinder on that side without crashing (the rest timed out before it).

    The side entropy is computed over successful rollouts; its interval is a percentile
    bootstrap over those rollouts (``bootstrap`` resamples, seeded).
    """
    n = len(rollouts)
    if n == 0:
        raise ValueError("no rollouts to summarize")
    crashed = [r.crash_reason is not None for r in rollouts]
    counts = {
        "crash": sum(crashed),
        # As in the paper's table, a rollout is a crash, or it passed left or right: a rollout
        # that passed the cylinder and crashed later counts as a crash only.
        "left": sum(r.side == "left" and not c for r, c in zip(rollouts, crashed, strict=True)),
        "right": sum(r.side == "right" and not c for r, c in zip(rollouts, crashed, strict=True)),
        "success": sum(r.success for r in rollouts),
    }
    summary: dict[str, Any] = {"n_rollouts": n}
    for name, count in counts.items():
        summary[f"{name}_rate"] = count / n
        summary[f"{name}_rate_ci"] = wilson_interval(count, n)
    summary["timeout_rate"] = (n - counts["crash"] - counts["success"]) / n
    successful_sides = [r.side for r in rollouts if r.success and r.side is not None]
    summary["side_entropy"] = side_entropy(successful_sides)
    if successful_sides:
        rng = np.random.default_rng(seed)
        draws = rng.integers(0, len(successful_sides), (bootstrap, len(successful_sides)))
        left = np.array([s == "left" for s in successful_sides])[draws].mean(axis=1)
        p = np.stack([left, 1 - left])
        with np.errstate(divide="ignore", invalid="ignore"):
            h = -np.nansum(np.where(p > 0, p * np.log(p), 0.0), axis=0) / math.log(2)
        summary["side_entropy_ci"] = tuple(np.percentile(h, [2.5, 97.5]).tolist())
    else:
        summary["side_entropy_ci"] = (math.nan, math.nan)
    # A successful rollout has a time to goal; a missing one counts as NaN, as np.asarray
    # would make it.
    times = [math.nan if r.time_to_goal is None else r.time_to_goal
             for r in rollouts if r.success]
    summary["time_to_goal"], *ci = mean_interval(times)
    summary["time_to_goal_ci"] = tuple(ci)
    summary["oscillation"], *ci = mean_interval([r.oscillation for r in rollouts])
    summary["oscillation_ci"] = tuple(ci)
    crash_reasons: dict[str, int] = {}
    for r in rollouts:
        if r.crash_reason is not None:
            crash_reasons[r.crash_reason] = crash_reasons.get(r.crash_reason, 0) + 1
    summary["crash_reasons"] = crash_reasons
    return summary


def entropy_bootstrap_interval(outcomes: Sequence[tuple[np.ndarray, np.ndarray]],
                               entropy: Callable[[np.ndarray], float],
                               bootstrap: int = 1000, seed: int = 0
                               ) -> tuple[float, float]:
    """Basic-bootstrap 95% interval of the mean entropy over seeds, rollouts pooled.

    Each resample draws every seed's rollouts with replacement, apart from the other seeds',
    computes each seed's entropy over its resampled successful rollouts, and averages the
    seeds whose entropy is defined (finite). The interval is the basic (reverse-percentile)
    one, ``2 * estimate - (97.5th, 2.5th percentile)``, clipped to [0, 1]: a resample holds
    fewer distinct rollouts than the data, so the plug-in entropy of resamples is biased low,
    and the percentile interval can miss the estimate altogether; the basic one corrects for
    that shift (as `snnpc.tasks.avoiding.metrics.entropy_interval` does for one seed). At the
    bounds it degenerates: every seed's rollouts in one outcome give [0, 0], and a perfectly
    even split of the quadrotor's two sides gives [1, 1].

    Args:
        outcomes: per seed ``(successes (n,) bool, labels (n,) int)``: per rollout, whether it
            succeeded and its outcome's label (a side, a mode).
        entropy: a task's entropy of the labels ``(k,)`` of k successful rollouts.
        bootstrap: resamples.
        seed: seed of the resampling.

    Returns:
        ``(low, high)``; NaN when no seed has a defined entropy.
    """
    estimates = [entropy(labels[successes]) for successes, labels in outcomes]
    finite_estimates = [v for v in estimates if math.isfinite(v)]
    if not finite_estimates:
        return (math.nan, math.nan)
    estimate = float(np.mean(finite_estimates))
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(bootstrap):
        values = []
        for successes, labels in outcomes:
            index = rng.integers(0, len(successes), len(successes))
            values.append(entropy(labels[index][successes[index]]))
        finite = [v for v in values if math.isfinite(v)]
        if finite:
            draws.append(float(np.mean(finite)))
    if not draws:
        return (math.nan, math.nan)
    low, high = np.percentile(draws, [2.5, 97.5])
    return (float(np.clip(2 * estimate - high, 0, 1)), float(np.clip(2 * estimate - low, 0, 1)))
