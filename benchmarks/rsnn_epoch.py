"""Time of one training epoch: recurrent SNN (SMC-EM, M = 30) vs feed-forward SNN (EM, M = 30).

Both train on the same synthetic demonstration-shaped data, in one run, on one CPU thread:
N trajectories of T steps (default 75 x 130, like the quadrotor set of 15 conditions x 5
rollouts), 50-D observations, 4-D actions with a full precision matrix per step.

- SNN: ``EMTrainer`` on the N T steps as independent points, minibatches of 100;
- RSNN: ``SMCEMTrainer`` on the N sequences, minibatches of 16 sequences (the default), SIR with
  resampling at ESS < M / 2, whole sequences (``unroll=None``) and windows of 40 steps; and
  minibatches of 32 sequences (time is a loop, so fewer, larger batches cost less per epoch).

Same layer sizes (hidden 20, 15; 2 Bernoulli units in the second layer). Target: RSNN epoch
within 5x of the SNN epoch.

    python benchmarks/rsnn_epoch.py [--trajectories 75] [--steps 130] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable

import numpy as np
import torch

from snn_policy import SNN, EMTrainer, RecurrentSNN, SMCEMTrainer


def median_epoch(fit: Callable[[], list[float]], repeats: int) -> float:
    """Median wall-clock seconds of one epoch (after one warm-up epoch)."""
    fit()
    return statistics.median(fit()[0] for _ in range(repeats))


def demonstrations(n: int, steps: int, rng: np.random.Generator) -> tuple[list, list, list]:
    """Per trajectory: observations (T, 50), actions (T, 4), precisions (T, 4, 4)."""
    obs, actions, precisions = [], [], []
    for _ in range(n):
        obs.append(rng.uniform(0.0, 5.0, size=(steps, 50)).astype(np.float32))
        actions.append(rng.normal(size=(steps, 4)).astype(np.float32))
        a = rng.normal(size=(steps, 4, 4))
        precisions.append(a @ a.transpose(0, 2, 1) + np.eye(4))
    return obs, actions, precisions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trajectories", type=int, default=75)
    parser.add_argument("--steps", type=int, default=130, help="steps per trajectory")
    parser.add_argument("--repeats", type=int, default=3, help="timed epochs (median)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    obs, actions, precisions = demonstrations(args.trajectories, args.steps, rng)
    flat = [np.concatenate(part) for part in (obs, actions, precisions)]
    sizes = dict(input_dim=50, output_dim=4, hidden_sizes=(20, 15), stochastic_sizes=(0, 2))

    torch.manual_seed(args.seed)
    snn = SNN(**sizes)
    em = EMTrainer(n_samples=30, batch_size=100, seed=args.seed)
    t_snn = median_epoch(
        lambda: em.fit(snn, *flat, epochs=1, progress=False).epoch_seconds, args.repeats
    )
    rows = [("SNN, EMTrainer, batch 100 points", t_snn)]
    for batch, unroll in ((16, None), (16, 40), (32, 40)):
        torch.manual_seed(args.seed)
        rsnn = RecurrentSNN(**sizes)
        smc = SMCEMTrainer(n_samples=30, batch_size=batch, unroll=unroll, seed=args.seed)

        def fit(net=rsnn, trainer=smc) -> list[float]:
            history = trainer.fit(net, obs, actions, precisions, epochs=1, progress=False)
            return history.epoch_seconds

        label = "whole sequences" if unroll is None else f"windows of {unroll}"
        rows.append((f"RSNN, SMCEMTrainer, {batch} seqs, {label}", median_epoch(fit, args.repeats)))

    print(
        f"One epoch over {args.trajectories} trajectories x {args.steps} steps (50-D obs, 4-D "
        f"actions, full precisions), M = 30, 1 CPU thread, median of {args.repeats}"
    )
    print(f"{'model':<52} {'epoch s':>8} {'vs SNN':>7}")
    for name, seconds in rows:
        print(f"{name:<52} {seconds:8.2f} {seconds / t_snn:6.2f}x")
    print("target: RSNN / SNN <= 5x")


if __name__ == "__main__":
    main()
