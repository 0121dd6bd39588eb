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

from quadrotor_gym.obstacle_env import ACTION_MODES
from snn_policy.training import LR_SCHEDULES, check_fan_out_std
from snnpc.actors import DRAWS
from snnpc.executors import DEFAULT_CONNECT_TIMEOUT, ExecutorError, ExecutorSpec, open_executor

#: ``--fan-out-std none``: PyTorch's initialization of the Bernoulli fan-out
NO_FAN_OUT = "none"


def fan_out_std(text: str) -> float | str:
    """``--fan-out-std``'s value: a finite std > 0, or `NO_FAN_OUT`."""
    if text.lower() == NO_FAN_OUT:
        return NO_FAN_OUT
    try:
        value = check_fan_out_std(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number > 0 or none, got {text!r}") from None
    assert value is not None
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``snnpc reproduce``: run folder, seeds, executor, env modes and run sizes."""
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="run folder")
    parser.add_argument("--seed", type=int, default=0, help="base seed of every random draw")
    parser.add_argument("--seeds", type=int, default=1, help="training/evaluation repetitions")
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
    parser.add_argument("--obs-mode", choices=["full", "laser"], default="full",
                        help="env observation the policies see")
    parser.add_argument("--action-mode", choices=ACTION_MODES,
                        help="env actions: rotor thrusts (default), or attitude or velocity set "
                             "points for an onboard loop")
    parser.add_argument("--start-offset", type=float,
                        help="half-width of the lateral start offset of all conditions, m (0.3)")
    parser.add_argument("--lr-schedule", choices=LR_SCHEDULES,
                        help="learning-rate schedule of the EM trainers of the MLP, SNN and "
                             "MDN: cosine (the default: the rate decays towards 0 after the "
                             "annealing) or constant")
    parser.add_argument("--fan-out-std", type=fan_out_std,
                        help="std of the weights from the SNN's Bernoulli units into its next "
                             "layer, drawn before EM: a number (1, the default) or none "
                             "(PyTorch's initialization)")
    parser.add_argument("--snn-draws", choices=DRAWS,
                        help="how the feed-forward SNN rows draw their configurations: afresh "
                             "at every step (step, the paper's and the default) or one uniform "
                             "per Bernoulli unit for the episode (episode), in the test "
                             "rollouts and in GPS's samples of the SNN")
    parser.add_argument("--conditions", type=int, help="demonstration conditions (15)")
    parser.add_argument("--rollouts", type=int, help="rollouts per condition (5)")
    parser.add_argument("--test-rollouts", type=int, help="test rollouts per method (150)")
    parser.add_argument("--max-demo-crash-rate", type=float,
                        help="refuse to train when more demonstrations crash (0.2)")
    parser.add_argument("--methods", nargs="+", metavar="KIND",
                        help="Table 1's rows, in order: some of MLP SNN MDN RSNN (the default) "
                             "and the multi-modal peers MDN-tuned Diffusion Flow")
    parser.add_argument("--gps-iterations", type=int, metavar="K",
                        help="guided policy search iterations: 1 (the paper, the default) is "
                             "the supervised phase alone; 2..K run mirror-descent GPS on the "
                             "--gps-methods, one Table 1 row each")
    parser.add_argument("--gps-sampling", choices=("policy", "controllers"),
                        help="what each MDGPS iteration samples: the current policy from each "
                             "condition (on-policy) or the local controllers (policy)")
    parser.add_argument("--gps-methods", nargs="+", metavar="KIND",
                        help="the policies MDGPS guides, some of MLP SNN MDN (all three; those "
                             "not in --methods are skipped)")
    parser.add_argument("--gps-kl-step", type=float,
                        help="MDGPS's KL step, nats per time step (0.2)")
    parser.add_argument("--gps-samples", type=int,
                        help="samples per local controller and MDGPS iteration (5)")
    parser.add_argument("--gps-target-covariances", choices=("controllers", "floor"),
                        help="the S-step's target covariances: the new controllers' own, or "
                             "floored at the demonstrations' (floor)")
    parser.add_argument("--gps-train-on", choices=("newest", "all"),
                        help="the S-step's data: the newest samples, or the demonstrations and "
                             "every iteration's samples so far (all)")
    parser.add_argument("--gps-epochs", type=int,
                        help="S-step epochs (default: the SNN's epochs, 15)")
    parser.add_argument("--gps-fitted-scale", action=argparse.BooleanOptionalAction,
                        default=None,
                        help="whether the S-step's precisions carry the precision scale the "
                             "first iteration's EM fitted (yes)")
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
    from snnpc.settings import Settings
    from snnpc.stages.demonstrations import DemoCrashRateError

    overrides = {"seed": args.seed, "n_seeds": args.seeds, "obs_mode": args.obs_mode}
    for key, value in (("n_conditions", args.conditions), ("n_rollouts", args.rollouts),
                       ("test_rollouts", args.test_rollouts), ("action_mode", args.action_mode),
                       ("start_offset", args.start_offset), ("snn_draws", args.snn_draws),
                       ("lr_schedule", args.lr_schedule),
                       ("max_demo_crash_rate", args.max_demo_crash_rate),
                       ("gps_iterations", args.gps_iterations),
                       ("gps_kl_step", args.gps_kl_step), ("gps_samples", args.gps_samples),
                       ("gps_sampling", args.gps_sampling),
                       ("gps_methods", None if args.gps_methods is None
                        else tuple(args.gps_methods)),
                       ("gps_target_covariances", args.gps_target_covariances),
                       ("gps_train_on", args.gps_train_on), ("gps_epochs", args.gps_epochs),
                       ("gps_fitted_scale", args.gps_fitted_scale)):
        if value is not None:
            overrides[key] = value
    if args.methods is not None:
        overrides["methods"] = tuple(args.methods)
    if args.fan_out_std is not None:
        overrides["fan_out_std"] = None if args.fan_out_std == NO_FAN_OUT else args.fan_out_std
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
