"""Evaluate a saved SNNPolicy in PyBullet, two ways.

1. SB3's own `evaluate_policy` on the registered env (the policy samples its mixture; env
   and sampling seeded by --seed).
2. `snnpc.evaluation`: 50 fresh initial states in lockstep, a fresh stochastic configuration
   per step acted on with its mean (as in the paper; `--draws episode`: one draw of the
   Bernoulli units held for each episode), scored with the Table-1 metrics.

Both fly the env the policy was trained for (its id and settings, recorded next to the policy
by `snnpc.policy_files.save_policy`); `--env-kwargs` that contradict the record are refused.

    python examples/evaluate_policy.py --policy runs/policies/snn_policy.pt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snnpc.actors import ComponentActor
from snnpc.evaluation import run_rollouts, summarize
from snnpc.policy_files import load_policy
from snnpc.tasks import quadrotor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=Path("runs/policies/snn_policy.pt"))
    parser.add_argument("--rollouts", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--draws", choices=["step", "episode"], default="step",
                        help="the SNN's configuration drawn at every step (the paper's) or "
                             "held for each episode")
    parser.add_argument("--env-kwargs", type=json.loads, default=None,
                        help="env settings as JSON; refused if they differ from the training's")
    args = parser.parse_args()
    policy, env_id, env_kwargs = load_policy(args.policy, env_kwargs=args.env_kwargs)
    print(f"{args.policy}: trained for {env_id} with {env_kwargs}")

    torch.manual_seed(args.seed)  # the policy's samples
    vec_env = make_vec_env(env_id, n_envs=1, seed=args.seed, env_kwargs=env_kwargs)
    mean_return, std_return = evaluate_policy(policy, vec_env, n_eval_episodes=10,
                                              deterministic=False)
    vec_env.close()
    print(f"SB3 evaluate_policy: return {mean_return:.2f} +- {std_return:.2f}")

    env = gym.make(env_id, **env_kwargs)
    states = quadrotor.sample_conditions(env.unwrapped, args.rollouts, seed=args.seed)
    env.close()
    actor = ComponentActor(policy=policy, seed=args.seed, draws=args.draws)
    rollouts = run_rollouts(actor, states, env_kwargs=env_kwargs, progress=True)
    summary = summarize(rollouts)
    for key in ("crash_rate", "left_rate", "right_rate", "success_rate"):
        low, high = summary[f"{key}_ci"]
        print(f"{key:13s} {100 * summary[key]:5.1f}%  [{100 * low:.0f}, {100 * high:.0f}]")
    print(f"side entropy  {summary['side_entropy']:.2f}; oscillation {summary['oscillation']:.2f}")


if __name__ == "__main__":
    main()
