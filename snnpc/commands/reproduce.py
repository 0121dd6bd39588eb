"""Reproduce the paper's Table 1 in one run folder (resumable, never overwritten without --force).

The run covers iLQG demonstrations, EM training of MLP, SNN and MDN policies, and evaluation in
PyBullet. The demonstrations and the evaluation rollouts run in this process, on a pool of
--workers processes, or on a Dask or Ray cluster (--executor); the results are the same.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from snnpc.executors import DEFAULT_CONNECT_TIMEOUT, ExecutorError, ExecutorSpec, open_executor
from snnpc.setting_options import add_setting_arguments, setting_overrides
from snnpc.settings import QUICK_SIZES, Settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``snnpc reproduce``: run folder, seeds, executor, env modes and run sizes."""
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="run folder")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes for demos and rollouts: of the local pool, or of a local "
                             "Dask cluster or Ray instance (1)")
    parser.add_argument("--executor", default="local", metavar="local|dask[=ADDRESS]|ray[=ADDRESS]",
                        help="where demos and rollouts run: local (this process, or a pool of "
                             "--workers), dask or ray (a local cluster of --workers processes), "
                             "dask=ADDRESS (a Dask scheduler, e.g. tcp://host:8786) or "
                             "ray=ADDRESS (a Ray cluster: auto, host:6379 or ray://host:10001); "
                             "the results are the same (local)")
    parser.add_argument("--connect-timeout", type=float, default=DEFAULT_CONNECT_TIMEOUT,
                        help=f"seconds to wait for the cluster at an executor's ADDRESS "
                             f"({DEFAULT_CONNECT_TIMEOUT:g})")
    parser.add_argument("--quick", action="store_true", help="minutes-long smoke run")
    parser.add_argument("--force", action="store_true", help="overwrite an existing run folder")
    # One option per setting, generated from Settings' fields (snnpc.setting_options).
    add_setting_arguments(parser, Settings, quick=QUICK_SIZES)
    parser.add_argument("--gif", action="store_true",
                        help="also save a GIF of one test rollout per method (videos/)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    """``snnpc reproduce``: run the pipeline into ``--out``, print Table 1 and a summary.

    The exit status is 0, or 2 (with a message on stderr) for invalid settings, an unknown
    ``--executor``, a cluster that cannot be reached within ``--connect-timeout`` (before
    anything is written) or too many crashed demonstrations (``--max-demo-crash-rate``). A run
    folder that cannot be used (see `snnpc.pipeline.reproduce`) raises
    `snnpc.runfolder.RunFolderError`, which `snnpc.cli.main` reports the same way.
    """
    # torch and PyBullet only when running
    from snnpc.pipeline import reproduce
    from snnpc.stages.demonstrations import DemoCrashRateError

    overrides = setting_overrides(args, Settings)
    try:
        settings = Settings.quick(**overrides) if args.quick else Settings(**overrides)
    except ValueError as error:
        print(f"snnpc reproduce: {error}", file=sys.stderr)
        return 2
    if args.workers < 1:
        print(f"snnpc reproduce: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    if not args.connect_timeout > 0:
        print(f"snnpc reproduce: --connect-timeout must be > 0 s, got {args.connect_timeout}",
              file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        spec = ExecutorSpec.parse(args.executor)
        with open_executor(spec, args.workers, args.connect_timeout) as executor:
            results = reproduce(settings, args.out, force=args.force,
                                progress=not args.no_progress, videos=args.gif,
                                executor=executor)
    except (ExecutorError, DemoCrashRateError) as error:
        print(f"snnpc reproduce: {error}", file=sys.stderr)
        return 2
    print((args.out / "table1.md").read_text())
    demos = results["demonstrations"]
    print(f"demonstrations: {demos['n_trajectories']} trajectories, crash rate "
          f"{100 * demos['crash_rate']:.1f}%, left {100 * demos['left_fraction']:.0f}% / right "
          f"{100 * demos['right_fraction']:.0f}%")
    print(f"done in {time.perf_counter() - start:.0f} s; outputs in {args.out}")
    return 0
