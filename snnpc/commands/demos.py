"""Collect iLQG demonstrations in the PyBullet env and plot them from above (the paper's Figure 4).

Every condition is solved by iLQG on the analytic model and its linear-Gaussian controller is
rolled out in QuadrotorObstacle-v0. The dataset (a gps.DemoDataset file) is written to --out and
a top-view plot of all trajectories to the same path with the suffix .png. Existing files are
kept unless --force is given.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadrotor_gym.obstacle_env import ACTION_MODES
from snnpc.runfolder import check_writable_folder
from snnpc.tasks import quadrotor
from snnpc.tasks.quadrotor.summary import format_summary, plot_demonstrations

ENV_ID = "QuadrotorObstacle-v0"


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``snnpc demos``."""
    parser.add_argument("--conditions", type=_positive_int, default=15,
                        help="initial conditions (default 15, as in the paper)")
    parser.add_argument("--rollouts", type=_positive_int, default=5,
                        help="rollouts per condition (default 5)")
    parser.add_argument("--out", type=Path, required=True,
                        help="dataset file to write (.npz); the plot goes beside it as .png")
    parser.add_argument("--seed", type=_non_negative_int, default=0,
                        help="base seed of conditions and rollout noise (default 0)")
    parser.add_argument("--workers", type=_positive_int, default=1,
                        help="worker processes, one condition at a time each (default 1)")
    parser.add_argument("--sides", choices=("both", "natural"), default="both",
                        help="both: every condition on both sides, rollouts alternating "
                             "(default); natural: the cheaper side per condition")
    parser.add_argument("--obs-mode", choices=("full", "laser"), default="full",
                        help="observation recorded: the env's full observation or the laser "
                             "only (default full)")
    parser.add_argument("--action-mode", choices=ACTION_MODES,
                        default="rotor",
                        help="env actions: rotor thrusts (default), or attitude or velocity "
                             "set points for an onboard loop")
    parser.add_argument("--start-offset", type=float, default=0.3,
                        help="half-width of the lateral start offset, m (default 0.3)")
    parser.add_argument("--force", action="store_true", help="overwrite existing files")


def run(args: argparse.Namespace) -> int:
    """``snnpc demos``: collect, save, summarize, plot.

    The exit status is 0; 1 when a file to write exists (without ``--force``); 2 (with a
    message on stderr) for an ``--out`` that is a .png or a folder. A folder of ``--out`` that
    cannot be written raises `snnpc.runfolder.FolderAccessError` before any work, which
    `snnpc.cli.main` reports as one line with status 2.
    """
    out = Path(args.out)
    plot = out.with_suffix(".png")
    if plot == out:
        print(f"snnpc demos: --out {out} must not be a .png (the plot is written there)",
              file=sys.stderr)
        return 2
    if out.is_dir():
        print(f"snnpc demos: --out {out} is a folder; give the dataset file to write",
              file=sys.stderr)
        return 2
    existing = [str(p) for p in (out, plot) if p.exists()]
    if existing and not args.force:
        print(f"snnpc demos: {', '.join(existing)} already exists; pass --force to overwrite",
              file=sys.stderr)
        return 1
    check_writable_folder(out.parent)  # before the minutes of collection, not after
    dataset = quadrotor.collect_demonstrations(
        ENV_ID, n_conditions=args.conditions, n_rollouts=args.rollouts, seed=args.seed,
        n_workers=args.workers, sides=args.sides, obs_mode=args.obs_mode,
        action_mode=args.action_mode, start_offset=args.start_offset)
    dataset.save(out)
    plot_demonstrations(dataset, plot)
    print(format_summary(quadrotor.demonstration_summary(dataset)))
    print(f"saved {out} and {plot}")
    return 0
