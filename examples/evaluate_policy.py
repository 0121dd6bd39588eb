"""Evaluate a saved policy in PyBullet, two ways.

1. SB3's own `evaluate_policy` on the registered env (the policy samples its mixture; env
   and sampling seeded by --seed); for SB3 policies, not the bare MDN.
2. `snnpc.evaluation`: 50 fresh initial states in lockstep, scored with the Table-1 metrics;
   an SNN draws a fresh stochastic configuration per step and acts with its mean (as in the
   paper; `--draws episode`: one draw of the Bernoulli units held for each episode), every
   other model acts as ``snnpc reproduce`` flies it.

Both fly the env the policy was trained for (its id and settings, recorded next to the policy:
`snnpc.policy_files`); `--env-kwargs` that contradict the record are refused. Any policy this
project saved for the quadrotor works: this example's, or any model of a run folder.

    python examples/evaluate_policy.py --policy runs/policies/snn_policy.pt
    python examples/evaluate_policy.py --policy "runs/reproduce/models/seed0/SNN(15).pt"
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.policies import BasePolicy

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snnpc.evaluation import run_rollouts, summarize
from snnpc.policy_files import PolicyEnvError, check_spaces, load_policy
from snnpc.settings import ENV_ID
from snnpc.stages.evaluation import make_actor
from snnpc.tasks import quadrotor
from snnpc.threads import set_torch_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=Path("runs/policies/snn_policy.pt"))
    parser.add_argument("--rollouts", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--draws", choices=["step", "episode"], default="step",
                        help="an SNN's configuration drawn at every step (the paper's) or "
                             "held for each episode (other models ignore it)")
    parser.add_argument("--env-kwargs", type=json.loads, default=None,
                        help="env settings as JSON; refused if they differ from the training's")
    args = parser.parse_args()
    set_torch_threads()  # one thread: the fastest for networks this small
    try:
        policy, env_id, env_kwargs = load_policy(args.policy, env_kwargs=args.env_kwargs)
    except (FileNotFoundError, PolicyEnvError) as error:
        parser.error(str(error))
    if env_id != ENV_ID:
        parser.error(f"{args.policy} was trained for {env_id}; this example flies the "
                     f"quadrotor's {ENV_ID} (the Avoiding task's benchmark evaluates "
                     "its own models)")
    print(f"{args.policy}: a {type(policy).__name__} trained for {env_id} with {env_kwargs}")

    torch.manual_seed(args.seed)  # the policy's samples
    if isinstance(policy, BasePolicy):
        vec_env = make_vec_env(env_id, n_envs=1, seed=args.seed, env_kwargs=env_kwargs)
        mean_return, std_return = evaluate_policy(policy, vec_env, n_eval_episodes=10,
                                                  deterministic=False)
        vec_env.close()
        print(f"SB3 evaluate_policy: return {mean_return:.2f} +- {std_return:.2f}")

    env = gym.make(env_id, **env_kwargs)
    check_spaces(policy, env, args.policy)
    states = quadrotor.sample_conditions(env.unwrapped, args.rollouts, seed=args.seed)
    env.close()
    actor = make_actor(policy, seed=args.seed, snn_draws=args.draws)
    rollouts = run_rollouts(actor, states, env_kwargs=env_kwargs, progress=True)
    summary = summarize(rollouts)
    for key in ("crash_rate", "left_rate", "right_rate", "success_rate"):
        low, high = summary[f"{key}_ci"]
        print(f"{key:13s} {100 * summary[key]:5.1f}%  [{100 * low:.0f}, {100 * high:.0f}]")
    print(f"side entropy  {summary['side_entropy']:.2f}; oscillation {summary['oscillation']:.2f}")


if __name__ == "__main__":
    main()
