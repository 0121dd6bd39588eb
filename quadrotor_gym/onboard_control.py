"""Onboard control loops: the action modes in which a policy commands set points, not rotors.

A flight controller runs these loops at the physics rate (240 Hz) between the policy's control
steps, like PX4 under offboard set points. Both map a 12-dim state (`quadrotor_gym.dynamics`
convention) and an action in [-1, 1]^4 to the four rotor thrusts, and give the exact
derivatives of that map, so `quadrotor_gym.dynamics.QuadrotorDynamics` includes them in its
model and Jacobians and the environment runs them on PyBullet's state.

``AttitudeController`` (``action_mode="attitude"``, PX4's attitude set point):

    ======  =======================================  ==================================
    action  set point                                scaling
    ======  =======================================  ==================================
    0       collective thrust F                      ``F = (a_0 + 1) / 2 * 4 T_max`` (N)
    1-3     roll, pitch, yaw (ZYX Euler angles)      ``a_i * max_angle`` (rad)
    ======  =======================================  ==================================

    A PD law on the Euler-angle error, damped by the body rates, gives the body torque, with
    gains from each axis's inertia, a bandwidth and a damping ratio (the same closed-loop
    response on any vehicle)::

        tau = K_p (a_{1:3} max_angle - eul) - K_d w,   K_p = J omega^2,   K_d = 2 zeta omega J

    and the rotor allocation ``[F, tau] = W T`` is solved for the rotor thrusts, clipped to
    ``[0, T_max]``. The yaw error is wrapped to [-pi, pi]. Hover is ``(a_hover, 0, 0, 0)``.

``VelocityController`` (``action_mode="velocity"``, PX4's velocity set point), a cascade on the
attitude loop:

    ======  =======================================  ==================================
    action  set point                                scaling
    ======  =======================================  ==================================
    0-1     world velocity vx, vy                    ``a_i * max_speed`` (m/s)
    2       world velocity vz                        ``a_2 * max_climb`` (m/s)
    3       yaw                                      ``a_3 * max_angle`` (rad)
    ======  =======================================  ==================================

    The desired force ``F = m (K_v (v_sp - v) + g e_3)`` (its vertical part kept above
    ``0.2 m g``) sets the collective thrust ``|F|`` and, in the frame of the yaw set point, the
    roll and pitch that point the thrust axis along ``F`` (clipped to the attitude loop's
    ``max_angle``): the attitude set point handed to the attitude loop. Hover is all zeros.
    The tilt is computed for the yaw set point, not the current yaw (PX4 uses the current
    one), so while the yaw loop still tracks, the thrust axis is off ``F`` by the yaw error;
    the model includes this exactly, and in this task yaw is held at 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from quadrotor_gym.params import IRIS, QuadrotorParams

EULER, VELOCITY, RATES = slice(3, 6), slice(6, 9), slice(9, 12)
_TWO_PI = 2.0 * math.pi  # the yaw error's wrap, as `math.remainder` takes it


def _clip_unit(v: float) -> float:
    """``min(1.0, max(-1.0, v))`` of Python floats, NaN to -1.0 as those give it."""
    return (v if v < 1.0 else 1.0) if v > -1.0 else -1.0


@dataclass(frozen=True)
class AttitudeController:
    """PD attitude loop with rotor allocation (see the module docstring).

    Args:
        params: vehicle parameters (inertia, mixer, thrust limit).
        max_angle: set point of an action of 1, rad (roll, pitch and yaw alike).
        bandwidth: closed-loop natural frequency per axis (roll, pitch, yaw), rad/s.
        damping: closed-loop damping ratio, all axes.
    """

    params: QuadrotorParams = IRIS
    max_angle: float = 0.5
    bandwidth: tuple[float, float, float] = (15.0, 15.0, 4.0)
    damping: float = 0.9
    _kp: np.ndarray = field(init=False, repr=False, compare=False)
    _kd: np.ndarray = field(init=False, repr=False, compare=False)
    _allocation_inverse: np.ndarray = field(init=False, repr=False, compare=False)
    _float_constants: tuple = field(init=False, repr=False, compare=False)
    _loop: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 0 < self.max_angle < math.pi / 2:
            raise ValueError(f"max_angle must be in (0, pi/2) rad, got {self.max_angle}")
        if len(self.bandwidth) != 3 or not all(
                math.isfinite(v) and v > 0 for v in (*self.bandwidth, self.damping)):
            raise ValueError(f"need three finite bandwidths > 0 and damping > 0, got "
                             f"{self.bandwidth}, "
                             f"{self.damping}")
        inertia = np.asarray(self.params.inertia, dtype=float)
        omega = np.asarray(self.bandwidth, dtype=float)
        allocation = np.vstack([np.ones(4), self.params.mixer])  # [F, tau] = W T
        object.__setattr__(self, "_kp", inertia * omega**2)
        object.__setattr__(self, "_kd", 2.0 * self.damping * omega * inertia)
        object.__setattr__(self, "_allocation_inverse", np.linalg.inv(allocation))
        # The float path's constants, converted once (it runs at every physics step).
        object.__setattr__(self, "_float_constants", (
            self._kp.tolist(), self._kd.tolist(), self._allocation_inverse.tolist()))
        # Flat, for the hot paths: the gains, the allocation's rows, max_angle and T_max.
        object.__setattr__(self, "_loop", (
            *self._kp.tolist(), *self._kd.tolist(), *self._allocation_inverse.ravel().tolist(),
            self.max_angle, self.params.max_thrust))

    @property
    def hover_action(self) -> np.ndarray:
        """(4,) action that hovers level at yaw 0."""
        level = 2.0 * self.params.hover_thrust / self.params.max_thrust - 1.0
        return np.array([level, 0.0, 0.0, 0.0])

    def rotor_thrusts(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Rotor thrusts in newtons, (..., 4), at states (..., 12) under actions (..., 4).

        The actions are clipped to [-1, 1].
        """
        return np.clip(self._raw_thrusts(x, u), 0.0, self.params.max_thrust)

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Derivatives of `rotor_thrusts`: d/dx (..., 4, 12) and d/du (..., 4, 4).

        Saturated rotors have zero rows, clipped actions zero columns.
        """
        raw = self._raw_thrusts(x, u)
        active = ((raw > 0.0) & (raw < self.params.max_thrust))[..., None]
        inv = self._allocation_inverse
        du_scale = np.concatenate([np.full(1, 2.0 * self.params.max_thrust),
                                   self._kp * self.max_angle])
        d_x = np.zeros((*raw.shape, 12))
        d_x[..., EULER] = inv[:, 1:] * -self._kp
        d_x[..., RATES] = inv[:, 1:] * -self._kd
        d_u = (inv * du_scale) * (np.abs(u) < 1.0)[..., None, :]
        return active * d_x, active * d_u

    def rotor_thrusts_single(self, x: Sequence[float], u: Sequence[float]) -> list[float]:
        """`rotor_thrusts` for one state (12 floats) on Python floats.

        The model's fast path runs it at every physics step; the env runs `hold`, which gives the
        same floats. It agrees with `rotor_thrusts` to round-off (its sums run in another order).
        """
        return self._thrusts_single(x, u[0], u[1], u[2], _clip_unit(u[3]) * self.max_angle)

    def hold(self, u: Sequence[float]) -> Callable[[Sequence[float]], list[float]]:
        """The loop with the action ``u`` (4 floats) held, as a function of the state.

        What depends on the action alone (its clipping and scaling, and the collective
        thrust's share of each rotor) is done here, once per control step; the function does
        the rest at each physics step. ``hold(u)(x)`` is ``rotor_thrusts_single(x, u)``, bit for
        bit: the same operations on the same floats in the same order.

        Args:
            u: the action, 4 floats (clipped to [-1, 1]).

        Returns:
            A function from a state (12 floats, `quadrotor_gym.dynamics` convention; it reads
            the Euler angles and the body rates) to the four rotor thrusts in newtons.
        """
        u0, u1, u2, u3 = u
        a0, a1, a2, a3 = _clip_unit(u0), _clip_unit(u1), _clip_unit(u2), _clip_unit(u3)
        kx, ky, kz, dx, dy, dz, *rows, angle, top = self._loop
        r00, r01, r02, r03, r10, r11, r12, r13, r20, r21, r22, r23, r30, r31, r32, r33 = rows
        roll, pitch, yaw = a1 * angle, a2 * angle, a3 * angle
        w0 = (a0 + 1.0) * 2.0 * top
        c0, c1, c2, c3 = r00 * w0, r10 * w0, r20 * w0, r30 * w0
        remainder, two_pi = math.remainder, _TWO_PI

        def thrusts(x: Sequence[float]) -> list[float]:
            w1 = kx * (roll - x[3]) - dx * x[9]
            w2 = ky * (pitch - x[4]) - dy * x[10]
            w3 = kz * remainder(yaw - x[5], two_pi) - dz * x[11]
            t0 = c0 + r01 * w1 + r02 * w2 + r03 * w3
            t1 = c1 + r11 * w1 + r12 * w2 + r13 * w3
            t2 = c2 + r21 * w1 + r22 * w2 + r23 * w3
            t3 = c3 + r31 * w1 + r32 * w2 + r33 * w3
            # min(top, max(0.0, t)), as conditional expressions (calls cost more here).
            return [(t0 if t0 < top else top) if t0 > 0.0 else 0.0,
                    (t1 if t1 < top else top) if t1 > 0.0 else 0.0,
                    (t2 if t2 < top else top) if t2 > 0.0 else 0.0,
                    (t3 if t3 < top else top) if t3 > 0.0 else 0.0]

        return thrusts

    def _thrusts_single(self, x: Sequence[float], a0: float, a1: float, a2: float,
                        yaw: float) -> list[float]:
        """The loop on floats: set point ``a0, a1, a2`` (unclipped), ``yaw`` set point in rad."""
        (kx, ky, kz, dx, dy, dz, r00, r01, r02, r03, r10, r11, r12, r13, r20, r21, r22, r23,
         r30, r31, r32, r33, angle, top) = self._loop
        # _clip_unit, inlined (the velocity loop calls this at every physics step).
        a0 = (a0 if a0 < 1.0 else 1.0) if a0 > -1.0 else -1.0
        a1 = (a1 if a1 < 1.0 else 1.0) if a1 > -1.0 else -1.0
        a2 = (a2 if a2 < 1.0 else 1.0) if a2 > -1.0 else -1.0
        w0 = (a0 + 1.0) * 2.0 * top
        w1 = kx * (a1 * angle - x[3]) - dx * x[9]
        w2 = ky * (a2 * angle - x[4]) - dy * x[10]
        w3 = kz * math.remainder(yaw - x[5], _TWO_PI) - dz * x[11]
        t0 = r00 * w0 + r01 * w1 + r02 * w2 + r03 * w3
        t1 = r10 * w0 + r11 * w1 + r12 * w2 + r13 * w3
        t2 = r20 * w0 + r21 * w1 + r22 * w2 + r23 * w3
        t3 = r30 * w0 + r31 * w1 + r32 * w2 + r33 * w3
        return [(t0 if t0 < top else top) if t0 > 0.0 else 0.0,
                (t1 if t1 < top else top) if t1 > 0.0 else 0.0,
                (t2 if t2 < top else top) if t2 > 0.0 else 0.0,
                (t3 if t3 < top else top) if t3 > 0.0 else 0.0]

    def _raw_thrusts(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        a = np.clip(u, -1.0, 1.0)
        error = a[..., 1:] * self.max_angle - x[..., EULER]
        # Wrapped to [-pi, pi], rounding half to even like `math.remainder` on the float path.
        error[..., 2] -= 2.0 * np.pi * np.round(error[..., 2] / (2.0 * np.pi))
        torque = self._kp * error - self._kd * x[..., RATES]
        collective = (a[..., :1] + 1.0) * 2.0 * self.params.max_thrust
        batch = np.broadcast_shapes(collective.shape[:-1], torque.shape[:-1])
        wrench = np.concatenate([np.broadcast_to(collective, (*batch, 1)),
                                 np.broadcast_to(torque, (*batch, 3))], axis=-1)
        return wrench @ self._allocation_inverse.T


@dataclass(frozen=True)
class VelocityController:
    """Velocity loop cascaded on an attitude loop (see the module docstring).

    Args:
        params: vehicle parameters.
        max_speed: horizontal velocity set point of an action of 1, m/s.
        max_climb: vertical velocity set point of an action of 1, m/s.
        gain: velocity-loop gains ``K_v`` per world axis, 1/s (the loop's bandwidth).
        attitude: the inner attitude loop; its ``max_angle`` limits the tilt and scales the
            yaw set point. Default: ``AttitudeController(params)``.
    """

    params: QuadrotorParams = IRIS
    max_speed: float = 3.0
    max_climb: float = 1.5
    gain: tuple[float, float, float] = (2.5, 2.5, 3.0)
    attitude: AttitudeController | None = None
    _inner: AttitudeController = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) and v > 0 for v in (self.max_speed, self.max_climb)):
            raise ValueError(f"max_speed and max_climb must be finite and > 0, got "
                             f"{self.max_speed}, {self.max_climb}")
        if len(self.gain) != 3 or not all(math.isfinite(v) and v > 0 for v in self.gain):
            raise ValueError(f"need three finite velocity gains > 0, got {self.gain}")
        inner = self.attitude if self.attitude is not None else AttitudeController(self.params)
        if inner.params != self.params:
            raise ValueError("the attitude loop was built for other vehicle parameters")
        object.__setattr__(self, "_inner", inner)

    @property
    def hover_action(self) -> np.ndarray:
        """(4,) action that holds position at yaw 0: all zeros."""
        return np.zeros(4)

    def attitude_set_point(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The attitude-loop action (..., 4) that the velocity loop hands on."""
        return self._set_point_and_jacobians(x, u, derivatives=False)[0]

    def rotor_thrusts(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Rotor thrusts in newtons, (..., 4), at states (..., 12) under actions (..., 4)."""
        return self._inner.rotor_thrusts(x, self.attitude_set_point(x, u))

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Derivatives of `rotor_thrusts` through both loops: d/dx (..., 4, 12), d/du (..., 4, 4).

        Clipped set points and saturated rotors contribute nothing.
        """
        set_point, ds_dx, ds_du = self._set_point_and_jacobians(x, u, derivatives=True)
        dt_dx, dt_ds = self._inner.jacobians(x, set_point)
        return dt_dx + dt_ds @ ds_dx, dt_ds @ ds_du

    def rotor_thrusts_single(self, x: Sequence[float], u: Sequence[float]) -> list[float]:
        """`rotor_thrusts` for one state (12 floats) on Python floats: ``hold(u)(x)``."""
        return self.hold(u)(x)

    def hold(self, u: Sequence[float]) -> Callable[[Sequence[float]], list[float]]:
        """Both loops with the action ``u`` (4 floats) held, as a function of the state.

        What depends on the action alone (its clipping and scaling, the yaw set point's
        rotation) is done here, once per control step; the function does the rest at each
        physics step, with the same operations on the same floats in the same order as the
        loop computed whole at each step: the env's trajectories depend on every bit of it.

        Args:
            u: the action, 4 floats (clipped to [-1, 1]).

        Returns:
            A function from a state (12 floats, `quadrotor_gym.dynamics` convention; it reads
            the Euler angles, the world velocity and the body rates) to the four rotor thrusts
            in newtons.
        """
        u0, u1, u2, u3 = u
        a0, a1, a2, a3 = _clip_unit(u0), _clip_unit(u1), _clip_unit(u2), _clip_unit(u3)
        m, g = self.params.mass, self.params.gravity
        kx, ky, kz = self.gain
        mkx, mky, floor = m * kx, m * ky, 0.2 * m * g
        vx, vy, vz = a0 * self.max_speed, a1 * self.max_speed, a2 * self.max_climb
        yaw = a3 * self._inner.max_angle
        c, s = math.cos(yaw), math.sin(yaw)
        minus_s = -s
        scale, two_top = 1.0 / self._inner.max_angle, 2.0 * self.params.max_thrust
        hypot, atan2, inner = math.hypot, math.atan2, self._inner._thrusts_single

        def thrusts(x: Sequence[float]) -> list[float]:
            fx = mkx * (vx - x[6])
            fy = mky * (vy - x[7])
            fz = m * (kz * (vz - x[8]) + g)
            if floor > fz:  # max(fz, floor): the vertical force floor
                fz = floor
            fx, fy = c * fx + s * fy, minus_s * fx + c * fy
            rho = hypot(fx, fz)
            return inner(x, hypot(rho, fy) / two_top - 1.0, atan2(-fy, rho) * scale,
                         atan2(fx, fz) * scale, yaw)

        return thrusts

    def _set_point_and_jacobians(self, x: np.ndarray, u: np.ndarray, derivatives: bool):
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x, u = np.broadcast_to(x, (*batch, 12)), np.broadcast_to(u, (*batch, 4))
        a = np.clip(u, -1.0, 1.0)
        m, g = self.params.mass, self.params.gravity
        gain = np.asarray(self.gain)
        scale = np.array([self.max_speed, self.max_speed, self.max_climb])
        force = m * (gain * (a[..., :3] * scale - x[..., VELOCITY]))
        force[..., 2] += m * g
        lifted = force[..., 2] < 0.2 * m * g  # keep pulling up: the vertical force floor
        force[..., 2] = np.where(lifted, 0.2 * m * g, force[..., 2])
        yaw = a[..., 3] * self._inner.max_angle
        c, s = np.cos(yaw), np.sin(yaw)
        fx = c * force[..., 0] + s * force[..., 1]
        fy = -s * force[..., 0] + c * force[..., 1]
        fz = force[..., 2]
        rho2 = fx**2 + fz**2
        norm2 = rho2 + fy**2
        rho, norm = np.sqrt(rho2), np.sqrt(norm2)
        angle = self._inner.max_angle
        set_point = np.stack([norm / (2.0 * self.params.max_thrust) - 1.0,
                              np.arctan2(-fy, rho) / angle, np.arctan2(fx, fz) / angle, a[..., 3]],
                             axis=-1)
        if not derivatives:
            return set_point, None, None
        zero = np.zeros_like(fx)
        # d(set point)/d(fx', fy', fz'), (..., 4, 3).
        d_frame = np.stack([
            np.stack([fx, fy, fz], -1) / (norm[..., None] * 2.0 * self.params.max_thrust),
            np.stack([fy * fx / rho, -rho, fy * fz / rho], -1) / (norm2[..., None] * angle),
            np.stack([fz, zero, -fx], -1) / (rho2[..., None] * angle),
            np.stack([zero, zero, zero], -1),
        ], -2)
        one = np.ones_like(fx)
        rotate = np.stack([np.stack([c, s, zero], -1), np.stack([-s, c, zero], -1),
                           np.stack([zero, zero, one], -1)], -2)
        # d(force)/d(world velocity) and /d(a_{0:3}); the floor cuts the vertical row.
        vertical = np.where(lifted, 0.0, 1.0)
        rows = np.stack([one, one, vertical], -1) * m * gain  # (..., 3)
        d_set = d_frame @ rotate  # d(set point)/d(force), (..., 4, 3)
        ds_dx = np.zeros((*set_point.shape, 12))
        ds_dx[..., VELOCITY] = -d_set * rows[..., None, :]
        active = np.abs(u) < 1.0
        ds_du = np.zeros((*set_point.shape, 4))
        ds_du[..., :3] = d_set * (rows * scale * active[..., :3])[..., None, :]
        # Yaw: the frame rotation's derivative, (d fx'/d yaw, d fy'/d yaw) = (fy', -fx').
        d_yaw = d_frame @ np.stack([fy, -fx, zero], -1)[..., None]
        ds_du[..., 3] = (d_yaw[..., 0] * angle) * active[..., 3:4]
        ds_du[..., 3, 3] = active[..., 3]
        return set_point, ds_dx, ds_du
