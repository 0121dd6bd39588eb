"""Many vehicles per step: ``QuadrotorObstacle-v0`` as a Gymnasium `VectorEnv`.

`QuadrotorVectorEnvBase` (`quadrotor_gym.vector_base`, importable from here too) flies N
vehicles on the course of `quadrotor_gym.obstacle_env.QuadrotorObstacleEnv` and holds
everything that does not depend on how the vehicles are simulated: argument checking (by the
single env's own constructor), the spaces, seeding, start-state draws, action checking, the
time limit, infos and autoreset, and the single env's rules (`quadrotor_gym.rules`: crashes,
success, sides, rewards, observations), which it applies to all N vehicles at once. A backend
subclass simulates the vehicles through its hooks (`_place`, `_advance`, `_laser`,
`_contacts`, and the attitude the rules see). Two backends exist:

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
2. Split at PyBullet's batch limit (`quadrotor_gym.pybullet_world.MAX_BEAMS` rays a call).
   Both cast to the end points of `quadrotor_gym.laser.beam_end` with
   `quadrotor_gym.pybullet_world.cast_rays`; a beam that passes farther than 5 cm from every
   cylinder's surface is not cast here (`quadrotor_gym.pybullet_world.cast_laser`), since
   PyBullet's answer for it is a miss, ``laser_range``.
3. Each vehicle gets the single env's forces from the same code
   (`quadrotor_gym.pybullet_world.Rotors`: the onboard loops on Python floats, from the state
   read as the single env reads it), and other vehicles in the world change nothing of a
   vehicle's dynamics. That matters: PyBullet's ray test turns round-off in a vehicle's pose
   into laser differences of up to millimetres (its convex cast stops within 1 mm of the
   surface).
4. The single env's rules, from the same code (`quadrotor_gym.rules.Rules`: on the single
   env's floats, on arrays here), from the states and from Bullet's own rotation and
   quaternion, as the single env reads them, with squares and arc cosines on Python floats as
   the single env takes them (`quadrotor_gym.rules.LIBM_ARRAYS`: numpy's ``square`` and
   ``arccos`` differ from them in the last bit for some arguments).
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

import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np
import pybullet as pb
from gymnasium.vector import AutoresetMode

from quadrotor_gym.dynamics import STATE_DIM
from quadrotor_gym.laser import BeamFan
from quadrotor_gym.pybullet_world import (
    Rotors,
    add_vehicle,
    build_course,
    cast_laser,
    contact_codes,
    place_vehicles,
    read_states,
)
from quadrotor_gym.rules import LIBM_ARRAYS, body_velocity
from quadrotor_gym.vector_base import QuadrotorVectorEnvBase

# The vector envs, by the names other modules import from here.
__all__ = ["PyBulletVectorEnv", "QuadrotorVectorEnvBase"]

# Where a vehicle whose episode has ended waits for its reset: far above the course, away from
# every contact and from every beam. It falls freely from rest, and is put back after
# _PARKED_STEPS control steps (33 s at 30 Hz): by then it has fallen at most 2.9 km (Bullet
# clamps its speed to 100 m/s), so a vehicle can wait for any number of steps.
_PARKING = [0.0, 0.0, 1.0e4]
_PARKED_STEPS = 1000

class PyBulletVectorEnv(QuadrotorVectorEnvBase):
    """N vehicles in one PyBullet world (DIRECT), as `QuadrotorObstacleEnv` simulates one.

    The world is the single env's (`quadrotor_gym.pybullet_world.build_course`) with N vehicles
    (`quadrotor_gym.pybullet_world.add_vehicle`) that collide with the ground and the cylinders
    only. Per physics step each vehicle gets its rotor forces and drag torque, and one
    ``stepSimulation`` steps them all (`quadrotor_gym.pybullet_world.Rotors`); per control step
    one ``rayTestBatch`` casts the beams of all vehicles that can hit a cylinder
    (`quadrotor_gym.pybullet_world.cast_laser`). See the module docstring for what differs from
    N single envs, and `QuadrotorVectorEnvBase` for the API.

    Args:
        num_envs: the number of vehicles N, an integer >= 1.
        max_episode_steps: steps after which an episode is truncated (300), or None.
        autoreset_mode: ``NEXT_STEP`` (default) or ``DISABLED``, see `QuadrotorVectorEnvBase`.
        **env_kwargs: the arguments of `QuadrotorObstacleEnv`; ``render_mode`` must be None.

    Raises:
        ValueError: as `QuadrotorVectorEnvBase`.
        RuntimeError: if PyBullet cannot connect.
    """

    # The rules' squares and arc cosines on Python floats, as the single env takes them
    # (Python's ``v ** 2`` and ``math.acos`` call libm's pow and acos; numpy's square and
    # arccos differ from them in the last bit for about 0.1% and 8% of arguments).
    _elementwise = LIBM_ARRAYS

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
        self._rotors = Rotors(self.params, self.controller, self.dynamics.substeps)
        self._fan = BeamFan(self.laser_angles)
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

        (`quadrotor_gym.pybullet_world.read_states`); they are kept as the states read last,
        and the rotations and quaternions of the finite ones as those of the last finite states.
        """
        indices = np.asarray(indices, dtype=np.intp)
        states, quaternions, rotations = read_states(
            self._client, [self._vehicles[i] for i in indices.tolist()])
        self._held[indices] = states
        finite = np.isfinite(states).all(axis=1)
        self._bullet_quaternions[indices[finite]] = quaternions[finite]
        self._bullet_rotations[indices[finite]] = rotations[finite]
        return states

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        self._parked_for[indices] = -1
        place_vehicles(self._client, [self._vehicles[i] for i in indices], states)
        return self._read(indices)

    def _park_waiting(self) -> None:
        """Move the vehicles that do not fly to the parking place, and back up there in time.

        A finished vehicle waits there until its reset, so that it costs no contact solving
        meanwhile.
        """
        cid, bodies = self._client, self._vehicles
        waiting = np.flatnonzero(~self._flying)
        parked_for = self._parked_for[waiting]
        for i in waiting[(parked_for < 0) | (parked_for >= _PARKED_STEPS)].tolist():
            pb.resetBasePositionAndOrientation(bodies[i], _PARKING, [0.0, 0.0, 0.0, 1.0], cid)
            pb.resetBaseVelocity(bodies[i], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], cid)
            self._parked_for[i] = 0
        self._parked_for[waiting] += 1

    def _advance(self, actions: np.ndarray) -> np.ndarray:
        # Only the flying vehicles get forces (the single env's, from the same code).
        self._park_waiting()
        flying = np.flatnonzero(self._flying)
        self._rotors.fly(self._client, [self._vehicles[i] for i in flying.tolist()],
                         actions[flying].tolist(), self._held[flying].tolist())
        self._read(flying)
        return self._held.copy()

    def _laser(self, states: np.ndarray) -> np.ndarray:
        return cast_laser(self._client, self._fan, states, self.obstacles, self.laser_range)

    def _contacts(self) -> np.ndarray:
        return np.array(contact_codes(pb.getContactPoints(physicsClientId=self._client),
                                      self._vehicle_index, self._ground, self.num_envs),
                        dtype=np.int8)

    # The attitude of the single env, so that rewards, crash rules, observations and infos come
    # out as its own, bit for bit: Bullet's rotation and quaternion (the Euler angles' differ
    # from them by round-off).

    def _tilt_cosines(self, states: np.ndarray) -> np.ndarray:
        return self._bullet_rotations[:, 8].copy()

    def _body_velocities(self, indices: np.ndarray | None,
                         states: np.ndarray) -> list[np.ndarray]:
        rotations = self._bullet_rotations if indices is None else self._bullet_rotations[indices]
        return body_velocity(rotations.T, states[:, 6:9].T)

    def _info_quaternions(self, indices: np.ndarray | None, states: np.ndarray) -> np.ndarray:
        quaternions = self._bullet_quaternions
        return quaternions.copy() if indices is None else quaternions[indices]
