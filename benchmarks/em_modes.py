"""Does EM find the modes by itself? One-to-many probes with known densities, defaults only.

Each probe draws training and held-out data from a conditional density p(y|x) that is known
exactly, trains an SNN and an MDN of the same mixture size with ``EMTrainer()``'s defaults (only
the learning rate, batch size and epochs of a plain run are set; each probe's layers, epochs,
the SNN's output std and both models' output covariance are its own, chosen on validation
draws), and reports per seed:

- held-out log-likelihood, nats per point, against the true density's (exact for the models:
  their configurations are enumerated);
- the share of samples between the modes: farther than 4 noise stds from every mode (the ring:
  from the circle; the inverse problem: outside the support of p(y|x), with a 0.05 margin);
- each mode's share of the samples on a mode (the ring: its quadrants), against its true share.

The recurrent probe draws a side once per 20-step sequence with nothing in the observation, so
only a state can keep it: a ``RecurrentSNNPolicy`` trained by ``SMCEMTrainer()`` is rolled out
and counted as keeping its mode when every action of the rollout has the sign of the first.

    python benchmarks/em_modes.py                 # every probe, 5 seeds (about 25 minutes)
    python benchmarks/em_modes.py --save docs/results/benchmarks/em_modes.json  # the docs' table
    python benchmarks/em_modes.py --probes two_modes four_modes --seeds 2
    python benchmarks/em_modes.py --probes inverse --split validation --stochastic 0 4 0
    python benchmarks/em_modes.py --probes ring --fan-out-std none --lr-schedule constant \
        --output-std learned --output-covariance diagonal --hidden 16 16 --activation sigmoid \
        --epochs 60   # as first run
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from results_file import benchmark_parser, machine_line, print_tables, save
from scipy.optimize import minimize
from tqdm.auto import tqdm

from snn_policy import MDN, SNN, EMTrainer, RecurrentSNNPolicy, SMCEMTrainer
from snn_policy.training import LR_SCHEDULES, check_fan_out_std

NOISE = 0.03  # std of every point mode, target units
FAIL_GAP = 0.1  # a seed fails more than this many nats below the MDN, ...
FAIL_BETWEEN = 0.05  # ... or with this share of its samples or more between the modes, ...
FAIL_SHARE = 0.15  # ... or a mode's share this far from its true share
FAIL_KEEP = 0.9  # the sequence probe: a seed fails keeping its side in fewer rollouts
RING_NOISE = 0.05


@dataclass(frozen=True)
class Probe:
    """A one-to-many data set with a known density.

    Attributes:
        draw: ``(n, rng) -> (x (n, 1), y (n, d))``.
        log_density: ``(x, y) -> log p(y|x)`` per point, ``(n,)``.
        modes: ``(x, y_samples) -> (between (n,) bool, mode index (n,) int or None)``.
        shares: the true share of each mode (empty: none reported).
        hidden: hidden layers of both models.
        stochastic: Bernoulli units per hidden layer of the SNN; the MDN gets 2^k components.
        epochs: training epochs.
        activation: of the deterministic units of both models.
        output_std: the SNN's ``output_std`` (the MDN's is always ``"predicted"``).
        output_covariance: both models' ``output_covariance``, ``"diagonal"`` or ``"full"``.
    """

    draw: Callable[[int, np.random.Generator], tuple[np.ndarray, np.ndarray]]
    log_density: Callable[[np.ndarray, np.ndarray], np.ndarray]
    modes: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None]]
    shares: tuple[float, ...]
    hidden: tuple[int, ...] = (16, 16)
    stochastic: tuple[int, ...] = (0, 2)
    epochs: int = 60
    activation: str = "sigmoid"
    output_std: str = "learned"
    output_covariance: str = "diagonal"


def point_modes(centres: Callable[[np.ndarray], np.ndarray],
                weights: tuple[float, ...] | None = None) -> tuple[Callable, Callable]:
    """Density and mode assignment of Gaussian modes at ``centres(x)`` (n, K).

    ``weights``: the modes' probabilities (K,); None: equal.
    """

    log_weights = None if weights is None else np.log(np.array(weights))

    def log_density(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        c = centres(x)
        sq = (y - c) ** 2 / NOISE**2
        weighted = -0.5 * sq if log_weights is None else -0.5 * sq + log_weights
        equal = math.log(c.shape[1]) if log_weights is None else 0.0  # equal weights: 1 / K
        return (np.logaddexp.reduce(weighted, axis=1) - equal
                - math.log(NOISE * math.sqrt(2 * math.pi)))

    def modes(x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        distance = np.abs(s - centres(x))
        return distance.min(axis=1) > 4 * NOISE, distance.argmin(axis=1)

    return log_density, modes


def uninformative(n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-0.05, 0.05, (n, 1))


def fixed(levels: list[float]) -> Callable[[np.ndarray], np.ndarray]:
    return lambda x: np.repeat(np.array([levels]), len(x), axis=0)


def moving_centres(x: np.ndarray) -> np.ndarray:
    base = 0.5 * np.sin(math.pi * x[:, 0])
    return np.stack([base - 0.4, base + 0.4], axis=1)


def draw_points(centres: Callable[[np.ndarray], np.ndarray], x_draw: Callable,
                weights: tuple[float, ...] | None = None) -> Callable:
    """Draws of the modes at ``centres(x)``, each picked with its weight (None: equal)."""

    def draw(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        x = x_draw(n, rng)
        c = centres(x)
        pick = (rng.integers(0, c.shape[1], n) if weights is None
                else rng.choice(c.shape[1], n, p=weights))
        return x, (c[np.arange(n), pick] + NOISE * rng.standard_normal(n))[:, None]
    return draw


def ring_draw(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    angle = rng.uniform(0, 2 * math.pi, n)
    y = np.stack([np.cos(angle), np.sin(angle)], 1) + RING_NOISE * rng.standard_normal((n, 2))
    return uninformative(n, rng), y


def ring_log_density(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    angles = np.linspace(0, 2 * math.pi, 721)[:-1]  # the circle, as a fine mixture
    c = np.stack([np.cos(angles), np.sin(angles)], 1)
    sq = ((y[:, None, :] - c[None]) ** 2).sum(-1) / RING_NOISE**2
    return (np.logaddexp.reduce(-0.5 * sq, axis=1) - math.log(len(angles))
            - 2 * math.log(RING_NOISE * math.sqrt(2 * math.pi)))


def ring_ceiling(n_points: int, y: np.ndarray) -> float:
    """Mean log-likelihood of ``y`` (n, 2) under the best ring of equal-weight points, one std.

    ``n_points`` Gaussians evenly spaced on a circle, with equal weights and one std per axis
    shared by all (what an SNN whose Bernoulli units are fair coins and whose std is learned
    puts on the ring at best, up to the points' spacing: free positions gain about 0.01 nats),
    radius, rotation and stds fitted to ``y`` by Nelder-Mead.
    """
    steps = 2 * math.pi * np.arange(n_points) / n_points

    def negative(params: np.ndarray) -> float:
        radius, phase, log_std = params[0], params[1], params[2:]
        centres = radius * np.stack([np.cos(steps + phase), np.sin(steps + phase)], 1)
        z = (y[:, None, :] - centres[None]) / np.exp(log_std)
        log_p = (np.logaddexp.reduce(-0.5 * (z**2).sum(-1), axis=1) - math.log(n_points)
                 - log_std.sum() - math.log(2 * math.pi))
        return -float(log_p.mean())

    # the best of a few starting rotations: the likelihood is periodic in the phase
    fits = [minimize(negative, np.array([1.0, phase, math.log(0.2), math.log(0.2)]),
                     method="Nelder-Mead")
            for phase in np.linspace(0, 2 * math.pi / n_points, 4, endpoint=False)]
    return -min(float(fit.fun) for fit in fits)


def ring_modes(x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    radius = np.sqrt((s**2).sum(1))
    quadrant = ((np.arctan2(s[:, 1], s[:, 0]) + math.pi) // (math.pi / 2)).astype(int) % 4
    return np.abs(radius - 1) > 4 * RING_NOISE, quadrant


def inverse_draw(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Bishop's inverse problem (the paper's Figure 2): predict y from x."""
    y = rng.uniform(0.0, 1.0, (n, 1))
    return y + 0.3 * np.sin(2 * np.pi * y) + rng.uniform(-0.1, 0.1, (n, 1)), y


def inverse_log_density(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    grid = np.linspace(0.0, 1.0, 20001)
    f = grid + 0.3 * np.sin(2 * np.pi * grid)
    width = np.concatenate([(np.abs(chunk - f[None]) <= 0.1).mean(axis=1)
                            for chunk in np.array_split(x, 50)])
    return -np.log(width)


def inverse_modes(x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, None]:
    g = s + 0.3 * np.sin(2 * np.pi * s)
    outside = (np.abs(x - g) > 0.15) | (s < -0.05) | (s > 1.05)
    return outside[:, 0], None


def make_probes() -> dict[str, Probe]:
    """The probes by name."""
    two, four = [-0.5, 0.5], [-0.75, -0.25, 0.25, 0.75]
    probes = {}
    for name, centres, x_draw in (("two_modes", fixed(two), uninformative),
                                  ("four_modes", fixed(four), uninformative),
                                  ("moving_modes", moving_centres,
                                   lambda n, rng: rng.uniform(-1, 1, (n, 1)))):
        log_density, modes = point_modes(centres)
        k = centres(np.zeros((1, 1))).shape[1]
        # modes that move with x need longer training (60 epochs: both models 0.5-0.8 nats short)
        epochs = 200 if name == "moving_modes" else 60
        probes[name] = Probe(draw_points(centres, x_draw), log_density, modes, (1 / k,) * k,
                             epochs=epochs)
    # Unequal weights, which a factorized Bernoulli prior must reach by grouping
    # configurations: its units and epochs were chosen on validation draws (docs/em.md).
    unequal, levels = (0.5, 0.3, 0.2), fixed([-0.6, 0.0, 0.6])
    log_density, modes = point_modes(levels, unequal)
    probes["unequal_modes"] = Probe(draw_points(levels, uninformative, unequal), log_density,
                                    modes, unequal, stochastic=(3, 0), epochs=200)
    # The ring's and the inverse problem's layers, epochs and SNN std were chosen on
    # validation draws (docs/em.md): a std per configuration, as the MDN's components have,
    # and on the ring a full covariance per configuration (and per MDN component).
    probes["ring"] = Probe(ring_draw, ring_log_density, ring_modes, (0.25,) * 4,
                           hidden=(32, 32), stochastic=(3, 0), epochs=200, activation="tanh",
                           output_std="predicted", output_covariance="full")
    probes["inverse"] = Probe(inverse_draw, inverse_log_density, inverse_modes, (),
                              hidden=(32, 36, 32), stochastic=(4, 0, 0), epochs=600,
                              activation="tanh", output_std="predicted")
    return probes


HELD_OUT_SEEDS = {"test": 10_000, "validation": 20_000}  # offsets of the held-out draws' seeds


def run_probe(probe: Probe, method: str, seed: int, n_train: int = 2000,
              split: str = "test", **trainer_options: Any) -> dict[str, float]:
    """Train one model on one draw; its held-out nats, between-mode share and mode shares.

    ``split``: the held-out points are the test draw, or a validation draw of their own to
    choose settings on. ``trainer_options``: `EMTrainer`'s, for both models, over ``lr=3e-3,
    batch_size=100``.
    """
    rng = np.random.default_rng(seed)
    x, y = (a.astype(np.float32) for a in probe.draw(n_train, rng))
    held_out = np.random.default_rng(HELD_OUT_SEEDS[split] + seed)
    xt, yt = (a.astype(np.float32) for a in probe.draw(4000, held_out))
    torch.manual_seed(seed)
    d = y.shape[1]
    if method == "SNN":
        model: SNN | MDN = SNN(1, d, probe.hidden, probe.stochastic,
                               activation=probe.activation, output_std=probe.output_std,
                               output_covariance=probe.output_covariance)
    else:
        model = MDN(1, d, probe.hidden, 2 ** sum(probe.stochastic), activation=probe.activation,
                    output_covariance=probe.output_covariance)
    trainer = EMTrainer(**{"lr": 3e-3, "batch_size": 100, "seed": seed, **trainer_options})
    start = time.perf_counter()
    trainer.fit(model, x, y, epochs=probe.epochs, progress=False, normalize_inputs=True)
    seconds = time.perf_counter() - start
    nats = trainer.evaluate(model, xt, yt)
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        samples = model.sample(torch.as_tensor(xt), 1, generator=generator)[0].numpy()
    between, mode = probe.modes(xt, samples)
    on = ~between
    shares = [float(np.mean(mode[on] == j)) for j in range(len(probe.shares))] if (
        mode is not None and on.any()) else []
    return {"nats": nats, "true": float(probe.log_density(xt, yt).mean()),
            "between": float(between.mean()), "shares": shares, "seconds": seconds}


def sequence_probe(seed: int, n_train: int = 200, steps: int = 20, epochs: int = 60,
                   **trainer_options: Any) -> dict[str, float]:
    """Recurrent SNN on sides drawn once per sequence; the share of rollouts keeping it."""
    rng = np.random.default_rng(seed)
    side = np.where(rng.random(n_train) < 0.5, 0.5, -0.5)
    obs = np.zeros((n_train, steps, 1), np.float32)
    actions = (side[:, None, None] + NOISE * rng.standard_normal((n_train, steps, 1)))
    torch.manual_seed(seed)
    box = spaces.Box(-1.0, 1.0, (1,), np.float32)
    policy = RecurrentSNNPolicy(box, box)
    start = time.perf_counter()
    SMCEMTrainer(seed=seed, **trainer_options).fit(
        policy, obs, actions.astype(np.float32), epochs=epochs, progress=False)
    seconds = time.perf_counter() - start
    policy.seed(seed)
    n, state, signs = 1000, None, []
    for t in range(steps):
        action, state = policy.predict(np.zeros((n, 1), np.float32), state,
                                       episode_start=np.full(n, t == 0))
        signs.append(np.sign(action[:, 0]))
    signs_array = np.array(signs)
    keep = np.all(signs_array == signs_array[0], axis=0)
    return {"keep": float(keep.mean()), "right": float(np.mean(signs_array[0] > 0)),
            "seconds": seconds}


def fan_out(text: str) -> tuple[float | None]:
    """``--fan-out-std``'s value: a std > 0, or ``none`` (kept in a tuple: None means unset)."""
    if text.lower() == "none":
        return (None,)
    try:
        return (check_fan_out_std(float(text)),)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def interval(values: list[float]) -> str:
    """Mean +- std over seeds."""
    return f"{np.mean(values):.3f} +- {np.std(values):.3f}"


def main() -> None:
    probes = make_probes()
    parser = benchmark_parser(__doc__)
    parser.add_argument("--probes", nargs="+", default=[*probes, "sequence"],
                        choices=[*probes, "sequence"],
                        help="the probes (the sequence probe, a RecurrentSNNPolicy with its "
                             "defaults, takes --seeds and --lr-schedule only)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--fan-out-std", type=fan_out, default=None,
                        help="the trainer's fan_out_std (std of the weights from Bernoulli "
                             "units into the next layer), a number or none (default: the "
                             "trainer's, 1)")
    parser.add_argument("--output-std", choices=["learned", "predicted"], default=None,
                        help="the SNN's output std (default: each probe's own)")
    parser.add_argument("--output-covariance", choices=["diagonal", "full"], default=None,
                        help="both models' output covariance (default: each probe's own)")
    parser.add_argument("--split", choices=list(HELD_OUT_SEEDS), default="test",
                        help="score on the test draws, or on validation draws to choose on")
    parser.add_argument("--stochastic", type=int, nargs="+", default=None,
                        help="the SNN's Bernoulli units per hidden layer, and so the MDN's "
                             "2^k components (default: each probe's own), e.g. --probes "
                             "inverse --stochastic 4 0 0")
    parser.add_argument("--hidden", type=int, nargs="+", default=None,
                        help="both models' hidden layers (default: each probe's own)")
    parser.add_argument("--activation", choices=["sigmoid", "tanh", "relu"], default=None,
                        help="both models' activation (default: each probe's own)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="both models' epochs (default: each probe's own)")
    parser.add_argument("--lr", type=float, default=3e-3, help="both models' learning rate")
    parser.add_argument("--lr-schedule", choices=LR_SCHEDULES, default=None,
                        help="both models' learning-rate schedule (default: the trainer's, "
                             "cosine)")
    args = parser.parse_args()
    if not (args.lr > 0 and math.isfinite(args.lr)):
        parser.error(f"--lr must be a finite number > 0, got {args.lr}")
    trainer_options: dict[str, Any] = {"lr": args.lr}
    if args.lr_schedule is not None:
        trainer_options["lr_schedule"] = args.lr_schedule
    if args.fan_out_std is not None:
        trainer_options["fan_out_std"] = args.fan_out_std[0]
    torch.set_num_threads(1)
    chosen = {}  # every probe's settings, checked before any training
    for name in args.probes:
        if name == "sequence":
            continue
        probe = probes[name]
        overrides = {"hidden": tuple(args.hidden or probe.hidden),
                     "stochastic": tuple(args.stochastic or probe.stochastic),
                     "activation": args.activation or probe.activation,
                     "output_std": args.output_std or probe.output_std,
                     "output_covariance": args.output_covariance or probe.output_covariance,
                     "epochs": probe.epochs if args.epochs is None else args.epochs}
        if len(overrides["stochastic"]) != len(overrides["hidden"]):
            parser.error(f"the {name} probe needs one Bernoulli-unit count per hidden layer: "
                         f"{overrides['stochastic']} for {overrides['hidden']} (--stochastic, "
                         "--hidden)")
        if overrides["epochs"] < 1:
            parser.error(f"--epochs must be at least 1, got {args.epochs}")
        chosen[name] = dataclasses.replace(probe, **overrides)
    measured: dict[str, Any] = {"split": args.split, "seeds": args.seeds, "probes": {}}
    for name in args.probes:
        if name == "sequence":
            sequence_options = {k: v for k, v in trainer_options.items() if k == "lr_schedule"}
            measured["probes"][name] = {"RSNN": [sequence_probe(s, **sequence_options)
                                                 for s in tqdm(range(args.seeds), desc=name)]}
            continue
        probe = chosen[name]
        entry: dict[str, Any] = {
            "settings": {k: v for k, v in dataclasses.asdict(probe).items()
                         if k not in ("draw", "log_density", "modes")},
            **{m: [run_probe(probe, m, s, split=args.split, **trainer_options)
                   for s in tqdm(range(args.seeds), desc=f"{name} {m}")]
               for m in ("MDN", "SNN")}}
        if name == "ring" and probe.output_std == "learned":  # the ceiling of one shared std
            k = sum(probe.stochastic)
            offset = HELD_OUT_SEEDS[args.split]
            entry["ceiling"] = [
                ring_ceiling(2**k, probe.draw(4000, np.random.default_rng(offset + s))[1])
                for s in range(args.seeds)]
        measured["probes"][name] = entry
    print_tables(tables(save(args.save, "em_modes", sys.argv[1:], measured)))


def failing_seeds(runs: list[dict[str, Any]], mdn: list[dict[str, Any]],
                  true_shares: list[float]) -> tuple[list[float], list[float], int]:
    """Per seed, the gap to the MDN (nats) and the worst share error; how many seeds fail.

    A seed fails when the model is more than ``FAIL_GAP`` nats below the MDN, puts
    ``FAIL_BETWEEN`` or more of its samples between the modes, or misses a mode's share by more
    than ``FAIL_SHARE``.
    """
    gaps = [r["nats"] - m["nats"] for r, m in zip(runs, mdn, strict=True)]
    errors = [max((abs(a - b) for a, b in zip(r["shares"], true_shares, strict=True)),
                  default=0.0) for r in runs]
    fails = sum(g < -FAIL_GAP or r["between"] >= FAIL_BETWEEN or e > FAIL_SHARE
                for r, g, e in zip(runs, gaps, errors, strict=True))
    return gaps, errors, fails


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' tables of one result file: ``probes`` (every probe, mean +- std over seeds)
    and ``per-seed`` (each seed's held-out nats)."""
    measured = result["measured"]
    rows = ["| probe | method | held-out nats | true density | minus the MDN, nats | between "
            "| worst share error | seeds failing |", "|---|---|---|---|---|---|---|---|"]
    seed_rows = ["| probe | method | " + " | ".join(f"seed {s}" for s in range(measured["seeds"]))
                 + " |", "|---|---|" + "---|" * measured["seeds"]]
    order = [*make_probes(), "sequence"]  # the result file's keys are sorted
    for name in sorted(measured["probes"], key=order.index):
        entry = measured["probes"][name]
        if name == "sequence":
            runs = entry["RSNN"]
            keeps = [r["keep"] for r in runs]
            fails = sum(k < FAIL_KEEP for k in keeps)
            rows.append(f"| sequence | RSNN | keeps its side in {percent(keeps)} of rollouts "
                        f"(worst seed {min(keeps):.1%}) | | | | right in "
                        f"{percent([r['right'] for r in runs])} | {fails} of {len(runs)} |")
            seed_rows.append("| sequence | RSNN, keeps its side | "
                             + " | ".join(f"{k:.1%}" for k in keeps) + " |")
            continue
        if "ceiling" in entry:
            rows.append(f"| ring | best {2 ** sum(entry['settings']['stochastic'])} "
                        f"equal-weight points, one shared std | {interval(entry['ceiling'])} "
                        "| | | | | |")
        true_shares = entry["settings"]["shares"]
        for method in ("MDN", "SNN"):
            runs = entry[method]
            gaps, errors, fails = failing_seeds(runs, entry["MDN"], true_shares)
            error = interval(errors) if true_shares else "-"
            rows.append(f"| {name} | {method} | {interval([r['nats'] for r in runs])} | "
                        f"{np.mean([r['true'] for r in runs]):.3f} | {interval(gaps)} | "
                        f"{interval([r['between'] for r in runs])} | {error} | "
                        f"{fails} of {len(runs)} |")
            seed_rows.append(f"| {name} | {method} | "
                             + " | ".join(f"{r['nats']:.3f}" for r in runs) + " |")
    minutes = sum(r["seconds"] for entry in measured["probes"].values()
                  for key, runs in entry.items() if key in ("MDN", "SNN", "RSNN")
                  for r in runs) / 60
    line = machine_line(result)
    note = (f"{measured['split'].capitalize()} draws, {measured['seeds']} seeds, mean +- std "
            f"over seeds; {minutes:.0f} minutes of training in all. {line}\n")
    return {"probes": "\n".join(rows) + "\n\n" + note,
            "per-seed": "\n".join(seed_rows) + "\n\nHeld-out nats per point (the sequence probe: "
                        "the share of rollouts that keep their side). " + line + "\n"}


def percent(values: list[float]) -> str:
    """Mean +- std over seeds, as percentages."""
    return f"{np.mean(values):.1%} +- {np.std(values):.1%}"

if __name__ == "__main__":
    main()
