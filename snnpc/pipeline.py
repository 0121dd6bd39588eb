"""The paper's Section 4.3 experiment, end to end: its `Settings`, its `Seeds` and `reproduce`.

`reproduce` runs the stages of `snnpc.stages` into one run folder:

1. Demonstrations (`snnpc.stages.demonstrations`): iLQG controllers from ``n_conditions``
   initial states, each rolled out ``n_rollouts`` times in PyBullet, cached in the run folder.
2. Training (`snnpc.stages.training`): MLP, SNN (checkpoints as in Table 1) and MDN by the same
   EM on the same transitions, the recurrent SNN by SMC-EM, and the multi-modal peers.
3. Evaluation (`snnpc.stages.evaluation`): every model flown in PyBullet from fresh test
   conditions.
4. ``n_seeds`` repetitions of training and evaluation with their own seeds (shuffles, initial
   weights, configuration draws), reported as mean and std over seeds (`snnpc.report`).
5. With ``gps_iterations`` > 1, mirror-descent GPS (`snnpc.stages.policy_search`): one more
   Table-1 row per iteration.

Every random draw flows from ``Settings.seed`` through `numpy.random.SeedSequence` (`Seeds`).
Every stage writes its outputs into the run folder atomically and is skipped when they are
already there, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import time
from concurrent.futures import Executor
from contextlib import ExitStack, closing
from pathlib import Path
from typing import Any

import torch
from torch import nn

from snnpc.runfolder import open_run_folder
from snnpc.settings import ENV_ID, SETTINGS_BEFORE_THEY_EXISTED, Seeds, Settings
from snnpc.workers import check_parallelism, process_pool


def reproduce(settings: Settings, out: Path, workers: int = 1, force: bool = False,
              progress: bool = True, videos: bool = False,
              executor: Executor | None = None) -> dict[str, Any]:
    """Run (or resume) the experiment in the folder ``out``.

    The demonstrations, the training (one task per seed, submitted together, so that later
    seeds train while earlier ones fly) and the evaluation rollouts run on ``executor``, or on
    one pool of ``workers`` processes (`snnpc.workers.process_pool`) for the whole run, or
    here. The results are the same whichever: every random draw follows from
    ``settings.seed``, and the tasks' results are read in the order they were submitted.

    Args:
        settings: everything that defines the run.
        out: the run folder.
        workers: processes of the run's pool; 1: this process, or ``executor``.
        force: overwrite a run folder with other settings.
        progress: show progress bars.
        videos: also save a GIF of one test rollout per method.
        executor: any `concurrent.futures.Executor` to run the demonstrations, the training and
            the rollouts on, e.g. ``distributed.Client(address).get_executor()`` or a
            `snnpc.executors.RayExecutor` (`snnpc.executors.open_executor` opens those that
            ``--executor`` names); then ``workers`` stays 1. Its workers need this project
            installed, in the same versions.

    Returns:
        The results dict that is also written to ``out/results.json`` (with ``table1.md`` and
        the figures, and with ``videos`` a GIF of one rollout per method).

    Raises:
        snnpc.runfolder.RunFolderError: ``out`` cannot be used (not writable, not a run folder,
            other settings, locked by another run) or a cached file is corrupt; raised before
            any work, but for a corrupt cache file, which is found when its stage is reached.
    """
    # Imported when run: the report loads matplotlib, and the stages' functions are looked
    # up in their modules at each run (a test may replace one there).
    from snnpc.report import write_report
    from snnpc.stages.demonstrations import demonstrations
    from snnpc.stages.evaluation import evaluate_seed, record_videos, test_conditions
    from snnpc.stages.policy_search import gps_policy_search
    from snnpc.stages.training import train_seeds

    check_parallelism(workers, executor)
    torch.set_num_threads(1)
    seeds = Seeds.from_settings(settings)
    # Locked from here to the end, so a second run into ``out`` is refused at once.
    with open_run_folder(out, settings.to_dict(), force=force,
                         missing_as=SETTINGS_BEFORE_THEY_EXISTED) as run, ExitStack() as stack:
        if executor is None and workers > 1:
            executor = stack.enter_context(process_pool(workers))
        timings: dict[str, float] = {}
        start = time.perf_counter()
        dataset = demonstrations(settings, run, seeds, progress=progress, executor=executor)
        timings["demonstrations"] = time.perf_counter() - start
        states = test_conditions(settings, seeds)
        per_seed, histories = [], []
        first_models: dict[str, nn.Module] = {}
        trained_seeds = stack.enter_context(
            closing(train_seeds(settings, run, dataset, seeds, executor, progress)))
        for r, trained, seconds in trained_seeds:
            timings[f"training_seed{r}"] = seconds
            start = time.perf_counter()
            per_seed.append(evaluate_seed(settings, run, trained["models"], states, r, seeds,
                                          progress=progress, executor=executor))
            timings[f"evaluation_seed{r}"] = time.perf_counter() - start
            histories.append(trained["histories"])
            if r == 0:
                first_models = trained["models"]
        if videos:
            record_videos(settings, run, first_models, states, seeds, progress, executor)
        results = write_report(run, ENV_ID, settings, seeds, dataset, per_seed, histories,
                               timings)
        if settings.gps_iterations > 1:
            results = gps_policy_search(settings, run, dataset, states, seeds, results,
                                        progress=progress, executor=executor)
        return results
