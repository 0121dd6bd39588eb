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
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb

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
    env = QuadrotorObstacleEnv(action_mode=mode)
    noise = np.random.default_rng(0).uniform(-1, 1, (steps, n, 4))
    actions = noise if mode == "rotor" else env.dynamics.hover_action + 0.3 * noise
    env.close()
    return actions.astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=32, help="vehicles N")
    parser.add_argument("--steps", type=int, default=300, help="control steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

    n = args.envs
    overhead = _timer_overhead()
    best: dict[str, dict[str, tuple[float, float]]] = {}
    inside: dict[str, dict[str, dict[str, float]]] = {}  # us per vehicle step in PyBullet calls
    for mode in ACTION_MODES:
        actions = mode_actions(mode, args.steps, n)
        vector = PyBulletVectorEnv(n, action_mode=mode)
        loop = [QuadrotorObstacleEnv(action_mode=mode) for _ in range(n)]
        sync = gym.make_vec("QuadrotorObstacle-v0", num_envs=n, vectorization_mode="sync",
                            action_mode=mode)
        rates = {"vector": (0.0, 0.0), "loop": (0.0, 0.0), "sync": (0.0, 0.0)}
        for _ in range(args.rounds):
            for name, rate in [("vector", vector_rates(vector, actions)),
                               ("loop", loop_rates(loop, actions)),
                               ("sync", vector_rates(sync, actions))]:
                rates[name] = (max(rates[name][0], rate[0]), max(rates[name][1], rate[1]))
        best[mode] = rates
        steps = actions.shape[0] * actions.shape[1]
        with pybullet_clock(overhead) as vector_calls:
            vector_rates(vector, actions)
        with pybullet_clock(overhead) as loop_calls:
            loop_rates(loop, actions)
        inside[mode] = {"vector": {group: 1e6 * t / steps for group, t in vector_calls.items()},
                        "loop": {group: 1e6 * t / steps for group, t in loop_calls.items()}}
        vector.close()
        sync.close()
        for env in loop:
            env.close()

    print(f"QuadrotorObstacle-v0, N = {n} vehicles (30 Hz control, 240 Hz physics, 40 beams, "
          f"one core), best of {args.rounds} rounds of {args.steps} steps")
    for clock, k in (("CPU", 0), ("wall-clock", 1)):
        print(f"vehicle steps per {clock} second:")
        print(f"  {'mode':9} {'vector':>8} {'loop':>8} {'sync':>8}  vector/loop  vector/sync")
        for mode, rates in best.items():
            ours, looped, synced = rates["vector"][k], rates["loop"][k], rates["sync"][k]
            print(f"  {mode:9} {ours:8.0f} {looped:8.0f} {synced:8.0f}  {ours / looped:10.2f}x  "
                  f"{ours / synced:10.2f}x")
        rotor = best["rotor"]["vector"][k]
        print("  vector env, " + ", ".join(
            f"{mode} mode {best[mode]['vector'][k] / rotor:.2f}x" for mode in ACTION_MODES[1:])
            + " the rotor mode's steps/s")
    print("inside PyBullet's calls, us per vehicle step (one more run each, wall clock):")
    groups = list(PYBULLET_CALLS)
    print(f"  {'mode':9} {'env':7} " + " ".join(f"{g:>16}" for g in groups)
          + f" {'all':>7} {'total':>7}")
    for mode, envs in inside.items():
        for kind, calls in envs.items():
            total = 1e6 / best[mode][kind][1]
            print(f"  {mode:9} {kind:7} " + " ".join(f"{calls[g]:16.1f}" for g in groups)
                  + f" {sum(calls.values()):7.1f} {total:7.1f}")
    print("  so a vector env bit-equal to the single env reaches at most, with no Python at all: "
          + ", ".join(f"{mode} {1e6 / best[mode]['loop'][1] / sum(envs['vector'].values()):.2f}x"
                      for mode, envs in inside.items()) + " the loop's steps/s")
    print("targets (issue #14): vector/loop >= 2.5x in the rotor and velocity modes; the "
          "attitude and velocity modes >= 0.8x the rotor mode")


if __name__ == "__main__":
    main()
