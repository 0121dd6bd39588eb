"""PPO's wall time with torch's default thread count against one thread, in one run.

torch starts one intra-op thread per core; the policies here are tiny, and on a machine whose
cores are busy with anything else those threads mostly wait for each other. This times SB3's
PPO (``n_steps=512``, 4 envs of the PyBullet env in a ``DummyVecEnv``) with `SNNPolicy` and
with ``"MlpPolicy"``, each with torch's default threads and with one, alternately, and prints
the ratio. ``--busy N`` runs N spinning processes beside it, as a loaded machine has.

    python benchmarks/torch_threads.py [--steps 4096] [--busy 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import quadrotor_gym  # noqa: F401  # registers the env
from snn_policy import SNNPolicy


def spin() -> None:
    while True:
        pass


def ppo_seconds(policy: object, threads: int, steps: int) -> float:
    """Wall seconds of ``steps`` PPO steps with torch on ``threads`` threads."""
    torch.set_num_threads(threads)
    env = make_vec_env("QuadrotorObstacle-v0", n_envs=4, seed=0)
    model = PPO(policy, env, n_steps=512, batch_size=256, seed=0, device="cpu")  # type: ignore[arg-type]
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    env.close()
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4096)
    parser.add_argument("--busy", type=int, default=0, help="spinning processes beside it")
    args = parser.parse_args()
    default = torch.get_num_threads()
    spinners = [multiprocessing.Process(target=spin, daemon=True) for _ in range(args.busy)]
    for process in spinners:
        process.start()
    try:
        for name, policy in (("SNNPolicy", SNNPolicy), ("MlpPolicy", "MlpPolicy")):
            many = ppo_seconds(policy, default, args.steps)
            one = ppo_seconds(policy, 1, args.steps)
            print(f"{name}: {args.steps} PPO steps, {default} threads {many:.1f} s, "
                  f"1 thread {one:.1f} s: one thread {many / one:.1f}x faster "
                  f"({args.busy} busy processes beside it)")
    finally:
        for process in spinners:
            process.terminate()


if __name__ == "__main__":
    main()
