"""PPO with SNNPolicy from scratch on the analytic twin of QuadrotorObstacle-v0, at scale.

The twin (`quadrotor_gym.analytic_twin`, docs/analytic_twin.md) flies N vehicles per step in
numpy, so PPO gets millions of env steps in minutes on a CPU. SB3 trains on its own VecEnv API,
so the Gymnasium vector env goes through `snnpc.sb3_vec.SB3VecEnv` (same-step resets, per-env
infos), then SB3's VecMonitor, which records each episode's return for the learning curve,
and SB3's VecNormalize, which scales observations and rewards as PPO needs them.

The policy learns on the twin; judge it on PyBullet (Table 1's numbers stay there): the script
ends with a few flights of the trained policy in the PyBullet env (``--eval-episodes``).

    python examples/ppo_analytic_twin.py --quick          # 24,576 steps on 64 vehicles
    python examples/ppo_analytic_twin.py --steps 1000000  # the full run, 256 vehicles

Writes ``<out>/learning_curve.png`` (mean episode return against env steps), the curve as
``<out>/learning_curve.csv``, the model as ``<out>/ppo_snn_twin.zip`` and SB3's observation and
reward normalization (``VecNormalize``, which the policy's inputs need) as
``<out>/vecnormalize.pkl``. To fly the policy later::

    model = PPO.load("runs/ppo_analytic_twin/ppo_snn_twin.zip")
    norm = VecNormalize.load("runs/ppo_analytic_twin/vecnormalize.pkl", venv)  # any VecEnv
    action, _ = model.predict(norm.normalize_obs(obs))  # one env's or a batch's observations

(``norm.training = True`` to train on with it).

Measured on the project's 2-core CPU machine (2026-12-15), one torch thread, seeds 0-2:
1,015,808 steps in 53-65 s. At the end every episode on the twin reaches the goal, and the
policy passes the cylinder in all 50 PyBullet flights of each seed, sampled or deterministic
(docs/history/results-log.md). Keep ``--threads`` at the free cores: two torch threads on
the two busy cores ran PPO 5-7x slower.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import time
from pathlib import Path

import gymnasium as gym
import matplotlib
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snn_policy import SNNPolicy
from snnpc.sb3_vec import SB3VecEnv

matplotlib.use("Agg")
import matplotlib.pyplot as plt


class EpisodeLog(BaseCallback):
    """Every finished episode's return, length and end (crash, success), with the step count."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, float, int, bool, bool]] = []

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done and "episode" in info:
                self.rows.append((self.num_timesteps, float(info["episode"]["r"]),
                                  int(info["episode"]["l"]), bool(info["crashed"]),
                                  bool(info["success"])))
        return True


def learning_curve(rows: list[tuple[int, float, int, bool, bool]],
                   bins: int) -> list[tuple[int, float, float, float, int]]:
    """Mean return, crash and success rates of the episodes ending in each step bin."""
    if not rows:
        return []
    steps = np.array([r[0] for r in rows])
    edges = np.linspace(0, steps.max(), bins + 1)
    curve = []
    for lo, hi in itertools.pairwise(edges):
        chosen = [r for r, s in zip(rows, steps, strict=True) if lo < s <= hi]
        if chosen:
            curve.append((int(hi), float(np.mean([r[1] for r in chosen])),
                          float(np.mean([r[3] for r in chosen])),
                          float(np.mean([r[4] for r in chosen])), len(chosen)))
    return curve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="env steps in all")
    parser.add_argument("--quick", action="store_true",
                        help="3 updates on 64 vehicles (24,576 steps)")
    parser.add_argument("--num-envs", type=int, default=256, help="vehicles per step")
    parser.add_argument("--action-mode", default="velocity",
                        choices=["rotor", "attitude", "velocity"])
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (more than the free cores slows PPO many times)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10,
                        help="flights of the trained policy in the PyBullet env")
    parser.add_argument("--out", type=Path, default=Path("runs/ppo_analytic_twin"))
    args = parser.parse_args()
    if args.quick:
        args.steps, args.num_envs = 20_000, 64
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)

    env_kwargs = {"action_mode": args.action_mode}
    monitored = VecMonitor(SB3VecEnv(gym.make_vec(
        "QuadrotorObstacle-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point",
        backend="analytic", **env_kwargs)))
    monitored.seed(args.seed)
    # SB3's running normalization of observations and rewards (VecMonitor below it records the
    # raw returns). Without it (and with 4 epochs per update) PPO got to 2% successes in 1M
    # steps; with it 19%, 87% with 10 epochs per update, 100% with the std below as well.
    venv = VecNormalize(monitored, norm_obs=True, norm_reward=True, gamma=0.99)
    # One update per 128 steps of every vehicle (32,768 samples at N = 256), 10 epochs of
    # 4,096-sample minibatches: large batches keep torch's per-call overhead small.
    n_steps = 128
    model = PPO(SNNPolicy, venv, n_steps=n_steps,
                batch_size=min(4096, n_steps * args.num_envs), n_epochs=10,
                learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, ent_coef=0.0,
                # std 0.37 at the start (SB3's default: 1, with which the policy ended needing
                # its noise to fly); chosen on the twin's returns, seed 0
                # the paper's layout (sigmoid, one learned std), with which this was measured
                policy_kwargs={"hidden_sizes": (20, 15), "stochastic_sizes": (0, 2),
                               "activation": "sigmoid", "output_std": "learned",
                               "log_std_init": -1.0},
                seed=args.seed, device="cpu", verbose=0)
    log = EpisodeLog()
    start = time.perf_counter()
    model.learn(args.steps, callback=log, progress_bar=False)
    seconds = time.perf_counter() - start
    venv.training = False  # its statistics are the policy's input scaling from now on
    model.save(args.out / "ppo_snn_twin")
    venv.save(str(args.out / "vecnormalize.pkl"))
    venv.close()

    curve = learning_curve(log.rows, bins=20)
    if not curve:
        raise SystemExit(f"no episode ended in {model.num_timesteps} steps: run more --steps")
    with open(args.out / "learning_curve.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["env_steps", "mean_return", "crash_rate", "success_rate", "episodes"])
        writer.writerows(curve)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([c[0] for c in curve], [c[1] for c in curve], marker="o")
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode return")
    ax.set_title(f"PPO + SNNPolicy on the analytic twin ({args.action_mode}, "
                 f"N = {args.num_envs})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out / "learning_curve.png", dpi=120)
    first, last = curve[0], curve[-1]
    rate = model.num_timesteps / seconds
    print(f"{model.num_timesteps} env steps in {seconds:.1f} s ({rate:,.0f} steps/s, "
          f"{args.threads} torch threads); {len(log.rows)} episodes")
    print(f"mean return {first[1]:.2f} -> {last[1]:.2f}; crash rate {first[2]:.2f} -> "
          f"{last[2]:.2f}; success rate {first[3]:.2f} -> {last[3]:.2f} (first and last bin)")
    print(f"wrote {args.out / 'learning_curve.png'}, {args.out / 'learning_curve.csv'}, "
          f"{args.out / 'ppo_snn_twin.zip'} and {args.out / 'vecnormalize.pkl'}")

    if args.eval_episodes:
        torch.manual_seed(args.seed)  # the sampled flights' draws
        env = gym.make("QuadrotorObstacle-v0", **env_kwargs)
        # Sampled, as PPO trained it, and deterministic (the most probable configuration's
        # mean), which can fly differently (docs/history/results-log.md).
        for deterministic in (False, True):
            outcomes = []
            for episode in range(args.eval_episodes):
                obs, _ = env.reset(seed=10_000 + episode)
                done, ret, info = False, 0.0, {}
                while not done:
                    action, _ = model.predict(venv.normalize_obs(obs),
                                              deterministic=deterministic)
                    obs, reward, terminated, truncated, info = env.step(action)
                    done, ret = terminated or truncated, ret + float(reward)
                outcomes.append((ret, info["crashed"], info["success"], info["side"]))
            print(f"PyBullet, {args.eval_episodes} flights, "
                  f"{'deterministic' if deterministic else 'sampled'} actions: mean return "
                  f"{np.mean([o[0] for o in outcomes]):.2f}, crashes "
                  f"{sum(o[1] for o in outcomes)}, successes {sum(o[2] for o in outcomes)}, "
                  f"passing left {sum(o[3] == 'left' for o in outcomes)}, right "
                  f"{sum(o[3] == 'right' for o in outcomes)}")
        env.close()


if __name__ == "__main__":
    main()
