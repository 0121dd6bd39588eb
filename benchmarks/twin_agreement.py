"""Table 1 under both backends: every trained model of run folders flown in PyBullet and the twin.

For each run folder of ``snnpc reproduce`` (its ``settings.json``, the models under
``models/seed*/``), the test states are rebuilt as the run built them
(`snnpc.stages.evaluation.test_conditions`, from the run's seeds), and every model is flown from
them by its evaluation actor (`snnpc.stages.evaluation.make_actor`, the run's evaluation seed),
in groups of the run's batch, once with ``backend="pybullet"`` (as Table 1 is) and once with
``backend="analytic"`` (`quadrotor_gym.analytic_twin.AnalyticVectorEnv`, the same env
arguments), by `snnpc.evaluation.run_rollouts`. It prints, per method over all run folders
(and with ``--per-run`` per folder), the crash, left and right rates of each backend with
their 95% Wilson intervals (`snnpc.evaluation.summarize`), whether the two intervals overlap,
and the share of rollouts whose outcome (crash, left, right or timeout) is the same in both:
the rollouts are paired (same model, start and draws), so that share says more than the
rates. It also says whether the PyBullet rollouts equal the ones the run saved.

The script only reads the run folders: it writes nothing there (``--out`` may not point into
one), and waits for a folder whose lock a live process holds (a run still writing it).

    python benchmarks/twin_agreement.py RUN [RUN ...] [--workers 2] [--out table.md]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from snnpc.evaluation import PolicyRollout, run_rollouts, summarize
from snnpc.runfolder import LOCK_FILE, SETTINGS_FILE, has_artifact
from snnpc.settings import Seeds, Settings
from snnpc.stages.evaluation import EVALUATION_BATCH, make_actor, test_conditions
from snnpc.stages.training import load_model

BACKENDS = ("pybullet", "analytic")
RATES = ("crash", "left", "right")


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
    """Rates with intervals under each backend, their overlap, and the paired agreement."""
    summaries = {"pybullet": summarize(pybullet), "analytic": summarize(analytic)}
    row: dict[str, Any] = {"n": len(pybullet), "same_outcome": float(np.mean(
        [outcome(a) == outcome(b) for a, b in zip(pybullet, analytic, strict=True)]))}
    for rate in RATES:
        (p_low, p_high), (a_low, a_high) = (summaries[b][f"{rate}_rate_ci"] for b in BACKENDS)
        row[rate] = {b: (summaries[b][f"{rate}_rate"], summaries[b][f"{rate}_rate_ci"])
                     for b in BACKENDS}
        row[rate]["overlap"] = p_low <= a_high and a_low <= p_high
    row["crash_reasons"] = {b: summaries[b]["crash_reasons"] for b in BACKENDS}
    return row


def table(rows: dict[str, dict[str, Any]]) -> str:
    """Markdown: per row, each rate under PyBullet and the twin, and whether they overlap."""
    def cell(value: tuple[float, tuple[float, float]]) -> str:
        rate, (low, high) = value
        return f"{100 * rate:.1f} [{100 * low:.0f}, {100 * high:.0f}]"

    header = ["method", "rollouts"]
    for rate in RATES:
        header += [f"%{rate} PyBullet", f"%{rate} twin", "overlap"]
    lines = ["| " + " | ".join([*header, "same outcome"]) + " |",
             "|" + "---|" * (len(header) + 1)]
    for label, row in rows.items():
        cells = [label, str(row["n"])]
        for rate in RATES:
            cells += [cell(row[rate]["pybullet"]), cell(row[rate]["analytic"]),
                      "yes" if row[rate]["overlap"] else "**no**"]
        lines.append("| " + " | ".join([*cells, f"{100 * row['same_outcome']:.1f}%"]) + " |")
    return "\n".join(lines)


def saved_rollouts(run: Path, seed_index: int, name: str) -> list[PolicyRollout] | None:
    """The PyBullet rollouts the run saved for this model, or None if it saved none."""
    path = run / "evaluation" / f"seed{seed_index}" / f"{name}.json"
    if not has_artifact(run, path):
        return None
    return [PolicyRollout.from_dict(r) for r in json.loads(path.read_text())["rollouts"]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run folders of snnpc reproduce")
    parser.add_argument("--workers", type=int, default=1, help="processes (one model each)")
    parser.add_argument("--per-run", action="store_true", help="also a table per run folder")
    parser.add_argument("--wait", type=float, default=3600.0,
                        help="seconds to wait for a run folder still being written")
    parser.add_argument("--out", type=Path, help="also write the tables to this file")
    args = parser.parse_args()
    runs = [run.resolve() for run in args.runs]
    if args.out is not None and any(run in args.out.resolve().parents for run in runs):
        parser.error(f"--out {args.out} is inside a run folder: this script only reads them")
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
    print(f"{len(jobs)} evaluations in {time.perf_counter() - start:.0f} s")

    pooled: dict[str, dict[str, list[PolicyRollout]]] = {}
    per_run: dict[str, dict[str, Any]] = {}
    seconds = dict.fromkeys(BACKENDS, 0.0)
    same_as_saved = []
    for (run, r, name, backend), result in flown.items():
        seconds[backend] += result["seconds"]
        pooled.setdefault(name, {b: [] for b in BACKENDS})[backend] += result["rollouts"]
        if backend == "pybullet":
            saved = saved_rollouts(run, r, name)
            if saved is not None:
                same_as_saved.append([x.to_dict() for x in saved]
                                     == [x.to_dict() for x in result["rollouts"]])
            per_run[f"{run.name}/seed{r} {name}"] = compare(
                result["rollouts"], flown[(run, r, name, "analytic")]["rollouts"])
    rows = {name: compare(by["pybullet"], by["analytic"]) for name, by in pooled.items()}
    text = [f"{len(runs)} run folder(s), {sum(r['n'] for r in rows.values())} rollouts per "
            "backend; rates in % of all rollouts, 95% Wilson intervals in brackets", "",
            table(rows), ""]
    overlaps = sum(row[rate]["overlap"] for row in per_run.values() for rate in RATES)
    text.append(f"Per model (one run folder and seed, {len(per_run)} models): "
                f"{overlaps} of {3 * len(per_run)} rate intervals overlap.")
    for label, row in rows.items():
        text.append(f"- {label} crash reasons: PyBullet {row['crash_reasons']['pybullet']}, "
                    f"twin {row['crash_reasons']['analytic']}")
    text.append(f"Flight time (wall clock, summed over the evaluations): PyBullet "
                f"{seconds['pybullet']:.0f} s, twin {seconds['analytic']:.0f} s.")
    if same_as_saved:
        text.append(f"PyBullet rollouts equal to those the runs saved: {sum(same_as_saved)} of "
                    f"{len(same_as_saved)} models.")
    if args.per_run:
        text += ["", table(per_run)]
    report = "\n".join(text)
    print(report)
    if args.out is not None:
        args.out.write_text(report + "\n")


if __name__ == "__main__":
    main()
