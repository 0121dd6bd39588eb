"""The vector env's API over N vehicles of ``QuadrotorObstacle-v0``, whatever simulates them.

`QuadrotorVectorEnvBase` is a Gymnasium `VectorEnv` of N vehicles on the course of
`quadrotor_gym.obstacle_env.QuadrotorObstacleEnv`, row by row the single env: its argument
checks (by the single env's own constructor), spaces, seeding, start draws, action checks,
time limit, infos and autoreset, and its rules (`quadrotor_gym.rules.Rules`: crashes, success,
sides, rewards, observations), applied to all N vehicles at once. A backend subclass simulates
the vehicles through its hooks: `quadrotor_gym.vector_env.PyBulletVectorEnv` (N vehicles in
one PyBullet world, ``backend="pybullet"``) and `quadrotor_gym.analytic_twin.AnalyticVectorEnv`
(the analytic model, ``backend="analytic"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadrotor_gym.checks import integer, real_array
from quadrotor_gym.dynamics import ACTION_DIM, STATE_DIM
from quadrotor_gym.obstacle_env import QuadrotorObstacleEnv
from quadrotor_gym.rules import COURSE_ATTRIBUTES, CRASH_REASONS, SIDES, Course, Elementwise, Rules

_AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED)
_INFO_KEYS = ("position", "quaternion", "velocity", "angular_velocity", "state", "laser",
              "crashed", "crash_reason", "success", "side")
# Start draws taken from a vehicle's generator at a time (`QuadrotorVectorEnvBase._draw_starts`).
_PREDRAWN = 16


def _autoreset_mode(value: str | AutoresetMode) -> AutoresetMode:
    """``value`` as one of the `AutoresetMode` s the vector envs support.

    Raises:
        ValueError: for any other.
    """
    try:
        mode = AutoresetMode(value)
    except ValueError:
        pass
    else:
        if mode in _AUTORESET_MODES:
            return mode
    raise ValueError(f"autoreset_mode must be one of "
                     f"{[each.value for each in _AUTORESET_MODES]}, got {value!r}")


def _seeds(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Each vehicle's seed: ``s + i`` for an int ``s``, all None for None, or the N given.

    Raises:
        ValueError: for a sequence of another length, or anything else.
    """
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(n)]
    if seed is None:
        return [None] * n
    if isinstance(seed, Sequence):
        seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"need {n} seeds, got {len(seeds)}")
        return seeds
    raise ValueError(f"seed must be None, an int or a sequence of {n}, got {seed!r}")


def _reset_mask(options: dict[str, Any], n: int, ready: bool) -> np.ndarray:
    """The vehicles a reset resets: ``options["reset_mask"]``, checked, or all.

    Raises:
        TypeError: for a mask that is not a bool numpy array (as gymnasium's).
        ValueError: for a mask not of shape (N,) or with no True entry.
        ResetNeeded: for a mask before every vehicle was reset.
    """
    if "reset_mask" not in options:
        return np.ones(n, dtype=bool)
    mask = options["reset_mask"]
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
        raise TypeError(f"options['reset_mask'] must be a bool numpy array, got {mask!r}")
    if mask.shape != (n,) or not mask.any():
        raise ValueError(f"options['reset_mask'] must have shape ({n},) and a True "
                         f"entry, got {mask!r}")
    if not ready:
        raise ResetNeeded("the first reset must reset every vehicle (no reset_mask)")
    return mask


class QuadrotorVectorEnvBase(VectorEnv, Course):
    """N vehicles on the course of `QuadrotorObstacleEnv`, simulated by a backend subclass.

    The task is the single env's, row by row (see the module docstring for what differs):
    observations ``(N, obs_dim)`` float32, rewards ``(N,)`` float64, terminations and
    truncations ``(N,)`` bool, and infos as a dict of ``(N, ...)`` arrays, each with its boolean
    mask ``"_" + key``, with the single env's keys. Autoreset is gymnasium's ``NEXT_STEP`` by
    default, or ``DISABLED`` (see `step`). The rules are the single env's
    (`quadrotor_gym.rules.Rules`), on all N rows at once.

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
      ``laser_angles`` from its yaw (`quadrotor_gym.laser.BeamFan`); a new array
      (``info["laser"]`` is it).
    - ``_contacts() -> (N,) int8``: per vehicle the contact its simulator reports after the
      last `_advance`, as a crash code (`quadrotor_gym.rules.GROUND`, ``OBSTACLE`` or 0); the
      geometric rules follow in any case.
    - the attitude the rules and infos see: ``_tilt_cosines(states (N, 12)) -> (N,)``, the
      (2, 2) entry of each rotation; ``_body_velocities(indices (k,) or None, states (k, 12))
      -> 3 x (k,)``, the velocities in the body frame (m/s), component by component;
      ``_info_quaternions(indices, states) -> (k, 4)``, the orientations (x, y, z, w);
      ``indices`` None means all N.
    - ``_elementwise``: the squares and arc cosines the rules take
      (`quadrotor_gym.rules.LIBM_ARRAYS` or ``NUMPY_ARRAYS``, see `quadrotor_gym.rules`).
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
    _elementwise: Elementwise

    def __init__(self, num_envs: int, max_episode_steps: int | None = 300,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any) -> None:
        self.num_envs = integer("num_envs", num_envs, lambda v: v >= 1, ">= 1")
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        if max_episode_steps is not None:
            max_episode_steps = integer("max_episode_steps", max_episode_steps,
                                        lambda v: v >= 1, ">= 1 (or None)")
        self.max_episode_steps = max_episode_steps
        if env_kwargs.get("render_mode") is not None:
            raise ValueError(f"the vector env does not render: render_mode must be None, got "
                             f"{env_kwargs['render_mode']!r}")
        self.env_kwargs = dict(env_kwargs)
        # The task's attributes (`quadrotor_gym.rules.Course`), taken over from a single env
        # built with these arguments, which checks them.
        template = QuadrotorObstacleEnv(**env_kwargs)
        try:
            for name in COURSE_ATTRIBUTES:
                setattr(self, name, getattr(template, name))
            observation_space = cast(spaces.Box, template.observation_space)
            self.single_observation_space = observation_space
            self.single_action_space = template.action_space
        finally:
            template.close()
        self.n_beams = len(self.laser_angles)
        self.metadata = {**self.metadata, "render_fps": self.control_hz,
                         "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rules = Rules(self, self.dynamics.hover_action, observation_space,
                            self._elementwise)
        # The bounds of the single env's start draw: y, then the world velocity.
        start_high = np.array([self.start_offset, *[self.start_velocity] * 3])
        self._start_low = -start_high
        self._start_range = start_high - self._start_low  # as Generator.uniform has it
        self._allocate(self.num_envs, observation_space.shape)
        self._ready = False  # reset has placed every vehicle

    def _allocate(self, n: int, observation_shape: tuple[int, ...]) -> None:
        """The vehicles' episode state, and what `_observe` reuses, for ``n`` vehicles."""
        self._generators: list[np.random.Generator | None] = [None] * n
        # Each vehicle's next _PREDRAWN uniform 4-vectors from its generator, and which is next
        # (_PREDRAWN: none left).
        self._units = np.zeros((n, _PREDRAWN, 4))
        self._next_unit = np.full(n, _PREDRAWN)
        self._states = np.zeros((n, STATE_DIM))  # the last finite state of each vehicle
        self._side_codes = np.zeros(n, dtype=np.int8)  # the side passed, in `SIDES`' codes
        self._elapsed = np.zeros(n, dtype=np.int64)
        # Whose episode ended on the last step; and whose rows `_advance` is to fly: a backend
        # may leave the others where they are (a finished vehicle waits for its reset).
        self._finished = np.zeros(n, dtype=bool)
        self._flying = np.ones(n, dtype=bool)
        self._observations = np.zeros((n, *observation_shape), dtype=np.float32)
        # The flat indices that gather state columns 0-2, 6-8 and 9-11 of an (N, 12) array, for
        # the infos (one call, where a copy of the strided block copies row by row).
        self._column_index = {first: (STATE_DIM * np.arange(n)[:, None]
                                      + np.arange(first, first + 3)).ravel()
                              for first in (0, 6, 9)}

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
        seeds = _seeds(seed, n)
        indices = np.flatnonzero(_reset_mask(options, n, self._ready))
        for i in indices:
            if seeds[i] is not None:
                self._generators[i] = seeding.np_random(seeds[i])[0]
                self._next_unit[i] = _PREDRAWN  # the old generator's draws are void
        if "initial_state" in options:
            starts = real_array("initial_state", options["initial_state"], (n, STATE_DIM))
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
        self._start_episodes(indices, placed)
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
        actions = real_array("actions", actions, (self.num_envs, ACTION_DIM))
        np.minimum(np.maximum(actions, -1.0, out=actions), 1.0, out=actions)  # np.clip's values
        finished = self._finished
        flying = ~finished
        self._flying = flying
        x_before = self._states[:, 0].copy()
        advanced = self._advance(actions)
        contacts = self._contacts()
        finite = np.isfinite(advanced).all(axis=1)
        self._store_advanced(advanced, flying & finite)
        states = self._states
        # The rules need the (2, 2) entry of each body-to-world rotation alone; the full
        # observation needs the whole rotations of the states it shows, after the resets
        # (`_observe`).
        crash, success, rewards, self._side_codes[:] = self._rules.judge(
            states[:, 0:3].T, x_before, actions.T, self._tilt_cosines(states), contacts, flying,
            finite, self._side_codes)
        self._elapsed[flying] += 1
        terminated = flying & ((crash != 0) | success)
        truncated = flying & (self._elapsed >= (self.max_episode_steps or np.inf))
        shown, infos = self._autoreset_and_observe(finished, crash, success)
        self._finished = (terminated | truncated) | (finished & ~shown)
        return self._observations.copy(), rewards, terminated, truncated, infos

    # -- shared logic --------------------------------------------------------------------

    def _store_advanced(self, advanced: np.ndarray, updated: np.ndarray) -> None:
        """Take the states (N, 12) `_advance` returned for the rows ``updated`` (N,) only."""
        if updated.all():
            self._states[:] = advanced
        else:  # all rows, then the others back (cheaper than a masked copy)
            kept = ~updated
            held = self._states[kept]
            self._states[:] = advanced
            self._states[kept] = held

    def _start_episodes(self, indices: np.ndarray, states: np.ndarray) -> None:
        """Begin new episodes of vehicles ``indices`` at ``states`` (k, 12): no side, no step."""
        self._states[indices] = states
        self._side_codes[indices] = 0
        self._elapsed[indices] = 0

    def _autoreset_and_observe(self, finished: np.ndarray, crash: np.ndarray,
                               success: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the vehicles ``finished`` before the step (NEXT_STEP) and observe the rows shown.

        Args:
            finished: (N,) whose episode had ended before this step.
            crash: (N,) this step's crash codes.
            success: (N,) this step's successes.

        Returns:
            The rows this step reports (N,) bool (those that flew, and those reset), and the
            infos; the observations are written into ``self._observations``.
        """
        shown = ~finished  # those that flew
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and finished.any():
            indices = np.flatnonzero(finished)
            # A drawn start is level at cruise altitude: always finite.
            self._start_episodes(indices, self._place(indices, self._draw_starts(indices)))
            shown |= finished
        states = self._states
        if shown.all():  # every row (always so in NEXT_STEP mode): no gathering
            _, infos = self._observe(None, states, crash, success)  # into self._observations
        else:
            indices = np.flatnonzero(shown)
            self._observations[indices], infos = self._observe(
                indices, states[indices], crash[indices], success[indices])
        return shown, infos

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

    def _observe(self, indices: np.ndarray | None, states: np.ndarray, crash: np.ndarray,
                 success: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Observations (k, obs_dim) and infos (masked to ``indices``) of vehicles ``indices``.

        Args:
            indices: (k,) the vehicles, or None for all N (then k = N).
            states: (k, 12) their states.
            crash: (k,) their crash reasons' codes (`quadrotor_gym.rules.CRASH_REASONS`).
            success: (k,) whether each reached the goal.

        Returns:
            The observations, float32 (for ``indices`` None: ``self._observations``, written
            over), and the infos.
        """
        laser = self._laser(states)
        n, k = self.num_envs, len(states)
        observations = (self._observations if indices is None
                        else np.empty((k, *self._observations.shape[1:]), dtype=np.float32))
        # The proprioception, quantity by quantity (the laser observation has none).
        proprio = ([states[:, 3], states[:, 4], states[:, 5],
                    *self._body_velocities(indices, states), states[:, 9], states[:, 10],
                    states[:, 11], states[:, 2]] if self.obs_mode == "full" else [])
        self._rules.observe(laser, proprio, observations)
        sides = self._side_codes if indices is None else self._side_codes[indices]
        # Each an array of its own: the state's parts are copied out of it.
        flat = np.ascontiguousarray(states).reshape(-1)
        parts = {first: (flat[self._column_index[first]].reshape(n, 3) if k == n
                         else states[:, first:first + 3].copy()) for first in (0, 6, 9)}
        values = {
            "position": parts[0], "quaternion": self._info_quaternions(indices, states),
            "velocity": parts[6], "angular_velocity": parts[9],
            "state": states.copy(), "laser": laser, "crashed": crash != 0,
            "crash_reason": CRASH_REASONS[crash], "success": success, "side": SIDES[sides],
        }
        return observations, self._masked_infos(indices, values)

    def _masked_infos(self, indices: np.ndarray | None,
                      values: dict[str, np.ndarray]) -> dict[str, Any]:
        """Gymnasium's vector infos of values (k, ...) of the vehicles ``indices`` (None: all N).

        Each value goes to its rows of an (N, ...) array (zeros or None elsewhere), beside its
        mask ``"_" + key``.
        """
        n = self.num_envs
        infos: dict[str, Any] = {}
        if indices is None:  # every row
            mask = np.ones(n, dtype=bool)
            for key in _INFO_KEYS:
                infos[key], infos[f"_{key}"] = values[key], mask.copy()
            return infos
        mask = np.zeros(n, dtype=bool)
        mask[indices] = True
        for key in _INFO_KEYS:
            value = values[key]
            if value.dtype == object:
                array = np.full(n, None, dtype=object)
            else:
                array = np.zeros((n, *value.shape[1:]), dtype=value.dtype)
            array[indices] = value
            infos[key] = array
            infos[f"_{key}"] = mask.copy()
        return infos

    # -- backend hooks -------------------------------------------------------------------

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _advance(self, actions: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _laser(self, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _contacts(self) -> np.ndarray:
        raise NotImplementedError

    def _tilt_cosines(self, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _body_velocities(self, indices: np.ndarray | None,
                         states: np.ndarray) -> list[np.ndarray]:
        raise NotImplementedError

    def _info_quaternions(self, indices: np.ndarray | None, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError
