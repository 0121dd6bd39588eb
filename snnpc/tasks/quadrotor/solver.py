"""One condition of ``QuadrotorObstacle-v0`` solved by iLQG for passing the cylinder on one side.

For each initial state, iLQG on the analytic model (``env.unwrapped.dynamics``) with the
:class:`~snnpc.tasks.quadrotor.cost.ObstacleAvoidanceCost` (:func:`obstacle_cost`) gives a
time-varying linear-Gaussian controller (:func:`solve_condition`, settings in
:class:`DemoSettings`).

**Both modes.** A local solver finds the optimum of whichever homotopy class its initial guess
lies in, and from straight in front of the cylinder both classes are about equally good. A
solve for one side (:func:`solve_condition`) therefore runs twice. The guided solve, from hover,
has the cylinders replaced by a :class:`~snnpc.tasks.quadrotor.cost.LateralGuidance` waypoint
beside the first one (``y = y_obstacle +/- offset``, weighted in a Gaussian window around the
time the vehicle should pass it): a smooth problem whose solution swerves to the chosen side.
The final solve starts from that solution with the true cost (cylinders, no waypoint); the
cylinder's barrier keeps it in the class the guided solve chose. (Keeping the barrier in the
guided solve does not work: a start aimed at the cylinder is pushed to its nearer side whatever
the waypoint says.)

The sides, `SIDES`, are also the mode names of every dataset of the task (:func:`side_modes`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from gps import Dynamics, ILQGResult, LinearGaussianController, ilqg
from gps.dataset import NO_MODE
from quadrotor_gym import QuadrotorObstacleEnv  # importing it registers QuadrotorObstacle-v0
from snnpc.tasks.quadrotor.cost import LateralGuidance, ObstacleAvoidanceCost, ObstacleCostWeights

SIDES = ("left", "right")  # also the datasets' mode names: mode i passed on side SIDES[i]


@dataclass(frozen=True)
class DemoSettings:
    """How a condition is solved and its controller rolled out (saved in dataset metadata).

    Attributes:
        horizon: ``T``, controller steps (at 30 Hz, 150 steps = 5 s; the goal 7 m ahead is
            reached after about 130).
        cruise_speed: forward speed the cost asks for after the ramp, m/s.
        speed_ramp: the speed reference rises from 0 to ``cruise_speed`` along a smoothstep
            over this many seconds (0: constant), so the vehicle accelerates gently instead
            of kicking at the first step.
        margin: clearance beyond cylinder plus vehicle radius that the cost asks for, m.
        weights: cost term weights.
        temperature: ``Sigma_t = temperature * inv(Quu_t)``: the rollout noise and the
            covariance recorded as supervised target. At 5e-2 the noise standard deviation is
            about 0.18 per rotor action (the action range is [-1, 1], hover is 0.04): visibly
            different rollouts, none near the cylinder. Lower it for sharper supervised
            precisions, raise it for more spread.
        guidance_offset: lateral distance of the guidance waypoint from the first cylinder's
            axis, m; ``None``: the cost's clearance (cylinder + vehicle radius + margin).
        guidance_delay: the waypoint's window is centred this many seconds after the speed
            reference would reach the first cylinder's x (the vehicle lags the reference).
        guidance_width: standard deviation of the waypoint's time window, s.
        guided_tol_fun: ``tol_fun`` of the guided solve (it only has to pick the side).
        max_iter: iteration limit of each solve.
        tol_fun: ``tol_fun`` of the final solve.
        tol_grad: ``tol_grad`` of both solves.
    """

    horizon: int = 150
    cruise_speed: float = 2.0
    speed_ramp: float = 1.5
    margin: float = 0.3
    weights: ObstacleCostWeights = field(default_factory=ObstacleCostWeights)
    temperature: float = 5e-2
    guidance_offset: float | None = None
    guidance_delay: float = 0.35
    guidance_width: float = 0.6
    guided_tol_fun: float = 1e-3
    max_iter: int = 100
    tol_fun: float = 1e-7
    tol_grad: float = 1e-4

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or (
                self.horizon < 1):
            raise ValueError(f"horizon must be a positive integer, got {self.horizon!r}")
        if not isinstance(self.weights, ObstacleCostWeights):
            raise ValueError(f"weights must be ObstacleCostWeights, got {self.weights!r}")
        for name in ("cruise_speed", "temperature", "guidance_width"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a positive finite number, got "
                                 f"{getattr(self, name)!r}")
        if not (np.isfinite(self.speed_ramp) and self.speed_ramp >= 0):
            raise ValueError(f"speed_ramp must be a finite number >= 0, got {self.speed_ramp!r}")
        if self.guidance_offset is not None and not (
                np.isfinite(self.guidance_offset) and self.guidance_offset > 0):
            raise ValueError(f"guidance_offset must be positive or None, got "
                             f"{self.guidance_offset!r}")


@dataclass(frozen=True, eq=False)
class DemoSolution:
    """One condition solved for one side.

    Attributes:
        x0: initial state, shape ``(12,)``.
        side: the side asked for (``"left"``: +y, ``"right"``, or ``None``: unguided).
        nominal_side: the side on which the nominal trajectory passes the first cylinder in
            the model (``None`` if it never reaches it).
        result: the final (unguided) iLQG solve; its controller is the demonstrator.
        guided: the guided first solve, without cylinders (``None`` when ``side`` is ``None``).
        solve_time: seconds for both solves.
    """

    x0: np.ndarray
    side: str | None
    nominal_side: str | None
    result: ILQGResult
    guided: ILQGResult | None
    solve_time: float

    def controller(self) -> LinearGaussianController:
        """The demonstrating linear-Gaussian controller."""
        return self.result.controller()

    def summary(self) -> dict[str, Any]:
        """JSON-friendly figures of the solve (for dataset metadata)."""
        return {"side": self.side, "nominal_side": self.nominal_side,
                "cost": self.result.cost, "converged": self.result.converged,
                "reason": self.result.reason, "iterations": self.result.iterations,
                "guided_iterations": None if self.guided is None else self.guided.iterations,
                "solve_time": self.solve_time,
                "timings": _add_timings(self.result.timings,
                                        None if self.guided is None else self.guided.timings)}


def _add_timings(a: dict[str, float], b: dict[str, float] | None) -> dict[str, float]:
    return dict(a) if b is None else {key: a[key] + b[key] for key in a}


def scene_of(env: gym.Env) -> QuadrotorObstacleEnv:
    """The `QuadrotorObstacleEnv` under ``env``'s wrappers (its scene, vehicle and model)."""
    scene = env.unwrapped
    if not isinstance(scene, QuadrotorObstacleEnv):
        raise ValueError(f"need a QuadrotorObstacleEnv, got {type(scene).__name__}")
    return scene


def speed_reference(settings: DemoSettings, dt: float) -> np.ndarray:
    """Forward-speed reference ``v_t`` for ``t = 0 .. T``, shape ``(T + 1,)``, m/s.

    ``v_t = cruise_speed * smoothstep(t dt / speed_ramp)``.
    """
    if settings.speed_ramp == 0:
        return np.full(settings.horizon + 1, settings.cruise_speed)
    z = np.clip(np.arange(settings.horizon + 1) * dt / settings.speed_ramp, 0.0, 1.0)
    return settings.cruise_speed * z * z * (3.0 - 2.0 * z)


def obstacle_cost(env: gym.Env, settings: DemoSettings | None = None) -> ObstacleAvoidanceCost:
    """The (unguided) demonstration cost for ``env``'s scene, vehicle and cruise altitude.

    It uses the speed reference of :func:`speed_reference`.
    """
    settings = DemoSettings() if settings is None else settings
    scene = scene_of(env)
    return ObstacleAvoidanceCost(
        scene.obstacles, scene.params.collision_radius, scene.dynamics.hover_action,
        cruise_speed=speed_reference(settings, scene.dynamics.dt),
        altitude=scene.cruise_altitude, weights=settings.weights, margin=settings.margin)



def _passing_side(X: np.ndarray, obstacle: tuple[float, float, float]) -> str | None:
    """Side of the first state at or past the cylinder's x, as the env defines it."""
    crossed = np.flatnonzero(X[:, 0] >= obstacle[0])
    if crossed.size == 0:
        return None
    return "left" if X[crossed[0], 1] >= obstacle[1] else "right"


def solve_condition(env: gym.Env, x0: np.ndarray, side: str | None,
                    settings: DemoSettings | None = None, dynamics: Dynamics | None = None
                    ) -> DemoSolution:
    """Run iLQG from ``x0`` for passing the first cylinder on ``side`` (see the module docstring).

    Args:
        env: a ``QuadrotorObstacle-v0`` env (its model, scene and vehicle are used, it is not
            stepped).
        x0: initial state, shape ``(12,)``.
        side: ``"left"`` (+y), ``"right"`` (-y), or ``None`` for one unguided solve from hover
            (the initial guess then picks the side; from a start exactly on the cylinder's
            axis it may not avoid it).
        settings: solver settings.
        dynamics: the model iLQG optimizes with; default ``env.unwrapped.dynamics`` (e.g. a
            :class:`gps.FiniteDifferenceDynamics` around it as a baseline).

    Returns:
        A :class:`DemoSolution`; check ``nominal_side`` against ``side``.
    """
    settings = DemoSettings() if settings is None else settings
    if side not in (*SIDES, None):
        raise ValueError(f"side must be 'left', 'right' or None, got {side!r}")
    scene = scene_of(env)
    if side is not None and not scene.obstacles:
        raise ValueError("a side needs an obstacle to pass: this env has none")
    dynamics = scene.dynamics if dynamics is None else dynamics
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (dynamics.state_dim,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be a finite state of shape ({dynamics.state_dim},), got "
                         f"{x0.shape}")
    cost = obstacle_cost(env, settings)
    start = time.perf_counter()
    U = np.tile(scene.dynamics.hover_action, (settings.horizon, 1))
    guided = None
    if side is not None:
        ox, oy, _ = scene.obstacles[0]
        offset = (float(cost.clearance[0]) if settings.guidance_offset is None
                  else settings.guidance_offset)
        # The cost's speed reference is per step here (from speed_reference).
        travelled = np.concatenate([[0.0],
                                    np.cumsum(np.asarray(cost.cruise_speed)[:-1]) * dynamics.dt])
        arrival = int(min(np.searchsorted(travelled, ox - x0[0]), settings.horizon))
        guidance = LateralGuidance.around(
            y=oy + (offset if side == "left" else -offset), horizon=settings.horizon,
            dt=dynamics.dt, time=arrival * dynamics.dt + settings.guidance_delay,
            width=settings.guidance_width)
        guided = ilqg(dynamics, cost.replace(obstacles=[], guidance=guidance), x0, U,
                      max_iter=settings.max_iter, tol_fun=settings.guided_tol_fun,
                      tol_grad=settings.tol_grad, temperature=settings.temperature)
        U = guided.U
    result = ilqg(dynamics, cost, x0, U, max_iter=settings.max_iter, tol_fun=settings.tol_fun,
                  tol_grad=settings.tol_grad, temperature=settings.temperature)
    nominal = _passing_side(result.X, scene.obstacles[0]) if scene.obstacles else None
    return DemoSolution(x0=x0, side=side, nominal_side=nominal, result=result, guided=guided,
                        solve_time=time.perf_counter() - start)


def side_modes(sides: Sequence[str | None]) -> list[int]:
    """The dataset modes of the sides passed, of the mode names `SIDES`.

    Args:
        sides: ``"left"``, ``"right"`` or ``None`` (passed on neither) per trajectory, ``(N,)``.

    Returns:
        ``(N,)`` modes: ``SIDES.index(side)``, or -1 (`gps.dataset.NO_MODE`) for ``None``.
    """
    return [NO_MODE if side is None else SIDES.index(side) for side in sides]
