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

import gymnasium as gym
import numpy as np

import quadrotor_gym  # noqa: F401  # registers the env
from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.obstacle_env import ACTION_MODES
from quadrotor_gym.vector_env import PyBulletVectorEnv

TIME_LIMIT = 300  # the registered env's max_episode_steps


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
    best: dict[str, dict[str, tuple[float, float]]] = {}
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
    print("targets (issue #14): vector/loop >= 2.5x in the rotor and velocity modes; the "
          "attitude and velocity modes >= 0.8x the rotor mode")


if __name__ == "__main__":
    main()
