"""An analytic batched twin of ``QuadrotorObstacle-v0``: the same task on `QuadrotorDynamics`.

`AnalyticVectorEnv` flies N vehicles on the course of `QuadrotorObstacleEnv` without PyBullet:
the dynamics are `QuadrotorDynamics` (the env's own analytic model, onboard loop included) over
the whole batch, the laser is an exact ray-circle intersection, and the crash rules are the
geometric ones of the single env (`quadrotor_gym.vector_env.QuadrotorVectorEnvBase` holds
them, with the reward, observation, seeding and autoreset). It is for reinforcement learning
and large sweeps; Table 1's headline numbers stay on PyBullet. Make it with::

    gym.make_vec("QuadrotorObstacle-v0", num_envs=1024, vectorization_mode="vector_entry_point",
                 backend="analytic")

The module's kernels are pure functions over whole batches (no state of their own):

- `laser_scan`: N x n_beams horizontal beams against the vertical cylinders, exactly.
- `step_states`: `QuadrotorDynamics.step` for a batch, in a column layout with the onboard
  loops unrolled over columns (the same arithmetic, to round-off; at N = 1024 1.2-1.4x as
  fast as the model's own batched step in the rotor mode, 1.7-2x with an onboard loop).
- `onboard_loop`: the attitude or velocity loop's rotor thrusts under actions held over a
  control step, as a function of the state (``controller.rotor_thrusts``, batched).

How the twin differs from PyBullet (measured in ``docs/analytic_twin.md``):

- Contact is geometric only: a vehicle touching a cylinder or the ground ends its episode by
  the single env's geometric rules (centre within ``radius + collision_radius`` of a cylinder's
  axis, centre at or below half the vehicle's ``collision_height``); there are no contact
  forces and no contact-point detection.
- Orientation is integrated through Euler-angle rates (Bullet uses the exponential map), and
  PyBullet's clamp of each velocity and rate component to 100 (m/s, rad/s) is absent.
- PyBullet's ray test against a cylinder (Bullet's ``btGjkConvexCast``) stops its conservative
  advancement once the ray point is within 1 mm of the shape, so it reports hits up to 1 mm
  outside the surface: distances up to 1 mm short head-on, up to ``sqrt(2 r 1 mm)`` (3 cm for
  r = 0.5 m) near grazing incidence, and beams that pass within 1 mm of a cylinder see it;
  `laser_scan` is exact.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from quadrotor_gym.dynamics import ACTION_DIM, STATE_DIM, QuadrotorDynamics
from quadrotor_gym.obstacle_env import OBSTACLE_HEIGHT
from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.vector_env import QuadrotorVectorEnvBase


def laser_scan(states: np.ndarray, beam_angles: np.ndarray, obstacles: np.ndarray,
               laser_range: float, obstacle_height: float = OBSTACLE_HEIGHT) -> np.ndarray:
    """Distances along horizontal beams from each vehicle's centre to the nearest cylinder.

    Beam ``j`` of vehicle ``i`` starts at the vehicle's centre and points at ``beam_angles[j]``
    from its yaw in the horizontal plane, as the single env's ``_cast_laser`` casts it. A beam
    meets cylinder ``(cx, cy, r)`` at the smaller root ``t >= 0`` of ``|p + t d - c|^2 = r^2``
    (``d`` a unit vector, so ``t`` is in metres). A beam that starts inside a cylinder does
    not see that cylinder, as PyBullet's ray test does not (beyond its 1 mm tolerance, see the
    module docstring); a vehicle there has crashed anyway. A beam sees a cylinder only at
    heights ``0 <= z < obstacle_height`` (PyBullet's cylinders stand on the ground), and the
    ground is never hit (the beams are horizontal).

    The beams are evenly spaced (as the env's ``laser_angles``, a ``linspace``), so the beams
    that can meet a cylinder are those in an angular window about its bearing, found by
    arithmetic: the exact test and root run on those few (vehicle, beam) pairs only.

    Args:
        states: (N, 12) vehicle states (`quadrotor_gym.dynamics` convention); x, y, z and yaw
            are used.
        beam_angles: (B,) evenly spaced beam angles from the heading, rad, counter-clockwise
            positive (any first angle and spacing).
        obstacles: (M, 3) cylinders as (x, y, radius) in m; M may be 0.
        laser_range: the beams' length, m (> 0).
        obstacle_height: the cylinders' height above the ground, m.

    Returns:
        (N, B) distances in m, ``laser_range`` where a beam hits nothing within its range.

    Raises:
        ValueError: if the beam angles are not evenly spaced.
    """
    states = np.asarray(states, dtype=float)
    angles = np.asarray(beam_angles, dtype=float)
    n_beams = angles.shape[0]
    first = angles[0]
    spacing = (angles[-1] - first) / (n_beams - 1) if n_beams > 1 else 1.0
    if np.abs(angles - (first + spacing * np.arange(n_beams))).max() > 1e-12:
        raise ValueError(f"beam_angles must be evenly spaced, got {angles.tolist()}")
    scan = np.full((states.shape[0], n_beams), float(laser_range))
    x, y, z, yaw = states[:, 0], states[:, 1], states[:, 2], states[:, 5]
    cos_beam, sin_beam = np.cos(angles), np.sin(angles)
    in_height = (z >= 0.0) & (z < obstacle_height)
    # A bearing is in [-pi, pi] and a window's half-angle at most pi / 2: the windows, whole
    # turns apart, that can hold beams (usually a turn earlier, none, a turn later), in beams.
    reach = 1.5 * np.pi
    shifts = np.arange(np.ceil((angles.min() - reach) / (2.0 * np.pi)),
                       np.floor((angles.max() + reach) / (2.0 * np.pi)) + 1.0)
    turns = shifts[:, None] * (2.0 * np.pi / spacing)
    for cx, cy, radius in np.asarray(obstacles, dtype=float).reshape(-1, 3):
        fx, fy = x - cx, y - cy
        c = fx * fx + fy * fy - radius * radius  # >= 0 outside the cylinder
        # Outside it, at its heights, and near enough: a hit is at least d - r away.
        rows = np.flatnonzero(in_height & (c >= 0.0)
                              & (c < laser_range * (laser_range + 2.0 * radius)))
        if not len(rows):
            continue
        fx, fy, c, heading = fx[rows], fy[rows], c[rows], yaw[rows]
        cos_yaw, sin_yaw = np.cos(heading), np.sin(heading)
        # (p - c) in the heading's frame; the beam at angle a has (p - c) . d = half_b =
        # forward cos a + left sin a = -|p - c| cos(a - bearing), and meets the circle iff
        # half_b <= 0 and half_b^2 >= c, i.e. |a - bearing| <= asin(r / |p - c|).
        forward, left = fx * cos_yaw + fy * sin_yaw, fy * cos_yaw - fx * sin_yaw
        centre = (np.arctan2(-left, -forward) - first) / spacing + turns  # (turns, k) beams
        # Widened by 1e-9 rad, far above the round-off of the bearing and the half-angle, so
        # that the windows hold every beam the exact test below keeps.
        half = ((np.arcsin(np.minimum(radius / np.sqrt(fx * fx + fy * fy), 1.0)) + 1e-9)
                / abs(spacing))
        low = np.maximum(np.ceil(centre - half), 0.0).astype(np.intp).ravel()
        high = np.minimum(np.floor(centre + half), n_beams - 1.0).astype(np.intp).ravel()
        count = np.maximum(high - low + 1, 0)
        # The (vehicle, beam) pairs of all windows: count[w] consecutive beams from low[w].
        starts = np.repeat(low - np.cumsum(count) + count, count)
        beam = np.arange(len(starts)) + starts
        row = np.repeat(np.tile(np.arange(len(rows)), len(shifts)), count)
        half_b = forward[row] * cos_beam[beam] + left[row] * sin_beam[beam]
        hit = (half_b <= 0.0) & (half_b * half_b >= c[row])  # the exact test
        row, beam, half_b = row[hit], beam[hit], half_b[hit]
        t = -half_b - np.sqrt(half_b * half_b - c[row])  # the nearer root
        row = rows[row]
        scan[row, beam] = np.minimum(scan[row, beam], t)
    return scan


def step_states(dynamics: QuadrotorDynamics, states: np.ndarray,
                actions: np.ndarray) -> np.ndarray:
    """`QuadrotorDynamics.step` for a batch: the states one control step later.

    The same substeps as the model (its ``_substep`` and ``_rotor_effects`` run here, on the
    state stored column by column, so that each of the 12 quantities is one contiguous array),
    with the onboard loop's thrusts recomputed at every physics step by `onboard_loop`.
    Agrees with ``dynamics.step(states, actions)`` to round-off: the arithmetic is the model's
    except for the summation order of the onboard loop's rotor allocation.

    Args:
        dynamics: the model (rotor, attitude or velocity action mode).
        states: (N, 12) states.
        actions: (N, 4) actions (clipped to [-1, 1] as the model clips them).

    Returns:
        (N, 12) new states, Fortran-ordered (column-contiguous); rows may be non-finite where
        the model diverged.

    Raises:
        ValueError: if the shapes are not (N, 12) and (N, 4).
    """
    states = np.asarray(states, dtype=float)
    actions = np.asarray(actions, dtype=float)
    if (states.ndim != 2 or states.shape[1] != STATE_DIM
            or actions.shape != (states.shape[0], ACTION_DIM)):
        raise ValueError(f"expected states (N, {STATE_DIM}) and actions (N, {ACTION_DIM}), got "
                         f"{states.shape} and {actions.shape}")
    x = np.array(states, order="F")
    if dynamics.controller is None:  # thrusts held over the control step
        thrust_accel, rotor_alpha = dynamics._rotor_effects(dynamics.thrusts(None, actions))
    else:
        thrusts = onboard_loop(dynamics.controller, actions)
    for _ in range(dynamics.substeps):
        if dynamics.controller is not None:  # the loop, on the current state
            thrust_accel, rotor_alpha = dynamics._rotor_effects(thrusts(x))
        dynamics._substep(x, thrust_accel, rotor_alpha)
    return x


def onboard_loop(controller: AttitudeController | VelocityController,
                 actions: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """The onboard loop under actions held over a control step: thrusts as a function of state.

    ``onboard_loop(controller, u)(x)`` is ``controller.rotor_thrusts(x, u)`` for a batch, with
    the arithmetic that depends on the actions alone (set points, the yaw frame's sine and
    cosine) done once per control step instead of at every physics step.

    Args:
        controller: the attitude or the velocity loop.
        actions: (N, 4) actions, clipped to [-1, 1].

    Returns:
        A function of the states (N, 12) (column-contiguous for speed) giving the rotor thrusts
        (N, 4) in N, in [0, T_max].
    """
    a = np.ascontiguousarray(np.clip(np.asarray(actions, dtype=float), -1.0, 1.0).T)  # (4, N)
    if isinstance(controller, AttitudeController):
        collective = (a[0] + 1.0) * 2.0 * controller.params.max_thrust
        angle = controller.max_angle
        targets = (a[1] * angle, a[2] * angle, a[3] * angle)
        return lambda x: _attitude_thrusts(controller, x, collective, targets)
    inner, params = controller._inner, controller.params
    m, g, top, angle = params.mass, params.gravity, params.max_thrust, inner.max_angle
    kx, ky, kz = controller.gain
    set_vx, set_vy = a[0] * controller.max_speed, a[1] * controller.max_speed
    set_vz, yaw = a[2] * controller.max_climb, a[3] * angle
    c, s = np.cos(yaw), np.sin(yaw)

    def thrusts(x: np.ndarray) -> np.ndarray:
        # VelocityController's desired force, in the yaw set point's frame, and the attitude
        # set point pointing the thrust axis along it (the arithmetic of its
        # _set_point_and_jacobians), handed on clipped as AttitudeController clips it.
        force_x = m * (kx * (set_vx - x[:, 6]))
        force_y = m * (ky * (set_vy - x[:, 7]))
        force_z = np.maximum(m * (kz * (set_vz - x[:, 8])) + m * g, 0.2 * m * g)  # the floor
        fx, fy = c * force_x + s * force_y, c * force_y - s * force_x
        rho2 = fx * fx + force_z * force_z
        rho, norm = np.sqrt(rho2), np.sqrt(rho2 + fy * fy)
        collective = (_clip_unit(norm / (2.0 * top) - 1.0) + 1.0) * 2.0 * top
        roll = _clip_unit(np.arctan2(-fy, rho) / angle) * angle
        pitch = _clip_unit(np.arctan2(fx, force_z) / angle) * angle
        return _attitude_thrusts(inner, x, collective, (roll, pitch, yaw))

    return thrusts


def _attitude_thrusts(controller: AttitudeController, x: np.ndarray, collective: np.ndarray,
                      targets: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """The attitude loop's rotor thrusts (N, 4), as ``AttitudeController.rotor_thrusts``.

    A PD law on the Euler-angle error (the yaw error wrapped to [-pi, pi], half to even) and
    the rotor allocation, clipped to ``[0, T_max]``.

    Args:
        controller: the attitude loop.
        x: (N, 12) states.
        collective: (N,) collective thrust set point, N.
        targets: roll, pitch and yaw set points, each (N,), rad.
    """
    (kpx, kpy, kpz), (kdx, kdy, kdz), _ = controller._float_constants
    error_yaw = targets[2] - x[:, 5]
    error_yaw -= (2.0 * np.pi) * np.round(error_yaw / (2.0 * np.pi))
    wrench = np.stack([
        collective,
        kpx * (targets[0] - x[:, 3]) - kdx * x[:, 9],
        kpy * (targets[1] - x[:, 4]) - kdy * x[:, 10],
        kpz * error_yaw - kdz * x[:, 11],
    ])  # (4, N)
    thrusts = controller._allocation_inverse @ wrench
    np.maximum(thrusts, 0.0, out=thrusts)
    return np.minimum(thrusts, controller.params.max_thrust, out=thrusts).T


def _clip_unit(values: np.ndarray) -> np.ndarray:
    """``np.clip(values, -1, 1)`` (the same values, NaN included), without its overhead."""
    return np.minimum(np.maximum(values, -1.0), 1.0)


class AnalyticVectorEnv(QuadrotorVectorEnvBase):
    """N vehicles of ``QuadrotorObstacle-v0`` on the analytic model, without PyBullet.

    The backend of ``backend="analytic"`` (see the module docstring): `step_states` advances
    all vehicles at once, `laser_scan` casts all their beams, and contact is left to the base
    class's geometric crash rules. Everything else (spaces, seeding, start draws, rewards, crash
    rules, sides, success, time limit, observations, infos, autoreset) is
    `quadrotor_gym.vector_env.QuadrotorVectorEnvBase`'s, as for the PyBullet backend.

    Args:
        num_envs: the number of vehicles N, an integer >= 1.
        max_episode_steps: steps after which an episode is truncated (the registered env's
            300), or None.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default) or ``AutoresetMode.DISABLED``.
        **env_kwargs: the arguments of `QuadrotorObstacleEnv`; ``render_mode`` must be None.

    Raises:
        ValueError: as `QuadrotorVectorEnvBase`.
    """

    def __init__(self, num_envs: int, max_episode_steps: int | None = 300,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any) -> None:
        super().__init__(num_envs, max_episode_steps, autoreset_mode, **env_kwargs)
        self._cylinders = np.array(self.obstacles, dtype=float).reshape(-1, 3)
        self._held = np.zeros((self.num_envs, STATE_DIM), order="F")  # the model's states

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        self._held[indices] = states
        return np.array(states, dtype=float)

    def _advance(self, actions: np.ndarray) -> np.ndarray:
        # All rows advance, those of finished episodes too (the base class ignores them, and
        # places them anew at their reset): one batch is cheaper than a masked one.
        # A diverging row (e.g. from rates of 1e300 rad/s) overflows to inf and NaN; the base
        # class ends its episode as "diverged", so numpy's warnings about it say nothing new.
        with np.errstate(over="ignore", invalid="ignore"):
            self._held = step_states(self.dynamics, self._held, actions)
        return self._held.copy()

    def _laser(self, states: np.ndarray) -> np.ndarray:
        return laser_scan(states, self.laser_angles, self._cylinders, self.laser_range)

    def _contacts(self) -> list[str | None]:
        return [None] * self.num_envs
