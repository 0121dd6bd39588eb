"""Scripted demonstrations of ``Avoiding-v0`` covering all 24 modes, as a `gps.DemoDataset`.

D3IL's own Avoiding data are human demonstrations (teleoperated); these are scripted, so
that every mode is covered equally and every draw follows from one seed.

**The path of a mode.** A mode fixes one gap per row (`avoiding_gym.mode_gaps`). Each gap has
a centre x: the inner gaps halfway between two obstacles, the outer ones 0.075 m (D3IL's
obstacle offset, half the spacing within a row) beyond the outermost obstacle, so the centres
of rows 1-3 are (0.425, 0.575), (0.35, 0.5, 0.65) and (0.275, 0.425, 0.575, 0.725) m. The
reference path holds the gap's x, plus noise, on a straight stretch ``y in [row - band, row +
band]`` through each row, and moves laterally between the rows, where no obstacle is, along a
quintic smoothstep ``x(y)`` (zero slope and curvature where it joins a stretch); it starts at
the start position and ends ``end_margin`` past the goal line, at the last row's x plus noise.
The path is a function ``x(y)``, densely sampled: a polyline of points at most 0.5 mm apart.

**Following it.** A proportional controller on the desired position ``d`` (observed) chases a
carrot on the path: ``a_mean = clip(gain (c - d), +-max_step)``, where ``c`` lies ``speed /
gain`` of arc length ahead of the path point nearest to ``d`` (searched forward from the last
one, so progress never goes back). On the path, ``d`` then advances by ``speed`` per step;
``speed`` is the path's length over a duration drawn uniformly from ``steps`` per
demonstration. The executed action adds Gaussian noise, ``a = clip(a_mean + e)``, ``e ~ N(0,
action_std^2 I)``; ``action_std^2 I`` is the recorded covariance.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from avoiding_gym import (
    ENV_ID,
    GOAL_Y,
    N_MODES,
    ROW_OBSTACLE_X,
    ROW_Y,
    mode_gaps,
)
from gps import DemoDataset
from gps.dataset import NO_MODE
from snnpc.imitation.evaluation import EpisodeOutcome
from snnpc.imitation.recording import ActionRule, Start, record_demonstrations

GAP_OFFSET = 0.075  # m: D3IL's obstacle_offset; an outer gap's centre is this far outside
_SAMPLE_SPACING = 5e-4  # m: the reference polyline's points are at most this far apart
_SEARCH_AHEAD = 0.03  # m of arc searched ahead of the last nearest point
#: The datasets' name of each mode ``0 .. 23``: its gaps in rows 1, 2 and 3, each counted from
#: low x (`avoiding_gym.mode_gaps`), e.g. ``"gaps 1-0-3"`` for mode 15.
MODE_NAMES = tuple("gaps " + "-".join(map(str, mode_gaps(mode))) for mode in range(N_MODES))

Point = Sequence[float] | np.ndarray  # (x, y), m


def gap_centres() -> tuple[tuple[float, ...], ...]:
    """The x of each gap's centre, row by row, in increasing x (m); see the module docstring."""
    return tuple(
        (xs[0] - GAP_OFFSET, *((a + b) / 2 for a, b in itertools.pairwise(xs)),
         xs[-1] + GAP_OFFSET)
        for xs in ROW_OBSTACLE_X)


@dataclass(frozen=True)
class DemoSettings:
    """How the scripted demonstrator draws and follows a path (saved in dataset metadata).

    Attributes:
        steps: (low, high): the path's duration in steps is drawn uniformly from these
            integers; the registered time limit is 150.
        gain: the proportional controller's gain, in (0, 1].
        band: half-height of the straight stretch through each row, m: the rod is straight
            while within ``band`` of a row's y (an obstacle and the rod reach 0.04 m).
        waypoint_std: standard deviation of the noise on each row's gap x and the end x, m.
        waypoint_bound: the waypoint noise is clipped to +-this, m (an inner gap leaves the rod
            0.04 m on each side of its centre).
        action_std: standard deviation of the action noise per axis, m per step.
        end_margin: the path ends this far past the goal line, m.
    """

    steps: tuple[int, int] = (80, 110)
    gain: float = 0.5
    band: float = 0.045
    waypoint_std: float = 0.01
    waypoint_bound: float = 0.02
    action_std: float = 1e-3
    end_margin: float = 0.1

    def __post_init__(self) -> None:
        low, high = self.steps
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in self.steps) or not (
                1 <= low <= high):
            raise ValueError(f"steps must be integers 1 <= low <= high, got {self.steps!r}")
        checks = {"gain": lambda v: 0 < v <= 1, "band": lambda v: 0 < v < 0.09,
                  "waypoint_std": lambda v: v >= 0, "waypoint_bound": lambda v: v >= 0,
                  "action_std": lambda v: v > 0, "end_margin": lambda v: v > 0}
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and ok(value)):
                raise ValueError(f"{name} is out of range: {value!r}")


def reference_path(start: Point, mode: int, rng: np.random.Generator,
                   settings: DemoSettings) -> np.ndarray:
    """A noisy reference path from ``start`` through the gaps of ``mode``.

    Args:
        start: (x, y) start position, m; below the first row's stretch.
        mode: in [0, 24).
        rng: draws the waypoint noise (4 normal draws).
        settings: the band, the noise and the end margin.

    Returns:
        ``(K, 2)`` points (x, y) in m, y increasing, from ``start`` to ``GOAL_Y + end_margin``.

    Raises:
        ValueError: if ``start`` is not below the first row's stretch.
    """
    sx, sy = float(start[0]), float(start[1])
    band = settings.band
    if not sy < ROW_Y[0] - band:
        raise ValueError(f"start y {sy} must be below the first row's stretch "
                         f"({ROW_Y[0] - band})")
    noise = np.clip(rng.normal(0.0, settings.waypoint_std, 4), -settings.waypoint_bound,
                    settings.waypoint_bound)
    xs = [centres[g] + float(e) for centres, g, e in
          zip(gap_centres(), mode_gaps(mode), noise[:3], strict=True)]
    knots = [(sx, sy)]
    for x, y in zip(xs, ROW_Y, strict=True):
        knots += [(x, y - band), (x, y + band)]
    knots.append((xs[-1] + float(noise[3]), GOAL_Y + settings.end_margin))
    pieces = []
    for (x0, y0), (x1, y1) in itertools.pairwise(knots):
        # The smoothstep's slope is at most 15/8: consecutive points are at most
        # _SAMPLE_SPACING apart in |dx| + |dy|.
        count = max(2, math.ceil((15 / 8 * abs(x1 - x0) + (y1 - y0)) / _SAMPLE_SPACING) + 1)
        u = np.linspace(0.0, 1.0, count)[:-1]
        blend = u**3 * (10.0 + u * (-15.0 + 6.0 * u))  # quintic smoothstep
        pieces.append(np.stack([x0 + (x1 - x0) * blend, y0 + (y1 - y0) * u], axis=1))
    pieces.append(np.array([knots[-1]]))
    return np.concatenate(pieces)


class ScriptedDemonstrator:
    """One demonstration's controller: a drawn path through a mode's gaps and its follower.

    Args:
        start: (x, y) start position, m.
        mode: the mode to demonstrate, in [0, 24).
        rng: draws the path and its duration now and the action noise in `act`.
        settings: see `DemoSettings`.
        max_step: the env's action bound, m per step.
    """

    def __init__(self, start: Point, mode: int, rng: np.random.Generator,
                 settings: DemoSettings, max_step: float) -> None:
        self.mode = mode
        self.path = reference_path(start, mode, rng, settings)
        self._arc = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(self.path, axis=0), axis=1))])
        steps = int(rng.integers(settings.steps[0], settings.steps[1] + 1))
        self.speed = float(self._arc[-1]) / steps  # m per step along the path
        self._lookahead = self.speed / settings.gain
        self._gain = settings.gain
        self._max_step = max_step
        self._action_std = settings.action_std
        self._rng = rng
        self._nearest = 0

    @property
    def covariance(self) -> np.ndarray:
        """The action noise covariance ``action_std^2 I`` (2, 2), (m per step)^2."""
        return self._action_std**2 * np.eye(2)

    def mean_action(self, desired: Point) -> np.ndarray:
        """The controller's action (2,), m per step, for the desired position ``desired`` (2,)."""
        d = np.asarray(desired, dtype=float)
        arc = self._arc
        stop = int(np.searchsorted(arc, arc[self._nearest] + _SEARCH_AHEAD, side="right"))
        window = self.path[self._nearest:stop]
        self._nearest += int(np.argmin(((window - d) ** 2).sum(axis=1)))
        carrot = min(len(arc) - 1, int(np.searchsorted(arc, arc[self._nearest] + self._lookahead)))
        return np.clip(self._gain * (self.path[carrot] - d), -self._max_step, self._max_step)

    def act(self, desired: Point, noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The executed and the mean action (both (2,), m per step) at ``desired`` (2,).

        Args:
            desired: the desired position (x, y), m.
            noise: whether to add the action noise (else the executed action is the mean).
        """
        mean = self.mean_action(desired)
        if not noise:
            return mean, mean
        executed = mean + self._rng.normal(0.0, self._action_std, 2)
        return np.clip(executed, -self._max_step, self._max_step), mean


class ScriptedPolicy:
    """The scripted demonstrator as a policy with SB3's ``predict``, one mode per episode.

    At each episode start (``episode_start[i]``, or the first call for env ``i``) it draws a
    mode uniformly from ``modes`` and a `ScriptedDemonstrator` from the rod's observed position.
    ``deterministic=True`` drops the action noise only: the mode and the path are the policy's
    plan and stay drawn. Its plans live in the policy (``state`` is returned as None).

    Args:
        seed: seeds the policy's generator (modes, paths, action noise).
        settings: see `DemoSettings`.
        max_step: the env's action bound, m per step.
        modes: the modes to draw from; default all 24.
    """

    def __init__(self, seed: int | np.random.SeedSequence | None = None,
                 settings: DemoSettings | None = None, max_step: float = 0.02,
                 modes: Sequence[int] | None = None) -> None:
        self.settings = settings or DemoSettings()
        self.max_step = max_step
        self.modes = list(range(N_MODES) if modes is None else modes)
        for mode in self.modes:
            mode_gaps(mode)  # validates
        self._rng = np.random.default_rng(seed)
        self._plans: list[ScriptedDemonstrator | None] = []

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, None]:
        """Actions for observations ``(n, 4)`` or ``(4,)`` (desired x, y, rod x, y; m).

        Args:
            observation: one or a batch of `Avoiding-v0` observations.
            state: ignored (SB3's recurrent state; the plans are kept here).
            episode_start: ``(n,)`` bool, True where an episode starts; None: none does.
            deterministic: whether to act with the mean action.

        Returns:
            Actions ``(n, 2)`` (``(2,)`` for one observation), float32, and None.
        """
        obs = np.asarray(observation, dtype=float)
        batch = obs.reshape(-1, 4)
        starts = (np.zeros(len(batch), dtype=bool) if episode_start is None
                  else np.asarray(episode_start, dtype=bool).reshape(-1))
        if len(self._plans) != len(batch):
            self._plans = [None] * len(batch)
        actions = np.empty((len(batch), 2), dtype=np.float32)
        for i, row in enumerate(batch):
            plan = self._plans[i]
            if plan is None or starts[i]:
                mode = self.modes[int(self._rng.integers(len(self.modes)))]
                plan = self._plans[i] = ScriptedDemonstrator(
                    row[2:4], mode, self._rng, self.settings, self.max_step)
            actions[i] = plan.act(row[0:2], noise=not deterministic)[0]
        return (actions if obs.ndim == 2 else actions[0]), None


def collect_demonstrations(n_per_mode: int = 4, seed: int | None = 0,
                           env_kwargs: dict[str, Any] | None = None,
                           settings: DemoSettings | None = None) -> DemoDataset:
    """Roll out the scripted demonstrator ``n_per_mode`` times for each of the 24 modes.

    Args:
        n_per_mode: demonstrations per mode (D3IL's human dataset has 96 in all, 4 per mode),
            >= 1.
        seed: base seed. ``np.random.SeedSequence(seed).spawn(1 + 24 n_per_mode)``: child 0
            shuffles the planned modes; child ``1 + i`` is demonstration ``i``'s, and its two
            children seed the env's reset (the start draw) and the demonstrator (path,
            duration, action noise).
        env_kwargs: `Avoiding-v0`'s constructor arguments.
        settings: see `DemoSettings`.

    Returns:
        A `gps.DemoDataset` of ``24 n_per_mode`` trajectories in shuffled mode order.
        Per step: ``observations`` (4,) as the env gives them (desired x, y, rod x, y; m),
        the executed ``actions`` and the controller's ``action_means`` (2,) (m per step),
        ``action_covariances`` ``action_std^2 I``, ``states`` = the same four positions in
        float64 (with the final one). Per trajectory: ``condition_ids`` = its index (each has
        its own start draw), ``success``, ``crash_reasons``, ``modes`` = the mode the env
        recorded (``12 g_1 + 4 g_2 + g_3``, -1 where it recorded none), with the 24
        ``mode_names`` `MODE_NAMES` (``"gaps g_1-g_2-g_3"``), and the outcomes (rewards, final
        observations, terminated, truncated). ``metadata`` holds ``env_id``, ``env_kwargs``,
        ``settings``, ``seed`` (the SeedSequence's entropy), ``n_per_mode``, ``planned_modes``
        (the mode scripted, per trajectory) and the field conventions.

    Raises:
        ValueError: if ``n_per_mode`` is not a positive integer.
    """
    if isinstance(n_per_mode, bool) or not isinstance(n_per_mode, int) or n_per_mode < 1:
        raise ValueError(f"n_per_mode must be a positive integer, got {n_per_mode!r}")
    settings = settings or DemoSettings()
    env_kwargs = dict(env_kwargs or {})
    sequence = np.random.SeedSequence(seed)
    order_seed, *episode_seeds = sequence.spawn(1 + N_MODES * n_per_mode)
    planned = np.random.default_rng(order_seed).permutation(
        np.repeat(np.arange(N_MODES), n_per_mode)).tolist()
    metadata = {
        "env_id": ENV_ID, "env_kwargs": env_kwargs, "settings": asdict(settings),
        "seed": sequence.entropy, "n_per_mode": n_per_mode, "planned_modes": planned,
        "seeding": "np.random.SeedSequence(seed).spawn(1 + 24 n_per_mode): child 0 shuffles "
                   "the planned modes; child 1 + i is demonstration i's: its children seed "
                   "env.reset and the demonstrator",
        "observation": "desired x, desired y, rod x, rod y (m), as D3IL's obs_dim = 4",
        "state": "the observation's four positions in float64",
        "condition_ids": "the trajectory's index: each has its own start draw",
        "mode": "12 g1 + 4 g2 + g3, g_k the gap passed in row k from low x; -1: not all "
                "rows passed",
    }
    env = gym.make(ENV_ID, **env_kwargs)
    try:
        max_step = float(env.unwrapped.max_step)  # type: ignore[attr-defined]

        def starter(mode: int, plan_seed: np.random.SeedSequence) -> Start:
            def start(obs: np.ndarray, info: dict[str, Any]) -> tuple[ActionRule, np.ndarray]:
                demonstrator = ScriptedDemonstrator(info["position"], mode,
                                                    np.random.default_rng(plan_seed), settings,
                                                    max_step)
                return (lambda obs, info: demonstrator.act(info["desired_position"]),
                        demonstrator.covariance)
            return start

        episodes = []
        for mode, episode_seed in zip(planned, episode_seeds, strict=True):
            reset_seed, plan_seed = episode_seed.spawn(2)
            episodes.append((int(reset_seed.generate_state(1)[0]), starter(mode, plan_seed)))
        return record_demonstrations(
            env, episodes,
            state=lambda obs, info: np.concatenate([info["desired_position"], info["position"]]),
            outcome=lambda info, states: EpisodeOutcome(
                bool(info["success"]), NO_MODE if info["mode"] is None else info["mode"],
                info["crash_reason"]),
            mode_names=MODE_NAMES, metadata=metadata)
    finally:
        env.close()
