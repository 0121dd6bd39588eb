"""PPO from scratch on QuadrotorObstacle-v0: SNNPolicy with its defaults against SB3's MlpPolicy.

Every policy gets SB3's PPO with its default hyperparameters, the env with its defaults, one
torch thread, the same steps and the same seeds; only the policy differs: `SNNPolicy` with its
defaults, `SNNPolicy` with the paper's layout (its default before the one chosen in
docs/em.md#the-default-layout: two Bernoulli units in the last layer, sigmoid, one learned
std), and SB3's ``MlpPolicy``. The learning curve is the mean return of the last 20 finished
episodes (SB3's ``Monitor``) after each rollout; the final figure is that mean at the last
rollout, and a deterministic evaluation of the trained policy (``evaluate_policy``, 20
episodes) follows.

    python benchmarks/ppo_from_scratch.py                 # 102,400 steps, seeds 0-2, 2 workers
    python benchmarks/ppo_from_scratch.py --save docs/results/benchmarks/ppo_from_scratch.json \
        --plot docs/ppo_from_scratch.png
    python benchmarks/ppo_from_scratch.py --steps 4096 --seeds 1   # a smoke run
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from results_file import benchmark_parser, run, table

POLICIES = ("SNNPolicy", "SNNPolicy, paper's layout", "MlpPolicy")
PAPER_LAYOUT = {"stochastic_sizes": (0, 2), "activation": "sigmoid", "output_std": "learned"}
WINDOW = 20  # episodes in the curve's moving mean
EVAL_EPISODES = 20


def train(policy: str, seed: int, steps: int) -> dict[str, Any]:
    """One PPO run from scratch; its learning curve, final return and evaluation."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    import quadrotor_gym  # noqa: F401 (registers the env)
    from snn_policy import SNNPolicy

    torch.set_num_threads(1)
    env = Monitor(gym.make("QuadrotorObstacle-v0"))
    curve: list[tuple[int, float]] = []

    class Curve(BaseCallback):
        def _on_rollout_end(self) -> None:
            returns = env.get_episode_rewards()[-WINDOW:]
            if returns:
                curve.append((self.num_timesteps, float(np.mean(returns))))

        def _on_step(self) -> bool:
            return True

    kwargs = {"policy_kwargs": PAPER_LAYOUT} if policy == POLICIES[1] else {}
    model = PPO(policy if policy == "MlpPolicy" else SNNPolicy, env, seed=seed, device="cpu",
                **kwargs)
    start = time.perf_counter()
    model.learn(steps, callback=Curve())
    seconds = time.perf_counter() - start
    evaluation = Monitor(gym.make("QuadrotorObstacle-v0"))
    evaluation.reset(seed=10_000 + seed)
    mean, std = evaluate_policy(model, evaluation, n_eval_episodes=EVAL_EPISODES,
                                deterministic=True)
    return {"policy": policy, "seed": seed, "curve": curve, "seconds": seconds,
            "final": curve[-1][1] if curve else float("nan"),
            "evaluation": float(mean), "evaluation_std": float(std),
            "episodes": len(env.get_episode_rewards())}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    jobs = [(p, s, args.steps) for p in POLICIES for s in range(args.seeds)]
    with ProcessPoolExecutor(args.workers) as pool:
        runs = list(pool.map(train, *zip(*jobs, strict=True)))
    if args.plot is not None:
        plot(runs, Path(args.plot))
    return {"steps": args.steps, "seeds": args.seeds, "runs": runs}


def plot(runs: list[dict[str, Any]], path: Path) -> None:
    """The learning curves, one line per run, a colour per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for colour, policy in zip(("tab:red", "tab:orange", "tab:blue"), POLICIES, strict=True):
        for r in (r for r in runs if r["policy"] == policy):
            steps, returns = zip(*r["curve"], strict=True) if r["curve"] else ((), ())
            ax.plot(steps, returns, color=colour, alpha=0.8,
                    label=policy if r["seed"] == 0 else None)
    ax.set_xlabel("env steps")
    ax.set_ylabel(f"mean return of the last {WINDOW} episodes")
    ax.set_title("PPO from scratch on QuadrotorObstacle-v0 (SB3 defaults)")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table: per policy, the final return and the evaluation over seeds."""
    measured = result["measured"]
    rows = ["| policy | final return, per seed | mean [min, max] | deterministic evaluation, "
            "per seed | training (s) |", "|---|---|---|---|---|"]
    for policy in POLICIES:
        runs = [r for r in measured["runs"] if r["policy"] == policy]
        finals, evaluations = [r["final"] for r in runs], [r["evaluation"] for r in runs]
        rows.append(f"| {policy} | {' / '.join(f'{f:.2f}' for f in finals)} | "
                    f"{np.mean(finals):.2f} [{min(finals):.2f}, {max(finals):.2f}] | "
                    f"{' / '.join(f'{e:.2f}' for e in evaluations)} | "
                    f"{np.mean([r['seconds'] for r in runs]):.0f} |")
    note = (f"{measured['steps']:,} steps of SB3's PPO with its default hyperparameters, seeds "
            f"0-{measured['seeds'] - 1}; final return: the mean of the last {WINDOW} training "
            f"episodes; evaluation: {EVAL_EPISODES} deterministic episodes.")
    return {"returns": table(rows, note, result)}


def main() -> None:
    parser = benchmark_parser(__doc__, steps=(102_400, "PPO steps per run"),
                              seeds=(3, "seeds 0..N-1"), workers=(2, "processes"))
    parser.add_argument("--plot", type=Path, default=None, help="write the curves as a PNG")
    run(parser, "ppo_from_scratch", measure, tables)


if __name__ == "__main__":
    main()
