"""PPO's wall time with torch's default thread count against one thread, in one run.

torch starts one intra-op thread per core; the policies here are tiny, and on a machine whose
cores are busy with anything else those threads mostly wait for each other. This times SB3's
PPO (``n_steps=512``, 4 envs of the PyBullet env in a ``DummyVecEnv``) with `SNNPolicy` and
with ``"MlpPolicy"``, each with torch's default threads and with one, alternately, and prints
the ratio. ``--busy N`` runs N spinning processes beside it, as a loaded machine has.

    python benchmarks/torch_threads.py [--steps 4096] [--busy 2]
        [--save docs/results/benchmarks/torch_threads.json]
"""

from __future__ import annotations

import argparse
import multiprocessing
from typing import Any

import torch
from results_file import benchmark_parser, run, table, timed
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import quadrotor_gym  # noqa: F401  # registers the env
from snn_policy import SNNPolicy

POLICIES = {"SNNPolicy": SNNPolicy, "MlpPolicy": "MlpPolicy"}  # name: SB3's policy argument


def spin() -> None:
    """Keep a core busy, forever."""
    while True:
        pass


def ppo_seconds(policy: object, threads: int, steps: int) -> float:
    """Wall seconds of ``steps`` PPO steps with torch on ``threads`` threads."""
    torch.set_num_threads(threads)
    env = make_vec_env("QuadrotorObstacle-v0", n_envs=4, seed=0)
    model = PPO(policy, env, n_steps=512, batch_size=256, seed=0, device="cpu")  # type: ignore[arg-type]
    _, seconds = timed(model.learn, steps)
    env.close()
    return seconds


def policy_seconds(steps: int, default: int) -> dict[str, Any]:
    """Per policy, wall seconds with torch's ``default`` threads and with one, in that order.

    Returns:
        ``{policy name: {"default": seconds, "one": seconds}}``.
    """
    measured = {}
    for name, policy in POLICIES.items():
        many = ppo_seconds(policy, default, steps)
        one = ppo_seconds(policy, 1, steps)
        print(f"{name}: {steps} PPO steps, {default} threads {many:.1f} s, 1 thread {one:.1f} s")
        measured[name] = {"default": many, "one": one}
    return measured


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table of one result file: ``ppo``."""
    measured = result["measured"]
    rows = [f"| policy | torch's default ({measured['default_threads']} threads) | 1 thread "
            "| default / 1 thread |", "|---|---|---|---|"]
    for name in POLICIES:  # the result file's keys are sorted
        seconds = measured["seconds"][name]
        label = "`SNNPolicy`" if name == "SNNPolicy" else '`"MlpPolicy"`'
        rows.append(f"| {label} | {seconds['default']:.1f} s | {seconds['one']:.1f} s | "
                    f"{seconds['default'] / seconds['one']:.1f}x |")
    note = (f"SB3's PPO, {measured['steps']:,} steps of 4 PyBullet envs (`n_steps=512`), wall "
            f"seconds, {measured['busy']} spinning processes beside it.")
    return {"ppo": table(rows, note, result)}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Each policy's seconds (`policy_seconds`), beside ``--busy`` spinning processes."""
    default = torch.get_num_threads()
    spinners = [multiprocessing.Process(target=spin, daemon=True) for _ in range(args.busy)]
    for process in spinners:
        process.start()
    try:
        seconds = policy_seconds(args.steps, default)
    finally:
        for process in spinners:
            process.terminate()
    return {"steps": args.steps, "busy": args.busy, "default_threads": default,
            "seconds": seconds}


def main() -> None:
    run(benchmark_parser(__doc__, steps=4096, busy=(0, "spinning processes beside it")),
        "torch_threads", measure, tables)


if __name__ == "__main__":
    main()
