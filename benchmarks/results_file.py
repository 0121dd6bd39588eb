"""The result file a benchmark writes with ``--save``, and how the docs' tables come from it.

Every benchmark script measures, then, with ``--save PATH``, writes what it measured with
:func:`save`: a JSON file holding the command, the machine (CPU, cores, load average, library
versions, date) and the measurements, raw (seconds, steps per second, ratios), under
``"measured"``. The script's ``tables(result) -> dict[str, str]`` renders its markdown tables
from that file alone, and prints them at the end of a run. The docs show those same tables:
``tools/render_tables.py`` fills each block named ``bench-<script>-<table>`` with
``tables(result)[<table>]`` of ``docs/results/benchmarks/<script>.json``, so a table in the
docs is what its committed result file gives, never typed.

    python benchmarks/env_step.py --save docs/results/benchmarks/env_step.json
    python tools/render_tables.py
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import os
import platform
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from snnpc.runfolder import write_json_atomic

LIBRARIES = ("numpy", "scipy", "torch", "pybullet", "gymnasium", "stable_baselines3", "mujoco")


def benchmark_parser(doc: str) -> argparse.ArgumentParser:
    """A benchmark's command line: described by its docstring's first line, with ``--save PATH``
    (the result file to write, ``docs/results/benchmarks/<script>.json`` for the docs)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--save", type=Path, metavar="PATH",
                        help="write what was measured to this result file (JSON), e.g. "
                             "docs/results/benchmarks/<script>.json for the docs' tables")
    return parser


def pin_to_one_core() -> None:
    """Run this process on one core (the lowest it may use), as the speed benchmarks do."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def table(rows: list[str], note: str, result: Mapping[str, Any]) -> str:
    """A markdown table's ``rows``, then ``note`` and where the result was measured."""
    return "\n".join(rows) + "\n\n" + note + " " + machine_line(result) + "\n"


def machine() -> dict[str, Any]:
    """The machine a measurement ran on: CPU, cores, load average, versions, date (UTC)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return {"cpu": cpu, "cores": os.cpu_count(), "load_average": list(os.getloadavg()),
            "python": platform.python_version(), "versions": versions,
            "date": datetime.datetime.now(datetime.timezone.utc).date().isoformat()}


def save(path: Path | None, script: str, argv: list[str],
         measured: Mapping[str, Any]) -> dict[str, Any]:
    """The result of one run of ``benchmarks/<script>.py``, written to ``path`` if given.

    Args:
        path: the result file to write atomically (JSON), or None to write nothing.
        script: the benchmark's file name without ``.py``.
        argv: the command-line arguments it ran with (``sys.argv[1:]``), ``--save`` dropped.
        measured: what it measured, JSON-serializable (non-finite floats become null).

    Returns:
        The result, as ``tables`` reads it: ``{"benchmark", "command", "machine", "measured"}``.
    """
    kept, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--save":
            skip = True
        elif not arg.startswith("--save="):
            kept.append(arg)
    result = {"benchmark": script, "command": " ".join([f"python benchmarks/{script}.py", *kept]),
              "machine": machine(), "measured": dict(measured)}
    if path is not None:
        write_json_atomic(path, result)
        result = json.loads(path.read_text())  # what tables() will read: nulls for non-finite
    return result


def machine_line(result: Mapping[str, Any]) -> str:
    """One line saying where and when a result was measured, for under a table."""
    m = result["machine"]
    load = ", ".join(f"{x:.1f}" for x in m["load_average"])
    return (f"Measured {m['date']} on {m['cpu']} ({m['cores']} cores, load average {load}): "
            f"`{result['command']}`.")


def print_tables(tables: Mapping[str, str]) -> None:
    """Print a benchmark's tables, each under its name."""
    for name, table in tables.items():
        print(f"\n{name}:\n{table}")
