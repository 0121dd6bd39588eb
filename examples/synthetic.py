"""The paper's synthetic benchmark (its Figure 2): Bishop's inverse problem.

y ~ U(0, 1), x = y + 0.3 sin(2 pi y) + U(-0.1, 0.1); predict y from x. For x in the middle of
the range p(y|x) has three branches. A deterministic network (MLP) with a Gaussian output can
only draw the conditional mean; an SNN with 4 Bernoulli hidden units, trained by generalized EM
with M = 30 importance samples and Adam, covers the branches. Both are trained by the same
``EMTrainer`` and the same architecture (hidden layers 32, 36, 32, tanh), the SNN with 4 of the
36 units of its second layer made Bernoulli, so that the deterministic third layer can shape
each configuration's curve. Both have a constant (state-independent) output variance whose value
is fitted with the weights.

Prints the held-out mean log-likelihood per point in raw y units (exact by enumerating the 16
configurations for the SNN; targets are not standardized, so no Jacobian correction is needed)
beside the reference values, and saves the two-panel figure ``synthetic.png`` (samples of each
model over the data) and ``synthetic.json`` in ``--out``.

    python examples/synthetic.py            # the full run, a few minutes on 2 CPU cores
    python examples/synthetic.py --quick    # a smoke run in well under a minute
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure

from snn_policy import SNN, EMTrainer
from snn_policy.io import write_atomic

MLP = "MLP (deterministic, constant variance)"
SNN_NAME = "SNN (4 Bernoulli units, M = 30)"
REFERENCE = {
    "true conditional density": 1.281,
    "best unimodal Gaussian, x-dependent variance": 0.659,
    "best unimodal Gaussian, constant variance": 0.217,
}


def inverse_problem(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points of Bishop's inverse problem: inputs x ``(n, 1)`` and targets y ``(n, 1)``."""
    y = rng.uniform(0.0, 1.0, size=(n, 1))
    x = y + 0.3 * np.sin(2.0 * np.pi * y) + rng.uniform(-0.1, 0.1, size=(n, 1))
    return x.astype(np.float32), y.astype(np.float32)


def true_log_likelihood(x: np.ndarray, grid_points: int = 20001) -> np.ndarray:
    """log p(y|x) of the true conditional density at the data points, shape ``(n,)``.

    p(y|x) = 1[|x - f(y)| <= 0.1] / Z(x) with f(y) = y + 0.3 sin(2 pi y) and
    Z(x) = integral over [0, 1] of 1[|x - f(y')| <= 0.1] dy', evaluated on a grid of y'.
    """
    grid = np.linspace(0.0, 1.0, grid_points)
    f = grid + 0.3 * np.sin(2.0 * np.pi * grid)
    z = np.concatenate(
        [(np.abs(chunk - f[None, :]) <= 0.1).mean(axis=1) for chunk in np.array_split(x, 50)]
    )
    return -np.log(z)


def plot(models: dict[str, SNN], x: np.ndarray, y: np.ndarray, path: Path, seed: int) -> None:
    """Two panels: the training data and, over it, samples of each model as mean +- std."""
    fig = Figure(figsize=(11, 4.5))
    axes = fig.subplots(1, len(models), sharey=True)
    grid = torch.linspace(float(x.min()), float(x.max()), 120)[:, None]
    generator = torch.Generator().manual_seed(seed)
    for ax, (name, net) in zip(axes, models.items(), strict=True):
        with torch.no_grad():
            centres = net.sample(grid, 8, generator=generator, noise=False)[..., 0]
            std = net.log_std.exp().item()
        xs = grid[:, 0].expand_as(centres)
        ax.scatter(x[:, 0], y[:, 0], s=4, color="gold", alpha=0.6, label="training data")
        ax.vlines(
            xs.flatten(),
            (centres - std).flatten(),
            (centres + std).flatten(),
            color="tab:blue",
            alpha=0.35,
            linewidth=1.2,
            label="model samples (mean +- std)",
        )
        ax.set_title(name)
        ax.set_xlabel("x")
    axes[0].set_ylabel("y")
    axes[0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: few epochs")
    parser.add_argument("--out", type=Path, default=Path("runs/synthetic"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    parser.add_argument("--epochs", type=int, default=None, help="override the epoch count")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)

    epochs = args.epochs or (40 if args.quick else 600)
    n_test = 2000 if args.quick else 20000
    rng = np.random.default_rng(args.seed)
    x_train, y_train = inverse_problem(1000, rng)
    x_val, y_val = inverse_problem(1000, rng)
    x_test, y_test = inverse_problem(n_test, rng)

    torch.manual_seed(args.seed)
    models = {
        MLP: SNN(
            1, 1, (32, 36, 32), (0, 0, 0), activation="tanh", output_std="learned",
            log_std_init=-2.0
        ),
        SNN_NAME: SNN(
            1, 1, (32, 36, 32), (0, 4, 0), activation="tanh", output_std="learned",
            log_std_init=-2.0
        ),
    }
    trainer = EMTrainer(n_samples=30, lr=3e-3, batch_size=100, seed=args.seed)
    results = {}
    for name, net in models.items():
        start = time.perf_counter()
        history = trainer.fit(
            net, x_train, y_train, epochs=epochs, validation=(x_val, y_val), normalize_inputs=True
        )
        with torch.no_grad():
            held_out = net.log_likelihood(x_test, y_test, n_samples=None).mean().item()
        results[name] = {
            "test_log_likelihood": held_out,
            "train_seconds": time.perf_counter() - start,
            "output_std": net.log_std.exp().item(),
            "history": history.to_dict(),
        }

    true_ll = float(true_log_likelihood(x_test).mean())
    mlp_ll = results[MLP]["test_log_likelihood"]
    snn_ll = results[SNN_NAME]["test_log_likelihood"]
    print(f"\nHeld-out mean log p(y|x), nats per point, raw y units ({n_test} test points):")
    rows = [
        (MLP, f"{mlp_ll:.3f}", "0.217  (best constant-variance Gaussian)"),
        (SNN_NAME, f"{snn_ll:.3f}", "target >= 1.0 (reference prototype: 1.07)"),
        ("true conditional density", f"{true_ll:.3f}", "1.281  (ours: numerical, same points)"),
        ("best unimodal Gaussian, x-dependent variance", "-", "0.659"),
        ("best unimodal Gaussian, constant variance", "-", "0.217"),
    ]
    print(f"  {'model':<46} {'ours':>6}   reference")
    for name, ours, reference in rows:
        print(f"  {name:<46} {ours:>6}   {reference}")

    figure = args.out / "synthetic.png"
    plot(models, x_train, y_train, figure, args.seed)
    summary = {
        "settings": {"epochs": epochs, "n_train": 1000, "n_test": n_test, "seed": args.seed},
        "true_conditional_log_likelihood": true_ll,
        "reference": REFERENCE,
        "models": results,
    }
    write_atomic(
        args.out / "synthetic.json",
        lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2)),
    )
    print(f"figure: {figure}\nresults: {args.out / 'synthetic.json'}")
    if not math.isfinite(snn_ll):
        raise SystemExit("the SNN's log-likelihood is not finite")


if __name__ == "__main__":
    main()
