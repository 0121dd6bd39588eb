"""Fine-tune an EM-trained SNNPolicy with Stable-Baselines3's PPO in the PyBullet env.

The supervised phase (examples/train_snn_policy.py) gives a policy that already flies; PPO
then improves it on the env's reward. The policy's mixture log-probability is exact (all 2^2
configurations enumerated), so PPO's probability ratio is exactly 1 before each update.

    python examples/finetune_ppo.py --policy runs/policies/snn_policy.pt --steps 20000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snn_policy import SNNPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=Path("runs/policies/snn_policy.pt"))
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--out", type=Path, default=Path("runs/policies/ppo_finetuned"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    trained = SNNPolicy.load(str(args.policy), device="cpu")
    kwargs = trained._get_constructor_parameters()
    policy_kwargs = {k: kwargs[k] for k in ("hidden_sizes", "stochastic_sizes", "activation",
                                            "log_std_init", "net_arch")}
    env = make_vec_env("QuadrotorObstacle-v0", n_envs=4, seed=args.seed)
    model = PPO(SNNPolicy, env, policy_kwargs=policy_kwargs, n_steps=512, batch_size=256,
                learning_rate=1e-4, seed=args.seed, verbose=1)
    model.policy.load_state_dict(trained.state_dict())  # start from the EM-trained actor
    model.learn(args.steps, progress_bar=False)
    model.save(args.out)
    print(f"saved {args.out}.zip (load with PPO.load)")

    eval_env = gym.make("QuadrotorObstacle-v0")
    obs, _ = eval_env.reset(seed=123)
    done, steps, info = False, 0, {}
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = eval_env.step(action)
        done, steps = terminated or truncated, steps + 1
    print(f"one test flight: {steps} steps, success={info['success']}, side={info['side']}")


if __name__ == "__main__":
    main()
