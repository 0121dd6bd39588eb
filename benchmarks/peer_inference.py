"""Inference time per action of the peers, as ratios to the SNN's, measured in the same run.

Every model maps a quadrotor-shaped observation (50 values) to one sampled 4-D action with
the same hidden layers, on one CPU thread, without gradients:

- SNN: 2 Bernoulli units in the first hidden layer (as the pipeline), one configuration drawn
  per observation, then the Gaussian (``SNN.sample``);
- MDN: 4 components, one drawn per observation (``MDN.sample``);
- diffusion: DDIM with 16 and with 4 steps (``DiffusionModel.sample``, K = 16);
- flow: 1, 4 and 16 Euler steps (``FlowModel.sample``).

The weights are untrained (inference cost does not depend on them). Times are medians over
repeats of one call, for a batch of 1 (one env) and of 256 (per action).

    python benchmarks/peer_inference.py [--hidden 20 15] [--repeats 200]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn

from snn_policy import MDN, SNN, DiffusionModel, FlowModel

OBS_DIM, ACTION_DIM = 50, 4


def seconds_per_call(act: Callable[[torch.Tensor], torch.Tensor], batch: int,
                     repeats: int) -> float:
    """Median wall-clock seconds of ``act`` on a batch of observations (after a warm-up)."""
    observations = torch.randn(batch, OBS_DIM)
    act(observations)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        act(observations)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def models(hidden: tuple[int, ...]) -> dict[str, tuple[nn.Module, Callable]]:
    """Each model with its act function (observations -> one action each)."""
    generator = torch.Generator().manual_seed(0)
    stochastic = (2,) + (0,) * (len(hidden) - 1)
    snn = SNN(OBS_DIM, ACTION_DIM, hidden, stochastic)
    mdn = MDN(OBS_DIM, ACTION_DIM, hidden, 4)
    diffusion = DiffusionModel(OBS_DIM, ACTION_DIM, hidden)
    flow = FlowModel(OBS_DIM, ACTION_DIM, hidden)
    return {
        "SNN": (snn, lambda obs: snn.sample(obs, 1, generator)),
        "MDN": (mdn, lambda obs: mdn.sample(obs, 1, generator)),
        "diffusion, 16 DDIM steps": (diffusion, lambda obs: diffusion.sample(obs, 1, generator,
                                                                             n_steps=16)),
        "diffusion, 4 DDIM steps": (diffusion, lambda obs: diffusion.sample(obs, 1, generator,
                                                                            n_steps=4)),
        "flow, 1 Euler step": (flow, lambda obs: flow.sample(obs, 1, generator, n_steps=1)),
        "flow, 4 Euler steps": (flow, lambda obs: flow.sample(obs, 1, generator, n_steps=4)),
        "flow, 16 Euler steps": (flow, lambda obs: flow.sample(obs, 1, generator, n_steps=16)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[20, 15],
                        help="hidden layer sizes of every model")
    parser.add_argument("--repeats", type=int, default=200, help="timed calls (median)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    hidden = tuple(args.hidden)
    timings = {}
    with torch.no_grad():
        for name, (model, act) in models(hidden).items():
            model.eval()
            parameters = sum(p.numel() for p in model.parameters())
            timings[name] = (parameters, seconds_per_call(act, 1, args.repeats),
                             seconds_per_call(act, 256, args.repeats) / 256)
    print(f"Inference per action, obs {OBS_DIM} -> action {ACTION_DIM}, hidden {hidden}, "
          f"1 CPU thread, median of {args.repeats} calls")
    header = (f"{'model':<26} {'params':>7} {'batch 1 us':>11} {'/SNN':>7} "
              f"{'batch 256 us':>13} {'/SNN':>7}")
    print(header)
    print("-" * len(header))
    _, snn_one, snn_many = timings["SNN"]
    for name, (parameters, one, many) in timings.items():
        print(f"{name:<26} {parameters:>7} {1e6 * one:11.1f} {one / snn_one:6.2f}x "
              f"{1e6 * many:13.2f} {many / snn_many:6.2f}x")


if __name__ == "__main__":
    main()
