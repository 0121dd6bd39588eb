"""Train an SNNPolicy on iLQG demonstrations by generalized EM (the supervised phase of GPS).

Loads a demonstration set (without --demos, it collects the default 15 x 5 set into
demos/demos.npz when that file is missing), fits an `SNNPolicy` (two Bernoulli units among
the 20 + 15 sigmoid units, M = 30 importance samples) to the controllers' mean actions with
the controllers' precisions, with the pipeline's trainer settings, and saves it with the env
it was trained for; the same `EMTrainer` fits the deterministic baseline.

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
from snnpc.settings import Settings
from snnpc.tasks import quadrotor
from snnpc.threads import set_torch_threads

DEFAULT_DEMOS = Path("demos/demos.npz")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, default=None,
                        help=f"a demonstration set (default: {DEFAULT_DEMOS}, collected if "
                             "missing)")
    parser.add_argument("--out", type=Path, default=Path("runs/policies"))
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a policy already saved in --out")
    args = parser.parse_args()
    set_torch_threads()  # one thread: the fastest for networks this small
    path = args.out / "snn_policy.pt"
    if path.exists() and not args.overwrite:
        parser.error(f"{path} exists; pass --overwrite to replace it")

    if args.demos is not None:
        if not args.demos.is_file():
            parser.error(f"--demos {args.demos}: no such file (collect one with "
                         "examples/collect_demonstrations.py or snnpc demos)")
        dataset = gps.DemoDataset.load(args.demos)
    elif DEFAULT_DEMOS.exists():
        dataset = gps.DemoDataset.load(DEFAULT_DEMOS)
    else:
        print(f"{DEFAULT_DEMOS} not found: collecting 15 x 5 demonstrations")
        dataset = quadrotor.collect_demonstrations(n_conditions=15, n_rollouts=5, seed=args.seed)
        dataset.save(DEFAULT_DEMOS)
    data = dataset.transitions()
    print(f"{len(dataset)} trajectories, {len(data['observations'])} transitions")

    env = gym.make(dataset.metadata.get("env_id", "QuadrotorObstacle-v0"),
                   **dataset.metadata.get("env_kwargs", {}))
    torch.manual_seed(args.seed)
    settings = Settings()  # the pipeline's network and trainer settings, read, not copied
    policy = SNNPolicy(env.observation_space, env.action_space, ConstantSchedule(3e-4),
                       hidden_sizes=settings.hidden_sizes,
                       stochastic_sizes=settings.snn_stochastic_sizes, activation="sigmoid",
                       output_std="learned")
    trainer = EMTrainer(n_samples=settings.n_samples, lr=settings.lr,
                        weight_decay=settings.weight_decay, batch_size=settings.batch_size,
                        seed=args.seed, lr_schedule=settings.lr_schedule,
                        fan_out_std=settings.fan_out_std)
    # The controllers' own precisions: the trainer's annealing finds the two sides, and the
    # policy's std is set from the controllers' covariances after training.
    history = trainer.fit(policy, data["observations"], data["action_means"],
                          target_precisions=data["action_precisions"],
                          epochs=args.epochs, normalize_inputs=True)
    print(f"train log-likelihood per step: {history.train_log_likelihood[-1]:.2f} nats")

    save_policy(policy, path, dataset.metadata)  # with the env it was trained for
    print(f"saved {path} and {env_record_path(path)} (load with snnpc.policy_files.load_policy)")
    env.close()


if __name__ == "__main__":
    main()
