"""Every method trained on one task's demonstrations and scored by its metrics, in a run folder.

One benchmark seed ``s`` is a new draw of the task's demonstrations and a new training and
evaluation seed (`snnpc.imitation.settings.SeedValues`). Every method of a seed is trained on
the same demonstrations (`snnpc.imitation.methods`) and flown in the same test rollouts (the
task's `TaskParts.evaluate`).

`run_benchmark` runs in a run folder with `snnpc.runfolder`'s rules (locked while in use; its
``settings.json`` refuses a run of other settings unless ``force``; the methods and seeds may
change). It writes one result file per (method, seed) as it finishes (``runs/METHOD/seedS.json``,
with the rollouts' paths in ``seedS.npz`` and the model in ``models/METHOD/seedS.zip``), each a
checksummed artifact; it reuses those that match their checksums (so an interrupted run
resumes), and then writes ``results.json``, ``results.md`` and ``paths.png``
(`snnpc.imitation.report`). Every file is written atomically.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from tqdm.auto import tqdm

from snn_policy import SNNPolicy
from snnpc.imitation.evaluation import ModeEvaluation
from snnpc.imitation.files import evaluation_bytes, model_path, result_path
from snnpc.imitation.methods import ActorPredictor, inference_seconds, train_method
from snnpc.imitation.parts import TaskParts
from snnpc.imitation.report import write_report
from snnpc.imitation.settings import SETTINGS_BEFORE_THEY_EXISTED, BenchmarkSettings, SeedValues
from snnpc.policy_files import env_record_path, env_record_text
from snnpc.runfolder import (
    has_artifact,
    open_run_folder,
    write_artifact,
    write_json_artifact,
    write_json_atomic,
)
from snnpc.stages.evaluation import make_actor
from snnpc.workers import process_pool


def evaluate_model(task: TaskParts, model: nn.Module, settings: BenchmarkSettings, seed: int,
                   observation: np.ndarray, action_space: spaces.Box
                   ) -> tuple[ModeEvaluation, dict[str, float]]:
    """The task's metrics of ``model`` over ``settings.test_rollouts`` rollouts, and timings.

    One batch-1 action is timed at ``observation`` (obs_dim,) (a demonstration's first);
    actions are clipped to the task's ``action_space``.

    Returns:
        The evaluation and ``{"evaluation_seconds": ..., "inference_seconds": ...}`` (the
        lockstep evaluation's wall time; the median time of one batch-1 action).
    """
    seeds = SeedValues.of(seed)
    predictor = ActorPredictor(make_actor(model, seeds.evaluation, settings.snn_draws),
                               action_space.low, action_space.high)
    start = time.perf_counter()
    evaluation = task.evaluate(predictor, settings.test_rollouts, seeds.evaluation,
                               settings.bootstrap)
    seconds = time.perf_counter() - start
    inference = inference_seconds(make_actor(model, seeds.evaluation, settings.snn_draws),
                                  observation)
    return evaluation, {"evaluation_seconds": seconds, "inference_seconds": inference}



# -- files -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class MethodOutcome:
    """One (method, seed) computed, as the bytes of its files: `store_method` writes them.

    A worker process computes it and the run's process writes it, so that only one process
    records checksums in the run folder's ``checksums.json``.
    """

    result: dict[str, Any]
    model: bytes
    rollouts: bytes
    env_record: str  # the model's env record (`snnpc.policy_files`)


def is_done(out: Path, method: str, seed: int) -> bool:
    """Whether the run folder ``out`` holds the complete (method, seed): result and rollouts.

    Raises:
        snnpc.runfolder.ArtifactError: one of them is corrupt or was not written by the run.
    """
    path = result_path(out, method, seed)
    return has_artifact(out, path) and has_artifact(out, path.with_suffix(".npz"))


def compute_method(task: TaskParts, method: str, seed: int, settings: BenchmarkSettings,
                   out: Path, progress: bool = False) -> MethodOutcome:
    """Train and evaluate one (method, seed); write nothing.

    The RSNN starts from the seed's SNN saved in ``out`` when there is one (else it trains
    the same SNN itself, from the same seed).

    Returns:
        The result (``method``, ``seed``, the seeds, the demonstrations' sizes, the
        evaluation's ``summary``, ``timings`` in s: training, evaluation and one batch-1
        action; the ``training`` record), the saved model's and the rollouts' bytes.
    """
    dataset = task.collect_demonstrations(settings.n_per_mode, SeedValues.of(seed).demonstrations)
    snn, snn_history = None, None
    if method == "RSNN":
        snn_file, snn_result = model_path(out, "SNN", seed), result_path(out, "SNN", seed)
        if has_artifact(out, snn_file) and has_artifact(out, snn_result):
            snn = SNNPolicy.load(str(snn_file), device="cpu").eval()
            snn_history = json.loads(snn_result.read_text())["training"]
    task_spaces = task.spaces()  # the task's env made once for the pair
    model, record = train_method(task_spaces, method, settings, dataset, seed, snn,
                                 snn_history, progress)
    with tempfile.TemporaryDirectory() as folder:
        saved = Path(folder) / "model.zip"
        model.save(str(saved))  # type: ignore[operator]
        model_bytes = saved.read_bytes()
    evaluation, timings = evaluate_model(task, model, settings, seed,
                                         dataset.observations[0][0], task_spaces[1])
    result = {"method": method, "seed": seed, "seeds": dataclasses.asdict(SeedValues.of(seed)),
              "demonstrations": {"trajectories": len(dataset),
                                 "transitions": int(sum(len(o) for o in
                                                        dataset.observations)),
                                 "success_rate": float(np.mean(dataset.success))},
              "summary": evaluation.summary(),
              "timings": {"training_seconds": record["seconds"], **timings},
              "training": record}
    return MethodOutcome(result, model_bytes, evaluation_bytes(evaluation),
                         env_record_text(model, {"env_id": task.env_id, "env_kwargs": {}}))


def store_method(out: Path, outcome: MethodOutcome) -> None:
    """Write one computed (method, seed) into the run folder ``out`` as checksummed artifacts.

    The model with its env record (``<model>.env.json``: ``snnpc.policy_files.load_policy``
    loads it with its env), the rollouts (``.npz``), then the result (``.json``), each
    atomically (`snnpc.runfolder.write_artifact`): the result comes last, so it marks the pair
    complete.
    """
    method, seed = outcome.result["method"], outcome.result["seed"]
    path, model = result_path(out, method, seed), model_path(out, method, seed)
    for target, content in ((model, outcome.model),
                            (env_record_path(model), outcome.env_record.encode()),
                            (path.with_suffix(".npz"), outcome.rollouts)):
        write_artifact(out, target, functools.partial(_write_bytes, content=content))
    write_json_artifact(out, path, outcome.result)


def _write_bytes(path: str, content: bytes) -> None:
    Path(path).write_bytes(content)


def run_method(task: TaskParts, method: str, seed: int, settings: BenchmarkSettings,
               out: Path, progress: bool = False) -> dict[str, Any]:
    """Train, evaluate and store one (method, seed) in the run folder ``out``, or load it.

    Returns:
        The result (see `compute_method`).

    Raises:
        snnpc.runfolder.ArtifactError: a file of the pair is corrupt or was not written by
            the run.
    """
    if not is_done(out, method, seed):
        store_method(out, compute_method(task, method, seed, settings, out, progress))
    return dict(json.loads(result_path(out, method, seed).read_text()))


def _compute_job(args: tuple[TaskParts, str, int, BenchmarkSettings, str]) -> MethodOutcome:
    task, method, seed, settings, out = args
    torch.set_num_threads(1)
    return compute_method(task, method, seed, settings, Path(out))


# -- the whole run --------------------------------------------------------------------------


def _run_jobs(task: TaskParts, settings: BenchmarkSettings, seeds: Sequence[int], out: Path,
              workers: int, progress: bool,
              on_result: Callable[[dict[str, Any]], None] | None) -> list[dict[str, Any]]:
    """Every (method, seed) result of `run_benchmark`, run or loaded."""
    jobs = [(m, s) for s in seeds for m in settings.methods]
    done = {job for job in jobs if is_done(out, *job)}
    results: list[dict[str, Any]] = []
    with tqdm(total=len(jobs), desc=f"{task.name} benchmark", disable=not progress) as bar:
        def finish(result: dict[str, Any]) -> None:
            results.append(result)
            bar.set_postfix_str(f"{result['method']} seed {result['seed']}: success "
                                f"{result['summary']['success_rate']:.2f}, entropy "
                                f"{result['summary']['entropy']:.2f}")
            bar.update()
            if on_result is not None:
                on_result(result)

        for job in jobs:
            if job in done:
                finish(run_method(task, *job, settings, out))
        pending = [job for job in jobs if job not in done]
        if workers <= 1:
            for method, seed in pending:
                finish(run_method(task, method, seed, settings, out))
        else:
            # RSNN jobs wait for their seed's SNN (its saved model); all others go at once.
            # The workers compute; this process stores, so only it writes checksums.json.
            with process_pool(workers) as pool:
                futures: dict[tuple[str, int], Future[MethodOutcome]] = {}
                waiting = [j for j in pending if j[0] == "RSNN" and ("SNN", j[1]) in pending]
                for job in pending:
                    if job not in waiting:
                        futures[job] = pool.submit(_compute_job, (task, *job, settings, str(out)))
                collected: set[tuple[str, int]] = set()
                while len(collected) < len(pending):
                    for job, future in list(futures.items()):
                        if job in collected or not future.done():
                            continue
                        collected.add(job)
                        store_method(out, future.result())
                        finish(run_method(task, *job, settings, out))
                        for rsnn in [w for w in waiting if ("SNN", w[1]) == job]:
                            waiting.remove(rsnn)
                            futures[rsnn] = pool.submit(_compute_job,
                                                        (task, *rsnn, settings, str(out)))
                    time.sleep(0.2)
    return results


def folder_settings(settings: BenchmarkSettings) -> dict[str, Any]:
    """What a run folder records in its ``settings.json``: the settings but the methods.

    A run may add or leave out methods, or seeds, in the same folder (each (method, seed) has
    its own files); nothing else may differ.
    """
    return {k: v for k, v in settings.to_dict().items() if k != "methods"}


def run_benchmark(task: TaskParts, settings: BenchmarkSettings, seeds: Sequence[int], out: Path,
                  workers: int = 1, progress: bool = True,
                  max_paths: int | None = 100,
                  on_result: Callable[[dict[str, Any]], None] | None = None,
                  force: bool = False) -> dict[str, Any]:
    """Run (or resume) every (method, seed) in the run folder ``out`` and write its report.

    ``out`` follows `snnpc.runfolder`'s rules: it is locked while the run uses it, records
    `folder_settings` in ``settings.json`` (a folder of other settings is refused, unless
    ``force``), and every (method, seed)'s files are checksummed artifacts, reused only when
    they match their checksums.

    Args:
        task: the task (its demonstrations, test rollouts and figure).
        settings: what to run.
        seeds: the benchmark seeds.
        out: the run folder (created if missing).
        workers: processes (`snnpc.workers.process_pool`) running (method, seed) pairs side
            by side; 1: here. A seed's RSNN waits for its SNN, whose saved model it starts
            from.
        progress: show a progress bar over the pairs.
        max_paths: paths drawn per method in ``paths.png`` (those of the first seed).
        on_result: called with each pair's result as it comes.
        force: empty a run folder of other settings and start afresh.

    Returns:
        The content of ``results.json``: the settings, the seeds, per method the aggregate
        (`aggregate`) and every pair's result, and the run's wall time.

    Raises:
        snnpc.runfolder.RunFolderError: ``out`` cannot be used (not writable, not a run
            folder, other settings, locked by another run) or a cached file is corrupt.
    """
    start = time.perf_counter()
    with open_run_folder(Path(out), folder_settings(settings), force=force,
                         missing_as=SETTINGS_BEFORE_THEY_EXISTED) as run:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # restored below
        try:
            results = _run_jobs(task, settings, seeds, run, workers, progress, on_result)
        finally:
            torch.set_num_threads(threads)
        report = write_report(task, settings, seeds, run, results, max_paths)
        report["wall_seconds"] = time.perf_counter() - start
        report["workers"] = workers
        write_json_atomic(run / "results.json", report)
    return report


__all__ = [
    "MethodOutcome",
    "compute_method",
    "evaluate_model",
    "folder_settings",
    "is_done",
    "run_benchmark",
    "run_method",
    "store_method",
]
