"""Time of one generalized-EM epoch: SNN (M = 30) vs MLP, and vs a per-sample loop.

All three are trained by the same ``EMTrainer`` on the same data, in one run, on one CPU thread:

- MLP: the same layers with no stochastic units (one configuration: maximum likelihood);
- SNN: M = 30 importance samples per data point as a tensor dimension, minibatches of 100;
- per-sample loop: the SNN with batch size 1 (the authors' scheme: each input tiled M times).

Two problems: the paper's synthetic 1-D benchmark (hidden 32, 36, 32; 4 Bernoulli units) and a
policy-shaped one like the quadrotor demonstrations (40-D observations, 4-D actions with full
per-sample precisions, hidden 20, 15 with 2 Bernoulli units). Targets: SNN epoch within 3x of
the MLP epoch, and more than 20x faster than the per-sample loop.

    python benchmarks/em_epoch.py [--points 1000] [--repeats 5]
        [--save docs/results/benchmarks/em_epoch.json]
"""

from __future__ import annotations

import argparse
import statistics
from typing import Any

import numpy as np
import torch
from results_file import after_warm_up, benchmark_parser, run, table

from snn_policy import SNN, EMTrainer

TARGET_SNN_VS_MLP = 3.0  # the SNN epoch at most this many MLP epochs
TARGET_LOOP_VS_SNN = 20.0  # the per-sample loop's epoch more than this many SNN epochs


def epoch_seconds(net: SNN, trainer: EMTrainer, data: tuple, repeats: int) -> list[float]:
    """Wall-clock seconds of each of ``repeats`` timed epochs (after one warm-up epoch).

    Each timed epoch is the first of a two-epoch run, so for a stochastic network it is an
    annealed epoch (its likelihood factors recomputed for the epoch's scale), the dearer kind.
    """
    inputs, targets, precisions = data

    def fit(epochs: int) -> list[float]:
        return trainer.fit(net, inputs, targets, precisions, epochs=epochs,
                           progress=False).epoch_seconds

    return after_warm_up(lambda: fit(2)[0], repeats, warm_up=lambda: fit(1))


def synthetic_problem(n: int, rng: np.random.Generator) -> tuple:
    y = rng.uniform(0.0, 1.0, size=(n, 1))
    x = y + 0.3 * np.sin(2 * np.pi * y) + rng.uniform(-0.1, 0.1, size=(n, 1))
    return x.astype(np.float32), y.astype(np.float32), None


def policy_problem(n: int, rng: np.random.Generator) -> tuple:
    obs = rng.uniform(0.0, 5.0, size=(n, 40)).astype(np.float32)
    actions = rng.normal(size=(n, 4)).astype(np.float32)
    a = rng.normal(size=(n, 4, 4))
    precisions = a @ a.transpose(0, 2, 1) + np.eye(4)
    return obs, actions, precisions


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Both problems' epochs: the MLP's, the SNN's and the per-sample loop's."""
    rng = np.random.default_rng(args.seed)
    problems = {
        "synthetic 1-D (hidden 32, 36, 32; 4 Bernoulli units)": (
            synthetic_problem(args.points, rng),
            dict(input_dim=1, output_dim=1, hidden_sizes=(32, 36, 32)),
            (0, 4, 0),
        ),
        "policy-shaped (40 -> 4, full precision matrices; hidden 20, 15; 2 Bernoulli units)": (
            policy_problem(args.points, rng),
            dict(input_dim=40, output_dim=4, hidden_sizes=(20, 15)),
            (0, 2),
        ),
    }
    batched = EMTrainer(n_samples=30, batch_size=100, seed=args.seed)
    per_sample = EMTrainer(n_samples=30, batch_size=1, seed=args.seed)
    loop_repeats = 1
    print(f"One EM epoch over {args.points} points, 1 CPU thread, median of {args.repeats} "
          f"(per-sample loop: {loop_repeats} epoch)")
    measured: dict[str, Any] = {"points": args.points, "repeats": args.repeats,
                                "loop_repeats": loop_repeats, "seed": args.seed, "problems": []}
    for name, (data, sizes, stochastic) in problems.items():
        torch.manual_seed(args.seed)
        mlp = SNN(**sizes, stochastic_sizes=(0,) * len(stochastic), activation="tanh",
                  output_std="learned")
        snn = SNN(**sizes, stochastic_sizes=stochastic, activation="tanh", output_std="learned")
        times = {"mlp": epoch_seconds(mlp, batched, data, args.repeats),
                 "snn": epoch_seconds(snn, batched, data, args.repeats),
                 "loop": epoch_seconds(snn, per_sample, data, loop_repeats)}
        print(f"  {name}: " + ", ".join(f"{key} {1e3 * statistics.median(seconds):.1f} ms"
                                        for key, seconds in times.items()), flush=True)
        measured["problems"].append({"problem": name, **sizes, "stochastic_sizes": stochastic,
                                     **times})
    return measured


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table of one result file: ``epochs`` (per problem, the three epochs' times)."""
    measured = result["measured"]
    rows = ["| problem | MLP epoch | SNN epoch | SNN vs MLP | per-sample loop epoch "
            "| loop vs SNN |", "|---|---|---|---|---|---|"]
    for problem in measured["problems"]:
        mlp, snn, loop = (statistics.median(problem[k]) for k in ("mlp", "snn", "loop"))
        rows.append(f"| {problem['problem']} | {1e3 * mlp:.1f} ms | {1e3 * snn:.1f} ms | "
                    f"{snn / mlp:.2f}x | {1e3 * loop:,.0f} ms | {loop / snn:.0f}x |")
    note = (f"One EM epoch over {measured['points']} points, M = 30, one CPU thread; median of "
            f"{measured['repeats']} timed epochs after a warm-up (the per-sample loop: "
            f"{measured['loop_repeats']}). Targets: SNN vs MLP <= {TARGET_SNN_VS_MLP:.0f}x, "
            f"loop vs SNN > {TARGET_LOOP_VS_SNN:.0f}x.")
    return {"epochs": table(rows, note, result)}


def main() -> None:
    run(benchmark_parser(__doc__, points=(1000, "data points per epoch"),
                         repeats=(5, "timed epochs (median)"), seed=0),
        "em_epoch", measure, tables, torch_threads=1)


if __name__ == "__main__":
    main()
