"""iLQG demonstrations on ``QuadrotorObstacle-v0``.

The trajectory-optimization phase of guided policy search: initial conditions from the env's
own reset distribution (:func:`sample_conditions`), each solved on one or both sides of the
cylinder (`snnpc.tasks.quadrotor.solver`: :func:`~snnpc.tasks.quadrotor.solve_condition` runs
iLQG on the analytic model), and each solution's controller rolled out in the PyBullet env
itself, never in the model (`snnpc.tasks.quadrotor.rollouts`, whose docstring says how the
rollouts are drawn). By default every condition is solved on both sides and its rollouts
alternate between them, so the demonstrations contain opposite actions from the same initial
state: the data is one-to-many (the paper's Figure 4) and balanced.

**Where they fly.** `collect_demonstrations` solves each condition as a task of its own, then
flies the rollouts of up to `FLIGHT_GROUP` conditions in one PyBullet vector env
(`~snnpc.tasks.quadrotor.rollout_controllers`): each vehicle flies its condition's rollouts one
after the other, with the condition's own noise generator, so each rollout is the one
`~snnpc.tasks.quadrotor.rollout_controller` gives in a single env, bit for bit.
"""

from __future__ import annotations

import contextlib
import itertools
import time
from collections.abc import Sequence
from concurrent.futures import Executor, Future, as_completed
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from tqdm.auto import tqdm

from gps import DemoDataset, LinearGaussianController
from quadrotor_gym.vector_env import QuadrotorVectorEnvBase
from snnpc.tasks.quadrotor.cost import ObstacleAvoidanceCost
from snnpc.tasks.quadrotor.mdgps_controllers import LocalControllers
from snnpc.tasks.quadrotor.rollouts import DemoRollout, rollout_controllers
from snnpc.tasks.quadrotor.solver import (
    SIDES,
    DemoSettings,
    DemoSolution,
    obstacle_cost,
    scene_of,
    side_modes,
    solve_condition,
)
from snnpc.workers import process_pool

# At most this many conditions' rollouts fly in one vector env, as many as the evaluation's
# lockstep groups hold (`snnpc.stages.evaluation.EVALUATION_BATCH`). Per vehicle, worlds of 4
# to 64 vehicles stepped about equally fast (rotor and velocity modes), 128 about 15% slower.
FLIGHT_GROUP = 32
PLANS = ("left", "right", "both", "natural")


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
    # MDGPS's local controllers: every side of a condition planned "both", else the planned one
    local_controllers: dict[str, LinearGaussianController]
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
            local_controllers={side: controllers[side] for side in SIDES
                               if task.plan == "both" or side in planned},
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
    return collect_demonstrations_and_controllers(
        env_id, n_conditions, n_rollouts, seed, n_workers, executor, progress, settings, sides,
        **env_kwargs)[0]


def collect_demonstrations_and_controllers(
        env_id: str = "QuadrotorObstacle-v0", n_conditions: int = 15, n_rollouts: int = 5,
        seed: int = 0, n_workers: int = 1, executor: Executor | None = None,
        progress: bool = True, settings: DemoSettings | None = None,
        sides: str | Sequence[str] = "both", **env_kwargs: Any
) -> tuple[DemoDataset, LocalControllers]:
    """:func:`collect_demonstrations` (the same arguments), and the controllers that flew it.

    The iLQG controllers of every condition and planned side, in the order of
    :class:`~snnpc.tasks.quadrotor.LocalControllers` (by condition; left, then right), kept
    from the solves: what ``LocalControllers.solve(dataset)`` would solve again, for
    mirror-descent GPS to start from.
    """
    _check_collection(n_conditions, n_rollouts, seed, n_workers, executor)
    settings = DemoSettings() if settings is None else settings
    plans = _condition_plans(sides, n_conditions)
    start = time.perf_counter()
    condition_seed, *rollout_seeds = np.random.SeedSequence(seed).spawn(n_conditions + 1)
    conditions, scene, cost = _draw_conditions(env_id, env_kwargs, plans, condition_seed,
                                               settings)
    tasks = [_ConditionTask(condition_id=i, x0=conditions[i], plan=plans[i],
                            first_side=SIDES[i % 2], n_rollouts=n_rollouts,
                            seed=rollout_seeds[i], env_id=env_id, env_kwargs=dict(env_kwargs),
                            settings=settings) for i in range(n_conditions)]
    groups = _flight_groups(n_conditions, n_workers if executor is None else 1)
    solved, flights = _run_tasks(tasks, groups, n_workers, executor, progress)
    columns, planned = _trajectory_columns(solved, flights)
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
    dataset = DemoDataset(**columns, mode_names=SIDES, metadata=metadata)
    return dataset, _local_controllers(solved, conditions)


def _local_controllers(solved: list[_SolvedCondition], initial_states: np.ndarray
                       ) -> LocalControllers:
    """The solves' local controllers, by condition, then side (``SIDES`` order)."""
    kept = [(outcome.condition_id, side, controller) for outcome in solved
            for side, controller in outcome.local_controllers.items()]
    return LocalControllers(controllers=tuple(controller for _, _, controller in kept),
                            condition_ids=np.array([condition for condition, _, _ in kept]),
                            sides=tuple(side for _, side, _ in kept),
                            initial_states=np.array([initial_states[c] for c, _, _ in kept]))


def _check_collection(n_conditions: int, n_rollouts: int, seed: int, n_workers: int,
                      executor: Executor | None) -> None:
    """Refuse the arguments of `collect_demonstrations` that it cannot run with.

    Raises:
        ValueError: a count is not a positive integer, the seed a non-negative one, or both a
            pool of workers and an executor (or an executor that is none) are asked for.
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


def _draw_conditions(env_id: str, env_kwargs: dict[str, Any], plans: list[str],
                     condition_seed: np.random.SeedSequence, settings: DemoSettings
                     ) -> tuple[np.ndarray, dict[str, Any], ObstacleAvoidanceCost]:
    """The initial states of the conditions, the scene they fly in and its cost.

    The env and its vector env are made first, so that their errors come before any solve.

    Args:
        env_id: the env's registered id.
        env_kwargs: its keyword arguments.
        plans: each condition's plan (`PLANS`).
        condition_seed: the seed of the initial states (its first generated word).
        settings: the solver's settings (the cost's).

    Returns:
        The initial states ``(len(plans), 12)`` (:func:`sample_conditions`), the scene
        (``obstacles``, ``goal_x``, ``vehicle_radius``, m) and the unguided cost.

    Raises:
        ValueError: a condition planned for a side in an env without an obstacle.
    """
    env = gym.make(env_id, **env_kwargs)
    try:
        quadrotor = scene_of(env)
        _flight_env(env_id, 1, env_kwargs).close()  # its errors before any solve
        if not quadrotor.obstacles and any(plan != "natural" for plan in plans):
            raise ValueError(f"{env_id} with {env_kwargs} has no obstacle to pass on a side")
        conditions = sample_conditions(env, len(plans),
                                       int(condition_seed.generate_state(1)[0]))
        cost = obstacle_cost(env, settings)
        scene = {"obstacles": [list(o) for o in quadrotor.obstacles],
                 "goal_x": quadrotor.goal_x,
                 "vehicle_radius": quadrotor.params.collision_radius}
    finally:
        env.close()
    return conditions, scene, cost


def _trajectory_columns(solved: list[_SolvedCondition],
                        flights: list[tuple[list[list[DemoRollout]], float]]
                        ) -> tuple[dict[str, list[Any]], list[str]]:
    """The rollouts as a `gps.DemoDataset`'s columns, ordered by condition, then rollout.

    Args:
        solved: the solved conditions, in order.
        flights: each group's rollouts (per condition of the group) and its seconds, in order.

    Returns:
        The dataset's keyword arguments but its ``mode_names`` and ``metadata`` (the
        trajectories, ``final_observations``, ``terminated``, ``truncated``,
        ``condition_ids``, ``success``, ``modes``, ``crash_reasons``), and each trajectory's
        planned side.
    """
    columns: dict[str, list[Any]] = {key: [] for key in (
        "observations", "actions", "action_means", "action_covariances", "states", "rewards",
        "final_observations", "terminated", "truncated", "condition_ids", "success",
        "crash_reasons")}
    passed, planned = [], []
    rollouts_of = [rollouts for flown, _ in flights for rollouts in flown]
    for outcome, rollouts in zip(solved, rollouts_of, strict=True):
        for side, rollout in zip(outcome.planned_sides, rollouts, strict=True):
            for key in ("observations", "actions", "action_means", "action_covariances",
                        "states", "rewards", "terminated", "truncated", "success"):
                columns[key].append(getattr(rollout, key))
            columns["final_observations"].append(rollout.final_observation)
            columns["condition_ids"].append(outcome.condition_id)
            columns["crash_reasons"].append(rollout.crash_reason)
            passed.append(rollout.side)
            planned.append(side)
    return {**columns, "modes": side_modes(passed)}, planned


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
