"""Table 1 under both backends: every trained model of run folders flown in PyBullet and the twin.

For each run folder of ``snnpc reproduce`` (its ``settings.json``, the models under
``models/seed*/``), the test states are rebuilt as the run built them
(`snnpc.stages.evaluation.test_conditions`, from the run's seeds), and every model is flown from
them by its evaluation actor (`snnpc.stages.evaluation.make_actor`, the run's evaluation seed),
in groups of the run's batch, once with ``backend="pybullet"`` (as Table 1 is) and once with
``backend="analytic"`` (`quadrotor_gym.analytic_twin.AnalyticVectorEnv`, the same env
arguments), by `snnpc.evaluation.run_rollouts`. It prints, per method over all run folders
(``pooled``; with ``--per-run`` also per model, ``per-model``), the crash, left and right rates
of each backend with their 95% Wilson intervals (`snnpc.evaluation.wilson_interval`, as
Table 1 gives them), whether the two intervals overlap, and the share of rollouts whose outcome
(crash, left, right or timeout) is the same in both: the rollouts are paired (same model, start
and draws), so that share says more than the rates. How the paired rollouts differ
(``paired``: those that crash under one backend only, by the other's outcome; where both
crash, the steps) and the rest (``summary``: overlaps per model, whether the PyBullet rollouts
equal the ones the run saved, flight times) are tables too.

The script only reads the run folders: it writes nothing there (``--out`` and ``--save`` may
not point into one), and waits for a folder whose lock a live process holds (a run still
writing it).

    python benchmarks/twin_agreement.py RUN [RUN ...] [--workers 2] [--per-run] [--out table.md]
        [--save docs/results/benchmarks/twin_agreement.json]

``--save`` writes the counts per model (the paired outcomes, crash reasons, crash steps where
both crash, flight times), from which `tables` renders every table.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields
from pathlib import Path
from typing import Any

import torch
from results_file import benchmark_parser, machine_line, print_tables, save

from snnpc.evaluation import PolicyRollout, run_rollouts, wilson_interval
from snnpc.runfolder import LOCK_FILE, SETTINGS_FILE, has_artifact
from snnpc.settings import Seeds, Settings
from snnpc.stages.evaluation import EVALUATION_BATCH, make_actor, test_conditions
from snnpc.stages.training import load_model

BACKENDS = ("pybullet", "analytic")
RATES = ("crash", "left", "right")
OUTCOMES = (*RATES, "timeout")


def read_settings(run: Path) -> Settings:
    """The `Settings` a run folder's ``settings.json`` records (lists as the tuples they were).

    Raises:
        ValueError: the file names settings this version does not know.
    """
    data = json.loads((run / SETTINGS_FILE).read_text())
    known = {f.name for f in fields(Settings)}
    if set(data) - known:
        raise ValueError(f"{run / SETTINGS_FILE} has settings this version does not know: "
                         f"{sorted(set(data) - known)}")
    return Settings(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def writer_alive(run: Path) -> bool:
    """Whether a live process on this host holds the run folder's lock (it is being written).

    Read from the lock file's recorded owner (`snnpc.runfolder`): the lock itself is not
    touched, so a run that starts meanwhile is never refused because of this script.
    """
    try:
        owner = json.loads((run / LOCK_FILE).read_text())
        pid, host = int(owner["pid"]), owner["host"]
    except (FileNotFoundError, ValueError, KeyError, TypeError):
        return False  # no lock file, or one a run left behind while starting or dying
    if host != socket.gethostname():
        return True  # another machine's run: assume it is alive
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fly(job: tuple[Path, int, str, str]) -> dict[str, Any]:
    """One model of one run folder under one backend: its rollouts and the time they took.

    Args:
        job: ``(run folder, seed index, method name, backend)``.

    Returns:
        ``{"rollouts": [PolicyRollout, ...], "seconds": float}``.
    """
    run, seed_index, name, backend = job
    torch.set_num_threads(1)
    settings = read_settings(run)
    seeds = Seeds.from_settings(settings)
    path = run / "models" / f"seed{seed_index}" / f"{name}.pt"
    if not has_artifact(run, path):
        raise FileNotFoundError(f"{path}: no trained model (the run has not trained it yet)")
    actor = make_actor(load_model(name, path), seeds.evaluation[seed_index])
    states = test_conditions(settings, seeds)
    start = time.perf_counter()
    rollouts = run_rollouts(actor, states, settings.env_kwargs, settings.max_steps,
                            episode_ids=list(range(len(states))), batch_size=EVALUATION_BATCH,
                            backend=backend)
    return {"rollouts": rollouts, "seconds": time.perf_counter() - start}


def outcome(rollout: PolicyRollout) -> str:
    """Table 1's outcome of a rollout: ``"crash"``, ``"left"``, ``"right"`` or ``"timeout"``."""
    if rollout.crash_reason is not None:
        return "crash"
    return rollout.side or "timeout"


def compare(pybullet: list[PolicyRollout], analytic: list[PolicyRollout]) -> dict[str, Any]:
    """What one model's paired rollouts under the two backends give, as counts.

    Returns:
        ``{"rollouts": n, "paired": {PyBullet outcome: {twin outcome: rollouts}},
        "crash_reasons": {backend: {reason: rollouts}}, "both_crash_step_difference":
        {str(twin's crash step - PyBullet's): rollouts}}``.
    """
    paired = {a: dict.fromkeys(OUTCOMES, 0) for a in OUTCOMES}
    steps: dict[str, int] = {}
    for a, b in zip(pybullet, analytic, strict=True):
        paired[outcome(a)][outcome(b)] += 1
        if outcome(a) == outcome(b) == "crash":
            key = str(b.steps - a.steps)
            steps[key] = steps.get(key, 0) + 1
    reasons: dict[str, dict[str, int]] = {backend: {} for backend in BACKENDS}
    for backend, rollouts in zip(BACKENDS, (pybullet, analytic), strict=True):
        for rollout in rollouts:
            if rollout.crash_reason is not None:
                reason = reasons[backend]
                reason[rollout.crash_reason] = reason.get(rollout.crash_reason, 0) + 1
    return {"rollouts": len(pybullet), "paired": paired, "crash_reasons": reasons,
            "both_crash_step_difference": steps}


def add_counts(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The counts of `compare` summed over ``rows`` (models)."""
    total: dict[str, Any] = {"rollouts": sum(row["rollouts"] for row in rows),
                             "paired": {a: dict.fromkeys(OUTCOMES, 0) for a in OUTCOMES},
                             "crash_reasons": {backend: {} for backend in BACKENDS},
                             "both_crash_step_difference": {}}
    for row in rows:
        for a, by_twin in row["paired"].items():
            for b, count in by_twin.items():
                total["paired"][a][b] += count
        for backend, reasons in row["crash_reasons"].items():
            for reason, count in reasons.items():
                total["crash_reasons"][backend][reason] = (
                    total["crash_reasons"][backend].get(reason, 0) + count)
        for key, count in row["both_crash_step_difference"].items():
            differences = total["both_crash_step_difference"]
            differences[key] = differences.get(key, 0) + count
    return total


def rates(counts: dict[str, Any]) -> dict[str, dict[str, tuple[int, tuple[float, float]]]]:
    """Per rate and backend: the count and its 95% Wilson interval (as fractions)."""
    n, paired = counts["rollouts"], counts["paired"]
    per_backend = {"pybullet": {a: sum(paired[a].values()) for a in OUTCOMES},
                   "analytic": {b: sum(paired[a][b] for a in OUTCOMES) for b in OUTCOMES}}
    return {rate: {backend: (per_backend[backend][rate], wilson_interval(
        per_backend[backend][rate], n)) for backend in BACKENDS} for rate in RATES}


def overlapping(counts: dict[str, Any]) -> list[str]:
    """The rates whose intervals under the two backends overlap."""
    return [rate for rate, by in rates(counts).items()
            if by["pybullet"][1][0] <= by["analytic"][1][1]
            and by["analytic"][1][0] <= by["pybullet"][1][1]]


def same_outcome(counts: dict[str, Any]) -> float:
    """The share of paired rollouts that end the same way under both backends."""
    return sum(counts["paired"][a][a] for a in OUTCOMES) / counts["rollouts"]


def rates_table(rows: dict[str, dict[str, Any]], label: str) -> str:
    """Markdown: per row (``label``), each rate under PyBullet and the twin, whether the two
    intervals overlap, and the share of paired rollouts with the same outcome."""
    def cell(count: int, n: int, interval: tuple[float, float]) -> str:
        low, high = interval
        return f"{100 * count / n:.1f} [{100 * low:.0f}, {100 * high:.0f}]"

    header = [label, "rollouts"]
    for rate in RATES:
        header += [f"%{rate} PyBullet", f"%{rate} twin"]
    lines = ["| " + " | ".join([*header, "intervals overlap", "same outcome"]) + " |",
             "|" + "---|" * (len(header) + 2)]
    for name, counts in rows.items():
        n = counts["rollouts"]
        cells = [name, str(n)]
        for by in rates(counts).values():
            cells += [cell(n=n, count=by[b][0], interval=by[b][1]) for b in BACKENDS]
        apart = [rate for rate in RATES if rate not in overlapping(counts)]
        cells += [f"**no**: {', '.join(apart)}" if apart else f"all {len(RATES)}",
                  f"{100 * same_outcome(counts):.1f}%"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def disagreements(counts: dict[str, Any], crashed: str) -> str:
    """The rollouts that crash under one backend only (``crashed``), by the other's outcome."""
    others = [o for o in OUTCOMES if o != "crash"]
    paired = counts["paired"]
    ends = ({o: paired["crash"][o] for o in others} if crashed == "pybullet"
            else {o: paired[o]["crash"] for o in others})
    total = sum(ends.values())
    return f"{total}" + (" (" + ", ".join(f"{o} {k}" for o, k in ends.items() if k) + ")"
                         if total else "")


def step_differences(counts: dict[str, Any]) -> str:
    """Where both crash: how many on the same step, and how many the twin crashes later or
    earlier, with the largest difference (steps)."""
    differences = {int(k): v for k, v in counts["both_crash_step_difference"].items()}
    if not differences:
        return "-"
    later = {d: k for d, k in differences.items() if d > 0}
    earlier = {d: k for d, k in differences.items() if d < 0}
    cells = [f"{sum(differences.values())}: same step {differences.get(0, 0)}"]
    if later:
        cells.append(f"twin later {sum(later.values())} (up to {max(later)})")
    if earlier:
        cells.append(f"twin earlier {sum(earlier.values())} (up to {-min(earlier)})")
    return ", ".join(cells)


def reasons_text(reasons: dict[str, int]) -> str:
    """Crash reasons with their counts, ``"obstacle 12, ground 1"`` (``-`` where none)."""
    return ", ".join(f"{reason} {count}" for reason, count in sorted(reasons.items())) or "-"


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' tables of one result file: ``pooled`` (per method, over every run folder),
    ``paired`` (how the paired rollouts differ, per method), ``per-model`` and ``summary``."""
    measured = result["measured"]
    models = measured["models"]
    methods = list(dict.fromkeys(m["method"] for m in models))
    pooled = {name: add_counts([m for m in models if m["method"] == name]) for name in methods}
    per_model = {f"{m['run']}/seed{m['seed']} {m['method']}": m for m in models}
    line = machine_line(result)
    runs = len(measured["runs"])
    note = (f"{runs} run folder(s), {len(models)} models; rates in % of all rollouts, 95% "
            "Wilson intervals in brackets; same outcome: the share of paired rollouts (same "
            "model, start and draws) that end the same way under both backends (crash, left, "
            f"right or timeout). {line}\n")

    paired = ["| method | rollouts | same outcome | crash in PyBullet only (the twin's outcome) "
              "| crash in the twin only (PyBullet's outcome) | both crash: the twin's crash step "
              "| crash reasons, PyBullet | crash reasons, twin |", "|---|" + "---|" * 7]
    for name, counts in pooled.items():
        paired.append(f"| {name} | {counts['rollouts']} | {100 * same_outcome(counts):.1f}% | "
                      f"{disagreements(counts, 'pybullet')} | "
                      f"{disagreements(counts, 'analytic')} | {step_differences(counts)} | "
                      f"{reasons_text(counts['crash_reasons']['pybullet'])} | "
                      f"{reasons_text(counts['crash_reasons']['analytic'])} |")

    intervals = sum(len(overlapping(m)) for m in models)
    gaps = {label: abs(rates(m)["crash"]["pybullet"][0] - rates(m)["crash"]["analytic"][0])
            / m["rollouts"] for label, m in per_model.items()}
    widest = max(gaps, key=lambda label: gaps[label])
    crash = rates(per_model[widest])["crash"]
    twin_more = {label: rates(m)["crash"]["analytic"][0] - rates(m)["crash"]["pybullet"][0]
                 for label, m in per_model.items()}
    most = max(twin_more, key=lambda label: twin_more[label])
    seconds = {b: sum(m["seconds"][b] for m in models) for b in BACKENDS}
    saved = [m["same_as_saved"] for m in models if m["same_as_saved"] is not None]
    summary = ["| | |", "|---|---|",
               f"| models (run folder, seed, method) | {len(models)} in {runs} run folder(s) |",
               f"| per model, rate intervals that overlap | {intervals} of "
               f"{len(RATES) * len(models)} |",
               f"| per model, the widest crash-rate gap | {widest}: "
               f"{crash['pybullet'][0]} crashes in PyBullet, {crash['analytic'][0]} in the twin, "
               f"of {per_model[widest]['rollouts']} |",
               f"| per model, the twin's crashes minus PyBullet's, at most | {most}: "
               f"{twin_more[most]} |",
               "| PyBullet rollouts equal to those the runs saved | "
               + (f"{sum(saved)} of {len(saved)} models |" if saved else "no saved rollouts |"),
               f"| flight time, summed over the evaluations | PyBullet {seconds['pybullet']:,.0f} "
               f"s, twin {seconds['analytic']:,.0f} s "
               f"({seconds['analytic'] / seconds['pybullet']:.0%} of PyBullet's) |",
               f"| wall clock, {measured['workers']} worker(s) | "
               f"{measured['wall_seconds']:,.0f} s |"]
    return {"pooled": rates_table(pooled, "method") + "\n\n" + note,
            "paired": "\n".join(paired) + "\n\nPooled over the run folders; in brackets, how "
                      "the rollouts that crash under one backend only end under the other; "
                      "where both crash, the twin's crash step against PyBullet's. " + line
                      + "\n",
            "per-model": rates_table(per_model, "model") + "\n\n" + note,
            "summary": "\n".join(summary) + "\n\n" + line + "\n"}


def saved_rollouts(run: Path, seed_index: int, name: str) -> list[PolicyRollout] | None:
    """The PyBullet rollouts the run saved for this model, or None if it saved none."""
    path = run / "evaluation" / f"seed{seed_index}" / f"{name}.json"
    if not has_artifact(run, path):
        return None
    return [PolicyRollout.from_dict(r) for r in json.loads(path.read_text())["rollouts"]]


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("runs", type=Path, nargs="+", help="run folders of snnpc reproduce")
    parser.add_argument("--workers", type=int, default=1, help="processes (one model each)")
    parser.add_argument("--per-run", action="store_true",
                        help="also print the table per model (it is always saved)")
    parser.add_argument("--wait", type=float, default=3600.0,
                        help="seconds to wait for a run folder still being written")
    parser.add_argument("--out", type=Path, help="also write the tables to this file")
    args = parser.parse_args()
    runs = [run.resolve() for run in args.runs]
    for option, path in (("--out", args.out), ("--save", args.save)):
        if path is not None and any(run in path.resolve().parents for run in runs):
            parser.error(f"{option} {path} is inside a run folder: this script only reads them")
    deadline = time.monotonic() + args.wait
    for run in runs:
        while writer_alive(run):
            if time.monotonic() > deadline:
                parser.error(f"{run} is still being written (its lock is held)")
            print(f"waiting for {run} (a run holds its lock)", flush=True)
            time.sleep(30.0)
    jobs = []
    for run in runs:
        settings = read_settings(run)
        jobs += [(run, r, name, backend) for r in range(settings.n_seeds)
                 for name in settings.method_names for backend in BACKENDS]
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        flown = dict(zip(jobs, pool.map(fly, jobs), strict=True))
    wall = time.perf_counter() - start
    print(f"{len(jobs)} evaluations in {wall:.0f} s")

    models = []
    for (run, r, name, backend), result in flown.items():
        if backend != "pybullet":
            continue
        twin = flown[(run, r, name, "analytic")]
        saved = saved_rollouts(run, r, name)
        models.append({"run": run.name, "seed": r, "method": name,
                       **compare(result["rollouts"], twin["rollouts"]),
                       "seconds": {"pybullet": result["seconds"], "analytic": twin["seconds"]},
                       "same_as_saved": None if saved is None else (
                           [x.to_dict() for x in saved]
                           == [x.to_dict() for x in result["rollouts"]])})
    measured = {"runs": [str(run) for run in runs], "workers": args.workers,
                "wall_seconds": wall, "models": models}
    rendered = tables(save(args.save, "twin_agreement", sys.argv[1:], measured))
    if not args.per_run:
        rendered = {k: v for k, v in rendered.items() if k != "per-model"}
    print_tables(rendered)
    if args.out is not None:
        args.out.write_text("".join(f"{name}:\n{table}\n" for name, table in rendered.items()))


if __name__ == "__main__":
    main()
