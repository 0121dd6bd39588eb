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
        [--save docs/results/benchmarks/rsnn_epoch.json]
"""

from __future__ import annotations

import argparse
import inspect
import statistics
from typing import Any

import numpy as np
import torch
from results_file import after_warm_up, benchmark_parser, run, table

from snn_policy import SNN, EMTrainer, RecurrentSNN, SMCEMTrainer

TARGET = 5.0  # the RSNN epoch at most this many SNN epochs
RSNN_SETTINGS = ((16, None), (16, 40), (32, 40))  # (sequences per minibatch, unroll)


def demonstrations(n: int, steps: int, rng: np.random.Generator) -> tuple[list, list, list]:
    """Per trajectory: observations (T, 50), actions (T, 4), precisions (T, 4, 4)."""
    obs, actions, precisions = [], [], []
    for _ in range(n):
        obs.append(rng.uniform(0.0, 5.0, size=(steps, 50)).astype(np.float32))
        actions.append(rng.normal(size=(steps, 4)).astype(np.float32))
        a = rng.normal(size=(steps, 4, 4))
        precisions.append(a @ a.transpose(0, 2, 1) + np.eye(4))
    return obs, actions, precisions


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table of one result file: ``epochs`` (each model's epoch, and vs the SNN's)."""
    measured = result["measured"]
    snn = statistics.median(measured["snn"])
    rows = ["| model | minibatch | epoch | vs the SNN epoch |", "|---|---|---|---|",
            f"| SNN, `EMTrainer` | 100 points | {snn:.2f} s | 1 |"]
    for rsnn in measured["rsnn"]:
        seconds = statistics.median(rsnn["seconds"])
        window = ("whole sequences" if rsnn["unroll"] is None
                  else f"windows of {rsnn['unroll']} steps")
        default = " (the default)" if rsnn["default"] else ""
        rows.append(f"| RSNN, `SMCEMTrainer` | {rsnn['batch']} trajectories, {window}{default} "
                    f"| {seconds:.2f} s | {seconds / snn:.2f}x |")
    note = (f"One epoch over {measured['trajectories']} trajectories x {measured['steps']} steps "
            "(50-D observations, 4-D actions, full precisions), M = 30, one CPU thread; median "
            f"of {measured['repeats']} timed epochs after a warm-up. Target: RSNN vs SNN <= "
            f"{TARGET:.0f}x.")
    return {"epochs": table(rows, note, result)}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """The SNN's epochs and each of `RSNN_SETTINGS`' (seconds of each timed epoch, after one
    warm-up epoch)."""
    rng = np.random.default_rng(args.seed)
    obs, actions, precisions = demonstrations(args.trajectories, args.steps, rng)
    flat = [np.concatenate(part) for part in (obs, actions, precisions)]
    sizes = dict(input_dim=50, output_dim=4, hidden_sizes=(20, 15), stochastic_sizes=(0, 2),
                 activation="sigmoid", output_std="learned")

    torch.manual_seed(args.seed)
    snn = SNN(**sizes)
    em = EMTrainer(n_samples=30, batch_size=100, seed=args.seed)
    measured: dict[str, Any] = {
        "trajectories": args.trajectories, "steps": args.steps, "repeats": args.repeats,
        "seed": args.seed, "rsnn": [],
        "snn": after_warm_up(lambda: em.fit(snn, *flat, epochs=1,
                                            progress=False).epoch_seconds[0], args.repeats)}
    print(f"SNN, EMTrainer, batch 100 points: {statistics.median(measured['snn']):.2f} s",
          flush=True)
    parameters = inspect.signature(SMCEMTrainer).parameters
    defaults = (parameters["batch_size"].default, parameters["unroll"].default)
    for batch, unroll in RSNN_SETTINGS:
        torch.manual_seed(args.seed)
        rsnn = RecurrentSNN(**sizes)
        smc = SMCEMTrainer(n_samples=30, batch_size=batch, unroll=unroll, seed=args.seed)

        def fit(net=rsnn, trainer=smc) -> float:
            history = trainer.fit(net, obs, actions, precisions, epochs=1, progress=False)
            return history.epoch_seconds[0]

        seconds = after_warm_up(fit, args.repeats)
        measured["rsnn"].append({"batch": batch, "unroll": unroll, "seconds": seconds,
                                 "default": (batch, unroll) == defaults})
        label = "whole sequences" if unroll is None else f"windows of {unroll}"
        print(f"RSNN, SMCEMTrainer, {batch} seqs, {label}: {statistics.median(seconds):.2f} s",
              flush=True)
    return measured


def main() -> None:
    run(benchmark_parser(__doc__, trajectories=75, steps=(130, "steps per trajectory"),
                         repeats=(3, "timed epochs (median)"), seed=0),
        "rsnn_epoch", measure, tables, torch_threads=1)


if __name__ == "__main__":
    main()
