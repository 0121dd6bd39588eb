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
``vector_entry_point``, `make_vector_env`; ``backend="analytic"`` for the twin) or directly,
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
| observations, rewards | | to round-off (4) |
| ``info["quaternion"]`` | Bullet's | from the Euler angles, to round-off (4) |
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
4. Computed from the 12-dim state on numpy (the single env uses Bullet's quaternion).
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
from collections.abc import Iterable, Sequence
from typing import Any, cast

import numpy as np
import pybullet as pb
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadrotor_gym.dynamics import (
    ACTION_DIM,
    STATE_DIM,
    quaternion_from_euler,
    rotation_matrix,
)
from quadrotor_gym.obstacle_env import (
    _WORLD_GROUP,
    MAX_BEAMS,
    QuadrotorObstacleEnv,
    _integer,
    _to_body,
    add_vehicle,
    build_course,
)

BACKENDS = ("pybullet", "analytic")
# A beam is cast only if it passes within this distance of a cylinder's surface (m). PyBullet's
# ray test against a cylinder (a convex cast) reports hits up to about 1 mm outside it, never
# farther, so the beams left out are misses there too.
_CAST_MARGIN = 0.05
# Where a vehicle whose episode has ended waits for its reset: far above the course, away from
# every contact (it falls freely, a few hundred metres in an episode) and from every beam.
_PARKING = [0.0, 0.0, 1.0e4]
_AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED)
_INFO_KEYS = ("position", "quaternion", "velocity", "angular_velocity", "state", "laser",
              "crashed", "crash_reason", "success", "side")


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
      ``laser_angles`` from its yaw.
    - ``_contacts() -> list[str | None]``: per vehicle ``"ground"``, ``"obstacle"`` or None, from
      the backend's contact detection after the last `_advance` (the geometric rules of the
      single env follow in any case).
    - ``close_extras()``: free the backend (`close` calls it once).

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
        n = self.num_envs
        self._generators: list[np.random.Generator | None] = [None] * n
        self._states = np.zeros((n, STATE_DIM))  # the last finite state of each vehicle
        self._sides = np.full(n, None, dtype=object)
        self._elapsed = np.zeros(n, dtype=np.int64)
        # Whose episode ended on the last step; and whose rows `_advance` is to fly: a backend
        # may leave the others where they are (a finished vehicle waits for its reset).
        self._finished = np.zeros(n, dtype=bool)
        self._flying = np.ones(n, dtype=bool)
        self._observations = np.zeros((n, *observation_space.shape), dtype=np.float32)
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
        self._sides[indices] = None
        self._elapsed[indices] = 0
        self._finished[indices] = False
        crash = np.full(len(indices), None, dtype=object)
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
        actions = np.clip(_real_array("actions", actions, (n, ACTION_DIM)), -1.0, 1.0)
        finished = self._finished
        flying = ~finished
        self._flying = flying
        x_before = self._states[:, 0].copy()
        advanced = self._advance(actions)
        contacts = self._contacts()
        finite = np.isfinite(advanced).all(axis=1)
        updated = flying & finite
        diverged = flying & ~finite
        self._states[updated] = advanced[updated]

        states = self._states
        rotation = rotation_matrix(states[:, 3:6])
        crash = self._crash_reasons(states, rotation, contacts)
        crash[diverged] = "diverged"
        crash[finished] = None
        crashed = crash != None  # noqa: E711
        x, y = states[:, 0], states[:, 1]
        success = updated & ~crashed & (x >= self.goal_x)
        if self.obstacles:
            passed = (updated & (self._sides == None)  # noqa: E711
                      & (x >= self.obstacles[0][0]))
            self._sides[passed] = np.where(y[passed] >= self.obstacles[0][1], "left", "right")
        tilt = np.arccos(np.clip(rotation[:, 2, 2], -1.0, 1.0))
        deviation = actions - self._hover_action
        control = (deviation[:, 0] ** 2 + deviation[:, 1] ** 2 + deviation[:, 2] ** 2
                   + deviation[:, 3] ** 2)
        rewards = (x - x_before - self.control_cost * control - self.tilt_cost * tilt**2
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
            self._sides[indices] = None
            self._elapsed[indices] = 0
            rotation[indices] = rotation_matrix(self._states[indices, 3:6])
            shown |= finished
        indices = np.flatnonzero(shown)
        self._observations[indices], infos = self._observe(
            indices, self._states[indices], crash[indices], success[indices], rotation[indices])
        self._finished = (terminated | truncated) | (finished & ~shown)
        return self._observations.copy(), rewards, terminated, truncated, infos

    # -- shared logic --------------------------------------------------------------------

    def _draw_starts(self, indices: np.ndarray) -> np.ndarray:
        """Start states (k, 12) of ``indices``, drawn as the single env's reset draws them."""
        starts = np.zeros((len(indices), STATE_DIM))
        for row, i in enumerate(indices):
            generator = self._generators[i]
            if generator is None:
                generator = self._generators[i] = seeding.np_random()[0]
            draw = generator.uniform(self._start_low, self._start_high)
            starts[row, 1], starts[row, 6:9] = draw[0], draw[1:]
            starts[row, 2] = self.cruise_altitude
        return starts

    def _crash_reasons(self, states: np.ndarray, rotation: np.ndarray,
                       contacts: list[str | None]) -> np.ndarray:
        """Per vehicle the single env's crash reason (object array of str or None), in its order.

        Contact first (``contacts``), then the geometric rules: inside a cylinder's reach,
        ground, altitude, out of bounds, flip (``rotation`` (N, 3, 3), the body-to-world
        rotations of ``states`` (N, 12)).
        """
        x, y, z = states[:, 0], states[:, 1], states[:, 2]
        radius = self.params.collision_radius
        inside = np.zeros(len(states), dtype=bool)
        for ox, oy, orad in self.obstacles:
            inside |= (x - ox) ** 2 + (y - oy) ** 2 <= (orad + radius) ** 2
        cos_tilt = rotation[:, 2, 2]
        rules = [
            ("obstacle", inside),
            ("ground", z <= 0.5 * self.params.collision_height),
            ("altitude", z > self.max_altitude),
            ("out_of_bounds", (np.abs(y) > self.lateral_bound) | (x < -2.0)),
            ("flip", cos_tilt < math.cos(self.max_tilt)),
        ]
        reasons = np.full(len(states), None, dtype=object)
        for name, hit in reversed(rules):  # the first rule that holds wins
            reasons[hit] = name
        touching = np.array([c is not None for c in contacts], dtype=bool)
        reasons[touching] = np.array(contacts, dtype=object)[touching]
        return reasons

    def _observe(self, indices: np.ndarray, states: np.ndarray, crash: np.ndarray,
                 success: np.ndarray, rotation: np.ndarray | None = None,
                 ) -> tuple[np.ndarray, dict[str, Any]]:
        """Observations (k, obs_dim) and infos (masked to ``indices``) of vehicles ``indices``.

        Args:
            indices: (k,) the vehicles.
            states: (k, 12) their states.
            crash: (k,) their crash reasons (str or None).
            success: (k,) whether each reached the goal.
            rotation: (k, 3, 3) their body-to-world rotations, if known.
        """
        laser = self._laser(states)
        observations = laser / self.laser_range
        if self.obs_mode == "full":
            if rotation is None:
                rotation = rotation_matrix(states[:, 3:6])
            body_velocity = np.einsum("kji,kj->ki", rotation, states[:, 6:9])
            proprio = np.concatenate([states[:, 3:6], body_velocity, states[:, 9:12],
                                      states[:, 2:3]], axis=1)
            observations = np.concatenate(
                [observations, np.clip(proprio, self._proprio_low, self._proprio_high)], axis=1)
        n = self.num_envs
        values = {
            "position": states[:, 0:3], "quaternion": quaternion_from_euler(states[:, 3:6]),
            "velocity": states[:, 6:9], "angular_velocity": states[:, 9:12],
            "state": states, "laser": laser, "crashed": crash != None,  # noqa: E711
            "crash_reason": crash, "success": success, "side": self._sides[indices],
        }
        mask = np.zeros(n, dtype=bool)
        mask[indices] = True
        infos: dict[str, Any] = {}
        for key in _INFO_KEYS:
            value = values[key]
            if value.dtype == object:
                array = np.full(n, None, dtype=object)
            else:
                array = np.zeros((n, *value.shape[1:]), dtype=value.dtype)
            array[indices] = value
            infos[key] = array
            infos[f"_{key}"] = mask.copy()
        return observations.astype(np.float32), infos

    # -- backend hooks -------------------------------------------------------------------

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _advance(self, actions: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _laser(self, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _contacts(self) -> list[str | None]:
        raise NotImplementedError


def _real_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """An action batch or a state batch, checked to be a finite real array of ``shape``.

    Args:
        name: what the value is, for the error message.
        value: an array-like.
        shape: the required shape.

    Returns:
        The value as a float64 array (a copy).

    Raises:
        ValueError: if it is ragged, not real, not of ``shape`` or not finite.
    """
    try:
        array = np.asarray(value)
    except ValueError as error:  # ragged nested sequences
        raise ValueError(f"{name} must be an array of shape {shape}, got {value!r}") from error
    if array.dtype.kind not in "biuf":
        raise ValueError(f"{name} must hold real numbers, got dtype {array.dtype}")
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {array.shape}")
    array = array.astype(float)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return array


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
        self._parked = np.zeros(self.num_envs, dtype=bool)

    def close_extras(self, **kwargs: Any) -> None:
        """Disconnect from the PyBullet server (`close` calls it once)."""
        self._disconnect()

    def _read_lists(self, indices: Iterable[int]) -> list[list[float]]:
        """The states of vehicles ``indices`` as Python floats (k x 12).

        Read as the single env reads its own (`QuadrotorObstacleEnv._physics_state`).
        """
        cid, bodies = self._client, self._vehicles
        pose, velocities = pb.getBasePositionAndOrientation, pb.getBaseVelocity
        matrix, euler = pb.getMatrixFromQuaternion, pb.getEulerFromQuaternion
        states = []
        for i in indices:
            # Positional arguments: PyBullet parses them faster than keywords.
            position, quaternion = pose(bodies[i], cid)
            velocity, angular = velocities(bodies[i], cid)
            states.append([*position, *euler(quaternion), *velocity,
                           *_to_body(matrix(quaternion), angular)])
        return states

    def _read(self, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """The states (k, 12) of vehicles ``indices``, as `_read_lists` reads them."""
        states = np.array(self._read_lists(indices)).reshape(len(indices), STATE_DIM)
        self._held[indices] = states
        return states

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        cid = self._client
        self._parked[indices] = False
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
        force, torque, step = pb.applyExternalForce, pb.applyExternalTorque, pb.stepSimulation
        p0, p1, p2, p3 = self._rotor_positions
        m0, m1, m2, m3 = self._yaw_mixer
        controller = self.controller
        # Only the flying vehicles get forces. A finished one waits at the parking place until
        # its reset, so that it costs no contact solving meanwhile.
        for i in np.flatnonzero(~self._flying & ~self._parked):
            pb.resetBasePositionAndOrientation(bodies[i], _PARKING, [0.0, 0.0, 0.0, 1.0], cid)
            pb.resetBaseVelocity(bodies[i], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], cid)
            self._parked[i] = True
        flying = np.flatnonzero(self._flying).tolist()
        bodies = [bodies[i] for i in flying]
        if controller is None:  # thrusts held over the control step
            thrusts = ((actions[flying] + 1.0) * self._half_max_thrust).tolist()
        else:
            set_points, states = actions[flying].tolist(), self._held[flying].tolist()
        for substep in range(self.dynamics.substeps):
            if controller is not None:
                # The onboard loop on the current physics state, on Python floats as in the
                # single env: bit for bit its thrusts (round-off in the state would reach the
                # laser, whose hits move by up to millimetres with it).
                if substep:
                    states = self._read_lists(flying)
                thrusts = [controller.rotor_thrusts_single(state, set_point)
                           for state, set_point in zip(states, set_points, strict=True)]
            for body, (t0, t1, t2, t3) in zip(bodies, thrusts, strict=True):
                # The single env's wrench: each thrust at its rotor, the drag torque at the body.
                force(body, -1, [0.0, 0.0, t0], p0, frame, cid)
                force(body, -1, [0.0, 0.0, t1], p1, frame, cid)
                force(body, -1, [0.0, 0.0, t2], p2, frame, cid)
                force(body, -1, [0.0, 0.0, t3], p3, frame, cid)
                torque(body, -1, [0.0, 0.0, m0 * t0 + m1 * t1 + m2 * t2 + m3 * t3], frame, cid)
            step(cid)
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


def make_vector_env(num_envs: int, backend: str = "pybullet",
                    **kwargs: Any) -> QuadrotorVectorEnvBase:
    """The ``vector_entry_point`` of ``QuadrotorObstacle-v0``: N vehicles as one `VectorEnv`.

    ``gym.make_vec("QuadrotorObstacle-v0", num_envs=N, vectorization_mode="vector_entry_point",
    **kwargs)`` calls it with the registered ``max_episode_steps`` (300) unless ``kwargs`` names
    one.

    Args:
        num_envs: the number of vehicles, an integer >= 1.
        backend: ``"pybullet"`` (`PyBulletVectorEnv`) or ``"analytic"``
            (`quadrotor_gym.analytic_twin.AnalyticVectorEnv`).
        **kwargs: ``max_episode_steps`` and the arguments of `QuadrotorObstacleEnv`.

    Returns:
        The vector env.

    Raises:
        ValueError: for an unknown backend, and whatever the backend's constructor raises.
    """
    if backend == "pybullet":
        return PyBulletVectorEnv(num_envs, **kwargs)
    if backend == "analytic":
        from quadrotor_gym.analytic_twin import AnalyticVectorEnv

        return AnalyticVectorEnv(num_envs, **kwargs)
    raise ValueError(f"unknown backend {backend!r}: expected one of {BACKENDS}")
