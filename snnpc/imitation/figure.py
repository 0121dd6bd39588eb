"""A task's test rollouts drawn as paths: one panel per method (matplotlib's Agg)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from snnpc.imitation.evaluation import ModeEvaluation


def plot_paths_figure(evaluations: Mapping[str, ModeEvaluation], path: str | Path,
                      max_paths: int | None, draw_scene: Callable[[Any], None],
                      mode_colour: Callable[[int], Any], limits: tuple[Sequence[float],
                                                                       Sequence[float]],
                      entropy_name: str = "entropy",
                      legend: Mapping[str, Any] | None = None) -> None:
    """A PNG of each method's rollouts, one panel per method.

    Successful paths are coloured by their mode (`mode_colour`; an unlabelled success is
    black, as a failure), failed ones in black. Titles give the success rate and the entropy.

    Args:
        evaluations: method name -> its evaluation.
        path: the PNG file to write.
        max_paths: draw at most this many paths per method (the first ones); None: all.
        draw_scene: draws the task's scene (walls, obstacles, goal, start) on an axes.
        mode_colour: a mode's colour.
        limits: ``(xlim, ylim)``, m.
        entropy_name: the entropy's name in the titles.
        legend: label -> colour of a legend under the panels; None: none.

    Raises:
        ValueError: if ``evaluations`` is empty.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not evaluations:
        raise ValueError("plot_paths needs at least one evaluation")
    figure = Figure(figsize=(3.2 * len(evaluations), 3.6))
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(evaluations), squeeze=False)[0]
    for ax, (name, evaluation) in zip(axes, evaluations.items(), strict=True):
        draw_scene(ax)
        count = evaluation.n_rollouts if max_paths is None else min(max_paths,
                                                                   evaluation.n_rollouts)
        for i in range(count):
            points = evaluation.paths[i]
            success = bool(evaluation.successes[i]) and int(evaluation.modes[i]) >= 0
            colour = mode_colour(int(evaluation.modes[i])) if success else "black"
            ax.plot(points[:, 0], points[:, 1], color=colour, lw=0.6,
                    alpha=0.5 if success else 0.8)
        ax.set(xlim=tuple(limits[0]), ylim=tuple(limits[1]), aspect="equal", xlabel="x (m)",
               title=f"{name}\nsuccess {evaluation.success_rate:.2f}, "
                     f"{entropy_name} {evaluation.entropy:.2f}")
        ax.title.set_fontsize(9)
    axes[0].set_ylabel("y (m)")
    if legend:
        handles = [axes[0].plot([], [], color=colour, label=label)[0]
                   for label, colour in legend.items()]
        figure.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7,
                      frameon=False)
        figure.tight_layout(rect=(0, 0.06, 1, 1))
    else:
        figure.tight_layout()
    figure.savefig(Path(path), dpi=120)


__all__ = ["plot_paths_figure"]
