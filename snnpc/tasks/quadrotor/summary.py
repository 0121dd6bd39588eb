"""What a demonstration set looks like.

A top-view plot of its trajectories (the paper's Figure 4) and a few lines of text summary.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from gps import DemoDataset
from snnpc.runfolder import write_atomic
from snnpc.tasks.quadrotor.demonstrations import demonstration_summary

SIDE_COLORS = {"left": "tab:blue", "right": "tab:orange", None: "0.5"}


def plot_demonstrations(dataset: DemoDataset, path: Path, title: str | None = None) -> None:
    """Top view of every trajectory around the cylinders, written atomically as PNG.

    Left passes are blue, right passes orange; crashes end in a red cross. The scene
    (cylinders, vehicle radius, goal line) comes from the metadata of
    :func:`~snnpc.tasks.quadrotor.collect_demonstrations`; the dashed circle is the crash
    boundary (cylinder plus vehicle radius) the vehicle's centre must stay out of.
    """
    scene = dataset.metadata.get("scene")
    if not isinstance(scene, dict) or "obstacles" not in scene:
        raise ValueError("the dataset's metadata has no scene (obstacles, goal_x): it was not "
                         "made by snnpc.tasks.quadrotor.collect_demonstrations")
    fig = Figure(figsize=(9, 4.2))
    ax = fig.subplots()
    for ox, oy, radius in scene["obstacles"]:
        ax.add_patch(Circle((ox, oy), radius, color="0.35", zorder=3))
        ax.add_patch(Circle((ox, oy), radius + scene.get("vehicle_radius", 0.0), fill=False,
                                linestyle="--", color="0.35", linewidth=0.8, zorder=3))
    for states, side, reason in zip(dataset.states, dataset.mode_labels, dataset.crash_reasons,
                                    strict=True):
        ax.plot(states[:, 0], states[:, 1], color=SIDE_COLORS[side], linewidth=0.9, alpha=0.6)
        if reason is not None:
            ax.plot(states[-1, 0], states[-1, 1], "x", color="tab:red", markersize=7)
    starts = np.array([states[0, :2] for states in dataset.states])
    ax.plot(starts[:, 0], starts[:, 1], "k.", markersize=4, label="start")
    ax.axvline(scene["goal_x"], color="k", linestyle=":", linewidth=0.8, label="goal")
    summary = demonstration_summary(dataset)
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
    """The summary of :func:`~snnpc.tasks.quadrotor.demonstration_summary` as readable lines."""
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
