"""Analytic rigid-body model of the quadrotor, with exact Jacobians.

State (12,), the convention shared by the environment (``info["state"]``), the model and `gps`:

    ====  ==========================================  =======
    idx   quantity                                    unit
    ====  ==========================================  =======
    0-2   position x, y, z (world; z up)              m
    3-5   roll, pitch, yaw (ZYX Euler angles)         rad
    6-8   linear velocity (world frame)               m/s
    9-11  angular velocity p, q, r (body frame)       rad/s
    ====  ==========================================  =======

Action (4,) in [-1, 1], out-of-range values clipped as in the environment. By default one entry
per rotor, rotor thrust ``T_i = (a_i + 1) / 2 * T_max``. With an onboard controller
(`quadrotor_gym.onboard_control`: attitude or velocity set points) the rotor thrusts
``T(x, a)`` of its loop are recomputed from the state at every physics step, and differentiated
through in `linearize`.

One control step integrates ``substeps`` physics steps of length ``h`` with the actions held
(zero-order hold), using the same semi-implicit Euler scheme as Bullet: velocities are updated
from the forces at the current state, then positions and angles from the new velocities::

    v+ = v + h (R(eul) e3 sum(T) / m - g e3)
    w+ = w + h I^-1 (M T - w x I w)
    p+ = p + h v+
    eul+ = eul + h E(eul) w+

with ``M`` the rotor mixer and ``E`` the body-rate to Euler-rate map. Bullet integrates the
orientation with the exact exponential map instead of Euler rates; the difference is
O(h^2 |w|^2) per physics step (about 1e-5 rad at 1 rad/s). Measured against PyBullet over one
control step from states tilted up to 0.5 rad, at up to 2 m/s and 2 rad/s, under random
actions (``tests/quadrotor_gym/test_dynamics.py``): position within 1e-5 m (typically 1e-7),
angles within 2e-3 rad (typically 1e-4), velocity within 5e-4 m/s, body rates within 1e-9
rad/s. There is no aerodynamic drag in either: the environment switches off PyBullet's default
damping.
"""

from __future__ import annotations

import math

import numpy as np

from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.params import IRIS, QuadrotorParams

STATE_DIM = 12
ACTION_DIM = 4


def rotation_matrix(euler: np.ndarray) -> np.ndarray:
    """Body-to-world rotation matrices ``Rz(yaw) Ry(pitch) Rx(roll)``.

    Args:
        euler: (..., 3) roll, pitch, yaw in radians.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    euler = np.asarray(euler, dtype=float)
    cr, cp, cy = np.cos(euler[..., 0]), np.cos(euler[..., 1]), np.cos(euler[..., 2])
    sr, sp, sy = np.sin(euler[..., 0]), np.sin(euler[..., 1]), np.sin(euler[..., 2])
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_from_quaternion(quaternion: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) from quaternions in PyBullet order (x, y, z, w).

    Args:
        quaternion: (..., 4) unit quaternions.

    Returns:
        (..., 3) roll, pitch, yaw in radians; pitch in [-pi/2, pi/2].
    """
    q = np.asarray(quaternion, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quaternion_from_euler(euler: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of ZYX Euler angles, the inverse of `euler_from_quaternion`.

    Args:
        euler: (..., 3) roll, pitch, yaw in radians.

    Returns:
        (..., 4) unit quaternions in PyBullet order.
    """
    half = 0.5 * np.asarray(euler, dtype=float)
    cr, cp, cy = np.cos(half[..., 0]), np.cos(half[..., 1]), np.cos(half[..., 2])
    sr, sp, sy = np.sin(half[..., 0]), np.sin(half[..., 1]), np.sin(half[..., 2])
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


class QuadrotorDynamics:
    """Discrete-time quadrotor model ``x_{t+1} = f(x_t, u_t)`` over one control period.

    Implements the `gps` dynamics protocol: ``state_dim``, ``action_dim``, ``dt``,
    ``step(x, u)`` and ``linearize(x, u)``, batched over any leading dimensions.

    Args:
        params: vehicle parameters.
        physics_dt: physics step in seconds (the simulator's fixed time step).
        substeps: physics steps per control step; ``dt = physics_dt * substeps``.
        controller: the onboard loop of the ``"attitude"`` or ``"velocity"`` action mode, or
            ``None`` (default) for rotor-thrust actions.
    """

    state_dim = STATE_DIM
    action_dim = ACTION_DIM

    def __init__(
        self, params: QuadrotorParams = IRIS, physics_dt: float = 1.0 / 240.0, substeps: int = 8,
        controller: AttitudeController | VelocityController | None = None,
    ) -> None:
        if physics_dt <= 0 or substeps < 1:
            raise ValueError(f"need physics_dt > 0 and substeps >= 1, got {physics_dt}, {substeps}")
        self.params = params
        self.physics_dt = float(physics_dt)
        self.substeps = int(substeps)
        self.dt = self.physics_dt * self.substeps
        if controller is not None and controller.params != params:
            raise ValueError("the onboard controller was built for other vehicle parameters")
        self.controller = controller
        self._inertia = np.asarray(params.inertia, dtype=float)
        self._mixer_alpha = params.mixer / self._inertia[:, None]  # rotor thrusts -> ang. accel.
        self._mixer_alpha_rows = self._mixer_alpha.tolist()
        self._half_max_thrust = 0.5 * params.max_thrust
        jx, jy, jz = params.inertia
        # Gyroscopic angular acceleration -(w x I w) / I = (kx q r, ky r p, kz p q).
        self._gyro = ((jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz)

    @property
    def hover_action(self) -> np.ndarray:
        """(4,) action whose thrusts balance gravity (level, yaw 0, with an onboard loop)."""
        if self.controller is not None:
            return self.controller.hover_action
        level = 2.0 * self.params.hover_thrust / self.params.max_thrust - 1.0
        return np.full(ACTION_DIM, level)

    def thrusts(self, x: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        """Rotor thrusts in newtons, (..., 4), at states x (..., 12) under actions u (..., 4).

        The actions are clipped to [-1, 1]; the arguments are in the order of ``step`` and the
        controllers' ``rotor_thrusts``. The state matters only with an onboard loop, where it is
        required; with rotor-thrust actions it may be None.
        """
        if self.controller is not None:
            if x is None:
                raise ValueError("an onboard loop's thrusts depend on the state: pass x")
            return self.controller.rotor_thrusts(x, u)
        return (np.clip(u, -1.0, 1.0) + 1.0) * self._half_max_thrust

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States (..., 12) one control period after states (..., 12) under actions (..., 4)."""
        x, u = self._check(x, u)
        if x.ndim == 1 and u.ndim == 1:
            return np.array(self._step_single(x.tolist(), u.tolist()))
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = np.array(np.broadcast_to(x, (*batch, STATE_DIM)))
        if self.controller is None:  # thrusts held over the control step
            thrust_accel, rotor_alpha = self._rotor_effects(self.thrusts(None, u))
        for _ in range(self.substeps):
            if self.controller is not None:
                thrust_accel, rotor_alpha = self._rotor_effects(self.thrusts(x, u))
            self._substep(x, thrust_accel, rotor_alpha)
        return x

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact Jacobians of `step`: ``A = df/dx`` (..., 12, 12) and ``B = df/du`` (..., 12, 4).

        Forward-mode differentiation by hand: the tangents of position, angles, velocity and
        body rates with respect to ``(x, u)`` are carried through the same substeps as the
        state, block by block; an onboard loop's thrusts are differentiated too. Clipped
        action components (|u_i| > 1) have zero columns in ``B``, saturated rotors contribute
        nothing.
        """
        x, u = self._check(x, u)
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = np.array(np.broadcast_to(x, (*batch, STATE_DIM)))
        u = np.broadcast_to(u, (*batch, ACTION_DIM))
        h, m = self.physics_dt, self.params.mass
        kx, ky, kz = self._gyro
        n = STATE_DIM + ACTION_DIM
        eye = np.eye(STATE_DIM, n)
        # Tangents d(quantity)/d(x, u), each (..., 3, 16).
        dp, de, dv, dw = (np.array(np.broadcast_to(eye[i:i + 3], (*batch, 3, n)))
                          for i in (0, 3, 6, 9))
        if self.controller is None:  # thrusts (..., 4) and their tangents (..., 4, 16): u only
            thrust = self.thrusts(None, u)
            dthrust = np.zeros((*batch, ACTION_DIM, n))
            dthrust[..., STATE_DIM:] = np.eye(ACTION_DIM) * np.where(
                np.abs(u) < 1.0, self._half_max_thrust, 0.0)[..., None, :]
        for _ in range(self.substeps):
            if self.controller is not None:  # the onboard loop's thrusts depend on the state
                thrust = self.thrusts(x, u)
                d_x, d_u = self.controller.jacobians(x, u)
                dthrust = d_x @ np.concatenate([dp, de, dv, dw], axis=-2)
                dthrust[..., STATE_DIM:] += d_u
            accel, rotor_alpha = self._rotor_effects(thrust)
            daccel = dthrust.sum(axis=-2) / m  # (..., 16)
            s, c = np.sin(x[..., 3:6]), np.cos(x[..., 3:6])
            sr, sp, sy, cr, cp, cy = (s[..., 0], s[..., 1], s[..., 2],
                                      c[..., 0], c[..., 1], c[..., 2])
            p, q, r = x[..., 9], x[..., 10], x[..., 11]
            axis = np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], -1)
            zero = np.zeros_like(sr)
            # d(thrust axis)/d(roll, pitch, yaw), (..., 3, 3).
            daxis = np.stack([
                np.stack([-cy * sp * sr + sy * cr, cy * cp * cr, -sy * sp * cr + cy * sr], -1),
                np.stack([-sy * sp * sr - cy * cr, sy * cp * cr, cy * sp * cr + sy * sr], -1),
                np.stack([-cp * sr, -sp * cr, zero], -1),
            ], -2)
            # d(gyroscopic acceleration)/d(body rates), (..., 3, 3).
            dgyro = np.stack([np.stack([zero, kx * r, kx * q], -1),
                              np.stack([ky * r, zero, ky * p], -1),
                              np.stack([kz * q, kz * p, zero], -1)], -2)
            dacc = daxis @ de * accel[..., None, None] + axis[..., :, None] * daccel[..., None, :]
            dalpha = dgyro @ dw + self._mixer_alpha @ dthrust
            self._substep(x, accel, rotor_alpha)  # x now holds the new state
            dv = dv + h * dacc
            dw = dw + h * dalpha
            dp = dp + h * dv
            # Angles: eul+ = eul + h E(eul) w+, with the old angles and the new rates.
            q, r, p = x[..., 10], x[..., 11], x[..., 9]
            a = sr * q + cr * r
            b = cr * q - sr * r
            rate_matrix = np.stack([np.stack([np.ones_like(sr), sr * sp / cp, cr * sp / cp], -1),
                                    np.stack([zero, cr, -sr], -1),
                                    np.stack([zero, sr / cp, cr / cp], -1)], -2)
            drates = np.stack([np.stack([sp / cp * b, a / cp**2, zero], -1),
                               np.stack([-a, zero, zero], -1),
                               np.stack([b / cp, a * sp / cp**2, zero], -1)], -2)
            de = de + h * (drates @ de + rate_matrix @ dw)
        jacobian = np.concatenate([dp, de, dv, dw], axis=-2)
        return jacobian[..., :STATE_DIM], jacobian[..., STATE_DIM:]

    # -- internals -----------------------------------------------------------------------

    def _check(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape[-1:] != (STATE_DIM,) or u.shape[-1:] != (ACTION_DIM,):
            raise ValueError(
                f"expected states (..., {STATE_DIM}) and actions (..., {ACTION_DIM}), "
                f"got {x.shape} and {u.shape}"
            )
        return x, u

    def _rotor_effects(self, thrust: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Total thrust over mass and the rotor torques' angular acceleration.

        Args:
            thrust: rotor thrusts (..., 4) in N.

        Returns:
            Total thrust over mass (...,) in m/s^2 and the rotor torques' angular acceleration
            (..., 3) in rad/s^2.
        """
        return thrust.sum(axis=-1) / self.params.mass, thrust @ self._mixer_alpha.T

    def _substep(self, x: np.ndarray, thrust_accel: np.ndarray, rotor_alpha: np.ndarray) -> None:
        """One physics step on states ``x`` (..., 12), in place.

        Args:
            x: states (..., 12), updated in place.
            thrust_accel: (...,) total thrust over mass, m/s^2.
            rotor_alpha: (..., 3) angular acceleration from the rotor torques, rad/s^2.
        """
        h, (kx, ky, kz) = self.physics_dt, self._gyro
        s, c = np.sin(x[..., 3:6]), np.cos(x[..., 3:6])
        sr, sp, sy, cr, cp, cy = s[..., 0], s[..., 1], s[..., 2], c[..., 0], c[..., 1], c[..., 2]
        sp_cr = sp * cr
        x[..., 6] += h * thrust_accel * (cy * sp_cr + sy * sr)
        x[..., 7] += h * thrust_accel * (sy * sp_cr - cy * sr)
        x[..., 8] += h * (thrust_accel * cp * cr - self.params.gravity)
        p, q, r = x[..., 9].copy(), x[..., 10].copy(), x[..., 11].copy()
        x[..., 9] += h * (rotor_alpha[..., 0] + kx * q * r)
        x[..., 10] += h * (rotor_alpha[..., 1] + ky * r * p)
        x[..., 11] += h * (rotor_alpha[..., 2] + kz * p * q)
        x[..., 0:3] += h * x[..., 6:9]
        p, q, r = x[..., 9], x[..., 10], x[..., 11]
        a = sr * q + cr * r
        x[..., 3] += h * (p + sp / cp * a)
        x[..., 4] += h * (cr * q - sr * r)
        x[..., 5] += h * a / cp

    def _step_single(self, x: list[float], u: list[float]) -> list[float]:
        """`step` for one state on Python floats: the same arithmetic as `_substep`.

        It is about 30x faster than numpy for a single 12-vector (iLQG's forward passes call it
        T times).
        """
        h, g, (kx, ky, kz) = self.physics_dt, self.params.gravity, self._gyro
        mass, controller = self.params.mass, self.controller
        mixer_alpha = self._mixer_alpha_rows

        def effects(thrust: list[float]) -> tuple[float, float, float, float]:
            # Sums from 0.0: the same floats as from sum's int 0, and typed as floats.
            ax, ay, az = (sum((m * t for m, t in zip(row, thrust, strict=True)), 0.0)
                          for row in mixer_alpha)
            return sum(thrust, 0.0) / mass, ax, ay, az

        if controller is None:
            thrust = [(min(1.0, max(-1.0, v)) + 1.0) * self._half_max_thrust for v in u]
            accel, ax, ay, az = effects(thrust)
        px, py, pz, roll, pitch, yaw, vx, vy, vz, p, q, r = x
        for _ in range(self.substeps):
            if controller is not None:
                accel, ax, ay, az = effects(controller.rotor_thrusts_single(
                    [px, py, pz, roll, pitch, yaw, vx, vy, vz, p, q, r], u))
            sr, cr = math.sin(roll), math.cos(roll)
            sp, cp = math.sin(pitch), math.cos(pitch)
            sy, cy = math.sin(yaw), math.cos(yaw)
            sp_cr = sp * cr
            vx += h * accel * (cy * sp_cr + sy * sr)
            vy += h * accel * (sy * sp_cr - cy * sr)
            vz += h * (accel * cp * cr - g)
            p, q, r = (p + h * (ax + kx * q * r), q + h * (ay + ky * r * p),
                       r + h * (az + kz * p * q))
            px, py, pz = px + h * vx, py + h * vy, pz + h * vz
            a = sr * q + cr * r
            roll += h * (p + sp / cp * a)
            pitch += h * (cr * q - sr * r)
            yaw += h * a / cp
        return [px, py, pz, roll, pitch, yaw, vx, vy, vz, p, q, r]
