"""A task x method x seed grid: every method on every task, from several base seeds.

The tasks are those of `snnpc.tasks.registry.TASKS`, and the grid knows them only through
`snnpc.tasks.base.Task`: each runs a base seed ``S`` by its own machinery into
``OUT/<task>/seed<S>/`` and returns one `SeedRecord` per method (every test rollout's success
and mode). Today: ``"quadrotor"`` (one `snnpc.pipeline.reproduce` run per base seed),
``"avoiding"`` (D3IL's Avoiding) and ``"pointmaze"`` (Gymnasium-Robotics' PointMaze with six
equally short routes), the last two runs of the imitation benchmark (`snnpc.imitation`).

The methods are the names the tasks know (`ALL_METHODS`: MLP, SNN, MDN, RSNN, MDN-tuned,
Diffusion, Flow; today every task knows all of them, `SHARED_METHODS`). A method that a task of
the grid lacks is refused before anything runs, with a message naming it (`GridError`): a grid
is a full task x method table, never one with silent holes.

`run_grid` aggregates the per-seed runs' own results across seeds into ``OUT/results.json``,
``OUT/benchmark.md`` and ``OUT/benchmark.png``. Per task and method:

- success rate and entropy (each task's own: the quadrotor's side entropy over 2 sides, the
  Avoiding task's behaviour entropy over 24 modes, PointMaze's route entropy over 6 routes;
  each over successful rollouts): the mean over seeds with a 95% Student-t interval **across
  seeds** (seeds as the unit; undefined for one seed), and a 95% interval over the **pooled
  rollouts** of all seeds (success: Wilson's score interval of the pooled rate; entropy: a
  basic bootstrap of the mean over seeds, each seed's rollouts resampled apart, seeded);
- the crash rate where a task counts crashes (the quadrotor), as the success rate;
- the inference time where a task records it (the median wall time of one batch-1 action,
  per seed; the quadrotor's runs do not record one).

``OUT`` itself is a run folder (`snnpc.runfolder`): locked while the grid runs, its
``settings.json`` records the grid and every task's full settings, and a grid of other settings
is refused unless ``force`` (which empties it first). Each per-seed folder follows the same
rules through its task's own run, so a stopped grid resumes where it stopped and recomputes
nothing that is there.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from tqdm.auto import tqdm

from snnpc.evaluation import entropy_bootstrap_interval, wilson_interval
from snnpc.runfolder import (
    open_run_folder,
    write_atomic,
    write_json_atomic,
    write_text_atomic,
)
from snnpc.tasks.base import SeedRecord, Task, TaskSettings
from snnpc.tasks.registry import TASKS

# Every method some task knows, in the order tasks list them (the quadrotor's Table 1 first).
ALL_METHODS = tuple(dict.fromkeys(m for task in TASKS.values() for m in task.methods))
# The methods every task knows: the default grid's.
SHARED_METHODS = tuple(m for m in ALL_METHODS if all(m in t.methods for t in TASKS.values()))
DEFAULT_SEEDS = (0, 1, 2, 3, 4)
BOOTSTRAP = 1000  # resamples of each pooled entropy interval
# One marker per method in benchmark.png, the same on every task.
MARKERS = {"MLP": "s", "SNN": "o", "MDN": "v", "RSNN": "D", "MDN-tuned": "^",
           "Diffusion": "P", "Flow": "X"}


class GridError(ValueError):
    """The grid cannot run as asked: an unknown task or method, or a task's invalid setting."""


@dataclass(frozen=True)
class GridSettings:
    """Everything that defines a grid (with every task's resolved settings, its ``settings.json``).

    Args:
        tasks: names of `TASKS`, in the report's order (default: all of them).
        methods: the methods run on every task, in the tables' order (default
            `SHARED_METHODS`).
        seeds: base seeds, integers >= 0; one run per task and base seed.
        quick: each task's quick settings: a smoke run, not a result.
        test_rollouts: test rollouts per method and seed on every task (None: each task's
            default: 150 on the quadrotor, D3IL's 480 on the imitation tasks).
        snn_draws: how the SNN draws its configurations on every task (``"step"``, the
            paper's, or ``"episode"``; None: each task's default, the paper's).
        options: per task name, settings of that task alone by their names in its settings
            (e.g. ``{"quadrotor": {"obs_mode": "laser"}}``).

    Raises:
        GridError: an unknown, repeated or missing task, method or seed; a method that a task
            of the grid lacks; options for a task the grid does not run; a setting that a
            task's own settings refuse (its message, after the task's name).
    """

    tasks: tuple[str, ...] = tuple(TASKS)
    methods: tuple[str, ...] = SHARED_METHODS
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    quick: bool = False
    test_rollouts: int | None = None
    snn_draws: str | None = None
    options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, known in (("tasks", tuple(TASKS)), ("methods", ALL_METHODS)):
            values = getattr(self, name)
            if isinstance(values, str):
                raise GridError(f"{name} must be a sequence of names, got the string {values!r}")
            object.__setattr__(self, name, tuple(values))
            values = getattr(self, name)
            singular = name[:-1]
            unknown = [v for v in values if v not in known]
            if unknown:
                raise GridError(f"unknown {singular} {unknown[0]!r}: expected some of "
                                f"{' '.join(known)}")
            if not values:
                raise GridError(f"{name} must name at least one of {' '.join(known)}")
            repeated = sorted({v for v in values if values.count(v) > 1})
            if repeated:
                raise GridError(f"{name} names {repeated[0]} more than once")
        for name in self.tasks:
            task = TASKS[name]
            lacking = [m for m in self.methods if m not in task.methods]
            if lacking:
                raise GridError(f"the {name} task has no method {lacking[0]} (its methods: "
                                f"{' '.join(task.methods)}): drop {lacking[0]} from "
                                f"--methods or {name} from --tasks")
        stray = [name for name in self.options if name not in self.tasks]
        if stray:
            raise GridError(f"options for the {stray[0]} task, which the grid does not run "
                            f"(its tasks: {' '.join(self.tasks)})")
        object.__setattr__(self, "options", {k: dict(v) for k, v in self.options.items()})
        object.__setattr__(self, "seeds", tuple(self.seeds))
        if not self.seeds:
            raise GridError("seeds must name at least one base seed")
        if any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0
               for s in self.seeds):
            raise GridError(f"seeds must be integers >= 0, got {list(self.seeds)}")
        if len(set(self.seeds)) != len(self.seeds):
            raise GridError(f"seeds name a seed more than once: {list(self.seeds)}")
        # Build each task's settings once, so that an invalid one fails here, not mid-grid.
        for name in self.tasks:
            try:
                self.task_settings(name, self.seeds[0])
            except (TypeError, ValueError) as error:
                raise GridError(f"{name}: {error}") from error

    def task_settings(self, name: str, seed: int) -> TaskSettings:
        """The settings of task ``name``'s run of base seed ``seed``."""
        overrides: dict[str, Any] = {"methods": self.methods}
        for setting in ("test_rollouts", "snn_draws"):
            if getattr(self, setting) is not None:
                overrides[setting] = getattr(self, setting)
        overrides.update(self.options.get(name, {}))
        return TASKS[name].settings(seed, self.quick, overrides)

    def to_dict(self) -> dict[str, Any]:
        """The grid and every task's resolved settings, JSON-ready (``OUT/settings.json``)."""
        data = dataclasses.asdict(self)
        for name in self.tasks:  # a task's settings but its base seed, which ``seeds`` gives
            data[name] = {k: v for k, v in self.task_settings(name, self.seeds[0]).to_dict()
                          .items() if k != "seed"}
        return data


def seed_folder(out: Path, task: str, seed: int) -> Path:
    """The run folder of one task and base seed: ``OUT/<task>/seed<S>``."""
    return Path(out) / task / f"seed{seed}"


# -- across seeds ------------------------------------------------------------------------------


def seeds_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """The mean of ``values`` (one per seed) and its 95% Student-t interval across seeds.

    Returns:
        ``(mean, low, high)``; the interval is NaN for fewer than 2 values (the mean too for
        none).
    """
    array = np.asarray(values, dtype=float)
    if len(array) == 0:
        return (math.nan, math.nan, math.nan)
    mean = float(array.mean())
    if len(array) < 2:
        return (mean, math.nan, math.nan)
    half = float(stats.t.ppf(0.975, len(array) - 1) * array.std(ddof=1) / math.sqrt(len(array)))
    return (mean, mean - half, mean + half)


def _rate(records: Sequence[dict[str, Any]], key: str, count: Callable[[dict[str, Any]], int]
          ) -> dict[str, Any]:
    """A rate's mean over seeds with its interval across seeds, and its pooled Wilson interval."""
    per_seed = [r[key] for r in records]
    mean, low, high = seeds_interval(per_seed)
    events, total = sum(count(r) for r in records), sum(r["n_rollouts"] for r in records)
    return {"mean": mean, "interval_across_seeds": [low, high], "per_seed": per_seed,
            "pooled": {"rate": events / total, "events": events, "rollouts": total,
                       "interval": list(wilson_interval(events, total))}}


def aggregate_method(task: Task, seeds: Sequence[int],
                     records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One task and method across seeds: success, entropy, crash rate, inference time.

    Args:
        task: the task (its entropy's definition; whether it counts crashes).
        seeds: the base seeds, in the order of ``records``.
        records: the method's seed record per seed (`SeedRecord.to_dict`).

    Returns:
        ``success_rate`` (and, where the task counts crashes, ``crash_rate``): ``mean`` over seeds,
        ``interval_across_seeds`` (95% Student t), ``per_seed``, and ``pooled`` (the pooled
        rollouts' rate, counts and 95% Wilson interval); ``entropy``: ``mean`` over the seeds
        where it is defined, ``interval_across_seeds``, ``per_seed``, ``seeds_defined`` and
        ``interval_pooled_rollouts`` (`entropy_bootstrap_interval`); ``inference_seconds``
        (``mean``, ``std`` over seeds, ``per_seed``) where the task records it, else None;
        ``row``, the method's name in its task's runs.
    """
    entropies = [r["entropy"] for r in records]
    defined = [e for e in entropies if math.isfinite(e)]
    mean, low, high = seeds_interval(defined)
    outcomes = [(np.array(r["outcomes"]["successes"], dtype=bool),
                 np.array(r["outcomes"]["labels"], dtype=int)) for r in records]
    entry: dict[str, Any] = {
        "row": records[0]["row"], "seeds": list(seeds),
        "success_rate": _rate(records, "success_rate", lambda r: r["successes"]),
        "entropy": {"mean": mean, "interval_across_seeds": [low, high], "per_seed": entropies,
                    "seeds_defined": len(defined),
                    "interval_pooled_rollouts": list(entropy_bootstrap_interval(
                        outcomes, task.entropy, BOOTSTRAP))},
        "crash_rate": None, "inference_seconds": None}
    if task.counts_crashes:
        entry["crash_rate"] = _rate(records, "crash_rate",
                                    lambda r: round(r["crash_rate"] * r["n_rollouts"]))
    times = [r["inference_seconds"] for r in records]
    if all(t is not None for t in times):
        entry["inference_seconds"] = {"mean": float(np.mean(times)),
                                      "std": float(np.std(times, ddof=1)) if len(times) > 1
                                      else 0.0, "per_seed": times}
    return entry


# -- the report --------------------------------------------------------------------------------


def _interval(low: float | None, high: float | None, digits: int = 2) -> str:
    if low is None or high is None or not (math.isfinite(low) and math.isfinite(high)):
        return "-"
    return f"[{max(low, 0.0):.{digits}f}, {min(high, 1.0):.{digits}f}]"


def _value(value: float | None, digits: int = 2) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _entropy_cell(entropy: dict[str, Any], n_seeds: int) -> str:
    """The entropy across seeds, with the number of seeds that define it when not all do."""
    if entropy["seeds_defined"] == 0:
        return f"- (no success in {n_seeds} seeds)"
    cell = f"{_value(entropy['mean'])} {_interval(*entropy['interval_across_seeds'])}"
    if entropy["seeds_defined"] < n_seeds:
        cell += f" ({entropy['seeds_defined']} of {n_seeds} seeds)"
    return cell


def markdown_report(results: dict[str, Any]) -> str:
    """``benchmark.md``: one table per task, a row per method (see `run_grid`)."""
    grid = results["settings"]
    quick = " (quick settings: a smoke run, not a result)" if grid["quick"] else ""
    lines = [
        "# Benchmark: success and entropy per task and method",
        "",
        f"Base seeds {list(grid['seeds'])}{quick}; "
        "one run per task and base seed with its own demonstrations, in `<task>/seed<S>/`. "
        "**across seeds**: mean over seeds [95% Student-t interval, seeds as the unit; - for "
        "one seed]. **pooled rollouts**: the rate over all seeds' rollouts [95% Wilson "
        "interval]; for entropy, [95% basic bootstrap of the mean over seeds, each seed's "
        "rollouts resampled apart]. Entropy over successful rollouts, normalized to [0, 1].",
    ]
    for task, table in results["tasks"].items():
        entropy = table["entropy_name"]
        lines += ["", f"## {task} ({table['env_id']}, {table['test_rollouts']} test rollouts "
                  "per method and seed)", "",
                  f"| method | success, across seeds | success, pooled rollouts | {entropy}, "
                  f"across seeds | {entropy}, pooled rollouts | crash rate, across seeds | "
                  "crash rate, pooled rollouts | one action, batch 1 (us) |",
                  "|---|---|---|---|---|---|---|---|"]
        for method, entry in table["methods"].items():
            success, ent, crash = entry["success_rate"], entry["entropy"], entry["crash_rate"]
            cells = [f"{_value(success['mean'])} {_interval(*success['interval_across_seeds'])}",
                     f"{_value(success['pooled']['rate'])} "
                     f"{_interval(*success['pooled']['interval'])}",
                     _entropy_cell(ent, len(entry["seeds"])),
                     _interval(*ent["interval_pooled_rollouts"])]
            if crash is None:
                cells += ["-", "-"]
            else:
                cells += [f"{_value(crash['mean'])} {_interval(*crash['interval_across_seeds'])}",
                          f"{_value(crash['pooled']['rate'])} "
                          f"{_interval(*crash['pooled']['interval'])}"]
            inference = entry["inference_seconds"]
            cells.append("-" if inference is None else
                         f"{1e6 * inference['mean']:.0f} +- {1e6 * inference['std']:.0f}")
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_grid(results: dict[str, Any], path: Path) -> None:
    """``benchmark.png``: per task, success vs entropy, one marker per method.

    Each point is the method's mean over seeds; its bars the 95% intervals across seeds
    (none for one seed), both axes clipped to [0, 1]. A method with no successful rollout
    has no entropy: it is named in the panel instead.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    tasks = results["tasks"]
    figure = Figure(figsize=(4.6 * len(tasks), 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(tasks), squeeze=False)[0]
    for ax, (task, table) in zip(axes, tasks.items(), strict=True):
        undefined = []
        for method, entry in table["methods"].items():
            x, y = entry["entropy"]["mean"], entry["success_rate"]["mean"]
            if not math.isfinite(x):
                undefined.append(method)
                continue
            errors = []
            for metric, centre in ((entry["entropy"], x), (entry["success_rate"], y)):
                low, high = metric["interval_across_seeds"]
                errors.append(None if not (math.isfinite(low) and math.isfinite(high)) else
                              [[max(centre - max(low, 0.0), 0.0)],
                               [max(min(high, 1.0) - centre, 0.0)]])
            ax.errorbar([x], [y], xerr=errors[0],
                        yerr=errors[1], marker=MARKERS[method], linestyle="none", capsize=3,
                        label=method)
        ax.set(xlim=(-0.05, 1.05), ylim=(-0.05, 1.05), xlabel=table["entropy_name"],
               ylabel="success rate", title=f"{task} (seeds {list(results['settings']['seeds'])})")
        ax.grid(alpha=0.3)
        if undefined:
            ax.text(0.5, 0.5, f"no successful rollout: {', '.join(undefined)}",
                    transform=ax.transAxes, ha="center", fontsize=8)
        if len(undefined) < len(table["methods"]):
            ax.legend(fontsize=8, loc="best")
    figure.suptitle("mean over seeds; bars: 95% intervals across seeds", fontsize=9)
    write_atomic(path, lambda tmp: figure.savefig(tmp, dpi=110, format="png"))


# -- the grid ----------------------------------------------------------------------------------


def run_grid(grid: GridSettings, out: Path, force: bool = False, workers: int = 1,
             progress: bool = True) -> dict[str, Any]:
    """Run (or resume) the grid in the run folder ``out`` and write its report.

    Per task and base seed, the task's own run in ``OUT/<task>/seed<S>/`` (`seed_folder`), then
    ``results.json``, ``benchmark.md`` and ``benchmark.png`` (see the module docstring).

    Args:
        grid: what to run.
        out: the grid's run folder.
        force: empty a folder of another grid and start afresh.
        workers: processes of each task's run (`reproduce`'s pool; the Avoiding benchmark's
            (method, seed) pairs side by side); the results are the same.
        progress: show progress bars (the grid's, and each run's).

    Returns:
        The content of ``results.json``: ``settings`` (`GridSettings.to_dict`), per task its
        env, test rollouts, ``folders`` (base seed -> folder, relative to ``out``) and per
        method `aggregate_method` with the seed records in ``per_seed``; ``wall_seconds``.

    Raises:
        snnpc.runfolder.RunFolderError: ``out`` or a per-seed folder cannot be used (not
            writable, not a run folder, other settings, locked by another run) or a cached
            file is corrupt.
        snnpc.stages.demonstrations.DemoCrashRateError: a quadrotor seed's demonstrations
            crash too often.
    """
    start = time.perf_counter()
    cells = [(name, seed) for name in grid.tasks for seed in grid.seeds]
    # the tasks' settings, nested, as runs from before some of them existed had them
    before = {name: dict(TASKS[name].settings_before_they_existed) for name in grid.tasks}
    with open_run_folder(Path(out), grid.to_dict(), force=force, missing_as=before) as run:
        records: dict[str, list[dict[str, SeedRecord]]] = {name: [] for name in grid.tasks}
        with tqdm(total=len(cells), desc="benchmark grid", disable=not progress) as bar:
            for name, seed in cells:
                bar.set_postfix_str(f"{name} seed {seed}")
                records[name].append(TASKS[name].run_seed(
                    grid.task_settings(name, seed), seed, seed_folder(run, name, seed),
                    workers, progress))
                bar.update()
        tasks: dict[str, Any] = {}
        for name in grid.tasks:
            task = TASKS[name]
            methods = {}
            for method in grid.methods:
                per_seed = [by_method[method].to_dict() for by_method in records[name]]
                methods[method] = {**aggregate_method(task, grid.seeds, per_seed),
                                   "per_seed": per_seed}
            tasks[name] = {"env_id": task.env_id, "entropy_name": task.entropy_name,
                           "mode_names": list(task.mode_names),
                           "test_rollouts": grid.task_settings(name, grid.seeds[0])
                           .test_rollouts,
                           "folders": {str(s): seed_folder(Path(), name, s).as_posix()
                                       for s in grid.seeds},
                           "methods": methods}
        results = {"settings": grid.to_dict(), "tasks": tasks,
                   "wall_seconds": time.perf_counter() - start}
        write_json_atomic(run / "results.json", results)
        write_text_atomic(run / "benchmark.md", markdown_report(results))
        plot_grid(results, run / "benchmark.png")
    return results


__all__ = [
    "ALL_METHODS",
    "SHARED_METHODS",
    "TASKS",
    "GridError",
    "GridSettings",
    "aggregate_method",
    "markdown_report",
    "plot_grid",
    "run_grid",
    "seed_folder",
    "seeds_interval",
]
