"""Collect iLQG demonstrations in the PyBullet env and plot them from above (the paper's
Figure 4).

Every condition is solved by iLQG on the analytic model and its linear-Gaussian controller is
rolled out in QuadrotorObstacle-v0. The dataset (a gps.DemoDataset file) is written to --out and
a top-view plot of all trajectories to the same path with the suffix .png. Existing files are
kept unless --force is given.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

import gps
from quadrotor_gym.obstacle_env import ACTION_MODES
from snnpc.runfolder import write_atomic

ENV_ID = "QuadrotorObstacle-v0"
SIDE_COLORS = {"left": "tab:blue", "right": "tab:orange", None: "0.5"}


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``snnpc demos``."""
    parser.add_argument("--conditions", type=_positive_int, default=15,
                        help="initial conditions (default 15, as in the paper)")
    parser.add_argument("--rollouts", type=_positive_int, default=5,
                        help="rollouts per condition (default 5)")
    parser.add_argument("--out", type=Path, required=True,
                        help="dataset file to write (.npz); the plot goes beside it as .png")
    parser.add_argument("--seed", type=_non_negative_int, default=0,
                        help="base seed of conditions and rollout noise (default 0)")
    parser.add_argument("--workers", type=_positive_int, default=1,
                        help="worker processes, one condition at a time each (default 1)")
    parser.add_argument("--sides", choices=("both", "natural"), default="both",
                        help="both: every condition on both sides, rollouts alternating "
                             "(default); natural: the cheaper side per condition")
    parser.add_argument("--obs-mode", choices=("full", "laser"), default="full",
                        help="observation recorded: the env's full observation or the laser "
                             "only (default full)")
    parser.add_argument("--action-mode", choices=ACTION_MODES,
                        default="rotor",
                        help="env actions: rotor thrusts (default), or attitude or velocity "
                             "set points for an onboard loop")
    parser.add_argument("--start-offset", type=float, default=0.3,
                        help="half-width of the lateral start offset, m (default 0.3)")
    parser.add_argument("--force", action="store_true", help="overwrite existing files")


def plot_demonstrations(dataset: gps.DemoDataset, path: Path, title: str | None = None) -> None:
    """Top view of every trajectory around the cylinders, written atomically as PNG.

    Left passes are blue, right passes orange; crashes end in a red cross. The scene
    (cylinders, vehicle radius, goal line) comes from the metadata of
    :func:`gps.collect_demonstrations`; the dashed circle is the crash boundary (cylinder
    plus vehicle radius) the vehicle's centre must stay out of.
    """
    scene = dataset.metadata.get("scene")
    if not isinstance(scene, dict) or "obstacles" not in scene:
        raise ValueError("the dataset's metadata has no scene (obstacles, goal_x): it was not "
                         "made by gps.collect_demonstrations")
    fig = Figure(figsize=(9, 4.2))
    ax = fig.subplots()
    for ox, oy, radius in scene["obstacles"]:
        ax.add_patch(Circle((ox, oy), radius, color="0.35", zorder=3))
        ax.add_patch(Circle((ox, oy), radius + scene.get("vehicle_radius", 0.0), fill=False,
                                linestyle="--", color="0.35", linewidth=0.8, zorder=3))
    for states, side, reason in zip(dataset.states, dataset.sides, dataset.crash_reasons,
                                    strict=True):
        ax.plot(states[:, 0], states[:, 1], color=SIDE_COLORS[side], linewidth=0.9, alpha=0.6)
        if reason is not None:
            ax.plot(states[-1, 0], states[-1, 1], "x", color="tab:red", markersize=7)
    starts = np.array([states[0, :2] for states in dataset.states])
    ax.plot(starts[:, 0], starts[:, 1], "k.", markersize=4, label="start")
    ax.axvline(scene["goal_x"], color="k", linestyle=":", linewidth=0.8, label="goal")
    summary = gps.demonstration_summary(dataset)
    for side in ("left", "right"):
        ax.plot([], [], color=SIDE_COLORS[side], label=f"{side} ({summary[side]})")
    if summary["crash_rate"] > 0:
        ax.plot([], [], "x", color="tab:red", label="crash")
    span = max(2.0, float(np.abs(np.concatenate(dataset.states)[:, 1]).max()) + 0.3)
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", ylim=(-span, span),
           xlim=(min(-0.3, float(starts[:, 0].min()) - 0.3), scene["goal_x"] + 0.8))
    ax.legend(loc="upper left", fontsize=8, ncol=4)
    ax.set_title(title or (
        f"iLQG demonstrations, top view: {summary['n_trajectories']} rollouts of "
        f"{summary['n_conditions']} conditions, {100 * summary['crash_rate']:.0f}% crashes"),
        fontsize=10)
    fig.tight_layout()
    write_atomic(Path(path), lambda tmp: fig.savefig(tmp, dpi=120, format="png"))


def format_summary(summary: dict[str, Any]) -> str:
    """The summary of :func:`gps.demonstration_summary` as a few readable lines."""
    lines = [
        f"trajectories: {summary['n_trajectories']} from {summary['n_conditions']} conditions "
        f"({summary['n_steps']} steps)",
        f"crash rate:   {100 * summary['crash_rate']:.1f}% {summary['crash_reasons'] or ''}"
        .rstrip(),
        f"side balance: left {summary['left']} ({100 * summary['left_fraction']:.0f}%), right "
        f"{summary['right']} ({100 * summary['right_fraction']:.0f}%), none "
        f"{summary['no_side']}; {summary['two_sided_conditions']} conditions demonstrated on "
        f"both sides",
    ]
    if "solve_time_mean" in summary:
        lines.append(
            f"iLQG solve:   {summary['solve_time_mean']:.2f} s per condition (max "
            f"{summary['solve_time_max']:.2f} s), {summary['side_solve_time_mean']:.2f} s per "
            f"condition and side (max {summary['side_solve_time_max']:.2f} s)")
    if "total_time" in summary:
        lines.append(f"total time:   {summary['total_time']:.1f} s")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """``snnpc demos``: collect, save, summarize, plot."""
    out = Path(args.out)
    plot = out.with_suffix(".png")
    if plot == out:
        print(f"snnpc demos: --out {out} must not be a .png (the plot is written there)",
              file=sys.stderr)
        return 2
    existing = [str(p) for p in (out, plot) if p.exists()]
    if existing and not args.force:
        print(f"snnpc demos: {', '.join(existing)} already exists; pass --force to overwrite",
              file=sys.stderr)
        return 1
    out.parent.mkdir(parents=True, exist_ok=True)
    dataset = gps.collect_demonstrations(
        ENV_ID, n_conditions=args.conditions, n_rollouts=args.rollouts, seed=args.seed,
        n_workers=args.workers, sides=args.sides, obs_mode=args.obs_mode,
        action_mode=args.action_mode, start_offset=args.start_offset)
    dataset.save(out)
    plot_demonstrations(dataset, plot)
    print(format_summary(gps.demonstration_summary(dataset)))
    print(f"saved {out} and {plot}")
    return 0
