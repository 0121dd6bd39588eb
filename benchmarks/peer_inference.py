"""Inference time per action of the peers, as ratios to the SNN's, measured in the same run.

Every model maps a quadrotor-shaped observation (50 values) to one sampled 4-D action with
the same hidden layers, on one CPU thread, without gradients:

- SNN: 2 Bernoulli units in the first hidden layer (as the pipeline), one configuration drawn
  per observation, then the Gaussian (``SNN.sample``);
- MDN: 4 components, one drawn per observation (``MDN.sample``);
- diffusion: DDIM with 16 and with 4 steps (``DiffusionModel.sample``, K = 16);
- flow: 1, 4 and 16 Euler steps (``FlowModel.sample``).

The weights are untrained (inference cost does not depend on them). Times are medians over
repeats of one call, for a batch of 1 (one env) and of 256 (per action). By default every model
is measured with hidden layers (20, 15) and again with (256, 256, 256); ``--hidden`` measures
one set of sizes instead.

    python benchmarks/peer_inference.py [--hidden 20 15] [--repeats 200]
        [--save docs/results/benchmarks/peer_inference.json]
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable
from typing import Any

import torch
from results_file import after_warm_up, benchmark_parser, run, table, timed
from torch import nn

from snn_policy import MDN, SNN, DiffusionModel, FlowModel

OBS_DIM, ACTION_DIM = 50, 4
HIDDEN = ((20, 15), (256, 256, 256))  # the hidden layers measured by default
BATCHES = (1, 256)


def seconds_per_call(act: Callable[[torch.Tensor], torch.Tensor], batch: int,
                     repeats: int) -> float:
    """Median wall-clock seconds of ``act`` on a batch of observations (after a warm-up)."""
    observations = torch.randn(batch, OBS_DIM)
    return statistics.median(after_warm_up(lambda: timed(act, observations)[1], repeats))


def models(hidden: tuple[int, ...]) -> dict[str, tuple[nn.Module, Callable]]:
    """Each model with its act function (observations -> one action each)."""
    generator = torch.Generator().manual_seed(0)
    stochastic = (2,) + (0,) * (len(hidden) - 1)
    snn = SNN(OBS_DIM, ACTION_DIM, hidden, stochastic, activation="sigmoid", output_std="learned")
    mdn = MDN(OBS_DIM, ACTION_DIM, hidden, 4)
    diffusion = DiffusionModel(OBS_DIM, ACTION_DIM, hidden)
    flow = FlowModel(OBS_DIM, ACTION_DIM, hidden)
    return {
        "SNN (2 Bernoulli units)": (snn, lambda obs: snn.sample(obs, 1, generator)),
        "MDN (4 components)": (mdn, lambda obs: mdn.sample(obs, 1, generator)),
        "diffusion, 16 DDIM steps": (diffusion, lambda obs: diffusion.sample(obs, 1, generator,
                                                                             n_steps=16)),
        "diffusion, 4 DDIM steps": (diffusion, lambda obs: diffusion.sample(obs, 1, generator,
                                                                            n_steps=4)),
        "flow, 1 Euler step": (flow, lambda obs: flow.sample(obs, 1, generator, n_steps=1)),
        "flow, 4 Euler steps": (flow, lambda obs: flow.sample(obs, 1, generator, n_steps=4)),
        "flow, 16 Euler steps": (flow, lambda obs: flow.sample(obs, 1, generator, n_steps=16)),
    }


def model_rows(hidden: tuple[int, ...], repeats: int) -> list[dict[str, Any]]:
    """Per model: its parameters and the median seconds per action at each batch.

    Returns:
        ``[{"model": name, "parameters": n, "seconds_per_action": {str(batch): s}}, ...]``,
        the SNN first.
    """
    rows = []
    with torch.no_grad():
        for name, (model, act) in models(hidden).items():
            model.eval()
            rows.append({"model": name, "parameters": sum(p.numel() for p in model.parameters()),
                         "seconds_per_action": {str(b): seconds_per_call(act, b, repeats) / b
                                                for b in BATCHES}})
    return rows


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table of one result file: ``ratios`` (each model's time per action vs the SNN's,
    per hidden layers and batch)."""
    measured = result["measured"]
    sizes = measured["sizes"]
    batches = sorted(sizes[0]["models"][0]["seconds_per_action"], key=int)
    header = "| model | " + " | ".join(
        f"hidden {tuple(size['hidden'])}, batch {b}" if i == 0 else f"batch {b}"
        for size in sizes for i, b in enumerate(batches)) + " |"
    rows = [header, "|---|" + "---|" * (len(sizes) * len(batches))]
    for i, row in enumerate(sizes[0]["models"]):
        cells = []
        for size in sizes:
            times = size["models"][i]["seconds_per_action"]
            snn = size["models"][0]["seconds_per_action"]
            cells += [f"1 ({1e6 * snn[b]:.3g} us)" if i == 0 else f"{times[b] / snn[b]:.3g}x"
                      for b in batches]
        rows.append(f"| {row['model']} | " + " | ".join(cells) + " |")
    note = (f"Time per sampled action as a ratio to the SNN's in the same run (in brackets: the "
            f"SNN's), observation {OBS_DIM} -> action {ACTION_DIM}, one CPU thread, without "
            f"gradients; median of {measured['repeats']} calls (a batch of {batches[-1]}: per "
            f"action).")
    return {"ratios": table(rows, note, result)}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Every model's rows (`model_rows`) per set of hidden layers."""
    torch.manual_seed(0)
    measured: dict[str, Any] = {"repeats": args.repeats, "sizes": []}
    for hidden in HIDDEN if args.hidden is None else (tuple(args.hidden),):
        rows = model_rows(hidden, args.repeats)
        measured["sizes"].append({"hidden": hidden, "models": rows})
        print(f"hidden {hidden}: " + ", ".join(
            f"{row['model']} {1e6 * row['seconds_per_action']['1']:.0f} us" for row in rows),
            flush=True)
    return measured


def main() -> None:
    parser = benchmark_parser(__doc__, repeats=(200, "timed calls (median)"))
    parser.add_argument("--hidden", type=int, nargs="+",
                        help="hidden layer sizes of every model (default: (20, 15), then "
                             "(256, 256, 256))")
    run(parser, "peer_inference", measure, tables, torch_threads=1)


if __name__ == "__main__":
    main()
