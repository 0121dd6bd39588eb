"""Results of a reproduce run: ``results.json``, ``table1.md`` and the figures."""

from __future__ import annotations

import importlib.metadata
import math
import platform
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from quadrotor_gym import QuadrotorObstacleEnv
from snnpc.runfolder import write_atomic, write_json_atomic, write_text_atomic

# The paper's Table 1 (% of test rollouts).
PAPER_TABLE1 = {
    "SNN(5)": {"crash": 32.0, "left": 22.9},
    "SNN(10)": {"crash": 49.3, "left": 15.2},
    "SNN(15)": {"crash": 33.3, "left": 11.3},
    "MLP": {"crash": 48.0, "left": 0.0},
}
METRICS = ("crash_rate", "left_rate", "right_rate", "success_rate", "side_entropy",
           "time_to_goal", "oscillation")
PACKAGES = ("snnpc", "gymnasium", "stable-baselines3", "torch", "pybullet", "numpy", "scipy")


def versions() -> dict[str, str]:
    """Versions of Python, the platform and each of ``PACKAGES`` ("not installed" if missing)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def aggregate(per_seed: list[dict[str, dict]], names: list[str]) -> dict[str, dict[str, Any]]:
    """Per method: the metric means over seeds, the std over seeds, and every seed's summary.

    With one seed the means are its values, with their 95% intervals over rollouts.
    """
    methods = {}
    for name in names:
        summaries = [seed[name]["summary"] for seed in per_seed]
        row: dict[str, Any] = {"n_rollouts": sum(s["n_rollouts"] for s in summaries),
                               "n_seeds": len(summaries)}
        for metric in METRICS:
            values = np.array([s[metric] for s in summaries], dtype=float)
            finite = values[np.isfinite(values)]
            row[metric] = float(finite.mean()) if len(finite) else math.nan
            row[f"{metric}_std"] = float(finite.std(ddof=1)) if len(finite) > 1 else 0.0
            if len(summaries) == 1:
                row[f"{metric}_ci"] = summaries[0][f"{metric}_ci"]
        row["per_seed"] = summaries
        methods[name] = row
    return methods


def _cell(row: dict[str, Any], metric: str, percent: bool) -> str:
    value, scale = row[metric], (100.0 if percent else 1.0)
    if not np.isfinite(value):
        return "-"
    text = f"{scale * value:.1f}" if percent else f"{value:.2f}"
    if row["n_seeds"] > 1:
        return f"{text} +- {scale * row[f'{metric}_std']:.1f}" if percent else (
            f"{text} +- {row[f'{metric}_std']:.2f}")
    low, high = row[f"{metric}_ci"]
    if not (np.isfinite(low) and np.isfinite(high)):
        return text
    return f"{text} [{scale * low:.0f}, {scale * high:.0f}]" if percent else (
        f"{text} [{low:.2f}, {high:.2f}]")


QUICK_NOTE = ("> A `--quick` smoke run: a few demonstrations and epochs check that every stage "
              "runs. Its models are barely trained, so crash rates up to 100% are expected and "
              "say nothing of the methods; run without `--quick` for Table 1.")


def table1_markdown(methods: dict[str, dict], settings: dict[str, Any],
                    quick: bool = False) -> str:
    """Our Table 1 beside the paper's; ``quick``: with `QUICK_NOTE` (a smoke run's table)."""
    spread = ("mean +- std over seeds" if settings["n_seeds"] > 1
              else "95% intervals over rollouts in brackets")
    lines = [
        "# Table 1: stochastic vs deterministic network policies",
        "",
        f"Observation `{settings.get('obs_mode', 'full')}`, action mode "
        f"`{settings.get('action_mode', 'rotor')}`, starts within +-"
        f"{settings.get('start_offset', 0.3):g} m; "
        f"{settings['test_rollouts']} test rollouts per method and seed, {settings['n_seeds']} "
        f"seed(s); rates in % of all test rollouts; {spread}. Side entropy over successful "
        "rollouts (1 = both sides equally); oscillation = sign changes of the lateral velocity "
        "before the cylinder; time to goal in s."
        + (" The SNN rows hold one uniform per Bernoulli unit for the episode (`--snn-draws "
           "episode`)." if settings.get("snn_draws", "step") == "episode" else ""),
        "",
        *([QUICK_NOTE, ""] if quick else []),
        "| method | %crash | %left | %right | %success | side entropy | oscillation "
        "| time to goal | paper %crash | paper %left |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in methods.items():
        paper = PAPER_TABLE1.get(name, {})
        lines.append(
            f"| {name} | {_cell(row, 'crash_rate', True)} | {_cell(row, 'left_rate', True)} "
            f"| {_cell(row, 'right_rate', True)} | {_cell(row, 'success_rate', True)} "
            f"| {_cell(row, 'side_entropy', False)} | {_cell(row, 'oscillation', False)} "
            f"| {_cell(row, 'time_to_goal', False)} | {paper.get('crash', '-')} "
            f"| {paper.get('left', '-')} |"
        )
    return "\n".join(lines) + "\n"


def _save_figure(fig: Figure, path: Path) -> None:
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


def plot_trajectories(path: Path, rollouts_by_method: dict[str, list[dict]],
                      obstacles: list[tuple[float, float, float]], goal_x: float,
                      shown: int = 40) -> None:
    """Top views of ``shown`` rollouts per method around the cylinders.

    These are the paper's Figures 5 and 6: left passes blue, right passes orange, crashes red
    with a cross.
    """
    names = list(rollouts_by_method)
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig = Figure(figsize=(5.2 * cols, 2.6 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        for ox, oy, radius in obstacles:
            ax.add_patch(Circle((ox, oy), radius, color="0.4"))
        for r in rollouts_by_method[name][:shown]:
            xy = np.asarray(r["positions"])[:, :2]
            color = ("tab:red" if r["crash_reason"] else
                     "tab:blue" if r["side"] == "left" else
                     "tab:orange" if r["side"] == "right" else "0.6")
            ax.plot(xy[:, 0], xy[:, 1], color=color, linewidth=0.8, alpha=0.7)
            if r["crash_reason"]:
                ax.plot(*xy[-1], "x", color="tab:red", markersize=5)
        ax.axvline(goal_x, color="k", linestyle="--", linewidth=0.6)
        ax.set(title=name, xlim=(-0.5, goal_x + 0.5), ylim=(-2.5, 2.5), aspect="equal")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle("test rollouts, top view (blue: left, orange: right, red x: crash)", fontsize=9)
    fig.tight_layout()
    _save_figure(fig, path)


# Each method kind's colour in the figures.
COLORS = {"MLP": "tab:gray", "SNN": "tab:blue", "MDN": "tab:green", "RSNN": "tab:purple",
          "MDN-tuned": "tab:olive", "Diffusion": "tab:brown", "Flow": "tab:cyan"}


def plot_training_curves(path: Path, histories: list[dict[str, dict]]) -> None:
    """Save `training_curves_figure` of ``histories`` as the PNG ``path``."""
    _save_figure(training_curves_figure(histories), path)


def training_curves_figure(histories: list[dict[str, dict]]) -> Figure:
    """Training curves per epoch, every model and seed.

    The EM-trained models (a ``train_log_likelihood`` in their history) share one axis; the
    diffusion and flow peers, which have no likelihood, plot their training ``loss`` on a
    second axis beside it. A history with neither is left out, named in the title. Where an
    annealing ends, a dotted line says so (the curves jump there).
    """
    kinds = {kind: history for seed_histories in histories
             for kind, history in seed_histories.items()}
    losses = [k for k, h in kinds.items() if "train_log_likelihood" not in h and "loss" in h]
    skipped = [k for k, h in kinds.items()
               if "train_log_likelihood" not in h and "loss" not in h]
    fig = Figure(figsize=(11 if losses else 6, 3.5))
    axes = fig.subplots(1, 2 if losses else 1, squeeze=False)[0]
    ax = axes[0]
    for seed_index, seed_histories in enumerate(histories):
        for kind, history in seed_histories.items():
            key = ("train_log_likelihood" if "train_log_likelihood" in history else
                   "loss" if "loss" in history else None)
            if key is None:
                continue
            values = history[key]
            target = ax if key == "train_log_likelihood" else axes[1]
            target.plot(range(1, len(values) + 1), values, color=COLORS.get(kind, "k"),
                        label=kind if seed_index == 0 else None, alpha=0.8)
    annealed = sorted({int(h.get("annealed_epochs", 0)) for h in kinds.values()} - {0})
    for i, epochs in enumerate(annealed):  # the likelihood's added noise ends: a jump
        annealed_kinds = [k for k, h in kinds.items() if h.get("annealed_epochs") == epochs]
        ax.axvline(epochs + 0.5, color="0.5", linestyle=":",
                   label=f"annealing ends ({', '.join(annealed_kinds)})" if i == 0 else None)
    title = "EM training on the demonstrations"
    if annealed:
        title += "\n(before a dotted line: the annealed, broader likelihood)"
    if skipped:
        title += f" ({', '.join(skipped)}: no curve)"
    ax.set(xlabel="epoch", ylabel="train log-likelihood per step (nats)", title=title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small", loc="best")
    if losses:
        axes[1].set(xlabel="epoch", ylabel="training loss (normalized units)",
                    title="denoising-loss training (no likelihood)")
        axes[1].legend()
    fig.tight_layout()
    return fig


def write_report(run: Path, env_id: str, settings, seeds, dataset, per_seed: list[dict],
                 histories: list, timings: dict[str, float]) -> dict[str, Any]:
    """Write ``results.json``, ``table1.md``, ``trajectories.png`` and ``training_curves.png``.

    The files go into ``run``.

    Returns:
        The results dict.
    """
    names = settings.method_names
    methods = aggregate(per_seed, names)
    sides = list(dataset.mode_labels)
    demo_summary = {
        "n_trajectories": len(dataset),
        "n_transitions": int(sum(dataset.lengths)),
        "crash_rate": float(np.mean([r is not None for r in dataset.crash_reasons])),
        "left_fraction": sides.count("left") / max(1, len(sides)),
        "right_fraction": sides.count("right") / max(1, len(sides)),
    }
    results = {
        "methods": methods,
        "settings": settings.to_dict(),
        "seeds": {"base": settings.seed, "demonstrations": seeds.demonstrations,
                  "test_conditions": seeds.test_conditions, "training": seeds.training,
                  "evaluation": seeds.evaluation},
        "demonstrations": demo_summary,
        "training": histories,
        "timings_s": timings,
        "versions": versions(),
        "paper_table1": PAPER_TABLE1,
    }
    write_json_atomic(run / "results.json", results)
    write_text_atomic(run / "table1.md", table1_markdown(
        methods, settings.to_dict(), quick=settings.is_quick(settings.to_dict())))
    env = gym.make(env_id)
    scene = env.unwrapped
    env.close()
    if not isinstance(scene, QuadrotorObstacleEnv):
        raise ValueError(f"{env_id} is not a QuadrotorObstacleEnv")
    obstacles, goal_x = scene.obstacles, scene.goal_x
    plot_trajectories(run / "trajectories.png",
                      {name: per_seed[0][name]["rollouts"] for name in names}, obstacles, goal_x)
    plot_training_curves(run / "training_curves.png", histories)
    return results
