"""The imitation benchmark's report: aggregates over seeds, ``results.md`` and ``paths.png``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from snn_policy.io import write_atomic
from snnpc.evaluation import entropy_bootstrap_interval, mean_interval, wilson_interval
from snnpc.imitation.evaluation import ModeEvaluation
from snnpc.imitation.files import load_evaluation, result_path
from snnpc.imitation.parts import TaskParts
from snnpc.imitation.settings import BenchmarkSettings
from snnpc.runfolder import write_json_atomic, write_text_atomic


def aggregate(results: Sequence[dict[str, Any]], methods: Sequence[str]) -> dict[str, Any]:
    """Per method: means over seeds of success, entropy, score and timings, with spreads.

    Each metric gets ``mean``, ``std`` (over seeds, ddof 1; 0 for one seed), ``min``,
    ``max``, ``interval`` (normal-approximation 95% interval of the mean over seeds) and
    ``per_seed``; success and entropy also the pooled rollouts' 95% intervals (``pooled``:
    Wilson's for success, the basic bootstrap for entropy, both over all seeds' rollouts,
    each seed's modes kept apart).
    """
    table: dict[str, Any] = {}
    for method in methods:
        rows = sorted((r for r in results if r["method"] == method), key=lambda r: r["seed"])
        if not rows:
            continue

        def stats(values: list[float]) -> dict[str, Any]:
            mean, low, high = mean_interval(values)
            return {"mean": mean, "std": float(np.std(values, ddof=1)) if len(values) > 1
                    else 0.0, "min": float(np.min(values)), "max": float(np.max(values)),
                    "interval": [low, high], "per_seed": values}

        entry: dict[str, Any] = {"seeds": [r["seed"] for r in rows]}
        for key in ("success_rate", "entropy", "score"):
            entry[key] = stats([float(r["summary"][key]) for r in rows])
        for key in ("training_seconds", "evaluation_seconds", "inference_seconds"):
            entry[key] = stats([float(r["timings"][key]) for r in rows])
        entry["diverged"] = [{"seed": r["seed"], "reason": r["training"]["diverged"]}
                             for r in rows if "diverged" in r.get("training", {})]
        entry["per_seed_intervals"] = {
            "success": [r["summary"]["success_interval"] for r in rows],
            "entropy": [r["summary"]["entropy_interval"] for r in rows]}
        table[method] = entry
    return table


def _cell(stats: dict[str, Any], digits: int = 2) -> str:
    low, high = stats["interval"]
    return (f"{stats['mean']:.{digits}f} [{max(low, 0.0):.{digits}f}, "
            f"{min(high, 1.0):.{digits}f}] (min {stats['min']:.{digits}f}, max "
            f"{stats['max']:.{digits}f})")


def _seconds(stats: dict[str, Any]) -> str:
    return f"{stats['mean']:.1f} +- {stats['std']:.1f}"


def markdown_table(task: TaskParts, table: dict[str, Any], settings: BenchmarkSettings) -> str:
    """The results as a Markdown table (means over seeds, 95% intervals, timings)."""
    seeds = sorted({s for entry in table.values() for s in entry["seeds"]})
    lines = [
        f"{task.env_id}, {len(task.mode_names) * settings.n_per_mode} scripted demonstrations "
        "per seed, "
        f"{settings.test_rollouts} test rollouts per method and seed, seeds {seeds}. "
        "Success and entropy: mean over seeds [normal 95% interval of that mean] (min, max "
        "over seeds). Times: mean +- std over seeds.",
        "",
        f"| method | success | {task.entropy_name} | D3IL score | modes reached (of "
        f"{len(task.mode_names)}) | "
        "training (s) | evaluation (s) | one action, batch 1 (us) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, entry in table.items():
        modes = entry.get("modes_reached", [])
        reached = "-" if not modes else f"{np.mean(modes):.1f} ({min(modes)}-{max(modes)})"
        inference = entry["inference_seconds"]
        lines.append(
            f"| {method} | {_cell(entry['success_rate'])} | {_cell(entry['entropy'])} | "
            f"{entry['score']['mean']:.2f} | {reached} | "
            f"{_seconds(entry['training_seconds'])} | {_seconds(entry['evaluation_seconds'])} | "
            f"{1e6 * inference['mean']:.0f} +- {1e6 * inference['std']:.0f} |")
    lines += ["", "Per seed (success / entropy):", "",
              "| method | " + " | ".join(f"seed {s}" for s in seeds) + " |",
              "|---|" + "---|" * len(seeds)]
    for method, entry in table.items():
        cells = dict(zip(entry["seeds"], zip(entry["success_rate"]["per_seed"],
                                             entry["entropy"]["per_seed"], strict=True),
                         strict=True))
        lines.append(f"| {method} | " + " | ".join(
            f"{cells[s][0]:.2f} / {cells[s][1]:.2f}" if s in cells else "-" for s in seeds)
            + " |")
    diverged = [(method, d) for method, entry in table.items()
                for d in entry.get("diverged", [])]
    if diverged:
        lines += ["", "Training that diverged (evaluated with the weights from before the "
                  "epoch that diverged):", ""]
        lines += [f"- {method}, seed {d['seed']}: {d['reason'].split(';')[0]}"
                  for method, d in diverged]
    return "\n".join(lines) + "\n"


def _write_png(task: TaskParts, path: Path, evaluations: dict[str, ModeEvaluation],
               max_paths: int | None) -> None:
    def write(tmp: str) -> None:
        # matplotlib picks the format from the suffix: draw beside, then move onto ``tmp``.
        png = Path(tmp).with_suffix(".png")
        task.plot_paths(evaluations, png, max_paths)
        png.replace(tmp)

    write_atomic(path, write)


def write_report(task: TaskParts, settings: BenchmarkSettings, seeds: Sequence[int], out: Path,
                 results: Sequence[dict[str, Any]],
                 max_paths: int | None = 100) -> dict[str, Any]:
    """``results.json``, ``results.md`` and ``paths.png`` (the first seed's rollouts)."""
    table = aggregate(results, settings.methods)

    evaluations: dict[str, list[ModeEvaluation]] = {}
    for method in table:
        for result in sorted((r for r in results if r["method"] == method),
                             key=lambda r: r["seed"]):
            npz = result_path(out, method, result["seed"]).with_suffix(".npz")
            evaluations.setdefault(method, []).append(
                load_evaluation(npz, result["summary"], task.crash_reason))
    for method, entry in table.items():
        runs = evaluations[method]
        entry["modes_reached"] = [int(np.count_nonzero(e.mode_counts)) for e in runs]
        successes = int(sum(int(e.successes.sum()) for e in runs))
        total = int(sum(e.n_rollouts for e in runs))
        entry["pooled"] = {"success_interval": list(wilson_interval(successes, total)),
                           "entropy_interval": list(entropy_bootstrap_interval(
                               [(e.successes, e.modes) for e in runs], task.entropy,
                               bootstrap=min(settings.bootstrap, 500)))}
    report = {"env_id": task.env_id, "n_modes": len(task.mode_names),
              "settings": settings.to_dict(),
              "seeds": list(seeds), "methods": table,
              "results": sorted(results, key=lambda r: (r["seed"], settings.methods.index(
                  r["method"])))}
    write_json_atomic(out / "results.json", report)
    write_text_atomic(out / "results.md", markdown_table(task, table, settings))
    first = {method: runs[0] for method, runs in evaluations.items()}
    if first:
        _write_png(task, out / "paths.png", first, max_paths)
    return report


__all__ = ["aggregate", "markdown_table", "write_report"]
