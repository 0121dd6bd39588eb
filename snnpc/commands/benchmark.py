"""Run a task x method x seed grid in one run folder (resumed; overwritten only with --force).

Per task (the quadrotor's Table-1 pipeline; D3IL's Avoiding task; PointMaze's six routes) and
base seed, the task's own run into OUT/<task>/seed<S>/, with its own demonstrations; then,
across seeds, OUT/results.json, OUT/benchmark.md (success and entropy with 95% intervals across
seeds and over the pooled rollouts, the quadrotor's crash rate, the imitation tasks' inference
time) and OUT/benchmark.png (per task, success vs entropy, one marker per method). A method a
task of the grid lacks is refused.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from snnpc.setting_options import add_setting_arguments, setting_overrides
from snnpc.settings import Settings

QUADROTOR_OPTIONS = ("obs_mode", "action_mode", "start_offset")  # the quadrotor's own options


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``snnpc benchmark``: the grid, the run folder and run sizes."""
    parser.add_argument("--out", type=Path, default=Path("runs/benchmark"),
                        help="the grid's run folder (runs/benchmark)")
    parser.add_argument("--tasks", nargs="+", metavar="TASK",
                        help="some of quadrotor avoiding pointmaze (all)")
    parser.add_argument("--methods", nargs="+", metavar="METHOD",
                        help="the methods run on every task: some of MLP SNN MDN RSNN "
                             "MDN-tuned Diffusion Flow (all of them)")
    parser.add_argument("--seeds", nargs="+", type=int, metavar="S",
                        help="base seeds, one run per task and seed with its own "
                             "demonstrations (0 1 2 3 4)")
    parser.add_argument("--quick", action="store_true",
                        help="every task's quick settings: a smoke run of seconds per seed")
    parser.add_argument("--force", action="store_true",
                        help="empty a run folder of another grid and start afresh")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes of each run: the quadrotor's demonstrations and "
                             "rollouts, the imitation tasks' (method, seed) pairs (1)")
    parser.add_argument("--test-rollouts", type=int,
                        help="test rollouts per method and seed on every task (quadrotor 150, "
                             "avoiding and pointmaze 480; quick 4, 48 and 24)")
    # the quadrotor's own options, generated from its Settings (snnpc.setting_options)
    add_setting_arguments(parser.add_argument_group("the quadrotor's env"), Settings,
                          QUADROTOR_OPTIONS)
    # The names of snnpc.actors.DRAWS (not imported: torch only when running; the settings
    # check them again).
    parser.add_argument("--snn-draws", choices=("step", "episode"),
                        help="how the SNN draws its configurations on every task: afresh at "
                             "every step (step, the paper's and the default) or one uniform "
                             "per Bernoulli unit for the episode (episode)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    """``snnpc benchmark``: run the grid into ``--out``, print its tables.

    The exit status is 0, or 2 with one line on stderr for an unknown task or method, a method
    a task lacks, any other invalid setting, or a quadrotor seed whose demonstrations crash too
    often. A run folder that cannot be used raises `snnpc.runfolder.RunFolderError`, which
    `snnpc.cli.main` reports the same way.
    """
    # torch and PyBullet only when running
    from snnpc.benchmark import (
        DEFAULT_SEEDS,
        SHARED_METHODS,
        TASKS,
        GridError,
        GridSettings,
        run_grid,
    )
    from snnpc.stages.demonstrations import DemoCrashRateError

    if args.workers < 1:
        print(f"snnpc benchmark: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    tasks = tuple(args.tasks or TASKS)
    quadrotor = setting_overrides(args, Settings, QUADROTOR_OPTIONS)
    if quadrotor and "quadrotor" not in tasks:
        flags = " ".join("--" + name.replace("_", "-") for name in quadrotor)
        print(f"snnpc benchmark: {flags} set the quadrotor's env, and --tasks leaves the "
              "quadrotor out", file=sys.stderr)
        return 2
    try:
        grid = GridSettings(tasks=tasks, methods=tuple(args.methods or SHARED_METHODS),
                            seeds=tuple(args.seeds or DEFAULT_SEEDS), quick=args.quick,
                            test_rollouts=args.test_rollouts, snn_draws=args.snn_draws,
                            options={"quadrotor": quadrotor} if quadrotor else {})
    except GridError as error:
        print(f"snnpc benchmark: {error}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        run_grid(grid, args.out, force=args.force, workers=args.workers,
                 progress=not args.no_progress)
    except DemoCrashRateError as error:
        print(f"snnpc benchmark: {error}", file=sys.stderr)
        return 2
    print((args.out / "benchmark.md").read_text())
    print(f"done in {time.perf_counter() - start:.0f} s; outputs in {args.out}: results.json, "
          f"benchmark.md, benchmark.png, and one run folder per task and seed")
    return 0
