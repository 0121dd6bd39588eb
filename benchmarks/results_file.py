"""The result file a benchmark writes with ``--save``, and how the docs' tables come from it.

Every benchmark script measures, then, with ``--save PATH``, writes what it measured with
:func:`save`: a JSON file holding the command, the machine (CPU, cores, load average, library
versions, date) and the measurements, raw (seconds, steps per second, ratios), under
``"measured"``. The script's ``tables(result) -> dict[str, str]`` renders its markdown tables
from that file alone, and prints them at the end of a run. The docs show those same tables:
``tools/render_tables.py`` fills each block named ``bench-<script>-<table>`` with
``tables(result)[<table>]`` of ``docs/results/benchmarks/<script>.json``, so a table in the
docs is what its committed result file gives, never typed. :func:`run` is a script's whole
command: parse (:func:`benchmark_parser`), measure, save, print; :func:`timed` and
:func:`after_warm_up` are the measuring loops the scripts share.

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
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from snnpc.runfolder import write_json_atomic

LIBRARIES = ("numpy", "scipy", "torch", "pybullet", "gymnasium", "stable_baselines3", "mujoco")
T = TypeVar("T")


def benchmark_parser(doc: str,
                     **integers: int | tuple[int | None, str]) -> argparse.ArgumentParser:
    """A benchmark's command line: described by its docstring's first line, with ``--save PATH``
    (the result file to write, ``docs/results/benchmarks/<script>.json`` for the docs) and an
    integer option per keyword, in their order: ``repeats=(5, "timed epochs")`` is
    ``--repeats N`` (default 5, that help), ``seed=0`` one without help, ``single_steps``
    ``--single-steps``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--save", type=Path, metavar="PATH",
                        help="write what was measured to this result file (JSON), e.g. "
                             "docs/results/benchmarks/<script>.json for the docs' tables")
    for name, option in integers.items():
        default, help_text = option if isinstance(option, tuple) else (option, None)
        parser.add_argument("--" + name.replace("_", "-"), type=int, default=default,
                            help=help_text)
    return parser


def run(parser: argparse.ArgumentParser, script: str,
        measure: Callable[[argparse.Namespace], Mapping[str, Any]],
        tables: Callable[[dict[str, Any]], dict[str, str]], *, one_core: bool = False,
        torch_threads: int | None = None) -> None:
    """Run ``benchmarks/<script>.py``: parse its command line, measure, save, print its tables.

    Args:
        parser: the script's command line (`benchmark_parser` and the script's own options).
        script: the benchmark's file name without ``.py``.
        measure: what the script measures, from the parsed arguments (JSON-serializable).
        tables: the script's tables of a result (`save`'s).
        one_core: measure on one core (`pin_to_one_core`).
        torch_threads: measure with torch on this many threads (None: torch's default).
    """
    args = parser.parse_args()
    if one_core:
        pin_to_one_core()
    if torch_threads is not None:
        import torch  # only the scripts that time torch load it

        torch.set_num_threads(torch_threads)
    print_tables(tables(save(args.save, script, sys.argv[1:], measure(args))))


def timed(function: Callable[..., T], /, *args: Any, **kwargs: Any) -> tuple[T, float]:
    """What ``function(*args, **kwargs)`` returns, and the wall-clock seconds it took."""
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def after_warm_up(measure: Callable[[], T], repeats: int,
                  warm_up: Callable[[], object] | None = None) -> list[T]:
    """``repeats`` calls of ``measure``, after a warm-up call not kept (``measure`` itself, or
    ``warm_up`` where given)."""
    (warm_up or measure)()
    return [measure() for _ in range(repeats)]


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
