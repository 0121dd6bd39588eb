"""Which SNN layout serves data nobody tuned it for? Chosen on one suite, held out on another.

A layout is where the Bernoulli units sit, how many there are, the activation and the output
std (one learned std, or a std predicted per configuration). Each candidate trains on data
shapes that users bring, each family drawn with two sets of parameters: a selection set, on
which the layout is chosen, and a held-out set, on which it is reported. Every fit is the
library's defaults but the layout: `SNNPolicy`'s hidden layers (20, 15), ``EMTrainer()``, 100
epochs, 2,000 points, scored on 4,000 held-out points. The reference is an MDN of the same
hidden layers and activation with as many components as the SNN has configurations.

A cell (family, parameters, seed) passes when the SNN is within 0.1 nats per point of its MDN,
puts under 5% of its samples off every mode (farther than 4 of that mode's stds) and, where
the modes' weights are known, misses none by more than 0.15. The rule: the layout passing the
most selection cells wins; ties go to the higher mean of (SNN - MDN) nats.

    python benchmarks/snn_defaults.py               # select, then hold out (about 40 minutes)
    python benchmarks/snn_defaults.py --save docs/results/benchmarks/snn_defaults.json
    python benchmarks/snn_defaults.py --seeds 1 --layouts paper first3   # a smoke run
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from results_file import benchmark_parser, machine_line, run
from tqdm.auto import tqdm

from snn_policy import MDN, SNN, EMTrainer

HIDDEN = (20, 15)  # SNNPolicy's default hidden layers
EPOCHS, N_TRAIN, N_TEST = 100, 2000, 4000
NOISE = 0.03  # a mode's std where the family does not say otherwise
PASS_GAP, PASS_OFF, PASS_SHARE = 0.1, 0.05, 0.15
TEST_SEED_OFFSET = 10_000


@dataclass(frozen=True)
class Layout:
    """A candidate: Bernoulli units per hidden layer, activation, output std."""

    stochastic: tuple[int, ...]
    activation: str
    output_std: str

    @property
    def components(self) -> int:
        return 2 ** sum(self.stochastic)


LAYOUTS = {
    "paper": Layout((0, 2), "sigmoid", "learned"),  # SNNPolicy's default until this script
    "first2": Layout((2, 0), "tanh", "predicted"),
    "first3": Layout((3, 0), "tanh", "predicted"),
    "first4": Layout((4, 0), "tanh", "predicted"),
    "first3-learned": Layout((3, 0), "tanh", "learned"),
    "first3-sigmoid": Layout((3, 0), "sigmoid", "predicted"),
}


@dataclass(frozen=True)
class Mixture:
    """A conditional Gaussian mixture p(y|x), x uniform on [-1, 1].

    Attributes:
        centres: ``x (n, 1) -> (n, K, d)`` the modes' means.
        stds: ``(K,)`` the modes' stds (isotropic).
        weights: ``(K,)`` the modes' probabilities.
        shares: whether the weights are the modes' shares to report (not where modes meet).
    """

    centres: Callable[[np.ndarray], np.ndarray]
    stds: tuple[float, ...]
    weights: tuple[float, ...]
    shares: bool = True

    def draw(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        x = rng.uniform(-1.0, 1.0, (n, 1))
        c = self.centres(x)
        pick = rng.choice(len(self.weights), n, p=self.weights)
        noise = np.array(self.stds)[pick, None] * rng.standard_normal((n, c.shape[2]))
        return x.astype(np.float32), (c[np.arange(n), pick] + noise).astype(np.float32)

    def log_density(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        c, s, d = self.centres(x), np.array(self.stds), y.shape[1]
        sq = ((y[:, None, :] - c) ** 2).sum(-1) / s**2
        log_k = np.log(self.weights) - d * np.log(s * math.sqrt(2 * math.pi)) - 0.5 * sq
        return np.logaddexp.reduce(log_k, axis=1)

    def modes(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per sample: off every mode (farther than 4 of its stds), and its nearest mode."""
        scaled = np.sqrt(((y[:, None, :] - self.centres(x)) ** 2).sum(-1)) / np.array(self.stds)
        return scaled.min(axis=1) > 4.0, scaled.argmin(axis=1)


def _fixed(points: list[list[float]]) -> Callable[[np.ndarray], np.ndarray]:
    return lambda x: np.repeat(np.array(points, float)[None], len(x), axis=0)


def _branching(gap: float, split: float) -> Callable[[np.ndarray], np.ndarray]:
    """One mode (0) below ``split``, two at +-gap/2 above it: an obstacle ahead."""
    def centres(x: np.ndarray) -> np.ndarray:
        half = np.where(x[:, :1] > split, gap / 2, 0.0)
        return np.stack([-half, half], axis=1)
    return centres


def _curves(offset: float, amplitude: float, frequency: float
            ) -> Callable[[np.ndarray], np.ndarray]:
    def centres(x: np.ndarray) -> np.ndarray:
        base = amplitude * np.sin(frequency * math.pi * x[:, :1])
        return np.stack([base - offset, base + offset], axis=1)
    return centres


def _one_curve(f: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    return lambda x: f(x[:, :1])[:, None, :]


#: family -> split -> its mixture. The held-out parameters are none of the selection ones.
FAMILIES: dict[str, dict[str, Mixture]] = {
    "branching": {"selection": Mixture(_branching(1.2, 0.0), (NOISE,) * 2, (0.5, 0.5), False),
                  "held_out": Mixture(_branching(0.8, 0.4), (NOISE,) * 2, (0.5, 0.5), False)},
    "unequal_noise": {"selection": Mixture(_fixed([[-0.5], [0.5]]), (0.03, 0.12), (0.5, 0.5)),
                      "held_out": Mixture(_fixed([[-0.4], [0.6]]), (0.02, 0.15), (0.5, 0.5))},
    "modes_2d": {"selection": Mixture(_fixed([[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5],
                                              [0.5, 0.5]]), (NOISE,) * 4, (0.25,) * 4),
                 "held_out": Mixture(_fixed([[0.0, 0.6], [-0.52, -0.3], [0.52, -0.3]]),
                                     (NOISE,) * 3, (1 / 3,) * 3)},
    "curves": {"selection": Mixture(_curves(0.4, 0.5, 1.0), (NOISE,) * 2, (0.5, 0.5)),
               "held_out": Mixture(_curves(0.3, 0.3, 2.0), (NOISE,) * 2, (0.5, 0.5))},
    "unequal_weights": {"selection": Mixture(_fixed([[-0.5], [0.5]]), (NOISE,) * 2, (0.7, 0.3)),
                        "held_out": Mixture(_fixed([[-0.3], [0.6]]), (NOISE,) * 2, (0.8, 0.2))},
    "one_mode": {"selection": Mixture(_one_curve(lambda x: 0.5 * np.sin(2 * x)), (0.05,), (1.0,)),
                 "held_out": Mixture(_one_curve(lambda x: x**2 - 0.4), (0.05,), (1.0,))},
}


def run_cell(mixture: Mixture, layout: Layout, method: str, seed: int) -> dict[str, Any]:
    """Train one model (the SNN of ``layout``, or its MDN) on one draw; score it held out."""
    x, y = mixture.draw(N_TRAIN, np.random.default_rng(seed))
    xt, yt = mixture.draw(N_TEST, np.random.default_rng(TEST_SEED_OFFSET + seed))
    torch.manual_seed(seed)
    model: SNN | MDN
    if method == "SNN":
        model = SNN(1, y.shape[1], HIDDEN, layout.stochastic, activation=layout.activation,
                    output_std=layout.output_std)
    else:
        model = MDN(1, y.shape[1], HIDDEN, layout.components, activation=layout.activation)
    trainer = EMTrainer(seed=seed)
    start = time.perf_counter()
    trainer.fit(model, x, y, epochs=EPOCHS, progress=False, normalize_inputs=True)
    seconds = time.perf_counter() - start
    with torch.no_grad():
        samples = model.sample(torch.as_tensor(xt), 1,
                               generator=torch.Generator().manual_seed(seed))[0].numpy()
    off, mode = mixture.modes(xt, samples)
    shares = ([float(np.mean(mode[~off] == k)) for k in range(len(mixture.weights))]
              if mixture.shares and (~off).any() else [])
    return {"nats": trainer.evaluate(model, xt, yt),
            "true": float(mixture.log_density(xt, yt).mean()), "off": float(off.mean()),
            "shares": shares, "seconds": seconds}


def passes(snn: dict[str, Any], mdn: dict[str, Any], weights: tuple[float, ...]) -> bool:
    """Whether an SNN cell passes against its MDN (see the module docs)."""
    share_error = max((abs(a - b) for a, b in zip(snn["shares"], weights, strict=True)),
                      default=0.0) if snn["shares"] else 0.0
    return (snn["nats"] - mdn["nats"] >= -PASS_GAP and snn["off"] < PASS_OFF
            and share_error <= PASS_SHARE)


def run_split(split: str, layouts: list[str], seeds: int) -> dict[str, Any]:
    """Every layout's SNN and its MDN on every family of ``split``, over ``seeds`` seeds."""
    measured: dict[str, Any] = {}
    mdns: dict[tuple[str, int, str], list[dict[str, Any]]] = {}
    jobs = [(name, family) for name in layouts for family in FAMILIES]
    for name, family in tqdm(jobs, desc=split):
        layout, mixture = LAYOUTS[name], FAMILIES[family][split]
        key = (family, layout.components, layout.activation)
        if key not in mdns:
            mdns[key] = [run_cell(mixture, layout, "MDN", s) for s in range(seeds)]
        snns = [run_cell(mixture, layout, "SNN", s) for s in range(seeds)]
        measured.setdefault(name, {})[family] = {
            "SNN": snns, "MDN": mdns[key],
            "passes": [passes(s, m, mixture.weights) for s, m in zip(snns, mdns[key],
                                                                     strict=True)]}
    return measured


def score(entry: dict[str, Any]) -> tuple[int, float]:
    """A layout's cells passed and its mean (SNN - MDN) nats, over one split's families."""
    cells = [c for family in entry.values() for c in family["passes"]]
    gaps = [s["nats"] - m["nats"] for family in entry.values()
            for s, m in zip(family["SNN"], family["MDN"], strict=True)]
    return sum(cells), float(np.mean(gaps))


def choose(selection: dict[str, Any]) -> str:
    """The rule: most selection cells passed, then the higher mean gap to the MDN."""
    return max(selection, key=lambda name: score(selection[name]))


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Select on the selection suite, then report the chosen layout and the paper's held out."""
    selection = run_split("selection", args.layouts, args.seeds)
    chosen = choose(selection)
    reported = sorted({chosen, "paper"} & set(args.layouts), key=args.layouts.index)
    return {"seeds": args.seeds, "chosen": chosen, "selection": selection,
            "held_out": run_split("held_out", reported, args.seeds)}


def _split_table(entry: dict[str, Any], seeds: int) -> list[str]:
    """One split's rows: a layout per row, each family's passes and mean gap to the MDN."""
    families = list(FAMILIES)
    rows = ["| layout | units, activation, std | " + " | ".join(f.replace("_", " ")
                                                             for f in families)
            + " | cells passed | mean minus the MDN, nats |",
            "|---|---|" + "---|" * (len(families) + 2)]
    for name, layout_entry in entry.items():
        layout = LAYOUTS[name]
        cells = []
        for family in families:
            f = layout_entry[family]
            gap = np.mean([s["nats"] - m["nats"] for s, m in zip(f["SNN"], f["MDN"],
                                                                 strict=True)])
            off = np.mean([s["off"] for s in f["SNN"]])
            cells.append(f"{sum(f['passes'])}/{seeds} ({gap:+.2f}, {off:.0%} off)")
        passed, mean_gap = score(layout_entry)
        rows.append(f"| {name} | {layout.stochastic}, {layout.activation}, {layout.output_std} "
                    f"| " + " | ".join(cells) + f" | {passed}/{seeds * len(families)} | "
                    f"{mean_gap:+.3f} |")
    return rows


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' tables: ``selection`` (every candidate) and ``held-out`` (the chosen layout
    and the paper's)."""
    measured, line = result["measured"], machine_line(result)
    seeds = measured["seeds"]
    legend = (f"Each cell: seeds passing of {seeds} (mean SNN minus MDN nats per point, mean "
              "share of samples off every mode). ")
    return {
        "selection": "\n".join(_split_table(measured["selection"], seeds)) + "\n\n" + legend
                     + f"Chosen by the rule: {measured['chosen']}. {line}\n",
        "held-out": "\n".join(_split_table(measured["held_out"], seeds)) + "\n\n" + legend
                    + f"Held-out parameters of every family. {line}\n",
    }


def main() -> None:
    parser = benchmark_parser(__doc__, seeds=(3, "seeds 0..N-1 of every family"))
    parser.add_argument("--layouts", nargs="+", default=list(LAYOUTS), choices=list(LAYOUTS))
    run(parser, "snn_defaults", measure, tables, torch_threads=1)


if __name__ == "__main__":
    main()
