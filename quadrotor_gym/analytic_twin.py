"""An analytic batched twin of ``QuadrotorObstacle-v0``: the same task on `QuadrotorDynamics`.

`AnalyticVectorEnv` flies N vehicles on the course of `QuadrotorObstacleEnv` without PyBullet:
the dynamics are `QuadrotorDynamics` (the env's own analytic model, onboard loop included) over
the whole batch, the laser is an exact ray-circle intersection (`quadrotor_gym.laser`), and
the rules are the single env's (`quadrotor_gym.rules`: its geometric crash rules, success,
sides, reward, observation), applied by `quadrotor_gym.vector_base.QuadrotorVectorEnvBase`
with the seeding and autoreset. It is for reinforcement learning and large sweeps; Table 1's
headline numbers stay on PyBullet. Make it with::

    gym.make_vec("QuadrotorObstacle-v0", num_envs=1024, vectorization_mode="vector_entry_point",
                 backend="analytic")

The module's kernels are pure functions over whole batches (no state of their own):

- `step_states`: `QuadrotorDynamics.step` for a batch, equal to it to round-off, on the state
  stored quantity by quantity (`advance_rows`, in place) and written for few numpy calls: at
  N = 1024 a numpy call's overhead outweighs its arithmetic on this project's machines.
- `onboard_loop`: the attitude or velocity loop's rotor thrusts under actions held over a
  control step, as a function of the state (``controller.rotor_thrusts``, batched).
- `laser_scan` (`quadrotor_gym.laser`'s, importable from here too): N x n_beams horizontal
  beams against the vertical cylinders, exactly.

The rules see the attitude of the Euler angles (`_rotation_entries`, `_quaternions`: the twin
has no other), take numpy's squares and arc cosines, and no contact but the geometric rules'.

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
from quadrotor_gym.laser import BeamFan, laser_scan
from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.rules import NUMPY_ARRAYS, body_velocity
from quadrotor_gym.vector_base import QuadrotorVectorEnvBase

# `laser_scan` by the name the twin's users import it from here, where it was defined before.
__all__ = ["AnalyticVectorEnv", "BeamFan", "ControlStep", "advance_rows", "laser_scan",
           "onboard_loop", "step_states"]


def step_states(dynamics: QuadrotorDynamics, states: np.ndarray,
                actions: np.ndarray) -> np.ndarray:
    """`QuadrotorDynamics.step` for a batch: the states one control step later.

    The model's substeps (its ``_substep`` and ``_rotor_effects``) run on the state stored
    quantity by quantity, (12, N), each of the 12 a contiguous array updated in place, with
    the onboard loop's thrusts recomputed at every physics step by `onboard_loop`. The
    equations are the model's, regrouped for few numpy calls (`advance_rows`), so the floats
    differ by round-off: constants are folded (``h`` into the rotor torques' and gyroscopic
    terms, ``m K`` in the velocity loop, the clips of the loops' set points), the rotor
    products are summed by matrix products in another order, and the sines and cosines of the
    Euler angles come from the tangent of the half angle (numpy vectorizes ``tan`` but not
    float64 ``sin`` and ``cos``: 3 of its calls cost about what one ``sin`` does), a few units
    in the last place off numpy's. It agrees with ``dynamics.step(states, actions)`` to 1e-12
    (``tests/quadrotor_gym/test_analytic_twin.py``).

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
    rows = np.array(states.T, order="C")
    advance_rows(dynamics, rows, actions)
    return rows.T


def advance_rows(dynamics: QuadrotorDynamics, rows: np.ndarray, actions: np.ndarray) -> None:
    """`step_states` in place, on states stored quantity by quantity.

    ``ControlStep(dynamics, rows)(actions)``; make the `ControlStep` once to step the same
    array again and again.

    Args:
        dynamics: the model (rotor, attitude or velocity action mode).
        rows: (12, N) C-ordered states (row ``k`` is state component ``k`` of every vehicle),
            overwritten with the states one control step later.
        actions: (N, 4) actions (clipped to [-1, 1] as the model clips them).
    """
    ControlStep(dynamics, rows)(actions)


class ControlStep:
    """`QuadrotorDynamics.step` of the states held in one (12, N) array, in place.

    What does not change from step to step (the substep's views and buffers, the onboard
    loop's per-vehicle gains and buffers) is made here once; each call then costs only the
    numpy calls of its arithmetic (see `step_states` for how it differs from the model's).

    Args:
        dynamics: the model (rotor, attitude or velocity action mode).
        rows: (12, N) C-ordered states, quantity by quantity, advanced in place by each call.
    """

    def __init__(self, dynamics: QuadrotorDynamics, rows: np.ndarray) -> None:
        h, n = dynamics.physics_dt, rows.shape[1]
        self.dynamics, self.rows = dynamics, rows
        # Rotor thrusts (4, N) -> total thrust over mass, and the rotor torques' angular
        # acceleration times h (`QuadrotorDynamics._rotor_effects`), as one (4, 4) product.
        self._effects_matrix = np.vstack([np.full(4, 1.0 / dynamics.params.mass),
                                          h * dynamics._mixer_alpha])
        self._effects = np.empty((4, n))
        self._substep = _physics_step(rows, h, dynamics._gyro, dynamics.params.gravity,
                                      self._effects)
        controller = dynamics.controller
        self._loop: _AttitudeLoop | _VelocityLoop | None = (
            None if controller is None else _AttitudeLoop(controller, n)
            if isinstance(controller, AttitudeController) else _VelocityLoop(controller, n))

    def __call__(self, actions: np.ndarray) -> None:
        """Advance the states by one control step under ``actions`` (N, 4), clipped to [-1, 1].

        Args:
            actions: (N, 4) actions.
        """
        substeps, effects = self.dynamics.substeps, self._effects
        if self._loop is None:  # thrusts held over the control step
            np.matmul(self._effects_matrix, self.dynamics.thrusts(None, actions).T, out=effects)
            for _ in range(substeps):
                self._substep()
            return
        self._loop.set_actions(actions)
        for _ in range(substeps):  # the loop, on the current state
            np.matmul(self._effects_matrix, self._loop(self.rows), out=effects)
            self._substep()


def _physics_step(s: np.ndarray, h: float, gyro: tuple[float, float, float], gravity: float,
                  effects: np.ndarray) -> Callable[[], None]:
    """`QuadrotorDynamics._substep` on the states ``s``, in place, as a function of nothing.

    Its arithmetic regrouped to run as few numpy calls as it can (at N = 1024 a call's
    overhead outweighs its arithmetic): every view and buffer is made here once, and most
    calls update two or three rows at a time. Sines and cosines come from the tangent of the
    half angle (see `step_states`). Equal to the model's substep to round-off.

    Args:
        s: (12, N) C-ordered states, updated in place by each call.
        h: the physics step, s.
        gyro: the gyroscopic coefficients of the rates' equations.
        gravity: m/s^2.
        effects: (4, N) the total thrust over mass (m/s^2), then h times the rotor torques'
            angular acceleration (rad/s), read at each call.

    Returns:
        One physics step of ``s`` under ``effects``.
    """
    n = s.shape[1]
    accel, h_alpha = effects[0], effects[1:4]
    position, angles, velocity, rates = s[0:3], s[3:6], s[6:9], s[9:12]
    p, q, r = rates
    # Constants broadcast to (3, N) beforehand: numpy broadcasts a (3, 1) array slowly.
    h_gyro = np.repeat(h * np.array(gyro)[:, None], n, axis=1)
    change = np.empty((3, n))
    # sin and cos of roll, pitch, yaw, interleaved: (sr, cr, sp, cp, sy, cy).
    trig = np.empty((6, n))
    update_trig = _euler_trig(angles, trig)
    sr, cr, sp, cp = trig[0], trig[1], trig[2], trig[3]
    sr_cr, cr_sr, sy_cy, cy_sy = trig[0:2], trig[1::-1], trig[4:6], trig[5:3:-1]
    sp_cr, pair, other = np.empty(n), np.empty((2, n)), np.empty((2, n))
    # The rates p, q, r, p, q: rows 1-3 are (q, r, p), rows 2-4 (r, p, q).
    cycle = np.empty((5, n))
    g, step = np.array(gravity), np.array(h)

    def substep() -> None:
        # Outputs passed positionally and scalars as 0-d arrays: both spare numpy work per call.
        update_trig()
        # v += h (a (cy sp cr + sy sr, sy sp cr - cy sr, cp cr) - g e3)
        np.multiply(sp, cr, sp_cr)
        np.multiply(cy_sy, sp_cr, change[0:2])
        np.multiply(sy_cy, sr, pair)
        np.add(change[0], pair[0], change[0])
        np.subtract(change[1], pair[1], change[1])
        np.multiply(cp, cr, change[2])
        np.multiply(change, accel, change)
        np.subtract(change[2], g, change[2])
        np.multiply(change, step, change)
        np.add(velocity, change, velocity)
        # w += h alpha + h (kx q r, ky r p, kz p q), on the rates before the update
        cycle[0:3] = rates
        cycle[3:5] = rates[0:2]
        np.multiply(h_gyro, cycle[1:4], change)
        np.multiply(change, cycle[2:5], change)
        np.add(change, h_alpha, change)
        np.add(rates, change, rates)
        # position += h v, on the new velocity
        np.multiply(velocity, step, change)
        np.add(position, change, position)
        # (roll, pitch, yaw) += h (p + sp / cp e, cr q - sr r, e / cp), e = sr q + cr r, on
        # the new rates
        np.multiply(sr_cr, q, pair)  # sr q, cr q
        np.multiply(cr_sr, r, other)  # cr r, sr r
        np.add(pair[0], other[0], change[2])  # e
        np.subtract(pair[1], other[1], change[1])
        np.divide(sp, cp, change[0])
        np.multiply(change[0], change[2], change[0])
        np.add(change[0], p, change[0])
        np.divide(change[2], cp, change[2])
        np.multiply(change, step, change)
        np.add(angles, change, angles)

    return substep


def _euler_trig(angles: np.ndarray, trig: np.ndarray) -> Callable[[], None]:
    """The sines and cosines of Euler angles from the tangent of the half angle, in place.

    ``t = tan(a / 2)``: ``cos a = 2 / (1 + t^2) - 1``, ``sin a = 2 t / (1 + t^2)`` (numpy
    vectorizes float64 ``tan``, not ``sin`` and ``cos``: see `step_states`).

    Args:
        angles: (3, N) roll, pitch, yaw, rad, read at each call.
        trig: (6, N) written at each call: (sin, cos) of roll, pitch and yaw, interleaved.

    Returns:
        The update of ``trig`` from ``angles``.
    """
    half_tan = np.empty(angles.shape)
    sines, cosines = trig[0::2], trig[1::2]
    half, one, two = np.array(0.5), np.array(1.0), np.array(2.0)

    def update() -> None:
        np.multiply(angles, half, half_tan)
        np.tan(half_tan, half_tan)
        np.multiply(half_tan, half_tan, cosines)
        np.add(cosines, one, cosines)
        np.divide(two, cosines, cosines)
        np.multiply(half_tan, cosines, sines)
        np.subtract(cosines, one, cosines)

    return update


def onboard_loop(controller: AttitudeController | VelocityController,
                 actions: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """The onboard loop under actions held over a control step: thrusts as a function of state.

    ``onboard_loop(controller, u)(s)`` is ``controller.rotor_thrusts(s.T, u).T`` to round-off,
    for a batch stored quantity by quantity, with the arithmetic that depends on the actions
    alone (set points, the yaw frame's sine and cosine) done once per control step instead of
    at every physics step, and every operation written into buffers made once, on two or three
    rows at a time where the expressions agree. The arithmetic is regrouped for few numpy
    calls: the attitude loop's PD law and rotor allocation as one matrix product, the velocity
    loop's ``m K (v_sp - v) + m g`` as ``offset - m K v``, and its clips of the collective and
    the tilt set points as clips to their bounds.

    Args:
        controller: the attitude or the velocity loop.
        actions: (N, 4) actions, clipped to [-1, 1].

    Returns:
        A function of the states (12, N) (`advance_rows`' layout) giving the rotor thrusts
        (4, N) in N, in [0, T_max]: a buffer that the next call overwrites.
    """
    n = np.shape(actions)[0]
    loop = (_AttitudeLoop(controller, n) if isinstance(controller, AttitudeController)
            else _VelocityLoop(controller, n))
    loop.set_actions(actions)
    return loop


class _AttitudeLoop:
    """`onboard_loop` of an `AttitudeController` for N vehicles, its buffers made once.

    A PD law on the Euler-angle error (the yaw error wrapped to [-pi, pi], half to even) and
    the rotor allocation, clipped to ``[0, T_max]``: the allocation's inverse times
    (collective, kp error - kd rates), as one (4, 7) matrix times (collective, error, rates).
    ``collective`` (N,) and ``targets`` (3, N, roll, pitch and yaw set points) are its inputs,
    which `set_actions` (or the velocity loop) writes.
    """

    def __init__(self, controller: AttitudeController, n: int) -> None:
        inverse = controller._allocation_inverse
        self._gains = np.hstack([inverse[:, :1], inverse[:, 1:] * controller._kp,
                                 -inverse[:, 1:] * controller._kd])  # (4, 7)
        self._inputs, self._thrusts, self._turns = np.empty((7, n)), np.empty((4, n)), np.empty(n)
        self.collective, self.targets = self._inputs[0], np.empty((3, n))
        self._error, self._yaw = self._inputs[1:4], self._inputs[3]
        self._controller = controller
        # Scalars as 0-d arrays: numpy handles them faster than Python floats.
        self._turn, self._zero = np.array(2.0 * np.pi), np.array(0.0)
        self._top = np.array(controller.params.max_thrust)

    def set_actions(self, actions: np.ndarray) -> None:
        """Hold attitude set points: ``actions`` (N, 4), clipped to [-1, 1]."""
        a = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0).T
        controller = self._controller
        self.collective[:] = (a[0] + 1.0) * 2.0 * controller.params.max_thrust
        np.multiply(a[1:4], controller.max_angle, out=self.targets)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The rotor thrusts (4, N) at the states ``x`` (12, N)."""
        # Outputs passed positionally where numpy allows it (not to maximum and minimum).
        yaw, turns, thrusts = self._yaw, self._turns, self._thrusts
        np.subtract(self.targets, x[3:6], self._error)
        np.divide(yaw, self._turn, turns)
        np.rint(turns, turns)  # np.round's half to even
        np.multiply(turns, self._turn, turns)
        np.subtract(yaw, turns, yaw)
        self._inputs[4:7] = x[9:12]
        np.matmul(self._gains, self._inputs, thrusts)
        np.maximum(thrusts, self._zero, out=thrusts)
        return np.minimum(thrusts, self._top, out=thrusts)


class _VelocityLoop:
    """`onboard_loop` of a `VelocityController` for N vehicles, its buffers made once.

    VelocityController's desired force ``m K (v_sp - v) + m g e3`` (as ``offset - m K v``, its
    vertical part floored at ``0.2 m g``), in the yaw set point's frame, and the attitude set
    point pointing the thrust axis along it (its ``_set_point_and_jacobians``), handed on
    clipped to the attitude loop as AttitudeController clips it.
    """

    def __init__(self, controller: VelocityController, n: int) -> None:
        self._controller = controller
        self._attitude = _AttitudeLoop(controller._inner, n)
        params = controller.params
        self._mk = np.repeat(params.mass * np.array(controller.gain)[:, None], n, axis=1)
        self._offset, self._force = np.empty((3, n)), np.empty((3, n))
        # turned: (fx, -fy, fz, rho), the force's horizontal part in the yaw set point's frame
        # (its lateral part negated), its vertical part, and the norm of (fx, fz), laid out
        # so that the arguments of roll = arctan2(-fy, rho) and pitch = arctan2(fx, fz) are
        # views.
        self._turned, self._rotated, self._squares = (np.empty((4, n)), np.empty((2, n)),
                                                      np.empty((3, n)))
        self._cos, self._sin = np.empty(n), np.empty(n)
        # Scalars as 0-d arrays (see _AttitudeLoop): the vertical force's floor, the largest
        # collective, and the tilt set points' bounds.
        angle = controller._inner.max_angle
        self._floor, self._most = (np.array(0.2 * params.mass * params.gravity),
                                   np.array(4.0 * params.max_thrust))
        self._tilt_low, self._tilt_high = np.array(-angle), np.array(angle)

    def set_actions(self, actions: np.ndarray) -> None:
        """Hold velocity set points: ``actions`` (N, 4), clipped to [-1, 1]."""
        a = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0).T
        controller, params = self._controller, self._controller.params
        np.multiply(self._mk, np.stack([a[0] * controller.max_speed,
                                        a[1] * controller.max_speed,
                                        a[2] * controller.max_climb]), out=self._offset)
        self._offset[2] += params.mass * params.gravity
        yaw = self._attitude.targets[2]
        np.multiply(a[3], controller._inner.max_angle, out=yaw)  # the yaw set point
        np.cos(yaw, out=self._cos)
        np.sin(yaw, out=self._sin)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The rotor thrusts (4, N) at the states ``x`` (12, N)."""
        # Outputs passed positionally where numpy allows it (not to maximum and minimum).
        force, turned, rotated, squares = self._force, self._turned, self._rotated, self._squares
        roll_pitch = self._attitude.targets[0:2]
        np.multiply(self._mk, x[6:9], force)
        np.subtract(self._offset, force, force)
        np.maximum(force[2], self._floor, out=turned[2])  # the floor
        np.multiply(self._cos, force[0:2], turned[0:2])  # c force_x, c force_y
        np.multiply(self._sin, force[1::-1], rotated)  # s force_y, s force_x
        np.add(turned[0], rotated[0], turned[0])  # fx
        np.subtract(rotated[1], turned[1], turned[1])  # -fy
        np.multiply(turned[0:3], turned[0:3], squares)
        np.add(squares[0], squares[2], turned[3])  # rho^2 = fx^2 + fz^2
        np.add(turned[3], squares[1], squares[1])  # |F|^2 = rho^2 + fy^2
        np.sqrt(turned[3], turned[3])
        np.sqrt(squares[1], squares[1])
        # The collective (clip(|F| / (2 T_max) - 1, -1, 1) + 1) 2 T_max, for |F| >= 0.
        np.minimum(squares[1], self._most, out=self._attitude.collective)
        np.arctan2(turned[1::-1], turned[3:1:-1], roll_pitch)
        # clip(angle_sp / max_angle, -1, 1) max_angle
        np.maximum(roll_pitch, self._tilt_low, out=roll_pitch)
        np.minimum(roll_pitch, self._tilt_high, out=roll_pitch)
        return self._attitude(x)


class AnalyticVectorEnv(QuadrotorVectorEnvBase):
    """N vehicles of ``QuadrotorObstacle-v0`` on the analytic model, without PyBullet.

    The backend of ``backend="analytic"`` (see the module docstring): `step_states` advances
    all vehicles at once, `laser_scan` casts all their beams, and contact is left to the
    geometric crash rules. Everything else (spaces, seeding, start draws, time limit, infos,
    autoreset, and the rules: rewards, crashes, sides, success, observations) is
    `quadrotor_gym.vector_base.QuadrotorVectorEnvBase`'s, as for the PyBullet backend.

    Args:
        num_envs: the number of vehicles N, an integer >= 1.
        max_episode_steps: steps after which an episode is truncated (the registered env's
            300), or None.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default) or ``AutoresetMode.DISABLED``.
        **env_kwargs: the arguments of `QuadrotorObstacleEnv`; ``render_mode`` must be None.

    Raises:
        ValueError: as `QuadrotorVectorEnvBase`.
    """

    _elementwise = NUMPY_ARRAYS  # numpy's squares and arc cosines (see `quadrotor_gym.rules`)

    def __init__(self, num_envs: int, max_episode_steps: int | None = 300,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any) -> None:
        super().__init__(num_envs, max_episode_steps, autoreset_mode, **env_kwargs)
        self._cylinders = np.array(self.obstacles, dtype=float).reshape(-1, 3)
        self._fan = BeamFan(self.laser_angles)
        # The model's states, quantity by quantity (`advance_rows`' layout): (12, N), and
        # their control step.
        self._rows = np.zeros((STATE_DIM, self.num_envs))
        self._control_step = ControlStep(self.dynamics, self._rows)

    def _place(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        self._rows[:, indices] = states.T
        return np.array(states, dtype=float)

    def _advance(self, actions: np.ndarray) -> np.ndarray:
        # All rows advance, those of finished episodes too (the base class ignores them, and
        # places them anew at their reset): one batch is cheaper than a masked one.
        # A diverging row (e.g. from rates of 1e300 rad/s) overflows to inf and NaN; the base
        # class ends its episode as "diverged", so numpy's warnings about it say nothing new.
        with np.errstate(over="ignore", invalid="ignore"):
            self._control_step(actions)
        # Column-contiguous, as the base class's per-vehicle finiteness test runs fastest.
        return self._rows.copy().T

    def _laser(self, states: np.ndarray) -> np.ndarray:
        return self._fan.scan(states, self._cylinders, self.laser_range)

    def _contacts(self) -> np.ndarray:
        return np.zeros(self.num_envs, dtype=np.int8)

    def _tilt_cosines(self, states: np.ndarray) -> np.ndarray:
        # cos(pitch) cos(roll), the rotation's (2, 2) entry (`_rotation_entries`).
        return np.cos(states[:, 4]) * np.cos(states[:, 3])

    def _body_velocities(self, indices: np.ndarray | None,
                         states: np.ndarray) -> list[np.ndarray]:
        return body_velocity(_rotation_entries(states[:, 3:6]),
                             [states[:, 6], states[:, 7], states[:, 8]])

    def _info_quaternions(self, indices: np.ndarray | None, states: np.ndarray) -> np.ndarray:
        return _quaternions(states[:, 3:6])


def _rotation_entries(euler: np.ndarray) -> list[np.ndarray]:
    """`quadrotor_gym.dynamics.rotation_matrix` of (k, 3) angles: its 9 entries, row-major.

    Its expressions, operation for operation: the same numbers, each entry a (k,) array.
    """
    cr, cp, cy = np.cos(euler[:, 0]), np.cos(euler[:, 1]), np.cos(euler[:, 2])
    sr, sp, sy = np.sin(euler[:, 0]), np.sin(euler[:, 1]), np.sin(euler[:, 2])
    cy_sp, sy_sp = cy * sp, sy * sp
    return [cy * cp, cy_sp * sr - sy * cr, cy_sp * cr + sy * sr,
            sy * cp, sy_sp * sr + cy * cr, sy_sp * cr - cy * sr,
            -sp, cp * sr, cp * cr]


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
