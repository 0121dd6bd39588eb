"""Onboard attitude loop: the action mode in which a policy commands thrust and attitude.

With ``action_mode="attitude"`` the four actions in [-1, 1] are set points for an onboard
controller that runs at the physics rate (240 Hz), like a flight controller's attitude loop
under an offboard attitude set point (PX4's ``SET_ATTITUDE_TARGET``):

    ======  =======================================  ==================================
    action  set point                                scaling
    ======  =======================================  ==================================
    0       collective thrust F                      ``F = (a_0 + 1) / 2 * 4 T_max`` (N)
    1-3     roll, pitch, yaw (ZYX Euler angles)      ``a_i * max_angle`` (rad)
    ======  =======================================  ==================================

At every physics step the loop computes the body torque of a PD law on the Euler-angle error,
damped by the body rates, with gains set from each axis's inertia, a bandwidth and a damping
ratio (so any vehicle gets the same closed-loop response)::

    tau = K_p (a_{1:3} max_angle - eul) - K_d w,   K_p = J omega^2,   K_d = 2 zeta omega J

then solves the rotor allocation ``[F, tau] = W T`` for the four rotor thrusts and clips them to
``[0, T_max]``. Hover is ``a = (a_hover, 0, 0, 0)``. The yaw error is wrapped to [-pi, pi].

The loop lives here once; `quadrotor_gym.dynamics.QuadrotorDynamics` includes it in its model
and Jacobians, and the environment runs it on PyBullet's state at every physics step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quadrotor_gym.params import IRIS, QuadrotorParams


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

    def __post_init__(self) -> None:
        if not 0 < self.max_angle < math.pi / 2:
            raise ValueError(f"max_angle must be in (0, pi/2) rad, got {self.max_angle}")
        if len(self.bandwidth) != 3 or min(self.bandwidth) <= 0 or self.damping <= 0:
            raise ValueError(f"need three bandwidths > 0 and damping > 0, got {self.bandwidth}, "
                             f"{self.damping}")
        inertia = np.asarray(self.params.inertia, dtype=float)
        omega = np.asarray(self.bandwidth, dtype=float)
        allocation = np.vstack([np.ones(4), self.params.mixer])  # [F, tau] = W T
        object.__setattr__(self, "_kp", inertia * omega**2)
        object.__setattr__(self, "_kd", 2.0 * self.damping * omega * inertia)
        object.__setattr__(self, "_allocation_inverse", np.linalg.inv(allocation))

    @property
    def hover_action(self) -> np.ndarray:
        """(4,) action that hovers level at yaw 0."""
        level = 2.0 * self.params.hover_thrust / self.params.max_thrust - 1.0
        return np.array([level, 0.0, 0.0, 0.0])

    def rotor_thrusts(self, euler: np.ndarray, rates: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Rotor thrusts in newtons, (..., 4).

        Args:
            euler: (..., 3) roll, pitch, yaw in rad.
            rates: (..., 3) body rates p, q, r in rad/s.
            u: (..., 4) actions (clipped to [-1, 1]).
        """
        return np.clip(self._raw_thrusts(euler, rates, u), 0.0, self.params.max_thrust)

    def jacobians(self, euler: np.ndarray, rates: np.ndarray,
                  u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Derivatives of `rotor_thrusts`: d/d(euler) (..., 4, 3), d/d(rates) (..., 4, 3) and
        d/du (..., 4, 4). Saturated rotors and clipped actions have zero rows and columns."""
        raw = self._raw_thrusts(euler, rates, u)
        active = ((raw > 0.0) & (raw < self.params.max_thrust))[..., None]
        inv = self._allocation_inverse
        u_active = np.abs(u) < 1.0
        du_scale = np.concatenate([np.full(1, 2.0 * self.params.max_thrust),
                                   self._kp * self.max_angle])
        d_euler = active * (inv[:, 1:] * -self._kp)
        d_rates = active * (inv[:, 1:] * -self._kd)
        d_u = active * (inv * du_scale) * u_active[..., None, :]
        return d_euler, d_rates, d_u

    def rotor_thrusts_single(self, euler: list[float], rates: list[float],
                             u: list[float]) -> list[float]:
        """`rotor_thrusts` for one state on Python floats (the env and the model's fast path run
        it at every physics step)."""
        a = [min(1.0, max(-1.0, v)) for v in u]
        (kx, ky, kz), (dx, dy, dz) = self._kp.tolist(), self._kd.tolist()
        error_yaw = math.remainder(a[3] * self.max_angle - euler[2], 2.0 * math.pi)
        wrench = (
            (a[0] + 1.0) * 2.0 * self.params.max_thrust,
            kx * (a[1] * self.max_angle - euler[0]) - dx * rates[0],
            ky * (a[2] * self.max_angle - euler[1]) - dy * rates[1],
            kz * error_yaw - dz * rates[2],
        )
        top = self.params.max_thrust
        return [min(top, max(0.0, sum(w * f for w, f in zip(row, wrench, strict=True))))
                for row in self._allocation_inverse.tolist()]

    def _raw_thrusts(self, euler: np.ndarray, rates: np.ndarray, u: np.ndarray) -> np.ndarray:
        a = np.clip(u, -1.0, 1.0)
        error = a[..., 1:] * self.max_angle - euler
        error[..., 2] = np.remainder(error[..., 2] + np.pi, 2.0 * np.pi) - np.pi
        torque = self._kp * error - self._kd * rates
        collective = (a[..., :1] + 1.0) * 2.0 * self.params.max_thrust
        batch = np.broadcast_shapes(collective.shape[:-1], torque.shape[:-1])
        wrench = np.concatenate([np.broadcast_to(collective, (*batch, 1)),
                                 np.broadcast_to(torque, (*batch, 3))], axis=-1)
        return wrench @ self._allocation_inverse.T
