"""Train an SNNPolicy on iLQG demonstrations by generalized EM (the supervised phase of GPS).

Loads (or collects) a demonstration set, fits an `SNNPolicy` (two Bernoulli units among the
20 + 15 sigmoid units, M = 30 importance samples) to the controllers' mean actions with the
controllers' precisions, and saves it; the same `EMTrainer` fits the deterministic baseline.

    python examples/train_snn_policy.py --demos demos/demos.npz --out runs/policies
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3.common.utils import ConstantSchedule

import gps
import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snn_policy import EMTrainer, SNNPolicy
from snnpc.policy_files import env_record_path, save_policy
from snnpc.tasks import quadrotor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, default=Path("demos/demos.npz"))
    parser.add_argument("--out", type=Path, default=Path("runs/policies"))
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    if args.demos.exists():
        dataset = gps.DemoDataset.load(args.demos)
    else:
        print(f"{args.demos} not found: collecting 15 x 5 demonstrations")
        dataset = quadrotor.collect_demonstrations(n_conditions=15, n_rollouts=5, seed=args.seed)
        args.demos.parent.mkdir(parents=True, exist_ok=True)
        dataset.save(args.demos)
    data = dataset.transitions()
    print(f"{len(dataset)} trajectories, {len(data['observations'])} transitions")

    env = gym.make(dataset.metadata.get("env_id", "QuadrotorObstacle-v0"),
                   **dataset.metadata.get("env_kwargs", {}))
    torch.manual_seed(args.seed)
    policy = SNNPolicy(env.observation_space, env.action_space, ConstantSchedule(3e-4),
                       hidden_sizes=(20, 15), stochastic_sizes=(2, 0))
    # The pipeline's trainer settings (snnpc.Settings: a constant rate and PyTorch's init of
    # the Bernoulli fan-out, as Table 1 and the fine-tuning results in docs were measured).
    trainer = EMTrainer(n_samples=30, lr=1e-2, weight_decay=5e-3, batch_size=100,
                        seed=args.seed, lr_schedule="constant", fan_out_std=None)
    # The controllers' own precisions: the trainer's annealing finds the two sides, and the
    # policy's std is set from the controllers' covariances after training.
    history = trainer.fit(policy, data["observations"], data["action_means"],
                          target_precisions=data["action_precisions"],
                          epochs=args.epochs, normalize_inputs=True)
    print(f"train log-likelihood per step: {history.train_log_likelihood[-1]:.2f} nats")

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "snn_policy.pt"
    save_policy(policy, path, dataset.metadata)  # with the env it was trained for
    print(f"saved {path} and {env_record_path(path)} (load with snnpc.policy_files.load_policy)")
    env.close()


if __name__ == "__main__":
    main()
