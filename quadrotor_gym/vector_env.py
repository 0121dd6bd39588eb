"""Many vehicles per step: ``QuadrotorObstacle-v0`` as a Gymnasium `VectorEnv`.

`QuadrotorVectorEnvBase` flies N vehicles on the course of
`quadrotor_gym.obstacle_env.QuadrotorObstacleEnv` and holds everything that does not depend on
how the vehicles are simulated: argument checking (by the single env's own constructor), the
spaces, seeding, start-state draws, action checking, rewards, crash rules, sides, success, the
time limit, observations, infos and autoreset. A backend subclass simulates the vehicles
through four hooks (`_place`, `_advance`, `_laser`, `_contacts`). Two backends exist:

- `PyBulletVectorEnv` (here, ``backend="pybullet"``): N vehicles in one PyBullet world, one
  ``stepSimulation`` per physics step for all of them and one ``rayTestBatch`` per control step
  for all their laser beams;
- `quadrotor_gym.analytic_twin.AnalyticVectorEnv` (``backend="analytic"``): the analytic model,
  without PyBullet.

Make one with ``gym.make_vec("QuadrotorObstacle-v0", num_envs=N)`` (the registered
``vector_entry_point``, `quadrotor_gym.vector_entry.make_vector_env`; ``backend="analytic"``
for the twin) or directly,
``PyBulletVectorEnv(N, action_mode="velocity")``; the keyword arguments are the single env's.

## What differs from N single envs

Nothing but the batching. Row ``i`` of a `PyBulletVectorEnv` is ``gym.make(
"QuadrotorObstacle-v0", **kwargs)`` as gymnasium's `gymnasium.vector.SyncVectorEnv` steps it:
the same spaces, start draws, trajectories, rewards, terminations, truncations and infos
(``tests/quadrotor_gym/test_vector_env.py`` checks it against single envs):

| | N single envs in a `SyncVectorEnv` | `PyBulletVectorEnv` |
|---|---|---|
| world | a PyBullet client per env | one client for all vehicles (1) |
| physics step | a ``stepSimulation`` per env | one ``stepSimulation`` for all |
| laser | a ``rayTestBatch`` per env | one for all beams (2) |
| trajectories, laser | | bit for bit the same (3) |
| observations, rewards, terminations, infos | | bit for bit the same (4) |
| seeding | ``reset(seed=s)``: env ``i`` gets ``s + i`` | the same |
| time limit | gym.make's ``TimeLimit``, 300 steps | ``max_episode_steps``, 300 |
| autoreset | ``NEXT_STEP`` | ``NEXT_STEP``, or ``DISABLED`` (5) |
| infos | dict of arrays with ``_key`` masks | the same keys, dtypes and masks |
| rendering | per env | not supported: ``render_mode`` must be None |

1. The vehicles are in a collision group that collides with the world group (ground and
   cylinders) only, so they never touch each other, and the laser tests the world group
   only, so they never see each other.
2. Split at PyBullet's batch limit (`quadrotor_gym.obstacle_env.MAX_BEAMS` rays a call). A beam
   that passes farther than 5 cm from every cylinder's surface is not cast: PyBullet's answer
   for it is a miss (its ray test reports hits up to about 1 mm outside a cylinder, and a
   horizontal beam never meets the ground), ``laser_range``, and that is what it gets.
3. Each vehicle gets the single env's forces, computed with the same floating-point
   operations (the onboard loops on Python floats, as in the single env, from the state read
   as it reads it), and other vehicles in the world change nothing of a vehicle's dynamics.
   That matters: PyBullet's ray test turns round-off in a vehicle's pose into laser
   differences of up to millimetres (its convex cast stops within 1 mm of the surface).
4. Computed on numpy from the states and from Bullet's own rotation and quaternion, as the
   single env reads them, with squares and arc cosines on Python floats as the single env
   takes them (numpy's ``square`` and ``arccos`` differ from them in the last bit for some
   arguments).
5. ``autoreset_mode=AutoresetMode.DISABLED``: a finished vehicle waits (it gets no more forces;
   its rows stay as they were, its info masks False) until ``reset(options={"reset_mask":
   ...})`` resets it; `snnpc.evaluation` flies each start once this way.

The speed-up over single envs (``benchmarks/vector_env.py``, ``docs/benchmarks.md``) comes
from fewer PyBullet calls and less Python per vehicle; most of what is left is PyBullet's ray
test of each beam that hits a cylinder and the per-vehicle force and state calls, which
PyBullet has no batch call for.

Options of `reset`: ``{"initial_state": (N, 12) array}`` sets the vehicles' starts exactly (rows
of vehicles not reset are ignored); ``{"reset_mask": (N,) bool array}`` resets only those
vehicles, as gymnasium's vector envs do.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import pybullet as pb
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadrotor_gym.dynamics import ACTION_DIM, STATE_DIM
from quadrotor_gym.obstacle_env import (
    _WORLD_GROUP,
    MAX_BEAMS,
    QuadrotorObstacleEnv,
    _integer,
    _real_array,
    add_vehicle,
    body_state,
    build_course,
)

# A beam is cast only if it passes within this distance of a cylinder's surface (m). PyBullet's
# ray test against a cylinder (a convex cast) reports hits up to about 1 mm outside it, never
# farther, so the beams left out are misses there too.
_CAST_MARGIN = 0.05
# Where a vehicle whose episode has ended waits for its reset: far above the course, away from
# every contact and from every beam. It falls freely from rest, and is put back after
# _PARKED_STEPS control steps (33 s at 30 Hz): by then it has fallen at most 2.9 km (Bullet
# clamps its speed to 100 m/s), so a vehicle can wait for any number of steps.
_PARKING = [0.0, 0.0, 1.0e4]
_PARKED_STEPS = 1000
_AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED)
_INFO_KEYS = ("position", "quaternion", "velocity", "angular_velocity", "state", "laser",
              "crashed", "crash_reason", "success", "side")
# The base class keeps crash reasons and sides as small integer codes, one array per step, and
# makes the infos' object arrays from them by indexing these tables (code 0: None).
_CRASH_REASONS = np.array([None, "obstacle", "ground", "altitude", "out_of_bounds", "flip",
                           "diverged"], dtype=object)
_CRASH_CODES = {name: code for code, name in enumerate(_CRASH_REASONS) if name is not None}
_SIDES = np.array([None, "left", "right"], dtype=object)
_LEFT, _RIGHT = 1, 2
# Start draws taken from a vehicle's generator at a time (`QuadrotorVectorEnvBase._draw_starts`).
_PREDRAWN = 16


class QuadrotorVectorEnvBase(VectorEnv):
    """N vehicles on the course of `QuadrotorObstacleEnv`, simulated by a backend subclass.

    The task is the single env's, row by row (see the module docstring for what differs):
    observations ``(N, obs_dim)`` float32, rewards ``(N,)`` float64, terminations and
    truncations ``(N,)`` bool, and infos as a dict of ``(N, ...)`` arrays, each with its boolean
    mask ``"_" + key``, with the single env's keys. Autoreset is gymnasium's ``NEXT_STEP`` by
    default, or ``DISABLED`` (see `step`).

    A backend implements, on float64 numpy arrays:

    - ``_place(indices (k,), states (k, 12)) -> (k, 12)``: put those vehicles at exact states
      (`quadrotor_gym.dynamics` convention); return the states as the backend now holds them.
    - ``_advance(actions (N, 4)) -> (N, 12)``: hold the clipped actions over one control step
      for all N vehicles (an onboard loop recomputed at every physics step from the current
      state); return the new states; rows may be non-finite (diverged). Only the rows where
      ``self._flying`` (N,) is True are used: a backend may leave the other vehicles (their
      episodes have ended) where they are.
    - ``_laser(states (k, 12)) -> (k, n_beams)``: raw laser distances in m (``laser_range``
      where nothing is hit), beams from each vehicle's centre in its horizontal plane at
      ``laser_angles`` from its yaw; a new array (``info["laser"]`` is it).
    - ``_contacts() -> list[str | None]``: per vehicle ``"ground"``, ``"obstacle"`` or None, from
      the backend's contact detection after the last `_advance` (the geometric rules of the
      single env follow in any case).
    - ``close_extras()``: free the backend (`close` calls it once).

    and may override the attitude it reports and the elementwise math of the rules (defaults:
    from the Euler angles, numpy's): ``_tilt_cosines``, ``_body_velocities``,
    ``_info_quaternions``, ``_square``, ``_arccos``.

    Args:
        num_envs: the number of vehicles N, an integer >= 1.
        max_episode_steps: steps after which an episode is truncated (the registered env's
            300), an integer >= 1, or None for no limit.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (gymnasium's default) or
            ``AutoresetMode.DISABLED`` (or their values, ``"NextStep"``, ``"Disabled"``).
        **env_kwargs: the arguments of `QuadrotorObstacleEnv`, checked by it; ``render_mode``
            must be None.

    Raises:
        ValueError: for a bad ``num_envs``, ``max_episode_steps``, ``autoreset_mode`` or
            ``render_mode``, and whatever `QuadrotorObstacleEnv` raises for its arguments.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  # gymnasium's VectorEnv declares it so
        "autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, max_episode_steps: int | None = 300,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any) -> None:
        self.num_envs = _integer("num_envs", num_envs, lambda v: v >= 1, ">= 1")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            self.autoreset_mode = None  # type: ignore[assignment]
        if self.autoreset_mode not in _AUTORESET_MODES:
            raise ValueError(f"autoreset_mode must be one of "
                             f"{[mode.value for mode in _AUTORESET_MODES]}, "
                             f"got {autoreset_mode!r}")
        if max_episode_steps is not None:
            max_episode_steps = _integer("max_episode_steps", max_episode_steps,
                                         lambda v: v >= 1, ">= 1 (or None)")
        self.max_episode_steps = max_episode_steps
        if env_kwargs.get("render_mode") is not None:
            raise ValueError(f"the vector env does not render: render_mode must be None, got "
                             f"{env_kwargs['render_mode']!r}")
        self.env_kwargs = dict(env_kwargs)
        template = QuadrotorObstacleEnv(**env_kwargs)  # checks the arguments
        try:
            self.obs_mode = template.obs_mode
            self.action_mode = template.action_mode
            self.params = template.params
            self.control_hz = template.control_hz
            self.controller = template.controller
            self.dynamics = template.dynamics
            self.laser_range = template.laser_range
            self.laser_angles = template.laser_angles
            self.n_beams = len(template.laser_angles)
            self.obstacles = template.obstacles
            self.goal_x = template.goal_x
            self.cruise_altitude = template.cruise_altitude
            self.start_offset = template.start_offset
            self.start_velocity = template.start_velocity
            self.max_altitude = template.max_altitude
            self.lateral_bound = template.lateral_bound
            self.max_tilt = template.max_tilt
            self.control_cost = template.control_cost
            self.tilt_cost = template.tilt_cost
            self.crash_penalty = template.crash_penalty
            observation_space = cast(spaces.Box, template.observation_space)
            self.single_observation_space = observation_space
            self.single_action_space = template.action_space
        finally:
            template.close()
        self.metadata = {**self.metadata, "render_fps": self.control_hz,
                         "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._proprio_low = observation_space.low[self.n_beams:].astype(float)
        self._proprio_high = observation_space.high[self.n_beams:].astype(float)
        self._hover_action = self.dynamics.hover_action
        # The bounds of the single env's start draw: y, then the world velocity.
        self._start_high = np.array([self.start_offset, *[self.start_velocity] * 3])
        self._start_low = -self._start_high
        self._start_range = self._start_high - self._start_low  # as Generator.uniform has it
        n = self.num_envs
        self._generators: list[np.random.Generator | None] = [None] * n
        # Each vehicle's next _PREDRAWN uniform 4-vectors from its generator, and which is next
        # (_PREDRAWN: none left).
        self._units = np.zeros((n, _PREDRAWN, 4))
        self._next_unit = np.full(n, _PREDRAWN)
        self._states = np.zeros((n, STATE_DIM))  # the last finite state of each vehicle
        self._side_codes = np.zeros(n, dtype=np.int8)  # the side passed, in `_SIDES`' codes
        self._elapsed = np.zeros(n, dtype=np.int64)
        # Whose episode ended on the last step; and whose rows `_advance` is to fly: a backend
        # may leave the others where they are (a finished vehicle waits for its reset).
        self._finished = np.zeros(n, dtype=bool)
        self._flying = np.ones(n, dtype=bool)
        self._observations = np.zeros((n, *observation_space.shape), dtype=np.float32)
        # For `_observe` on all N rows: the proprioception's bounds per vehicle, quantity by
        # quantity (10, N) (numpy broadcasts a (10, 1) array slowly), and the flat indices that
        # gather state columns 0-2, 6-8 and 9-11 of an (N, 12) array (one call, where a copy
        # of the strided block copies row by row).
        self._proprio_bounds = (np.repeat(self._proprio_low[:, None], n, axis=1),
                                np.repeat(self._proprio_high[:, None], n, axis=1))
        self._column_index = {first: (STATE_DIM * np.arange(n)[:, None]
                                      + np.arange(first, first + 3)).ravel()
                              for first in (0, 6, 9)}
        self._ready = False  # reset has placed every vehicle

    # -- gymnasium API -------------------------------------------------------------------

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start new episodes and return ``(observations (N, obs_dim), infos)``.

        Args:
            seed: None (each vehicle keeps its generator, or gets a fresh one), an int ``s``
                (vehicle ``i`` draws as ``QuadrotorObstacleEnv.reset(seed=s + i)`` would), or
                a sequence of N ints or Nones.
            options: ``"initial_state"``: (N, 12) exact start states; ``"reset_mask"``: (N,)
                bool numpy array, the vehicles to reset (at least one); the others go on.

        Returns:
            The observations (rows of vehicles not reset are their current ones) and the infos
            of the vehicles reset (masked by ``"_" + key``).

        Raises:
            ValueError: on an unknown option, a bad seed list, reset mask or initial state
                (not real, finite and of shape (N, 12)), or a state the backend cannot hold as
                finite numbers (the vector env then needs a full reset).
            TypeError: for a reset mask that is not a bool numpy array (as gymnasium's).
            ResetNeeded: for a reset mask before every vehicle was reset.
        """
        n = self.num_envs
        options = dict(options or {})
        unknown = set(options) - {"initial_state", "reset_mask"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}: expected "
                             "'initial_state' and 'reset_mask'")
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds: list[int | None] = [int(seed) + i for i in range(n)]
        elif seed is None:
            seeds = [None] * n
        elif isinstance(seed, Sequence):
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"need {n} seeds, got {len(seeds)}")
        else:
            raise ValueError(f"seed must be None, an int or a sequence of {n}, got {seed!r}")
        mask = np.ones(n, dtype=bool)
        if "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
                raise TypeError(f"options['reset_mask'] must be a bool numpy array, got {mask!r}")
            if mask.shape != (n,) or not mask.any():
                raise ValueError(f"options['reset_mask'] must have shape ({n},) and a True "
                                 f"entry, got {mask!r}")
            if not self._ready:
                raise ResetNeeded("the first reset must reset every vehicle (no reset_mask)")
        indices = np.flatnonzero(mask)
        for i in indices:
            if seeds[i] is not None:
                self._generators[i] = seeding.np_random(seeds[i])[0]
                self._next_unit[i] = _PREDRAWN  # the old generator's draws are void
        if "initial_state" in options:
            starts = _real_array("initial_state", options["initial_state"], (n, STATE_DIM))
            starts = starts[indices]
        else:
            starts = self._draw_starts(indices)
        placed = self._place(indices, starts)
        if not np.isfinite(placed).all():
            self._ready = False
            bad = indices[~np.isfinite(placed).all(axis=1)]
            raise ValueError(f"initial states of vehicles {bad.tolist()} are not finite in the "
                             "simulation")
        self._ready = True
        self._states[indices] = placed
        self._side_codes[indices] = 0
        self._elapsed[indices] = 0
        self._finished[indices] = False
        crash = np.zeros(len(indices), dtype=np.int8)
        success = np.zeros(len(indices), dtype=bool)
        observations, infos = self._observe(indices, placed, crash, success)
        self._observations[indices] = observations
        return self._observations.copy(), infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
        """Hold ``actions`` (N, 4), clipped to [-1, 1], over one control step of every vehicle.

        A vehicle whose episode ended on the previous step does not fly (its action is
        ignored). With ``autoreset_mode`` ``NEXT_STEP`` it is reset: its row is its reset
        observation, reward 0, not terminated, not truncated. With ``DISABLED`` it waits where
        it ended until ``reset(options={"reset_mask": ...})`` resets it: its row is its last
        observation, reward 0, not terminated, not truncated, and its info masks are False.

        Returns:
            ``(observations (N, obs_dim), rewards (N,), terminated (N,), truncated (N,),
            infos)``; an episode is truncated after ``max_episode_steps`` steps. A row whose
            state became non-finite is a ``"diverged"`` crash on its last finite state, reward
            ``-crash_penalty``.

        Raises:
            ResetNeeded: before the first `reset`.
            ValueError: if ``actions`` is not a finite real array of shape (N, 4).
        """
        if not self._ready:
            raise ResetNeeded("call reset() before step()")
        n = self.num_envs
        actions = _real_array("actions", actions, (n, ACTION_DIM))
        np.minimum(np.maximum(actions, -1.0, out=actions), 1.0, out=actions)  # np.clip's values
        finished = self._finished
        flying = ~finished
        self._flying = flying
        x_before = self._states[:, 0].copy()
        advanced = self._advance(actions)
        contacts = self._contacts()
        finite = np.isfinite(advanced).all(axis=1)
        updated = flying & finite
        diverged = flying & ~finite
        if updated.all():
            self._states[:] = advanced
        else:  # all rows, then the others back (cheaper than a masked copy)
            kept = ~updated
            held = self._states[kept]
            self._states[:] = advanced
            self._states[kept] = held

        states = self._states
        # The crash rules and the reward need the (2, 2) entry of each body-to-world rotation
        # alone; the full observation needs the whole rotations of the states it shows, after
        # the resets (`_observe`).
        cos_tilt = self._tilt_cosines(states)
        crash = self._crash_codes(states, cos_tilt, contacts)
        crash[diverged] = _CRASH_CODES["diverged"]
        np.multiply(crash, flying, out=crash)  # none for the finished
        crashed = crash != 0
        x, y = states[:, 0], states[:, 1]
        success = updated & ~crashed & (x >= self.goal_x)
        if self.obstacles:
            passed = updated & (self._side_codes == 0) & (x >= self.obstacles[0][0])
            self._side_codes[passed] = np.where(y[passed] >= self.obstacles[0][1], _LEFT,
                                                _RIGHT)
        square = self._square
        tilt = self._arccos(np.minimum(np.maximum(cos_tilt, -1.0), 1.0))  # np.clip's values
        deviation = actions - self._hover_action
        control = (square(deviation[:, 0]) + square(deviation[:, 1]) + square(deviation[:, 2])
                   + square(deviation[:, 3]))
        rewards = (x - x_before - self.control_cost * control - self.tilt_cost * square(tilt)
                   - self.crash_penalty * crashed)
        rewards[diverged] = -self.crash_penalty
        rewards[finished] = 0.0
        self._elapsed[flying] += 1
        terminated = flying & (crashed | success)
        truncated = flying & (self._elapsed >= (self.max_episode_steps or np.inf))

        shown = flying.copy()  # the rows this step reports
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and finished.any():
            indices = np.flatnonzero(finished)
            # A drawn start is level at cruise altitude: always finite.
            self._states[indices] = self._place(indices, self._draw_starts(indices))
            self._side_codes[indices] = 0
            self._elapsed[indices] = 0
            shown |= finished
        if shown.all():  # every row (always so in NEXT_STEP mode): no gathering
            _, infos = self._observe(None, states, crash, success)  # into self._observations
        else:
            indices = np.flatnonzero(shown)
            self._observations[indices], infos = self._observe(
                indices, states[indices], crash[indices], success[indices])
        self._finished = (terminated | truncated) | (finished & ~shown)
        return self._observations.copy(), rewards, terminated, truncated, infos

    # -- shared logic --------------------------------------------------------------------

    def _draw_starts(self, indices: np.ndarray) -> np.ndarray:
        """Start states (k, 12) of ``indices`` (distinct), drawn as the single env draws them.

        The single env's reset draws ``generator.uniform(low, high)`` with 4-vectors, that is
        ``low + (high - low) * u`` with ``u`` the generator's next 4 doubles. Here each
        vehicle's generator gives its next `_PREDRAWN` ``u`` at once, in the same order (one
        call every `_PREDRAWN` resets), and the arithmetic runs on the whole batch: the same
        numbers as the single env's, from far fewer generator calls.
        """
        generators, units, next_unit = self._generators, self._units, self._next_unit
        for i in indices[next_unit[indices] == _PREDRAWN]:  # those with no draw left
            if generators[i] is None:
                generators[i] = seeding.np_random()[0]
            units[i] = cast(np.random.Generator, generators[i]).random((_PREDRAWN, 4))
            next_unit[i] = 0
        draws = self._start_low + self._start_range * units[indices, next_unit[indices]]
        next_unit[indices] += 1
        starts = np.zeros((len(indices), STATE_DIM))
        starts[:, 1], starts[:, 6:9] = draws[:, 0], draws[:, 1:]
        starts[:, 2] = self.cruise_altitude
        return starts

    def _crash_codes(self, states: np.ndarray, cos_tilt: np.ndarray,
                     contacts: list[str | None]) -> np.ndarray:
        """Per vehicle the single env's crash reason, as a code of `_CRASH_REASONS` (0: none).

        Contact first (``contacts``), then the geometric rules, in the single env's order:
        inside a cylinder's reach, ground, altitude, out of bounds, flip.

        Args:
            states: (N, 12) the vehicles' states.
            cos_tilt: (N,) the cosine of each one's tilt (its rotation's (2, 2) entry).
            contacts: N contact reasons from the backend (``"ground"``, ``"obstacle"``, None).

        Returns:
            (N,) int8 codes.
        """
        x, y, z = states[:, 0], states[:, 1], states[:, 2]
        radius = self.params.collision_radius
        inside = np.zeros(len(states), dtype=bool)
        for ox, oy, orad in self.obstacles:
            inside |= self._square(x - ox) + self._square(y - oy) <= (orad + radius) ** 2
        rules = [
            ("obstacle", inside),
            ("ground", z <= 0.5 * self.params.collision_height),
            ("altitude", z > self.max_altitude),
            ("out_of_bounds", (np.abs(y) > self.lateral_bound) | (x < -2.0)),
            ("flip", cos_tilt < math.cos(self.max_tilt)),
        ]
        codes = np.zeros(len(states), dtype=np.int8)
        for name, hit in reversed(rules):  # the first rule that holds wins
            codes[hit] = _CRASH_CODES[name]
        if contacts.count(None) < len(contacts):  # (list.count: no Python loop otherwise)
            touching = [i for i, contact in enumerate(contacts) if contact is not None]
            codes[touching] = [_CRASH_CODES[cast(str, contacts[i])] for i in touching]
        return codes

    def _observe(self, indices: np.ndarray | None, states: np.ndarray, crash: np.ndarray,
                 success: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Observations (k, obs_dim) and infos (masked to ``indices``) of vehicles ``indices``.

        Args:
            indices: (k,) the vehicles, or None for all N (then k = N).
            states: (k, 12) their states.
            crash: (k,) their crash reasons' codes (`_CRASH_REASONS`).
            success: (k,) whether each reached the goal.

        Returns:
            The observations, float32 (for ``indices`` None: ``self._observations``, written
            over), and the infos.
        """
        laser = self._laser(states)
        n, k = self.num_envs, len(states)
        observations = (self._observations if indices is None
                        else np.empty((k, *self._observations.shape[1:]), dtype=np.float32))
        # Computed in float64 and rounded to float32 as they are written (as astype would):
        # the laser times 1 / its range (the single env's arithmetic), then angles, body
        # velocity, rates and altitude, clipped to the space (np.clip's values), built quantity
        # by quantity.
        scale = 1.0 / self.laser_range
        if self.obs_mode == "full":
            body_velocity = self._body_velocities(indices, states)
            proprio = np.empty((len(self._proprio_low), k))
            proprio[0:3], proprio[3:6] = states[:, 3:6].T, body_velocity.T
            proprio[6:9], proprio[9] = states[:, 9:12].T, states[:, 2]
            low, high = (self._proprio_bounds if k == n else
                         (np.repeat(bound[:, None], k, axis=1)
                          for bound in (self._proprio_low, self._proprio_high)))
            np.minimum(np.maximum(proprio, low, out=proprio), high, out=proprio)
            observations[:, self.n_beams:] = proprio.T
            np.multiply(laser, scale, out=observations[:, :self.n_beams], casting="same_kind")
        else:
            np.multiply(laser, scale, out=observations, casting="same_kind")
        sides = self._side_codes if indices is None else self._side_codes[indices]
        # Each an array of its own: the state's parts are copied out of it.
        flat = np.ascontiguousarray(states).reshape(-1)
        parts = {first: (flat[self._column_index[first]].reshape(n, 3) if k == n
                         else states[:, first:first + 3].copy()) for first in (0, 6, 9)}
        values = {
            "position": parts[0], "quaternion": self._info_quaternions(indices, states),
            "velocity": parts[6], "angular_velocity": parts[9],
            "state": states.copy(), "laser": laser, "crashed": crash != 0,
            "crash_reason": _CRASH_REASONS[crash], "success": success, "side": _SIDES[sides],
        }
        if indices is None:  # every row
            mask = np.ones(n, dtype=bool)
            infos: dict[str, Any] = {}
            for key in _INFO_KEYS:
                infos[key], infos[f"_{key}"] = values[key], mask.copy()
            return observations, infos
        mask = np.zeros(n, dtype=bool)
        mask[indices] = True
        infos = {}
        for key in _INFO_KEYS:
            value = values[key]
            if value.dtype == object:
                array = np.full(n, None, dtype=object)
            else:
                array = np.zeros((n, *value.shape[1:]), dtype=value.dtype)
            array[indices] = value
            infos[key] = array
            infos[f"_{key}"] = mask.copy()
        return observations, infos

    # -- backend hooks -------------------------------------------------------------------

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _advance(self, actions: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _laser(self, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _contacts(self) -> list[str | None]:
        raise NotImplementedError

    # -- attitude and elementwise math: defaults a backend may override ----------------------

    def _tilt_cosines(self, states: np.ndarray) -> np.ndarray:
        """(N,) the cosine of each vehicle's tilt, its rotation's (2, 2) entry, from ``states``.

        Default: cos(pitch) cos(roll), `_rotations`' arithmetic.
        """
        return np.cos(states[:, 4]) * np.cos(states[:, 3])

    def _body_velocities(self, indices: np.ndarray | None, states: np.ndarray) -> np.ndarray:
        """(k, 3) the velocities of vehicles ``indices`` (None: all) at ``states`` in body axes.

        Default: the world velocities rotated by `_rotations` of the Euler angles.
        """
        return np.einsum("kji,kj->ki", _rotations(states[:, 3:6]), states[:, 6:9])

    def _info_quaternions(self, indices: np.ndarray | None, states: np.ndarray) -> np.ndarray:
        """(k, 4) the orientations (x, y, z, w) of vehicles ``indices`` (None: all), for infos.

        Default: `_quaternions` of the Euler angles.
        """
        return _quaternions(states[:, 3:6])

    @staticmethod
    def _square(values: np.ndarray) -> np.ndarray:
        """Elementwise square, for the reward and the crash rules (default: numpy's)."""
        return np.square(values)

    @staticmethod
    def _arccos(values: np.ndarray) -> np.ndarray:
        """Elementwise arc cosine in rad, for the reward's tilt (default: numpy's)."""
        return np.arccos(values)


def _rotations(euler: np.ndarray) -> np.ndarray:
    """`quadrotor_gym.dynamics.rotation_matrix` of (k, 3) angles: the same (k, 3, 3) numbers.

    Its expressions, operation for operation, written into one array instead of stacked.
    """
    cr, cp, cy = np.cos(euler[:, 0]), np.cos(euler[:, 1]), np.cos(euler[:, 2])
    sr, sp, sy = np.sin(euler[:, 0]), np.sin(euler[:, 1]), np.sin(euler[:, 2])
    cy_sp, sy_sp = cy * sp, sy * sp
    rotation = np.empty((len(euler), 3, 3))
    rotation[:, 0, 0] = cy * cp
    rotation[:, 0, 1] = cy_sp * sr - sy * cr
    rotation[:, 0, 2] = cy_sp * cr + sy * sr
    rotation[:, 1, 0] = sy * cp
    rotation[:, 1, 1] = sy_sp * sr + cy * cr
    rotation[:, 1, 2] = sy_sp * cr - cy * sr
    rotation[:, 2, 0] = -sp
    rotation[:, 2, 1] = cp * sr
    rotation[:, 2, 2] = cp * cr
    return rotation


def _quaternions(euler: np.ndarray) -> np.ndarray:
    """`quadrotor_gym.dynamics.quaternion_from_euler` of (k, 3) angles: the same (k, 4) numbers.

    Its expressions, operation for operation, written into one array instead of stacked.
    """
    half = 0.5 * euler
    cr, cp, cy = np.cos(half[:, 0]), np.cos(half[:, 1]), np.cos(half[:, 2])
    sr, sp, sy = np.sin(half[:, 0]), np.sin(half[:, 1]), np.sin(half[:, 2])
    cr_cp, sr_cp, cr_sp, sr_sp = cr * cp, sr * cp, cr * sp, sr * sp
    quaternion = np.empty((len(euler), 4))
    quaternion[:, 0] = sr_cp * cy - cr_sp * sy
    quaternion[:, 1] = cr_sp * cy + sr_cp * sy
    quaternion[:, 2] = cr_cp * sy - sr_sp * cy
    quaternion[:, 3] = cr_cp * cy + sr_sp * sy
    return quaternion


class PyBulletVectorEnv(QuadrotorVectorEnvBase):
    """N vehicles in one PyBullet world (DIRECT), as `QuadrotorObstacleEnv` simulates one.

    The world is the single env's (`quadrotor_gym.obstacle_env.build_course`) with N vehicles
    (`quadrotor_gym.obstacle_env.add_vehicle`) that collide with the ground and the cylinders
    only. Per physics step each vehicle gets its rotor forces and drag torque, and one
    ``stepSimulation`` steps them all; per control step one ``rayTestBatch`` casts the beams of
    all vehicles that can hit a cylinder. See the module docstring for what differs from N
    single envs, and `QuadrotorVectorEnvBase` for the API.

    Args:
        num_envs: the number of vehicles N, an integer >= 1.
        max_episode_steps: steps after which an episode is truncated (300), or None.
        autoreset_mode: ``NEXT_STEP`` (default) or ``DISABLED``, see `QuadrotorVectorEnvBase`.
        **env_kwargs: the arguments of `QuadrotorObstacleEnv`; ``render_mode`` must be None.

    Raises:
        ValueError: as `QuadrotorVectorEnvBase`.
        RuntimeError: if PyBullet cannot connect.
    """

    def __init__(self, num_envs: int, max_episode_steps: int | None = 300,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any) -> None:
        super().__init__(num_envs, max_episode_steps, autoreset_mode, **env_kwargs)
        self._client = pb.connect(pb.DIRECT)
        if self._client < 0:
            raise RuntimeError("cannot connect to PyBullet")
        cid = self._client
        # Frees the client when the env is garbage-collected unclosed; `close` runs it early.
        self._disconnect = weakref.finalize(self, pb.disconnect, physicsClientId=cid)
        self._ground, _ = build_course(cid, self.obstacles, self.params.gravity)
        self._vehicles = [add_vehicle(cid, self.params, self.cruise_altitude)
                          for _ in range(self.num_envs)]
        self._vehicle_index = {body: i for i, body in enumerate(self._vehicles)}
        self._rotor_positions = [list(r) for r in self.params.rotor_positions]
        self._yaw_mixer = self.params.mixer[2].tolist()
        self._half_max_thrust = 0.5 * self.params.max_thrust
        # As the single env computes them, so that the beams' end points are the same floats.
        self._beam_cos = np.array(np.cos(self.laser_angles).tolist())
        self._beam_sin = np.array(np.sin(self.laser_angles).tolist())
        self._held = np.zeros((self.num_envs, STATE_DIM))  # the states read last
        # Bullet's orientation of each vehicle's last finite state read, as the single env keeps
        # it: the row-major body-to-world rotation and the quaternion (x, y, z, w).
        self._bullet_rotations = np.tile(np.eye(3).ravel(), (self.num_envs, 1))
        self._bullet_quaternions = np.tile([0.0, 0.0, 0.0, 1.0], (self.num_envs, 1))
        self._parked_for = np.full(self.num_envs, -1)  # control steps since parked (-1: not)

    def close_extras(self, **kwargs: Any) -> None:
        """Disconnect from the PyBullet server (`close` calls it once)."""
        self._disconnect()

    def _read(self, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """The states (k, 12) of vehicles ``indices``, read as the single env reads its own.

        (`quadrotor_gym.obstacle_env.body_state`); they are kept as the states read last, and
        the rotations and quaternions of the finite ones as those of the last finite states.
        """
        if len(indices) == 0:  # no vehicle flying
            return np.empty((0, STATE_DIM))
        cid, bodies = self._client, self._vehicles
        reads = [body_state(cid, bodies[i]) for i in indices]
        states = np.array([state for state, _, _ in reads]).reshape(len(indices), STATE_DIM)
        self._held[indices] = states
        finite = np.isfinite(states).all(axis=1)
        kept = [read for read, ok in zip(reads, finite, strict=True) if ok]
        if kept:
            rows = np.asarray(indices)[finite]
            self._bullet_quaternions[rows] = [quaternion for _, quaternion, _ in kept]
            self._bullet_rotations[rows] = [rotation for _, _, rotation in kept]
        return states

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        cid = self._client
        self._parked_for[indices] = -1
        for i, state in zip(indices, states, strict=True):
            body = self._vehicles[i]
            quaternion = pb.getQuaternionFromEuler(state[3:6].tolist())
            rotation = np.array(pb.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
            pb.resetBasePositionAndOrientation(body, state[0:3].tolist(), quaternion,
                                               physicsClientId=cid)
            pb.resetBaseVelocity(body, state[6:9].tolist(), (rotation @ state[9:12]).tolist(),
                                 physicsClientId=cid)
        return self._read(indices)

    def _advance(self, actions: np.ndarray) -> np.ndarray:
        cid, frame, bodies = self._client, pb.LINK_FRAME, self._vehicles
        force, torque, simulate = pb.applyExternalForce, pb.applyExternalTorque, pb.stepSimulation
        p0, p1, p2, p3 = self._rotor_positions
        m0, m1, m2, m3 = self._yaw_mixer
        controller = self.controller
        # Only the flying vehicles get forces. A finished one waits at the parking place until
        # its reset, so that it costs no contact solving meanwhile.
        waiting = np.flatnonzero(~self._flying)
        parked_for = self._parked_for[waiting]
        for i in waiting[(parked_for < 0) | (parked_for >= _PARKED_STEPS)].tolist():
            pb.resetBasePositionAndOrientation(bodies[i], _PARKING, [0.0, 0.0, 0.0, 1.0], cid)
            pb.resetBaseVelocity(bodies[i], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], cid)
            self._parked_for[i] = 0
        self._parked_for[waiting] += 1
        flying = np.flatnonzero(self._flying).tolist()
        bodies = [bodies[i] for i in flying]
        # Each vehicle gets the single env's wrench, computed with the same floating-point
        # operations (`QuadrotorObstacleEnv.step`): each thrust at its rotor, the drag torque
        # (summed from 0.0 in the rotors' order) at the body. PyBullet's calls take positional
        # arguments: it parses them faster than keywords.
        if controller is None:  # thrusts, and so the wrenches, held over the control step
            wrenches = [([0.0, 0.0, t0], [0.0, 0.0, t1], [0.0, 0.0, t2], [0.0, 0.0, t3],
                         [0.0, 0.0, 0.0 + m0 * t0 + m1 * t1 + m2 * t2 + m3 * t3])
                        for t0, t1, t2, t3 in
                        ((actions[flying] + 1.0) * self._half_max_thrust).tolist()]
            for _ in range(self.dynamics.substeps):
                for body, (f0, f1, f2, f3, drag) in zip(bodies, wrenches, strict=True):
                    force(body, -1, f0, p0, frame, cid)
                    force(body, -1, f1, p1, frame, cid)
                    force(body, -1, f2, p2, frame, cid)
                    force(body, -1, f3, p3, frame, cid)
                    torque(body, -1, drag, frame, cid)
                simulate(cid)
        else:
            # The onboard loop of each vehicle on its current physics state, on Python floats
            # as in the single env (`hold`): bit for bit its thrusts (round-off in the state
            # would reach the laser, whose hits move by up to millimetres with it).
            loops = [controller.hold(u) for u in actions[flying].tolist()]
            states = self._held[flying].tolist()
            for substep in range(self.dynamics.substeps):
                if substep:
                    states = [body_state(cid, body)[0] for body in bodies]
                for body, loop, state in zip(bodies, loops, states, strict=True):
                    t0, t1, t2, t3 = loop(state)
                    force(body, -1, [0.0, 0.0, t0], p0, frame, cid)
                    force(body, -1, [0.0, 0.0, t1], p1, frame, cid)
                    force(body, -1, [0.0, 0.0, t2], p2, frame, cid)
                    force(body, -1, [0.0, 0.0, t3], p3, frame, cid)
                    torque(body, -1, [0.0, 0.0, 0.0 + m0 * t0 + m1 * t1 + m2 * t2 + m3 * t3],
                           frame, cid)
                simulate(cid)
        self._read(flying)
        return self._held.copy()

    def _laser(self, states: np.ndarray) -> np.ndarray:
        x, y, z = states[:, 0:1], states[:, 1:2], states[:, 2:3]
        yaw = states[:, 5].tolist()
        cos_yaw = np.array([math.cos(v) for v in yaw])[:, None]
        sin_yaw = np.array([math.sin(v) for v in yaw])[:, None]
        c, s, reach = self._beam_cos, self._beam_sin, self.laser_range
        # The single env's arithmetic, elementwise: the same end points, bit for bit.
        end_x = x + reach * (c * cos_yaw - s * sin_yaw)
        end_y = y + reach * (s * cos_yaw + c * sin_yaw)
        near = np.zeros(end_x.shape, dtype=bool)
        for ox, oy, radius in self.obstacles:
            # Closest approach of each beam segment to the cylinder's axis, in the plane.
            dx, dy = end_x - x, end_y - y
            t = np.clip(((ox - x) * dx + (oy - y) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
            gap_x, gap_y = x + t * dx - ox, y + t * dy - oy
            near |= gap_x * gap_x + gap_y * gap_y <= (radius + _CAST_MARGIN) ** 2
        distances = np.full(end_x.shape, reach)
        rows, beams = np.nonzero(near)
        if len(rows):
            starts = np.concatenate([x, y, z], axis=1)[rows]
            ends = np.stack([end_x[rows, beams], end_y[rows, beams], z[rows, 0]], axis=1)
            fractions = []
            for first in range(0, len(rows), MAX_BEAMS):
                hits = pb.rayTestBatch(starts[first:first + MAX_BEAMS].tolist(),
                                       ends[first:first + MAX_BEAMS].tolist(),
                                       collisionFilterMask=_WORLD_GROUP,
                                       physicsClientId=self._client)
                fractions += [h[2] for h in hits]
            distances[rows, beams] = reach * np.array(fractions)  # a miss has fraction 1
        return distances

    # The attitude and the math of the single env, so that rewards, crash rules, observations
    # and infos come out as its own, bit for bit: Bullet's rotation and quaternion (the Euler
    # angles' differ from them by round-off), and squares and arc cosines on Python floats, as
    # the single env takes them (Python's ``v ** 2`` and ``math.acos`` call libm's pow and
    # acos; numpy's square and arccos differ from them in the last bit for about 0.1% and 8%
    # of arguments).

    def _tilt_cosines(self, states: np.ndarray) -> np.ndarray:
        return self._bullet_rotations[:, 8].copy()

    def _body_velocities(self, indices: np.ndarray | None, states: np.ndarray) -> np.ndarray:
        r = self._bullet_rotations if indices is None else self._bullet_rotations[indices]
        vx, vy, vz = states[:, 6], states[:, 7], states[:, 8]
        # `quadrotor_gym.obstacle_env._to_body`'s sums, elementwise.
        body = np.empty((len(states), 3))
        body[:, 0] = r[:, 0] * vx + r[:, 3] * vy + r[:, 6] * vz
        body[:, 1] = r[:, 1] * vx + r[:, 4] * vy + r[:, 7] * vz
        body[:, 2] = r[:, 2] * vx + r[:, 5] * vy + r[:, 8] * vz
        return body

    def _info_quaternions(self, indices: np.ndarray | None, states: np.ndarray) -> np.ndarray:
        quaternions = self._bullet_quaternions
        return quaternions.copy() if indices is None else quaternions[indices]

    @staticmethod
    def _square(values: np.ndarray) -> np.ndarray:
        return np.array([v**2 for v in values.tolist()])

    @staticmethod
    def _arccos(values: np.ndarray) -> np.ndarray:
        return np.array([math.acos(v) for v in values.tolist()])

    def _contacts(self) -> list[str | None]:
        contacts: list[str | None] = [None] * self.num_envs
        index, ground = self._vehicle_index, self._ground
        for point in pb.getContactPoints(physicsClientId=self._client):
            body_a, body_b = point[1], point[2]
            if body_a in index:
                vehicle, other = index[body_a], body_b
            elif body_b in index:
                vehicle, other = index[body_b], body_a
            else:  # no vehicle in this pair
                continue
            if contacts[vehicle] is None:
                contacts[vehicle] = "ground" if other == ground else "obstacle"
        return contacts
