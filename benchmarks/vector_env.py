"""Vehicle steps per second of PyBulletVectorEnv (N vehicles, one world) against N single envs.

All run in this process, pinned to one core, interleaved over several rounds (best round
counts, as these machines are noisy), for each action mode; rates are per second of this
process's CPU time (other jobs on the core inflate it less than wall-clock time, which is
printed too):

- vector: ``PyBulletVectorEnv(N)`` stepped with (N, 4) actions, autoresets included;
- loop: N ``QuadrotorObstacleEnv`` stepped one after the other with the same actions, each
  reset when its episode ends (or after 300 steps, the registered time limit), the leanest
  way to fly N single envs;
- sync: gymnasium's ``SyncVectorEnv`` of N ``gym.make("QuadrotorObstacle-v0")``, the way
  gymnasium batches single envs (``vectorization_mode="sync"``).

After the rounds, one more vector run and one more loop run time the PyBullet calls inside them
(`pybullet_clock`): the laser's ray batches, the force and torque calls, the physics steps,
the state reads, the resets and contact queries. A vector env whose trajectories equal the
single env's bit for bit must make these calls (it casts only the beams that can hit, and
Bullet sums each call's force into its accumulators, so fewer calls give other bits), so the
loop's time per vehicle step over the vector run's PyBullet time per vehicle step bounds what
any such vector env can reach against the loop on this machine, with no Python at all. Pure
conversions (``getEulerFromQuaternion`` and the like) are left out of that floor.

Actions are uniformly random in the rotor mode (as in ``env_step.py``) and random set points
about hover in the attitude and velocity modes (``hover + 0.3 U(-1, 1)``). The vector env flies
each vehicle as a single env does, bit for bit (``tests/quadrotor_gym/test_vector_env.py``), so
the three do the same physical work.

    python benchmarks/vector_env.py [--envs 32] [--steps 300] [--rounds 5]
        [--save docs/results/benchmarks/vector_env.json]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb
from results_file import benchmark_parser, machine_line, run

import quadrotor_gym  # noqa: F401  # registers the env
from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.obstacle_env import ACTION_MODES
from quadrotor_gym.vector_env import PyBulletVectorEnv

TIME_LIMIT = 300  # the registered env's max_episode_steps
# The PyBullet calls the envs make, by what they do (`pybullet_clock` times them).
PYBULLET_CALLS = {
    "laser": ("rayTestBatch",),
    "forces": ("applyExternalForce", "applyExternalTorque"),
    "physics": ("stepSimulation",),
    "state reads": ("getBasePositionAndOrientation", "getBaseVelocity"),
    "resets, contacts": ("resetBasePositionAndOrientation", "resetBaseVelocity",
                         "getContactPoints"),
}
# Issue #14's targets: the vector env at least 2.5x the loop's vehicle steps per second in
# these modes; the attitude and velocity modes at least 0.8x the rotor mode's.
VECTOR_TARGET, VECTOR_TARGET_MODES, MODE_TARGET = 2.5, ("rotor", "velocity"), 0.8
CLOCKS = {"cpu": "CPU", "wall": "wall clock"}


def _timed(function: Callable[..., Any], group: str, totals: dict[str, float],
           overhead: float) -> Callable[..., Any]:
    """``function``, adding the seconds spent in each call (less ``overhead``) to ``totals``."""
    clock = time.perf_counter

    def call(*args: Any, **kwargs: Any) -> Any:
        start = clock()
        result = function(*args, **kwargs)
        totals[group] += clock() - start - overhead
        return result

    return call


def _timer_overhead(calls: int = 200_000) -> float:
    """Seconds that `_timed` counts for a call that costs next to nothing (a builtin's), per call.

    Taking it off every call makes the PyBullet times a little too small, never too large, so
    the bound printed from them errs on the high side.
    """
    totals = {"none": 0.0}
    empty = _timed(abs, "none", totals, 0.0)
    best = float("inf")
    for _ in range(5):
        totals["none"] = 0.0
        for _ in range(calls):
            empty(0)
        best = min(best, totals["none"] / calls)
    return best


@contextmanager
def pybullet_clock(overhead: float) -> Iterator[dict[str, float]]:
    """Within the block, the seconds (wall clock) spent inside each group of `PYBULLET_CALLS`.

    The envs look PyBullet's functions up on the module at each control step, so wrapping the
    module's functions reaches every call they make. ``overhead``: `_timer_overhead`'s seconds,
    taken off each call.
    """
    totals = dict.fromkeys(PYBULLET_CALLS, 0.0)
    originals = {name: getattr(pb, name) for names in PYBULLET_CALLS.values() for name in names}
    for group, names in PYBULLET_CALLS.items():
        for name in names:
            setattr(pb, name, _timed(originals[name], group, totals, overhead))
    try:
        yield totals
    finally:
        for name, original in originals.items():
            setattr(pb, name, original)


def vector_rates(env: gym.vector.VectorEnv, actions: np.ndarray) -> tuple[float, float]:
    """Vehicle steps per CPU second and per wall second of a vector env over ``actions``."""
    env.reset(seed=0)
    cpu, wall = time.process_time(), time.perf_counter()
    for row in actions:
        env.step(row)
    steps = actions.shape[0] * actions.shape[1]
    return steps / (time.process_time() - cpu), steps / (time.perf_counter() - wall)


def loop_rates(envs: list[QuadrotorObstacleEnv], actions: np.ndarray) -> tuple[float, float]:
    """Vehicle steps per CPU second and per wall second of single envs stepped in a loop."""
    for i, env in enumerate(envs):
        env.reset(seed=i)
    elapsed = [0] * len(envs)
    cpu, wall = time.process_time(), time.perf_counter()
    for row in actions:
        for i, (env, action) in enumerate(zip(envs, row, strict=True)):
            _, _, terminated, _, _ = env.step(action)
            elapsed[i] += 1
            if terminated or elapsed[i] >= TIME_LIMIT:
                env.reset()
                elapsed[i] = 0
    steps = actions.shape[0] * actions.shape[1]
    return steps / (time.process_time() - cpu), steps / (time.perf_counter() - wall)


def mode_actions(mode: str, steps: int, n: int) -> np.ndarray:
    """``(steps, n, 4)`` actions: uniform in the rotor mode, set points about hover otherwise."""
    env = QuadrotorObstacleEnv(action_mode=mode)
    noise = np.random.default_rng(0).uniform(-1, 1, (steps, n, 4))
    actions = noise if mode == "rotor" else env.dynamics.hover_action + 0.3 * noise
    env.close()
    return actions.astype(np.float32)


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """The vector env, the loop and ``SyncVectorEnv`` in every action mode; PyBullet's share.

    Args:
        args: ``envs``, the vehicles N; ``steps``, control steps per round; ``rounds``,
            interleaved rounds (the best counts, per clock).

    Returns:
        ``{"envs", "steps", "rounds", "timer_overhead_seconds", "modes": {mode: {"rates":
        {env: {"cpu", "wall"}}, "pybullet": {"vector" | "loop": {group: seconds}}}}}``: vehicle
        steps per second of CPU and wall-clock time (env ``vector``, ``loop``, ``sync``), and
        the wall-clock seconds per vehicle step inside each group of `PYBULLET_CALLS`.
    """
    n, steps, rounds = args.envs, args.steps, args.rounds
    print(f"QuadrotorObstacle-v0, N = {n} vehicles (30 Hz control, 240 Hz physics, 40 beams, "
          f"one core), {rounds} rounds of {steps} steps")
    overhead = _timer_overhead()
    modes: dict[str, Any] = {}
    for mode in ACTION_MODES:
        actions = mode_actions(mode, steps, n)
        vector = PyBulletVectorEnv(n, action_mode=mode)
        loop = [QuadrotorObstacleEnv(action_mode=mode) for _ in range(n)]
        sync = gym.make_vec("QuadrotorObstacle-v0", num_envs=n, vectorization_mode="sync",
                            action_mode=mode)
        rates = {name: {"cpu": 0.0, "wall": 0.0} for name in ("vector", "loop", "sync")}
        for _ in range(rounds):
            for name, (cpu, wall) in [("vector", vector_rates(vector, actions)),
                                      ("loop", loop_rates(loop, actions)),
                                      ("sync", vector_rates(sync, actions))]:
                rates[name] = {"cpu": max(rates[name]["cpu"], cpu),
                               "wall": max(rates[name]["wall"], wall)}
        with pybullet_clock(overhead) as vector_calls:
            vector_rates(vector, actions)
        with pybullet_clock(overhead) as loop_calls:
            loop_rates(loop, actions)
        vehicle_steps = actions.shape[0] * actions.shape[1]
        modes[mode] = {"rates": rates, "pybullet": {
            "vector": {group: t / vehicle_steps for group, t in vector_calls.items()},
            "loop": {group: t / vehicle_steps for group, t in loop_calls.items()}}}
        print(f"  {mode}: vector {rates['vector']['cpu']:,.0f}, loop {rates['loop']['cpu']:,.0f}"
              f", sync {rates['sync']['cpu']:,.0f} vehicle steps per CPU second")
        vector.close()
        sync.close()
        for env in loop:
            env.close()
    return {"envs": n, "steps": steps, "rounds": rounds, "timer_overhead_seconds": overhead,
            "modes": modes}


def bound(mode: dict[str, Any]) -> float:
    """The loop's wall-clock time per vehicle step over the vector env's time in PyBullet."""
    return 1 / mode["rates"]["loop"]["wall"] / sum(mode["pybullet"]["vector"].values())


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' tables of one result file: ``rates`` (vehicle steps/s of the three ways to fly
    N vehicles), ``pybullet-calls`` (us per vehicle step inside PyBullet's calls) and ``bound``
    (what those calls leave a vector env bit-equal to the single env)."""
    measured = result["measured"]
    modes, n = measured["modes"], measured["envs"]
    line = machine_line(result)
    rate_rows = [f"| mode | clock | vector env, vehicle steps/s | {n} single envs in a loop | "
                 "`SyncVectorEnv` | vector / loop | vector / `SyncVectorEnv` | mode / rotor, "
                 "vector env |", "|---|---|---|---|---|---|---|---|"]
    for clock, clock_name in CLOCKS.items():
        for mode in ACTION_MODES:
            rates = {name: r[clock] for name, r in modes[mode]["rates"].items()}
            rotor = modes["rotor"]["rates"]["vector"][clock]
            rate_rows.append(
                f"| {mode} | {clock_name} | {rates['vector']:,.0f} | {rates['loop']:,.0f} | "
                f"{rates['sync']:,.0f} | {rates['vector'] / rates['loop']:.2f}x | "
                f"{rates['vector'] / rates['sync']:.2f}x | {rates['vector'] / rotor:.2f}x |")
    targets = (f"Targets (issue #14): vector / loop >= {VECTOR_TARGET}x in the "
               f"{' and '.join(VECTOR_TARGET_MODES)} modes")
    rates_note = (f"{n} vehicles, best of {measured['rounds']} interleaved rounds of "
                  f"{measured['steps']} steps on one pinned core, resets included; vehicle steps "
                  "per second of the process's CPU time and of wall-clock time. "
                  f"{targets}; the attitude and velocity modes >= {MODE_TARGET}x the rotor "
                  f"mode. {line}\n")
    groups = list(PYBULLET_CALLS)
    call_rows = ["| mode | env | " + " | ".join(groups) + " | all PyBullet | the rest | total |",
                 "|---|---|" + "---|" * (len(groups) + 3)]
    bound_rows = ["| mode | loop, time per vehicle step | vector env, inside PyBullet | bound | "
                  "vector / loop, wall clock | target |", "|---|---|---|---|---|---|"]
    for mode in ACTION_MODES:
        entry = modes[mode]
        for kind in ("vector", "loop"):
            calls = entry["pybullet"][kind]
            inside, total = sum(calls.values()), 1 / entry["rates"][kind]["wall"]
            cells = [f"{1e6 * calls[g]:.0f} us" for g in groups]
            inside_cell, total_cell = f"{1e6 * inside:.0f} us", f"{1e6 * total:.0f} us"
            if kind == "vector":
                inside_cell = f"**{inside_cell}**"
            else:
                total_cell = f"**{total_cell}**"
            call_rows.append(f"| {mode} | {kind} | " + " | ".join(cells)
                             + f" | {inside_cell} | {1e6 * (total - inside):.0f} us "
                             f"| {total_cell} |")
        rates = entry["rates"]
        target = f">= {VECTOR_TARGET}x" if mode in VECTOR_TARGET_MODES else "-"
        bound_rows.append(
            f"| {mode} | {1e6 / rates['loop']['wall']:.0f} us | "
            f"{1e6 * sum(entry['pybullet']['vector'].values()):.0f} us | {bound(entry):.2f}x | "
            f"{rates['vector']['wall'] / rates['loop']['wall']:.2f}x | {target} |")
    calls_note = ("Microseconds per vehicle step inside PyBullet's calls, wall clock, timed in "
                  "one more run of each env after the rounds (each call less the timer's own "
                  f"{1e6 * measured['timer_overhead_seconds']:.2f} us); total: the best round's "
                  "wall-clock time per vehicle step; the rest: total minus all PyBullet, "
                  "Python's share. In bold, the two figures the bound divides. "
                  f"{line}\n")
    bound_note = ("The loop's wall-clock time per vehicle step over the vector env's time "
                  "inside PyBullet's calls: what a vector env whose every output equals the "
                  "single env's can reach against the loop, with no Python at all. "
                  f"{targets}. {line}\n")
    return {"rates": "\n".join(rate_rows) + "\n\n" + rates_note,
            "pybullet-calls": "\n".join(call_rows) + "\n\n" + calls_note,
            "bound": "\n".join(bound_rows) + "\n\n" + bound_note}


def main() -> None:
    run(benchmark_parser(__doc__, envs=(32, "vehicles N"),
                         steps=(300, "control steps per round"), rounds=5),
        "vector_env", measure, tables, one_core=True)


if __name__ == "__main__":
    main()
