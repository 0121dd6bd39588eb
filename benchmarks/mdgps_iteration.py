"""One mirror-descent GPS iteration on the paper's 15 conditions against the demonstration stage.

In one run folder (a temporary directory), with the pipeline's own stages and one pool of
``--workers`` processes for both:

- baseline: the demonstration stage (`snnpc.stages.demonstrations.demonstrations`): 15
  conditions x 5 rollouts, iLQG on both sides of each, rolled out in PyBullet;
- then, not timed against it: the supervised phase (`snnpc.stages.training.train`, the policy to
  guide) and the local controllers, loaded as the demonstration stage kept them (once per run,
  `snnpc.stages.policy_search.initial_controllers`; printed apart);
- one MDGPS iteration of the policy exactly as ``snnpc reproduce --gps-iterations 2`` runs it
  (`snnpc.stages.policy_search.mdgps_seed`): sampling (the policy's samples flown on the pool
  with ``--sampling policy``), local models, C-steps, and the S-step (its seconds from the
  iteration's ``history.json``); the rest of the iteration is sampling, models and C-steps.

It prints each part's seconds and the ratio of the iteration to the demonstration stage; the
budget (issue #13) is 2x. The test evaluation of the new policy is not part of an iteration.

    python benchmarks/mdgps_iteration.py [--workers 2] [--method SNN] [--sampling policy]
        [--conditions 15] [--seed 0] [--gps-epochs E] [--snn-draws step|episode]
        [--save docs/results/benchmarks/mdgps_iteration.json]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from results_file import benchmark_parser, run, table, timed

from snnpc.runfolder import open_run_folder
from snnpc.settings import Seeds, Settings
from snnpc.stages.demonstrations import demonstrations
from snnpc.stages.policy_search import initial_controllers, mdgps_seed
from snnpc.stages.training import train
from snnpc.workers import process_pool

BUDGET = 2.0  # one iteration / the demonstration stage (issue #13)


def part_seconds(settings: Settings, workers: int, method: str) -> dict[str, Any]:
    """Wall seconds of each part, in one run folder, on one pool of ``workers`` processes.

    Returns:
        ``demonstrations`` (the baseline), ``training`` (the supervised phase), ``controllers``
        (loading the local controllers the demonstrations kept), ``iteration`` (one MDGPS
        iteration) and ``s_step`` (the iteration's S-step, from its ``history.json``).
    """
    seeds = Seeds.from_settings(settings)
    with tempfile.TemporaryDirectory() as folder, process_pool(workers) as pool, \
            open_run_folder(Path(folder) / "run", settings.to_dict()) as run_folder:
        dataset, demos = timed(demonstrations, settings, run_folder, seeds, progress=False,
                               executor=pool)
        trained, training = timed(train, settings, run_folder, dataset, 0, seeds, progress=False)
        controllers, solving = timed(initial_controllers, settings, run_folder, dataset, pool,
                                     progress=False)
        _, iteration = timed(mdgps_seed, settings, run_folder, dataset, controllers, trained, 0,
                             method, False, pool)
        history = run_folder / "gps" / "seed0" / "it2" / method / "history.json"
        s_step = json.loads(history.read_text())["seconds"]
    return {"demonstrations": demos, "training": training, "controllers": solving,
            "iteration": iteration, "s_step": s_step}


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table of one result file: ``iteration``."""
    measured = result["measured"]
    seconds = measured["seconds"]
    demos = seconds["demonstrations"]
    ratio = seconds["iteration"] / demos
    rest = seconds["iteration"] - seconds["s_step"]
    verdict = "met" if ratio <= BUDGET else "not met"
    rows = ["| part | seconds | of the demonstration stage |", "|---|---|---|",
            f"| demonstration stage (the baseline) | {demos:.1f} | 1 |",
            f"| one MDGPS iteration | {seconds['iteration']:.1f} | **{ratio:.2f}x** (budget "
            f"<= {BUDGET:g}x: {verdict}) |",
            f"| of which sampling, local models, C-steps | {rest:.1f} | {rest / demos:.2f}x |",
            f"| of which the S-step | {seconds['s_step']:.1f} | "
            f"{seconds['s_step'] / demos:.2f}x |",
            f"| supervised phase, all epochs (not compared) | {seconds['training']:.1f} | |",
            f"| local controllers, loaded once per run (not compared) | "
            f"{seconds['controllers']:.1f} | |"]
    note = (f"{measured['method']}, sampling `{measured['sampling']}`, draws "
            f"`{measured['snn_draws']}`, {measured['samples']} samples per controller, "
            f"S-step epochs {measured['s_step_epochs']}; {measured['conditions']} conditions x "
            f"{measured['rollouts']} rollouts, pool workers {measured['workers']}, one run "
            f"folder; wall seconds.")
    return {"iteration": table(rows, note, result)}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """The settings the run took, and each part's seconds (`part_seconds`)."""
    settings = Settings(seed=args.seed, n_conditions=args.conditions, obs_mode="laser",
                        action_mode="velocity", start_offset=0.3, methods=(args.method,),
                        gps_iterations=2, gps_sampling=args.sampling,
                        gps_methods=(args.method,), gps_epochs=args.gps_epochs,
                        snn_draws=args.snn_draws)
    print(f"{os.cpu_count()} CPUs, {args.workers} workers; {args.conditions} conditions x "
          f"{settings.n_rollouts} rollouts; {args.method}, sampling {args.sampling!r}, "
          f"{settings.gps_samples} samples per controller, draws {args.snn_draws!r}, S-step "
          f"epochs {settings.gps_epochs or settings.epochs}")
    return {"workers": args.workers, "method": args.method, "sampling": args.sampling,
            "conditions": args.conditions, "rollouts": settings.n_rollouts, "seed": args.seed,
            "samples": settings.gps_samples,
            "s_step_epochs": settings.gps_epochs or settings.epochs,
            "snn_draws": args.snn_draws,
            "seconds": part_seconds(settings, args.workers, args.method)}


def main() -> None:
    """Time the demonstration stage and one MDGPS iteration in one run; print the ratio."""
    parser = benchmark_parser(
        __doc__, workers=(2, "pool processes (2)"), conditions=(15, "conditions (15)"),
        seed=(0, "base seed (0)"),
        gps_epochs=(None, "S-step epochs (default: the supervised phase's, 15)"))
    parser.add_argument("--method", choices=("MLP", "SNN", "MDN"), default="SNN",
                        help="the policy to guide (SNN)")
    parser.add_argument("--sampling", choices=("policy", "controllers"), default="policy",
                        help="what the iteration samples (policy)")
    parser.add_argument("--snn-draws", choices=("step", "episode"), default="step",
                        help="how the SNN's samples draw their configurations (step)")
    run(parser, "mdgps_iteration", measure, tables, torch_threads=1)


if __name__ == "__main__":
    main()
