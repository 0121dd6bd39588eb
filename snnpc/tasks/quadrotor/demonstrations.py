"""iLQG demonstrations on ``QuadrotorObstacle-v0``.

Initial conditions, two-mode solves and rollouts in PyBullet: the trajectory-optimization phase
of guided policy search.

For each initial state, iLQG on the analytic model (``env.unwrapped.dynamics``) with the
:class:`~snnpc.tasks.quadrotor.cost.ObstacleAvoidanceCost` gives a time-varying
linear-Gaussian controller; each controller is then rolled out in the PyBullet env itself,
never in the model.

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
By default every condition is solved on both sides and its rollouts alternate between them, so
the demonstrations contain opposite actions from the same initial state: the data is
one-to-many (the paper's Figure 4) and balanced.

**Rollouts.** Rollout noise is the controller's own: ``u_t = K_t x_t + k_t + e_t``, ``e_t ~
N(0, Sigma_t)``, ``Sigma_t = temperature * inv(Quu_t)`` (:class:`DemoSettings`), clipped to the
action space ``[-1, 1]``; ``x_t`` is the simulator's state. The controller covers ``horizon``
steps, chosen so that the goal line is crossed well before (about 130 of 150 steps at the default
cruise speed); an episode that outlives it keeps the last step's gains, offsets and covariance.
Episodes end as the env ends them (goal, crash, or the registered time limit). Each rollout
keeps the env's rewards, its last ``terminated`` / ``truncated`` and the final observation.

**Where they fly.** `collect_demonstrations` solves each condition as a task of its own, then
flies the rollouts of up to `FLIGHT_GROUP` conditions in one PyBullet vector env
(`rollout_controllers`): each vehicle flies its condition's rollouts one after the other, with
the condition's own noise generator, so each rollout is the one `rollout_controller` gives in a
single env, bit for bit.
"""

from __future__ import annotations

import contextlib
import itertools
import time
from collections.abc import Sequence
from concurrent.futures import Executor, Future, as_completed
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from tqdm.auto import tqdm

from gps import DemoDataset, Dynamics, ILQGResult, LinearGaussianController, ilqg
from gps.dataset import NO_MODE
from quadrotor_gym import QuadrotorObstacleEnv  # importing it registers QuadrotorObstacle-v0
from quadrotor_gym.dynamics import STATE_DIM
from quadrotor_gym.vector_env import QuadrotorVectorEnvBase
from snnpc.tasks.quadrotor.cost import LateralGuidance, ObstacleAvoidanceCost, ObstacleCostWeights
from snnpc.workers import process_pool

SIDES = ("left", "right")  # also the datasets' mode names: mode i passed on side SIDES[i]
# At most this many conditions' rollouts fly in one vector env, as many as the evaluation's
# lockstep groups hold (`snnpc.stages.evaluation.EVALUATION_BATCH`). Per vehicle, worlds of 4
# to 64 vehicles stepped about equally fast (rotor and velocity modes), 128 about 15% slower.
FLIGHT_GROUP = 32
PLANS = ("left", "right", "both", "natural")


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


def _scene(env: gym.Env) -> QuadrotorObstacleEnv:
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
    scene = _scene(env)
    return ObstacleAvoidanceCost(
        scene.obstacles, scene.params.collision_radius, scene.dynamics.hover_action,
        cruise_speed=speed_reference(settings, scene.dynamics.dt),
        altitude=scene.cruise_altitude, weights=settings.weights, margin=settings.margin)


def sample_conditions(env: gym.Env, n: int, seed: int | None) -> np.ndarray:
    """``n`` initial states from ``env``'s own reset distribution, shape ``(n, 12)``.

    For ``QuadrotorObstacle-v0`` that is ``x = 0``, ``|y| <= start_offset`` (0.3 m), cruise
    altitude, level, small random velocity: roughly in front of the cylinder, as in the paper.
    The env is reset ``n`` times (the first time with ``seed``), so its episode state is lost.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    states = []
    for i in range(int(n)):
        _, info = env.reset(seed=seed if i == 0 else None)
        states.append(np.asarray(info["state"], dtype=float))
    return np.stack(states)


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
    scene = _scene(env)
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


@dataclass(frozen=True, eq=False)
class DemoRollout:
    """One episode of a controller in the env; ``T_i`` steps.

    Attributes:
        observations: ``(T_i, obs_dim)`` the env's observation at each step.
        actions: ``(T_i, 4)`` executed (noisy, clipped) actions.
        action_means: ``(T_i, 4)`` the controller's mean ``K_t x_t + k_t`` (not clipped).
        action_covariances: ``(T_i, 4, 4)`` the controller's ``Sigma_t``.
        states: ``(T_i + 1, 12)`` simulator states, including the one after the last step.
        rewards: ``(T_i,)`` the env's reward of each step.
        final_observation: ``(obs_dim,)`` the env's observation after the last step.
        terminated: the env's ``terminated`` of the last step (goal or crash).
        truncated: the env's ``truncated`` of the last step (its time limit).
        success: whether the goal line was crossed.
        side: the env's ``info["side"]`` at the end.
        crash_reason: the env's ``info["crash_reason"]`` (``None``: no crash).
    """

    observations: np.ndarray
    actions: np.ndarray
    action_means: np.ndarray
    action_covariances: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    final_observation: np.ndarray
    terminated: bool
    truncated: bool
    success: bool
    side: str | None
    crash_reason: str | None


class _Episode:
    """A controller's episode as it is flown: each action drawn, each step recorded."""

    def __init__(self, controller: LinearGaussianController, observation: np.ndarray,
                 state: np.ndarray) -> None:
        self.controller = controller
        self.observation = np.asarray(observation, dtype=float)  # the one to act on
        self.observations: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.means: list[np.ndarray] = []
        self.covariances: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.states = [state]

    def act(self, rng: np.random.Generator, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """The next action, ``clip(K_s x_t + k_s + e_t, low, high)``, ``e_t`` from ``rng``."""
        controller = self.controller
        step = min(len(self.actions), controller.horizon - 1)
        mean = controller.mean(step, self.states[-1])
        action = np.clip(mean + controller.chol[step] @ rng.standard_normal(mean.shape[0]),
                         low, high)
        self.observations.append(self.observation)
        self.actions.append(action)
        self.means.append(mean)
        self.covariances.append(controller.covariance[step])
        return action

    def record(self, observation: np.ndarray, reward: float, state: np.ndarray) -> None:
        """What the env returned for the last action."""
        self.observation = np.asarray(observation, dtype=float)
        self.rewards.append(float(reward))
        self.states.append(state)

    def finish(self, terminated: bool, truncated: bool, success: bool, side: str | None,
               crash_reason: str | None) -> DemoRollout:
        """The episode, ended with the env's last ``terminated`` / ``truncated`` and outcome."""
        return DemoRollout(observations=np.array(self.observations),
                           actions=np.array(self.actions), action_means=np.array(self.means),
                           action_covariances=np.array(self.covariances),
                           states=np.array(self.states), rewards=np.array(self.rewards),
                           final_observation=self.observation, terminated=bool(terminated),
                           truncated=bool(truncated), success=bool(success), side=side,
                           crash_reason=crash_reason)


def _action_bounds(action_space: spaces.Space) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"need a Box action space, got {action_space}")
    return action_space.low.astype(float), action_space.high.astype(float)


def rollout_controller(env: gym.Env, controller: LinearGaussianController, x0: np.ndarray,
                       rng: np.random.Generator) -> DemoRollout:
    """Run ``controller`` in ``env`` from state ``x0`` until the episode ends.

    The action at step ``t`` is ``clip(K_s x_t + k_s + e_t, -1, 1)`` with ``s = min(t, T - 1)``
    and ``e_t ~ N(0, Sigma_s)`` drawn from ``rng``; ``x_t`` is ``info["state"]``. The env's
    rewards, its last ``terminated`` / ``truncated`` and the final observation are recorded
    too, so the episode is complete without a replay. `rollout_controllers` flies many in
    lockstep, with the same results.
    """
    low, high = _action_bounds(env.action_space)
    observation, info = env.reset(options={"initial_state": np.asarray(x0, dtype=float)})
    episode = _Episode(controller, observation, info["state"])
    while True:
        observation, reward, terminated, truncated, info = env.step(episode.act(rng, low, high))
        episode.record(observation, float(reward), info["state"])
        if terminated or truncated:
            return episode.finish(terminated, truncated, info["success"], info["side"],
                                  info["crash_reason"])


def rollout_controllers(env: QuadrotorVectorEnvBase, initial_states: np.ndarray,
                        controllers: Sequence[Sequence[LinearGaussianController]],
                        rngs: Sequence[np.random.Generator]) -> list[list[DemoRollout]]:
    """Fly the controllers of N vehicles in lockstep, in one vector env.

    Vehicle ``i`` flies ``controllers[i]`` one after the other, each from
    ``initial_states[i]``, with noise drawn from ``rngs[i]``. In `PyBulletVectorEnv`, which
    flies each vehicle as the single env does, its rollouts are those that `rollout_controller`
    gives for the same controllers, start and generator in the single env, one after the other,
    bit for bit. A vehicle whose rollouts are done waits for the others.

    Args:
        env: a vector env of ``QuadrotorObstacle-v0`` (`quadrotor_gym.vector_env`) with N
            vehicles and ``autoreset_mode="Disabled"``.
        initial_states: ``(N, 12)`` each vehicle's start.
        controllers: N sequences of controllers (a sequence may be empty).
        rngs: N generators, vehicle ``i``'s noise.

    Returns:
        N lists: vehicle ``i``'s rollouts, in the order of ``controllers[i]``.

    Raises:
        ValueError: if ``env`` does not have N vehicles or does not leave finished vehicles
            waiting, or the lengths disagree.
    """
    n = env.num_envs
    initial_states = np.asarray(initial_states, dtype=float)
    if initial_states.shape != (n, STATE_DIM) or len(controllers) != n or len(rngs) != n:
        raise ValueError(f"need ({n}, {STATE_DIM}) initial states and {n} controller sequences "
                         f"and generators for {n} vehicles, got {initial_states.shape}, "
                         f"{len(controllers)} and {len(rngs)}")
    if env.autoreset_mode != AutoresetMode.DISABLED:
        raise ValueError(f"need a vector env with autoreset_mode='Disabled', got "
                         f"{env.autoreset_mode}")
    low, high = _action_bounds(env.single_action_space)
    queues = [list(sequence) for sequence in controllers]
    rollouts: list[list[DemoRollout]] = [[] for _ in range(n)]
    episodes: list[_Episode | None] = [None] * n
    actions = np.zeros((n, low.shape[0]))
    observations, info = env.reset(options={"initial_state": initial_states})  # all of them
    starting = [i for i in range(n) if queues[i]]
    while starting or any(episode is not None for episode in episodes):
        for i in starting:
            episodes[i] = _Episode(queues[i].pop(0), observations[i], info["state"][i])
        flying = [i for i in range(n) if episodes[i] is not None]
        for i in flying:
            actions[i] = cast(_Episode, episodes[i]).act(rngs[i], low, high)
        observations, rewards, terminated, truncated, info = env.step(actions)
        for i in flying:
            episode = cast(_Episode, episodes[i])
            episode.record(observations[i], rewards[i], info["state"][i])
            if terminated[i] or truncated[i]:
                rollouts[i].append(episode.finish(terminated[i], truncated[i], info["success"][i],
                                                  info["side"][i], info["crash_reason"][i]))
                episodes[i] = None
        starting = [i for i in flying if episodes[i] is None and queues[i]]
        if starting:  # their next rollouts start where their first did
            mask = np.zeros(n, dtype=bool)
            mask[starting] = True
            observations, info = env.reset(options={"initial_state": initial_states,
                                                    "reset_mask": mask})
    return rollouts


@dataclass(frozen=True, eq=False)
class _ConditionTask:
    """Everything a worker process needs for one condition (picklable)."""

    condition_id: int
    x0: np.ndarray
    plan: str
    first_side: str
    n_rollouts: int
    seed: np.random.SeedSequence
    env_id: str
    env_kwargs: dict[str, Any]
    settings: DemoSettings


@dataclass(frozen=True, eq=False)
class _SolvedCondition:
    condition_id: int
    solutions: dict[str, dict[str, Any]]
    controllers: list[LinearGaussianController]  # one per rollout, in order
    planned_sides: list[str]
    solve_time: float


def _rollout_sides(task: _ConditionTask, solutions: dict[str, DemoSolution]) -> list[str]:
    """The planned side of each rollout of a condition."""
    if task.plan in SIDES:
        return [task.plan] * task.n_rollouts
    if task.plan == "natural":
        best = min(solutions, key=lambda side: solutions[side].result.cost)
        return [best] * task.n_rollouts
    other = SIDES[1 - SIDES.index(task.first_side)]
    return [task.first_side if j % 2 == 0 else other for j in range(task.n_rollouts)]


def _solve_condition(task: _ConditionTask) -> _SolvedCondition:
    """Solve one condition (one or both sides): its rollouts' controllers."""
    env = gym.make(task.env_id, **task.env_kwargs)
    try:
        start = time.perf_counter()
        sides = [task.plan] if task.plan in SIDES else list(SIDES)
        solutions = {side: solve_condition(env, task.x0, side, task.settings) for side in sides}
        planned = _rollout_sides(task, solutions)
        controllers = {side: solution.controller() for side, solution in solutions.items()}
        return _SolvedCondition(
            condition_id=task.condition_id,
            solutions={side: solution.summary() for side, solution in solutions.items()},
            controllers=[controllers[side] for side in planned], planned_sides=planned,
            solve_time=time.perf_counter() - start)
    finally:
        env.close()


@dataclass(frozen=True, eq=False)
class _FlightTask:
    """Conditions whose rollouts fly in lockstep in one vector env (picklable)."""

    env_id: str
    env_kwargs: dict[str, Any]
    initial_states: np.ndarray  # (k, 12)
    controllers: list[list[LinearGaussianController]]
    seeds: list[np.random.SeedSequence]


def _flight_env(env_id: str, num_envs: int, env_kwargs: dict[str, Any]
                ) -> QuadrotorVectorEnvBase:
    """``env_id``'s vector env of ``num_envs`` vehicles, finished vehicles waiting.

    Raises:
        ValueError: if ``env_id`` has no vector env of ``quadrotor_gym`` or ``env_kwargs``
            does not suit it (e.g. a ``render_mode``).
    """
    if gym.spec(env_id).vector_entry_point is None:
        raise ValueError(f"{env_id} has no vector_entry_point: the demonstrations' rollouts fly "
                         f"in its vector env")
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                       autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
    if not isinstance(env, QuadrotorVectorEnvBase):
        env.close()
        raise ValueError(f"{env_id}'s vector env is a {type(env).__name__}, not one of "
                         f"quadrotor_gym.vector_env")
    return env


def _fly(task: _FlightTask) -> tuple[list[list[DemoRollout]], float]:
    """The rollouts of each condition of ``task`` (`rollout_controllers`), and the seconds."""
    start = time.perf_counter()
    env = _flight_env(task.env_id, len(task.seeds), task.env_kwargs)
    try:
        rollouts = rollout_controllers(env, task.initial_states, task.controllers,
                                       [np.random.default_rng(seed) for seed in task.seeds])
    finally:
        env.close()
    return rollouts, time.perf_counter() - start


def _flight_groups(n_conditions: int, parallel: int) -> list[range]:
    """Consecutive conditions in groups of at most `FLIGHT_GROUP`.

    At least ``parallel`` groups (one per condition if there are fewer conditions).
    """
    count = min(n_conditions, max(parallel, -(-n_conditions // FLIGHT_GROUP)))
    bounds = np.linspace(0, n_conditions, count + 1).round().astype(int).tolist()
    return [range(a, b) for a, b in itertools.pairwise(bounds)]


def _condition_plans(sides: str | Sequence[str], n_conditions: int) -> list[str]:
    if isinstance(sides, str):
        if sides not in ("both", "natural"):
            raise ValueError(f"sides must be 'both', 'natural' or a sequence of per-condition "
                             f"{PLANS}, got {sides!r}")
        return [sides] * n_conditions
    plans = list(sides)
    if len(plans) != n_conditions or any(plan not in PLANS for plan in plans):
        raise ValueError(f"a sides sequence needs one of {PLANS} per condition "
                         f"({n_conditions}), got {plans!r}")
    return plans


def _jsonable(value: Any) -> Any:
    """``value`` if JSON can hold it, else its ``repr`` (e.g. a QuadrotorParams)."""
    if isinstance(value, dict):
        return {str(key): _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    return repr(value)


def side_modes(sides: Sequence[str | None]) -> list[int]:
    """The dataset modes of the sides passed, of the mode names `SIDES`.

    Args:
        sides: ``"left"``, ``"right"`` or ``None`` (passed on neither) per trajectory, ``(N,)``.

    Returns:
        ``(N,)`` modes: ``SIDES.index(side)``, or -1 (`gps.dataset.NO_MODE`) for ``None``.
    """
    return [NO_MODE if side is None else SIDES.index(side) for side in sides]


def collect_demonstrations(env_id: str = "QuadrotorObstacle-v0", n_conditions: int = 15,
                           n_rollouts: int = 5, seed: int = 0, n_workers: int = 1,
                           executor: Executor | None = None, progress: bool = True,
                           settings: DemoSettings | None = None,
                           sides: str | Sequence[str] = "both", **env_kwargs: Any
                           ) -> DemoDataset:
    """Collect iLQG demonstrations rolled out in the PyBullet env.

    Args:
        env_id: a registered id of ``QuadrotorObstacleEnv``.
        n_conditions: number of initial states, drawn by :func:`sample_conditions`.
        n_rollouts: rollouts per condition.
        seed: base seed. ``np.random.SeedSequence(seed).spawn(n_conditions + 1)`` gives the
            conditions' seed (child 0) and each condition's rollout-noise seed, so the dataset
            is identical for any worker count or executor.
        n_workers: worker processes (a ``ProcessPoolExecutor`` whose workers exit when this
            process dies, `snnpc.workers.process_pool`); 1 runs in this process.
        executor: any ``concurrent.futures.Executor`` (a Dask or Ray pool, ...) to run the
            conditions on instead; then ``n_workers`` must stay 1.
        progress: show a tqdm progress bar over the tasks (solves and flights).
        settings: solver and rollout settings.
        sides: ``"both"`` (default): every condition is solved on both sides and its rollouts
            alternate left/right, starting left on even and right on odd conditions (balanced
            to within one trajectory per condition, one-to-many from every initial state);
            ``"natural"``: one side per condition, the one of lower cost (as iLQG alone would
            choose, like the paper; balance not guaranteed); or a sequence with one of
            ``"left"``, ``"right"``, ``"both"``, ``"natural"`` per condition.
        **env_kwargs: passed to ``gym.make`` (e.g. ``obs_mode="laser"``); the observations
            recorded are the env's for these kwargs.

    Returns:
        A :class:`gps.DemoDataset`, trajectories ordered by condition, then rollout, with the
        env's outcomes (rewards, ``terminated`` / ``truncated``, final observations). Per
        trajectory: ``condition_ids``, ``modes`` (the side where it actually passed, from the
        env, with ``mode_names`` `SIDES`: 0 left, 1 right, -1 neither; ``mode_labels`` gives
        the sides), ``success`` and crash reason. ``metadata`` holds the env id and kwargs, the
        scene, seeds, initial states, settings and cost, per-condition solve results (cost,
        iterations, convergence, nominal side, timings), the planned side of each trajectory
        and wall-clock timings (the only entries that differ between runs).
    """
    for name, value in (("n_conditions", n_conditions), ("n_rollouts", n_rollouts),
                        ("n_workers", n_workers)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if executor is not None and n_workers != 1:
        raise ValueError("pass either n_workers > 1 or an executor, not both")
    if executor is not None and not isinstance(executor, Executor):
        raise ValueError(f"executor must be a concurrent.futures.Executor, got {executor!r}")
    settings = DemoSettings() if settings is None else settings
    plans = _condition_plans(sides, n_conditions)
    start = time.perf_counter()
    condition_seed, *rollout_seeds = np.random.SeedSequence(seed).spawn(n_conditions + 1)
    env = gym.make(env_id, **env_kwargs)
    try:
        quadrotor = _scene(env)
        _flight_env(env_id, 1, env_kwargs).close()  # its errors before any solve
        if not quadrotor.obstacles and any(plan != "natural" for plan in plans):
            raise ValueError(f"{env_id} with {env_kwargs} has no obstacle to pass on a side")
        conditions = sample_conditions(env, n_conditions, int(condition_seed.generate_state(1)[0]))
        cost = obstacle_cost(env, settings)
        scene = {"obstacles": [list(o) for o in quadrotor.obstacles],
                 "goal_x": quadrotor.goal_x,
                 "vehicle_radius": quadrotor.params.collision_radius}
    finally:
        env.close()
    tasks = [_ConditionTask(condition_id=i, x0=conditions[i], plan=plans[i],
                            first_side=SIDES[i % 2], n_rollouts=n_rollouts,
                            seed=rollout_seeds[i], env_id=env_id, env_kwargs=dict(env_kwargs),
                            settings=settings) for i in range(n_conditions)]
    groups = _flight_groups(n_conditions, n_workers if executor is None else 1)
    solved, flights = _run_tasks(tasks, groups, n_workers, executor, progress)

    trajectories: dict[str, list[Any]] = {key: [] for key in (
        "observations", "actions", "action_means", "action_covariances", "states", "rewards")}
    condition_ids, success, passed, crashes, planned = [], [], [], [], []
    finals, terminated, truncated = [], [], []
    rollouts_of = [rollouts for flown, _ in flights for rollouts in flown]
    for outcome, rollouts in zip(solved, rollouts_of, strict=True):
        for side, rollout in zip(outcome.planned_sides, rollouts, strict=True):
            for key, values in trajectories.items():
                values.append(getattr(rollout, key))
            finals.append(rollout.final_observation)
            terminated.append(rollout.terminated)
            truncated.append(rollout.truncated)
            condition_ids.append(outcome.condition_id)
            success.append(rollout.success)
            passed.append(rollout.side)
            crashes.append(rollout.crash_reason)
            planned.append(side)
    metadata = {
        "generator": "snnpc.tasks.quadrotor.collect_demonstrations",
        "env_id": env_id, "env_kwargs": _jsonable(env_kwargs), "scene": scene,
        "seed": int(seed), "n_conditions": n_conditions, "n_rollouts": n_rollouts,
        "sides": plans, "planned_sides": planned, "initial_states": conditions,
        "seeding": "np.random.SeedSequence(seed).spawn(n_conditions + 1): child 0 draws the "
                   "conditions, child 1 + i the rollout noise of condition i",
        "settings": _jsonable(asdict(settings)), "cost": cost.config(),
        "solutions": [outcome.solutions for outcome in solved],
        "timings": {"total": time.perf_counter() - start,
                    "solve": [outcome.solve_time for outcome in solved],
                    "rollout": [seconds for _, seconds in flights],
                    "rollout_groups": [[group.start, group.stop] for group in groups],
                    "n_workers": n_workers if executor is None else type(executor).__name__},
    }
    return DemoDataset(**trajectories, condition_ids=condition_ids, success=success,
                       modes=side_modes(passed), mode_names=SIDES, crash_reasons=crashes,
                       metadata=metadata, final_observations=finals, terminated=terminated,
                       truncated=truncated)


def _run_tasks(tasks: list[_ConditionTask], groups: list[range], n_workers: int,
               executor: Executor | None, progress: bool
               ) -> tuple[list[_SolvedCondition], list[tuple[list[list[DemoRollout]], float]]]:
    """The solved conditions, in order, and each group's flight, in order.

    Run here, on ``executor`` or on a process pool; there a group's flight is submitted as
    soon as its conditions are solved (it then waits behind the solves submitted before it),
    and the results are put in order as they come.
    """
    # Tasks: a solve per condition, then a flight per group.
    bar = tqdm(total=len(tasks) + len(groups), desc="demonstrations", unit="task",
               disable=not progress)

    def flight(group: range, solved: dict[int, _SolvedCondition]) -> _FlightTask:
        return _FlightTask(env_id=tasks[0].env_id, env_kwargs=tasks[0].env_kwargs,
                           initial_states=np.array([tasks[i].x0 for i in group]),
                           controllers=[solved[i].controllers for i in group],
                           seeds=[tasks[i].seed for i in group])

    try:
        done: dict[int, _SolvedCondition] = {}
        if executor is None and n_workers == 1:
            for task in tasks:
                done[task.condition_id] = _solve_condition(task)
                bar.update()
            flights = []
            for group in groups:
                flights.append(_fly(flight(group, done)))
                bar.update()
            return [done[i] for i in range(len(tasks))], flights
        solving: dict[Future[Any], int] = {}
        flying: dict[Future[Any], int] = {}
        with contextlib.ExitStack() as stack:
            # Our own pool ends its workers at once on an error or Ctrl-C (WorkerPool).
            pool = (executor if executor is not None
                    else stack.enter_context(process_pool(min(n_workers, len(tasks)))))
            try:
                solving.update({pool.submit(_solve_condition, task): task.condition_id
                                for task in tasks})
                unsolved = [set(group) for group in groups]
                for solve in as_completed(solving):
                    done[solving[solve]] = solve.result()
                    bar.update()
                    for g, group in enumerate(groups):
                        unsolved[g].discard(solving[solve])
                        if not unsolved[g] and g not in flying.values():
                            flying[pool.submit(_fly, flight(group, done))] = g
                flown: dict[int, tuple[list[list[DemoRollout]], float]] = {}
                for fly in as_completed(flying):
                    flown[flying[fly]] = fly.result()
                    bar.update()
                return ([done[i] for i in range(len(tasks))],
                        [flown[g] for g in range(len(groups))])
            finally:
                if executor is not None:  # after a failure, nothing stays queued on it
                    for future in (*solving, *flying):
                        future.cancel()
    finally:
        bar.close()


class DemonstrationPhase:
    """The one-iteration trajectory phase of :class:`gps.GuidedPolicySearch`.

    It is :func:`collect_demonstrations` with fixed arguments (the policy is not used).

    Args:
        **collect_kwargs: arguments of :func:`collect_demonstrations` (env id, number of
            conditions and rollouts, seed, workers, settings, env kwargs, ...).
    """

    policy_aware = False

    def __init__(self, **collect_kwargs: Any) -> None:
        self.collect_kwargs = collect_kwargs

    def __call__(self, iteration: int, policy: Any) -> DemoDataset:
        """Collect the demonstrations with the fixed arguments; ``iteration``, ``policy`` unused."""
        return collect_demonstrations(**self.collect_kwargs)

    def __repr__(self) -> str:
        return f"DemonstrationPhase({self.collect_kwargs!r})"


def demonstration_summary(dataset: DemoDataset) -> dict[str, Any]:
    """Headline figures of a dataset from :func:`collect_demonstrations`.

    Returns:
        ``n_trajectories``, ``n_conditions``, ``n_steps``; ``success_rate`` and
        ``crash_rate`` (fractions of trajectories) and ``crash_reasons`` (counts);
        ``left``, ``right``, ``no_side`` (counts) and ``left_fraction``, ``right_fraction``;
        ``two_sided_conditions`` (conditions with successful trajectories on both sides);
        ``side_mismatches`` (trajectories that passed on another side than planned); and when
        the metadata has them, ``solve_time_mean`` / ``solve_time_max`` (s per condition, all
        its sides), ``side_solve_time_mean`` / ``side_solve_time_max`` (s per condition and
        side) and ``total_time`` (s).
    """
    count = len(dataset)
    sides = list(dataset.mode_labels)
    crashes = [reason for reason in dataset.crash_reasons if reason is not None]
    successful: dict[int, set[str]] = {}
    for condition, side, ok in zip(dataset.condition_ids.tolist(), sides, dataset.success,
                                   strict=True):
        if ok and side is not None:
            successful.setdefault(condition, set()).add(side)
    summary: dict[str, Any] = {
        "n_trajectories": count,
        "n_conditions": len(set(dataset.condition_ids.tolist())),
        "n_steps": dataset.num_transitions,
        "success_rate": float(np.mean(dataset.success)),
        "crash_rate": len(crashes) / count,
        "crash_reasons": {reason: crashes.count(reason) for reason in sorted(set(crashes))},
        "left": sides.count("left"), "right": sides.count("right"),
        "no_side": sides.count(None),
        "left_fraction": sides.count("left") / count,
        "right_fraction": sides.count("right") / count,
        "two_sided_conditions": sum(len(s) == 2 for s in successful.values()),
    }
    metadata = dataset.metadata
    planned = metadata.get("planned_sides")
    if isinstance(planned, list) and len(planned) == count:
        summary["side_mismatches"] = sum(p != s for p, s in zip(planned, sides, strict=True))
    timings = metadata.get("timings", {})
    if timings.get("solve"):
        summary["solve_time_mean"] = float(np.mean(timings["solve"]))
        summary["solve_time_max"] = float(np.max(timings["solve"]))
    side_times = [solution["solve_time"] for condition in metadata.get("solutions", [])
                  for solution in condition.values()]
    if side_times:
        summary["side_solve_time_mean"] = float(np.mean(side_times))
        summary["side_solve_time_max"] = float(np.max(side_times))
    if "total" in timings:
        summary["total_time"] = float(timings["total"])
    return summary
