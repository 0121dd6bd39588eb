"""A task x method x seed grid: every method on every task, from several base seeds.

The tasks (`TASKS`), each run by its own machinery into ``OUT/<task>/seed<S>/``, one run
folder per base seed ``S``:

- ``"quadrotor"``: one `snnpc.pipeline.reproduce` run of `Settings` (``seed=S``,
  ``n_seeds=1``): its own iLQG demonstrations, one training and evaluation seed. Its SNN row
  is the SNN after its last epoch (``checkpoints = (epochs,)``).
- ``"avoiding"``: D3IL's Avoiding task, one `snnpc.tasks.avoiding.benchmark.run_benchmark`
  run of benchmark seed ``S``: its own draw of the scripted demonstrations, training and
  evaluation seeds.

The methods are the names both tasks know (`SHARED_METHODS`: MLP, SNN, RSNN, MDN-tuned,
Diffusion, Flow) and the quadrotor's MDN. A method that a task of the grid lacks (MDN on the
Avoiding task) is refused before anything runs, with a message naming it (`GridError`):
a grid is a full task x method table, never one with silent holes.

`run_grid` aggregates the per-seed runs' own results across seeds into ``OUT/results.json``,
``OUT/benchmark.md`` and ``OUT/benchmark.png``. Per task and method:

- success rate and entropy (the quadrotor's side entropy, 2 sides; the Avoiding task's
  behaviour entropy, 24 modes; each over successful rollouts, by its task's own definition):
  the mean over seeds with a 95% Student-t interval **across seeds** (seeds as the unit;
  undefined for one seed), and a 95% interval over the **pooled rollouts** of all seeds
  (success: Wilson's score interval of the pooled rate; entropy: a basic bootstrap of the
  mean over seeds, each seed's rollouts resampled apart, seeded);
- the quadrotor's crash rate, as the success rate;
- the Avoiding task's inference time (the median wall time of one batch-1 action, per seed;
  the quadrotor's runs do not record one).

``OUT`` itself is a run folder (`snnpc.runfolder`): locked while the grid runs, its
``settings.json`` records the grid and every task's full settings, and a grid of other settings
is refused unless ``force`` (which empties it first). Each per-seed folder follows the same
rules through its task's own run, so a stopped grid resumes where it stopped and recomputes
nothing that is there.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from tqdm.auto import tqdm

from snnpc.evaluation import (
    PolicyRollout,
    entropy_bootstrap_interval,
    side_entropy,
    wilson_interval,
)
from snnpc.pipeline import reproduce
from snnpc.runfolder import (
    ArtifactError,
    has_artifact,
    open_run_folder,
    write_atomic,
    write_json_atomic,
    write_text_atomic,
)
from snnpc.settings import METHOD_KINDS, SETTINGS_BEFORE_THEY_EXISTED, Settings
from snnpc.tasks.avoiding import benchmark as avoiding
from snnpc.tasks.avoiding.metrics import behaviour_entropy

TASKS = ("quadrotor", "avoiding")
QUADROTOR_ENV_ID = "QuadrotorObstacle-v0"  # the env of `Settings`' runs
TASK_METHODS: dict[str, tuple[str, ...]] = {"quadrotor": METHOD_KINDS,
                                            "avoiding": avoiding.METHODS}
# The methods every task knows, in the quadrotor's Table-1 order: the default grid.
SHARED_METHODS = tuple(m for m in METHOD_KINDS if m in avoiding.METHODS)
DEFAULT_SEEDS = (0, 1, 2, 3, 4)
BOOTSTRAP = 1000  # resamples of each pooled entropy interval
ENTROPY_NAMES = {"quadrotor": "side entropy", "avoiding": "behaviour entropy"}
SIDES = ("left", "right")  # the quadrotor's outcome labels 0 and 1
# One marker per method in benchmark.png, the same on every task.
MARKERS = {"MLP": "s", "SNN": "o", "MDN": "v", "RSNN": "D", "MDN-tuned": "^",
           "Diffusion": "P", "Flow": "X"}


class GridError(ValueError):
    """The grid cannot run as asked: an unknown task or method, or a task's invalid setting."""


@dataclass(frozen=True)
class GridSettings:
    """Everything that defines a grid (with every task's resolved settings, its ``settings.json``).

    Args:
        tasks: some of `TASKS`, in the report's order.
        methods: the methods run on every task, in the tables' order (default
            `SHARED_METHODS`).
        seeds: base seeds, integers >= 0; one run per task and base seed.
        quick: each task's quick settings (`Settings.quick`, `BenchmarkSettings.quick`): a
            smoke run, not a result.
        test_rollouts: test rollouts per method and seed on every task (None: each task's
            default: 150 on the quadrotor, D3IL's 480 on the Avoiding task; quick 4 and 48).
        obs_mode, action_mode, start_offset: the quadrotor's env (`Settings`; None: its
            default).
        snn_draws: how the SNN draws its configurations on every task (`Settings.snn_draws`,
            `BenchmarkSettings.snn_draws`; None: their default, the paper's per-step draws).

    Raises:
        GridError: an unknown, repeated or missing task, method or seed; a method that a task
            of the grid lacks; a setting that a task's own settings refuse (its message, after
            the task's name).
    """

    tasks: tuple[str, ...] = TASKS
    methods: tuple[str, ...] = SHARED_METHODS
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    quick: bool = False
    test_rollouts: int | None = None
    obs_mode: str | None = None
    action_mode: str | None = None
    start_offset: float | None = None
    snn_draws: str | None = None

    def __post_init__(self) -> None:
        for name, known in (("tasks", TASKS), ("methods", METHOD_KINDS)):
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
        for task in self.tasks:
            lacking = [m for m in self.methods if m not in TASK_METHODS[task]]
            if lacking:
                raise GridError(f"the {task} task has no method {lacking[0]} (its methods: "
                                f"{' '.join(TASK_METHODS[task])}): drop {lacking[0]} from "
                                f"--methods or {task} from --tasks")
        object.__setattr__(self, "seeds", tuple(self.seeds))
        if not self.seeds:
            raise GridError("seeds must name at least one base seed")
        if any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0
               for s in self.seeds):
            raise GridError(f"seeds must be integers >= 0, got {list(self.seeds)}")
        if len(set(self.seeds)) != len(self.seeds):
            raise GridError(f"seeds name a seed more than once: {list(self.seeds)}")
        # Build each task's settings once, so that an invalid one fails here, not mid-grid.
        for task in self.tasks:
            try:
                self.task_settings(task)
            except ValueError as error:
                raise GridError(f"{task}: {error}") from error

    def task_settings(self, task: str) -> Settings | avoiding.BenchmarkSettings:
        """The settings of ``task``'s runs (the quadrotor's of the first base seed)."""
        return (self.quadrotor_settings(self.seeds[0]) if task == "quadrotor"
                else self.avoiding_settings())

    def quadrotor_settings(self, seed: int) -> Settings:
        """The `reproduce` settings of base seed ``seed``: one seed, SNN at its last epoch."""
        overrides: dict[str, Any] = {"seed": seed, "n_seeds": 1, "methods": self.methods}
        for name in ("test_rollouts", "obs_mode", "action_mode", "start_offset", "snn_draws"):
            if getattr(self, name) is not None:
                overrides[name] = getattr(self, name)
        settings = Settings.quick(**overrides) if self.quick else Settings(**overrides)
        return dataclasses.replace(settings, checkpoints=(settings.epochs,))

    def avoiding_settings(self) -> avoiding.BenchmarkSettings:
        """The Avoiding benchmark's settings (the same for every benchmark seed)."""
        overrides: dict[str, Any] = {"methods": self.methods}
        for name in ("test_rollouts", "snn_draws"):
            if getattr(self, name) is not None:
                overrides[name] = getattr(self, name)
        factory = avoiding.BenchmarkSettings
        return factory.quick(**overrides) if self.quick else factory(**overrides)

    def to_dict(self) -> dict[str, Any]:
        """The grid and every task's resolved settings, JSON-ready (``OUT/settings.json``)."""
        data = dataclasses.asdict(self)
        for task in self.tasks:  # the quadrotor's but its base seed, which ``seeds`` gives
            data[task] = {k: v for k, v in self.task_settings(task).to_dict().items()
                          if k != "seed"}
        return data


# -- one task, one base seed -------------------------------------------------------------------


def seed_folder(out: Path, task: str, seed: int) -> Path:
    """The run folder of one task and base seed: ``OUT/<task>/seed<S>``."""
    return Path(out) / task / f"seed{seed}"


def quadrotor_row(settings: Settings, method: str) -> str:
    """The quadrotor's Table-1 row of ``method``: ``SNN(e)`` for the SNN, else its name."""
    return f"SNN({settings.epochs})" if method == "SNN" else method


def run_quadrotor_seed(grid: GridSettings, seed: int, folder: Path, workers: int = 1,
                       progress: bool = True) -> dict[str, dict[str, Any]]:
    """Run (or resume) the quadrotor's `reproduce` run of base seed ``seed`` in ``folder``.

    Returns:
        Per method its seed record (see `seed_record`): counts from the run's summaries, the
        outcome of every test rollout from its saved rollouts.

    Raises:
        snnpc.runfolder.RunFolderError: as `reproduce`; `ArtifactError` if a rollouts file is
            missing or corrupt.
    """
    settings = grid.quadrotor_settings(seed)
    results = reproduce(settings, folder, workers=workers, progress=progress)
    records = {}
    for method in grid.methods:
        row = quadrotor_row(settings, method)
        summary = results["methods"][row]["per_seed"][0]
        path = folder / "evaluation" / "seed0" / f"{row}.json"
        if not has_artifact(folder, path):
            raise ArtifactError(f"{path} is missing; rerun with --force to start the grid "
                                "afresh")
        rollouts = [PolicyRollout.from_dict(r) for r in json.loads(path.read_text())["rollouts"]]
        successes = np.array([r.success for r in rollouts])
        labels = np.array([SIDES.index(r.side) if r.success and r.side in SIDES else -1
                           for r in rollouts])
        records[method] = seed_record(
            row=row, n_rollouts=summary["n_rollouts"], success_rate=summary["success_rate"],
            entropy=summary["side_entropy"], successes=successes, labels=labels,
            crash_rate=summary["crash_rate"])
    return records


def run_avoiding_seed(grid: GridSettings, seed: int, folder: Path, workers: int = 1,
                      progress: bool = True) -> dict[str, dict[str, Any]]:
    """Run (or resume) the Avoiding benchmark of benchmark seed ``seed`` in ``folder``.

    Returns:
        Per method its seed record (see `seed_record`), from the run's results and its saved
        rollouts.

    Raises:
        snnpc.runfolder.RunFolderError: as `snnpc.tasks.avoiding.benchmark.run_benchmark`.
    """
    report = avoiding.run_benchmark(grid.avoiding_settings(), [seed], folder, workers=workers,
                                    progress=progress)
    by_method = {r["method"]: r for r in report["results"]}
    records = {}
    for method in grid.methods:
        result = by_method[method]
        summary = result["summary"]
        with np.load(avoiding.result_path(folder, method, seed).with_suffix(".npz")) as data:
            successes, modes = data["successes"].astype(bool), data["modes"]
        records[method] = seed_record(
            row=method, n_rollouts=summary["n_rollouts"], success_rate=summary["success_rate"],
            entropy=summary["entropy"], successes=successes,
            labels=np.where(successes, modes, -1),
            inference_seconds=result["timings"]["inference_seconds"])
    return records


def seed_record(row: str, n_rollouts: int, success_rate: float, entropy: float,
                successes: np.ndarray, labels: np.ndarray, crash_rate: float | None = None,
                inference_seconds: float | None = None) -> dict[str, Any]:
    """One method's outcome on one task and base seed, as `aggregate_method` reads it.

    Args:
        row: the method's name in its task's own run (the quadrotor's SNN: ``SNN(e)``).
        n_rollouts: its test rollouts.
        success_rate: the run's own success rate.
        entropy: the run's own entropy (NaN on the quadrotor when no rollout succeeded; 0 on
            the Avoiding task, D3IL's convention).
        successes: ``(n_rollouts,)`` bool, each rollout's success.
        labels: ``(n_rollouts,)`` int, each successful rollout's outcome (the quadrotor's side
            0 = left, 1 = right; the Avoiding mode 0..23), -1 for the others.
        crash_rate: the quadrotor's crash rate (None on the Avoiding task).
        inference_seconds: one batch-1 action's median wall time, s (None where not recorded).

    Returns:
        The record, JSON-ready.

    Raises:
        ValueError: the rollouts disagree with the run's success rate.
    """
    successes = np.asarray(successes, dtype=bool)
    if len(successes) != n_rollouts or not math.isclose(successes.mean(), success_rate):
        raise ValueError(f"{row}: {len(successes)} saved rollouts, success rate "
                         f"{successes.mean():.4f}, disagree with the run's {n_rollouts} "
                         f"rollouts at {success_rate:.4f}")
    return {"row": row, "n_rollouts": int(n_rollouts), "success_rate": float(success_rate),
            "successes": int(successes.sum()), "entropy": float(entropy),
            "crash_rate": None if crash_rate is None else float(crash_rate),
            "inference_seconds": (None if inference_seconds is None
                                  else float(inference_seconds)),
            "outcomes": {"successes": successes.tolist(),
                         "labels": np.asarray(labels, dtype=int).tolist()}}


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


def quadrotor_entropy(labels: np.ndarray) -> float:
    """The quadrotor's side entropy of successful rollouts' sides (0 = left, 1 = right)."""
    return side_entropy([SIDES[int(label)] for label in labels])


def avoiding_entropy(labels: np.ndarray) -> float:
    """D3IL's behaviour entropy of successful rollouts' modes."""
    return behaviour_entropy(labels)


TASK_ENTROPY: dict[str, Callable[[np.ndarray], float]] = {"quadrotor": quadrotor_entropy,
                                                           "avoiding": avoiding_entropy}
# Each task's run of one base seed, and its env.
TASK_RUNNERS: dict[str, Callable[..., dict[str, dict[str, Any]]]] = {
    "quadrotor": run_quadrotor_seed, "avoiding": run_avoiding_seed}
TASK_ENV_IDS = {"quadrotor": QUADROTOR_ENV_ID, "avoiding": avoiding.ENV_ID}


def _rate(records: Sequence[dict[str, Any]], key: str, count: Callable[[dict[str, Any]], int]
          ) -> dict[str, Any]:
    """A rate's mean over seeds with its interval across seeds, and its pooled Wilson interval."""
    per_seed = [r[key] for r in records]
    mean, low, high = seeds_interval(per_seed)
    events, total = sum(count(r) for r in records), sum(r["n_rollouts"] for r in records)
    return {"mean": mean, "interval_across_seeds": [low, high], "per_seed": per_seed,
            "pooled": {"rate": events / total, "events": events, "rollouts": total,
                       "interval": list(wilson_interval(events, total))}}


def aggregate_method(task: str, seeds: Sequence[int],
                     records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One task and method across seeds: success, entropy, crash rate, inference time.

    Args:
        task: one of `TASKS` (its entropy's definition).
        seeds: the base seeds, in the order of ``records``.
        records: the method's seed record per seed (`seed_record`).

    Returns:
        ``success_rate`` (and the quadrotor's ``crash_rate``): ``mean`` over seeds,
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
                        outcomes, TASK_ENTROPY[task], BOOTSTRAP))},
        "crash_rate": None, "inference_seconds": None}
    if task == "quadrotor":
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
        entropy = ENTROPY_NAMES[task]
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
        ax.set(xlim=(-0.05, 1.05), ylim=(-0.05, 1.05), xlabel=ENTROPY_NAMES[task],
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
    cells = [(task, seed) for task in grid.tasks for seed in grid.seeds]
    # the tasks' settings, nested, as runs from before some of them existed had them
    before = {"quadrotor": SETTINGS_BEFORE_THEY_EXISTED,
              "avoiding": avoiding.SETTINGS_BEFORE_THEY_EXISTED}
    with open_run_folder(Path(out), grid.to_dict(), force=force, missing_as=before) as run:
        records: dict[str, list[dict[str, dict[str, Any]]]] = {task: [] for task in grid.tasks}
        with tqdm(total=len(cells), desc="benchmark grid", disable=not progress) as bar:
            for task, seed in cells:
                bar.set_postfix_str(f"{task} seed {seed}")
                records[task].append(TASK_RUNNERS[task](
                    grid, seed, seed_folder(run, task, seed), workers, progress))
                bar.update()
        tasks: dict[str, Any] = {}
        for task in grid.tasks:
            methods = {}
            for method in grid.methods:
                per_seed = [by_method[method] for by_method in records[task]]
                methods[method] = {**aggregate_method(task, grid.seeds, per_seed),
                                   "per_seed": per_seed}
            tasks[task] = {"env_id": TASK_ENV_IDS[task],
                           "test_rollouts": grid.task_settings(task).test_rollouts,
                           "folders": {str(s): seed_folder(Path(), task, s).as_posix()
                                       for s in grid.seeds},
                           "methods": methods}
        results = {"settings": grid.to_dict(), "tasks": tasks,
                   "wall_seconds": time.perf_counter() - start}
        write_json_atomic(run / "results.json", results)
        write_text_atomic(run / "benchmark.md", markdown_report(results))
        plot_grid(results, run / "benchmark.png")
    return results


__all__ = [
    "SHARED_METHODS",
    "TASKS",
    "TASK_ENTROPY",
    "TASK_METHODS",
    "TASK_RUNNERS",
    "GridError",
    "GridSettings",
    "aggregate_method",
    "markdown_report",
    "plot_grid",
    "run_avoiding_seed",
    "run_grid",
    "run_quadrotor_seed",
    "seed_folder",
    "seed_record",
    "seeds_interval",
]
