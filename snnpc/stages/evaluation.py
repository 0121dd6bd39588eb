"""Stage 3 of the run: each trained model flown in PyBullet from fresh test conditions.

The test conditions are drawn like the training conditions with a disjoint seed
(`test_conditions`). Each model flies with its actor (`make_actor`): the MLP acts with its mean;
the stochastic models draw their configuration at every step (or, for the SNN with
``Settings.snn_draws="episode"``, hold one uniform per Bernoulli unit for the episode) and act
with its mean; the recurrent SNN carries its sampled units through the episode. The rollouts
and metrics are `snnpc.evaluation`'s; this stage runs them here, on a process pool or on an
executor, and caches them in the run folder (`evaluate_seed`). `record_videos` saves one test
flight of each model as a GIF.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from concurrent.futures import Executor, Future, as_completed
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn
from tqdm.auto import tqdm

from snn_policy import (
    SNN,
    ConditionalGaussianMixture,
    GenerativePolicy,
    RecurrentSNNPolicy,
    SNNPolicy,
)
from snnpc.actors import ComponentActor, MeanActor, RecurrentActor, SampleActor
from snnpc.evaluation import BatchActor, PolicyRollout, run_rollouts, summarize
from snnpc.runfolder import has_artifact, write_json_artifact
from snnpc.settings import ENV_ID, Seeds, Settings
from snnpc.tasks import quadrotor
from snnpc.workers import check_parallelism, process_pool

EVALUATION_BATCH = 32  # test episodes flown in lockstep (one PyBullet client each)


def make_actor(model: nn.Module, seed: int, snn_draws: str = "step") -> BatchActor:
    """The evaluation actor for a trained model, by the model's type.

    Args:
        model: the trained model.
        seed: seed of the actor's draws.
        snn_draws: how a feed-forward SNN draws its configurations (`ComponentActor`'s
            ``draws``); other models ignore it.

    Raises:
        TypeError: no actor flies this kind of model.
    """
    if isinstance(model, RecurrentSNNPolicy):
        return RecurrentActor(model, seed=seed)
    if isinstance(model, GenerativePolicy):
        return SampleActor(model, seed=seed)
    if isinstance(model, SNNPolicy):
        return ComponentActor(policy=model, seed=seed, draws=snn_draws)
    if isinstance(model, SNN):
        return ComponentActor(mixture=model, seed=seed, draws=snn_draws)
    if isinstance(model, ConditionalGaussianMixture):
        return ComponentActor(mixture=model, seed=seed)
    if isinstance(model, ActorCriticPolicy):
        return MeanActor(model)
    raise TypeError(f"no evaluation actor for a {type(model).__name__}")


def _rollout_chunk(args: tuple) -> list[PolicyRollout]:
    """One task of `evaluate`: ``(actor, states, episode ids, env kwargs, max steps)``."""
    actor, states, ids, env_kwargs, max_steps = args
    torch.set_num_threads(1)
    return run_rollouts(actor, states, env_kwargs, max_steps, episode_ids=ids,
                        batch_size=EVALUATION_BATCH)


def evaluate(settings: Settings, actor: BatchActor, test_states: np.ndarray, workers: int = 1,
             progress: bool = False, desc: str = "evaluate",
             executor: Executor | None = None) -> list[PolicyRollout]:
    """Rollouts of ``actor`` from every test state: here, on a process pool or on ``executor``.

    The episodes are cut into consecutive groups of `EVALUATION_BATCH`, flown in lockstep,
    whatever runs them; elsewhere than here each group is one task. So every episode meets the
    same batch, the actor seeds its draws from the episode's index, and the rollouts come back
    in the order of ``test_states``: the results do not depend on the worker count or the
    executor. The pool's workers exit when this process dies (`snnpc.workers.process_pool`).

    Args:
        settings: the run's settings (env, episode limit).
        actor: what flies; pickled into every task.
        test_states: initial states, shape ``(n, 12)``.
        workers: processes of a pool made for this call; 1: this process, or ``executor``.
        progress: show a progress bar over episodes.
        desc: the progress bar's label.
        executor: any `concurrent.futures.Executor` (a Dask or Ray one, see `snnpc.executors`)
            to fly the groups on; then ``workers`` stays 1.

    Returns:
        One rollout per test state, in their order.
    """
    check_parallelism(workers, executor)
    if executor is None and workers == 1:
        return run_rollouts(actor, test_states, settings.env_kwargs, settings.max_steps,
                            episode_ids=list(range(len(test_states))),
                            batch_size=EVALUATION_BATCH, progress=progress, desc=desc)
    with ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(process_pool(workers))
        futures = _submit(executor, settings, actor, test_states)
        return _gather(futures, len(test_states), progress, desc)


def _submit(executor: Executor, settings: Settings, actor: BatchActor,
            test_states: np.ndarray) -> list[Future[list[PolicyRollout]]]:
    """One `_rollout_chunk` task on ``executor`` per group of `EVALUATION_BATCH` episodes."""
    ids = np.arange(len(test_states))
    groups = [ids[i:i + EVALUATION_BATCH] for i in range(0, len(ids), EVALUATION_BATCH)]
    return [executor.submit(_rollout_chunk, (actor, test_states[g], g.tolist(),
                                             settings.env_kwargs, settings.max_steps))
            for g in groups]


def _gather(futures: Sequence[Future[list[PolicyRollout]]], total: int, progress: bool,
            desc: str) -> list[PolicyRollout]:
    """The rollouts of ``futures``' tasks, in the order they were submitted.

    The progress bar follows the tasks as they finish. When one fails, the others are
    cancelled and its error raised.
    """
    try:
        with tqdm(total=total, desc=desc, disable=not progress, leave=False) as bar:
            for future in as_completed(futures):
                bar.update(len(future.result()))
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    return [rollout for future in futures for rollout in future.result()]


def test_conditions(settings: Settings, seeds: Seeds) -> np.ndarray:
    """Fresh initial states, drawn like the training conditions with a disjoint seed."""
    env = gym.make(ENV_ID, **settings.env_kwargs)
    states = quadrotor.sample_conditions(env.unwrapped, settings.test_rollouts,
                                         seeds.test_conditions)
    env.close()
    return np.asarray(states)


def evaluate_seed(settings: Settings, run: Path, models: dict[str, nn.Module],
                  test_states: np.ndarray, seed_index: int, seeds: Seeds, workers: int = 1,
                  progress: bool = True,
                  executor: Executor | None = None) -> dict[str, dict[str, Any]]:
    """Evaluate every model of one seed, or load its cached rollouts.

    The models are flown as `evaluate` flies them (``workers`` and ``executor`` as there,
    the same groups of episodes), but on an executor or pool every model's groups are
    submitted at once, so its workers never wait between two models. The summaries are always
    computed afresh from the rollouts (so a resumed run never reports stale metrics).
    """
    check_parallelism(workers, executor)
    folder = run / "evaluation" / f"seed{seed_index}"
    paths = {name: folder / f"{name}.json" for name in settings.method_names}
    cached = {name: [PolicyRollout.from_dict(r)
                     for r in json.loads(path.read_text())["rollouts"]]
              for name, path in paths.items() if has_artifact(run, path)}
    actors = {name: make_actor(models[name], seeds.evaluation[seed_index], settings.snn_draws)
              for name in paths if name not in cached}
    results = {}
    with ExitStack() as stack:
        if executor is None and workers > 1 and actors:
            executor = stack.enter_context(process_pool(workers))
        pending = ({} if executor is None else
                   {name: _submit(executor, settings, actor, test_states)
                    for name, actor in actors.items()})
        everything = [future for futures in pending.values() for future in futures]

        def cancel_all() -> None:  # any method's groups not run when this ends early
            for future in everything:
                future.cancel()

        stack.callback(cancel_all)
        for name in tqdm(paths, desc=f"evaluate seed {seed_index}", disable=not progress):
            rollouts = cached.get(name)
            if rollouts is None:
                rollouts = (_gather(pending[name], len(test_states), progress, name)
                            if pending else
                            evaluate(settings, actors[name], test_states, progress=progress,
                                     desc=name))
                write_json_artifact(run, paths[name],
                                    {"rollouts": [r.to_dict() for r in rollouts]})
            results[name] = {"summary": summarize(rollouts),
                             "rollouts": [r.to_dict() for r in rollouts]}
    return results


def record_videos(settings: Settings, run: Path, models: dict[str, nn.Module],
                  test_states: np.ndarray, seeds: Seeds, progress: bool = True,
                  executor: Executor | None = None) -> None:
    """One GIF per method (``videos/NAME.gif``): its first test rollout of seed 0.

    The rollout starts from the same initial state with the same draws as in evaluation (flown
    alone, so float rounding in the batched forward pass can make it differ slightly from the
    evaluated flight). Rendered here or, one task per method, on ``executor``; the GIFs are
    written here. A GIF already there is kept.
    """
    from snnpc.video import render_rollout, write_gif  # PIL only when asked for

    paths = {name: run / "videos" / f"{name}.gif" for name in settings.method_names}
    tasks = {name: (make_actor(models[name], seeds.evaluation[0], settings.snn_draws),
                    test_states[0], 0, settings.env_kwargs, settings.max_steps)
             for name, path in paths.items() if not path.exists()}
    futures: dict[str, Future[tuple[bytes, dict[str, Any]]]] = {}
    try:
        if executor is not None:
            for name, task in tasks.items():
                futures[name] = executor.submit(_render_task, task)
        for name in tqdm(tasks, desc="videos", disable=not progress):
            gif, _ = futures[name].result() if futures else render_rollout(*tasks[name])
            write_gif(paths[name], gif)
    finally:
        for future in futures.values():
            future.cancel()


def _render_task(task: tuple) -> tuple[bytes, dict[str, Any]]:
    """One task of `record_videos`: `snnpc.video.render_rollout(*task)`, torch on one thread."""
    from snnpc.video import render_rollout

    torch.set_num_threads(1)
    return render_rollout(*task)
