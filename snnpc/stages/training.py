"""Stage 2 of the run: every Table-1 model of each seed, trained (or loaded) and saved.

Every model is trained by the same `snn_policy.EMTrainer` on the same transitions (controller
mean actions as targets, the inverse control covariances as per-sample precisions): MLP (SB3's
``ActorCriticPolicy``, the paper's deterministic network), SNN (`SNNPolicy` with Bernoulli
units, checkpoints at 5, 10 and 15 epochs as in Table 1) and MDN (mixture density network,
maximum likelihood). The recurrent SNN (RSNN) is trained by SMC-EM (the paper's Algorithm 1) on
the demonstration trajectories; the multi-modal peers (MDN-tuned, Diffusion, Flow) as
`fit_models` says. The models are saved in the run folder (`save_model`, `load_model`); the
seeds train here or, one task each, on an executor (`train_seeds`).
"""

from __future__ import annotations

import copy
import json
import pickle
import time
import warnings
from collections.abc import Callable, Generator
from concurrent.futures import Executor, Future
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel
from stable_baselines3.common.utils import ConstantSchedule
from torch import nn

import gps
from snn_policy import (
    MDN,
    ConditionalGaussianMixture,
    EMTrainer,
    GenerativeHistory,
    GenerativePolicy,
    GenerativeTrainer,
    NormalizedFlattenExtractor,
    RecurrentSNN,
    RecurrentSNNPolicy,
    SMCEMTrainer,
    SNNPolicy,
    TrainingHistory,
    tune_mdn,
)
from snn_policy.annealing import DEFAULT_ANNEALING
from snn_policy.model_selection import validation_split
from snnpc.policy_files import env_record_path, env_record_text
from snnpc.runfolder import has_artifact, write_artifact, write_json_artifact
from snnpc.settings import ENV_ID, Seeds, Settings


def _spaces(settings: Settings) -> tuple[spaces.Box, spaces.Box]:
    env = gym.make(ENV_ID, **settings.env_kwargs)
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    if not (isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)):
        raise ValueError(f"{ENV_ID} needs Box observation and action spaces, got "
                         f"{observation_space} and {action_space}")
    return observation_space, action_space


def build_models(settings: Settings, seed: int) -> dict[str, nn.Module]:
    """The untrained model of each kind in ``settings.methods``, initialized from ``seed``.

    In the order of `snnpc.settings.METHOD_KINDS` (the order `fit_models` fits them in). MLP, SNN,
    MDN and RSNN are always drawn in that order from torch's global generator seeded with
    ``seed`` (those not asked for are dropped), so each starts the same whichever others run;
    the diffusion and flow policies are drawn after, each from its own generator seeded with
    ``seed``, leaving the global one as it was. ``"MDN-tuned"`` has none here: `tune_mdn`
    builds it.
    """
    observation_space, action_space = _spaces(settings)
    schedule = ConstantSchedule(0.0)  # no RL here; PPO fine-tuning sets its own
    torch.manual_seed(seed)
    mlp = ActorCriticPolicy(
        observation_space, action_space, schedule,
        net_arch=dict(pi=list(settings.hidden_sizes), vf=[64, 64]), activation_fn=nn.Sigmoid,
        features_extractor_class=NormalizedFlattenExtractor,
    )
    snn = SNNPolicy(
        observation_space, action_space, schedule, hidden_sizes=settings.hidden_sizes,
        stochastic_sizes=settings.snn_stochastic_sizes, activation="sigmoid",
        output_std="learned",
    )
    mdn = MDN(
        int(np.prod(observation_space.shape)), int(np.prod(action_space.shape)),
        settings.hidden_sizes, settings.mdn_components, activation="sigmoid",
    )
    models = {"MLP": mlp, "SNN": snn, "MDN": mdn}
    if settings.rsnn:
        models["RSNN"] = RecurrentSNNPolicy(
            observation_space, action_space, hidden_sizes=settings.hidden_sizes,
            stochastic_sizes=settings.snn_stochastic_sizes, activation="sigmoid",
        )
    models = {kind: model for kind, model in models.items() if kind in settings.methods}
    peers = {"Diffusion": ("diffusion", settings.diffusion_steps),
             "Flow": ("flow", settings.flow_steps)}
    for kind, (model_kind, n_steps) in peers.items():
        if kind in settings.methods:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                models[kind] = GenerativePolicy(
                    observation_space, action_space, kind=model_kind,
                    network_kwargs=dict(hidden_sizes=settings.peer_hidden_sizes,
                                        n_steps=n_steps),
                    noise_seed=seed)
    return models


# The class of each method's model, by the method's kind (its row name without the epoch).
MODEL_CLASSES: dict[str, type[BaseModel] | type[ConditionalGaussianMixture]] = {
    "MLP": ActorCriticPolicy, "SNN": SNNPolicy, "MDN": MDN, "RSNN": RecurrentSNNPolicy,
    "MDN-tuned": MDN, "Diffusion": GenerativePolicy, "Flow": GenerativePolicy,
}


def method_kind(name: str) -> str:
    """The kind of a Table-1 row: ``"SNN"`` for ``SNN(e)``, else the name itself."""
    return name.split("(")[0]


def env_metadata(settings: Settings) -> dict[str, Any]:
    """The env every model of a run with ``settings`` was trained for (its env record)."""
    return {"env_id": ENV_ID, "env_kwargs": settings.env_kwargs}


def save_model(model: nn.Module, run: Path, path: Path, settings: Settings) -> None:
    """Save as a checksummed artifact of run folder ``run``, atomically, as its ``save`` does.

    That is SB3's format for policies, and constructor arguments and weights for bare networks
    (see `snnpc.runfolder.write_artifact` for the checksum). Its env record (the env of
    ``settings``, and the model's class; `snnpc.policy_files`) goes beside it, so that
    ``snnpc.policy_files.load_policy(path)`` loads it with the env it flies.

    Raises:
        TypeError: ``model`` is neither an SB3 policy nor an `snn_policy` mixture network.
    """
    if not isinstance(model, (BaseModel, ConditionalGaussianMixture)):
        raise TypeError(f"cannot save a {type(model).__name__}: not an SB3 policy or an "
                        f"snn_policy mixture network")
    write_artifact(run, path, lambda tmp: model.save(str(tmp)))
    save_env_record(model, run, path, settings)


def save_env_record(model: nn.Module, run: Path, path: Path, settings: Settings) -> None:
    """Write the env record of the model saved at ``path`` as an artifact of ``run``."""
    text = env_record_text(model, env_metadata(settings))
    write_artifact(run, env_record_path(path), lambda tmp: Path(tmp).write_text(text))


def load_model(name: str, path: Path) -> nn.Module:
    """The model of row ``name`` that :func:`save_model` wrote, on the CPU."""
    return MODEL_CLASSES[method_kind(name)].load(str(path), device="cpu")


def warm_start(recurrent: RecurrentSNNPolicy, feed_forward: SNNPolicy,
               persistence: float = 0.0) -> None:
    """Make ``recurrent`` a copy of the trained ``feed_forward`` policy.

    The same features normalization and SNN weights, recurrent weights zero but for the
    Bernoulli units' ``persistence`` (see `snn_policy.RecurrentSNN.from_snn`).
    """
    recurrent.rsnn.load_state_dict(
        RecurrentSNN.from_snn(feed_forward.snn, persistence=persistence).state_dict())
    recurrent.features_extractor.load_state_dict(
        feed_forward.pi_features_extractor.state_dict())


def train(settings: Settings, run: Path, dataset: gps.DemoDataset, seed_index: int, seeds: Seeds,
          progress: bool = True) -> dict[str, Any]:
    """Train every model of one seed here and save them in ``run``, or load them from there.

    What `fit_models` returns, with the same models after a resume.
    """
    cached = load_trained(settings, run, seed_index)
    if cached is not None:
        return cached
    trained = fit_models(settings, dataset, seed_index, seeds, progress)
    save_trained(settings, run, seed_index, trained)
    return trained


def train_seeds(settings: Settings, run: Path, dataset: gps.DemoDataset, seeds: Seeds,
                executor: Executor | None = None, progress: bool = True
                ) -> Generator[tuple[int, dict[str, Any], float], None, None]:
    """Every seed's models, in seed order, trained here or on ``executor`` and saved in ``run``.

    Without an executor each seed is trained here when the caller asks for it (`train`). With
    one, every seed that ``run`` does not hold yet is submitted at once, one task per seed
    (`fit_models` in the worker, torch on one thread, its progress bars off), so the training
    of later seeds overlaps whatever the caller does with the earlier ones, such as flying
    them on the same executor. The models are the same either way on the same hardware and
    software: each seed's draws follow from its own seeds alone, and `snnpc.pipeline.reproduce`
    runs torch on one thread here too. The tasks' models come back pickled and are saved here,
    the only process that writes the run folder.

    When the caller stops early (``close``, or an error in its loop) or a task fails, the
    tasks not yet started are cancelled, and those already finished are saved, so that a
    rerun trains only what is missing. Use it under ``contextlib.closing``, so that this
    happens at once.

    Args:
        settings: everything that defines the run.
        run: the run folder.
        dataset: the demonstrations.
        seeds: the run's seeds.
        executor: any `concurrent.futures.Executor` (a process pool, Dask's or Ray's); None:
            here.
        progress: show the progress bars of the training done here.

    Yields:
        ``(seed index, trained, seconds)``: what `fit_models` returned, and the seconds its
        training took (0 for models loaded from ``run``).
    """
    cached = {r: load_trained(settings, run, r) for r in range(settings.n_seeds)}
    futures: dict[int, Future[bytes]] = {}
    try:
        if executor is not None:
            for r, trained in cached.items():
                if trained is None:
                    futures[r] = executor.submit(_fit_task, (settings, dataset, r, seeds))
        for r in range(settings.n_seeds):
            trained = cached[r]
            seconds = 0.0
            if trained is None:
                if r in futures:
                    trained, seconds = pickle.loads(futures.pop(r).result())
                else:
                    start = time.perf_counter()
                    trained = fit_models(settings, dataset, r, seeds, progress)
                    seconds = time.perf_counter() - start
                save_trained(settings, run, r, trained)
            yield r, trained, seconds
    finally:
        for future in futures.values():
            future.cancel()
        for r, future in futures.items():  # finished ones: saved, whatever else failed
            if future.done() and not future.cancelled() and future.exception() is None:
                try:
                    save_trained(settings, run, r, pickle.loads(future.result())[0])
                except Exception as error:  # the error that stopped the loop goes on
                    warnings.warn(f"seed {r}'s trained models could not be saved: {error}",
                                  stacklevel=2)


def _fit_task(args: tuple[Settings, gps.DemoDataset, int, Seeds]) -> bytes:
    """One task of `train_seeds`: `fit_models` with torch on one thread, and its seconds.

    Returned as plain pickle bytes, so that the tensors travel by value (a process pool would
    otherwise hand them over as shared-memory file descriptors).
    """
    settings, dataset, seed_index, seeds = args
    torch.set_num_threads(1)
    start = time.perf_counter()
    trained = fit_models(settings, dataset, seed_index, seeds, progress=False)
    return pickle.dumps((trained, time.perf_counter() - start))


def _paths(settings: Settings, run: Path, seed_index: int) -> tuple[dict[str, Path], Path]:
    """Where one seed's models (by row name) and their histories are saved in ``run``."""
    folder = run / "models" / f"seed{seed_index}"
    return ({name: folder / f"{name}.pt" for name in settings.method_names},
            folder / "histories.json")


def load_trained(settings: Settings, run: Path, seed_index: int) -> dict[str, Any] | None:
    """One seed's models and histories as `save_trained` left them in ``run``; None if absent."""
    paths, histories_path = _paths(settings, run, seed_index)
    if not all(has_artifact(run, p) for p in [*paths.values(), histories_path]):
        return None
    models = {n: load_model(n, p) for n, p in paths.items()}
    for name, path in paths.items():  # runs saved before models had env records get them
        if not has_artifact(run, env_record_path(path)):
            save_env_record(models[name], run, path, settings)
    return {"models": models, "histories": json.loads(histories_path.read_text())}


def save_trained(settings: Settings, run: Path, seed_index: int, trained: dict[str, Any]) -> None:
    """Save what `fit_models` returned as artifacts of ``run`` (the histories last)."""
    paths, histories_path = _paths(settings, run, seed_index)
    for name, model in trained["models"].items():
        save_model(model, run, paths[name], settings)
    write_json_artifact(run, histories_path, trained["histories"])


def fit_models(settings: Settings, dataset: gps.DemoDataset, seed_index: int, seeds: Seeds,
               progress: bool = True) -> dict[str, Any]:
    """Train every model of one seed; nothing is read or written.

    MLP, SNN and MDN by `EMTrainer` on the transitions (the controllers' mean actions, weighted
    by their precisions), the RSNN by `SMCEMTrainer` on the trajectories. The peers:

    - ``"Diffusion"``, ``"Flow"``: `GenerativeTrainer` on the controllers' mean actions, with
      no precisions (a denoising loss has no per-sample weights); their histories hold
      ``loss`` (normalized units), not ``train_log_likelihood``.
    - ``"MDN-tuned"``: `tune_mdn` with the MDN's other settings, its grid point chosen by the
      log-likelihood of whole demonstration conditions held out of the training data (the
      test conditions never enter), then trained on all of it; its history also records the
      ``selection`` (every grid point's score, the chosen components and lr, the held-out
      conditions).

    Returns:
        ``{"models": {row name: model}, "histories": {kind: history dict}}``.
    """
    data = dataset.transitions()
    inputs, targets = data["observations"], data["action_means"]
    precisions = data["action_precisions"] * settings.precision_scale
    seed = seeds.training[seed_index]
    trainer, smc_trainer = _em_trainers(settings, seed)
    models: dict[str, nn.Module] = {}
    histories: dict[str, dict[str, Any]] = {}
    for kind, model in build_models(settings, seed).items():
        snapshots: dict[int, nn.Module] = {}
        start = time.perf_counter()
        history: TrainingHistory | GenerativeHistory
        if isinstance(model, RecurrentSNNPolicy):
            history = _fit_rsnn(settings, model, dataset, smc_trainer, models, histories,
                                progress)
        elif isinstance(model, GenerativePolicy):
            history = GenerativeTrainer(
                lr=settings.peer_lr, batch_size=settings.peer_batch_size, seed=seed,
            ).fit(model, inputs, targets, epochs=settings.peer_epochs, normalize_inputs=True,
                  progress=progress)
        else:
            history = trainer.fit(model, inputs, targets, target_precisions=precisions,
                                  epochs=settings.epochs, normalize_inputs=True,
                                  progress=progress,
                                  callback=_snn_checkpoints(settings, kind, model, snapshots))
        record = history.to_dict()
        record["seconds"] = time.perf_counter() - start
        histories[kind] = record
        models.update(_trained_rows(kind, model, snapshots))
    if "MDN-tuned" in settings.methods:
        start = time.perf_counter()
        models["MDN-tuned"], histories["MDN-tuned"] = _tune_mdn(
            settings, inputs, targets, precisions,
            dataset.condition_ids[data["trajectory_index"]], seed, progress)
        histories["MDN-tuned"]["seconds"] = time.perf_counter() - start
    return {"models": models, "histories": histories}


def _em_trainers(settings: Settings, seed: int) -> tuple[EMTrainer, SMCEMTrainer]:
    """The EM trainer of the MLP, SNN and MDN and the SMC-EM trainer of the RSNN, of ``seed``."""
    trainer = EMTrainer(n_samples=settings.n_samples, lr=settings.lr,
                        weight_decay=settings.weight_decay, batch_size=settings.batch_size,
                        seed=seed, lr_schedule=settings.lr_schedule,
                        fan_out_std=settings.fan_out_std)
    # A warm-started RSNN is fine-tuned: its output layer and the modes its SNN found stay
    # (no data-driven output start, no annealing); from scratch it gets the defaults.
    warm = settings.rsnn_warm_start
    smc_trainer = SMCEMTrainer(n_samples=settings.n_samples, resample=0.5,
                               unroll=settings.rsnn_unroll, lr=settings.rsnn_lr,
                               weight_decay=settings.weight_decay,
                               batch_size=settings.rsnn_batch_size, seed=seed,
                               annealing=None if warm else DEFAULT_ANNEALING,
                               init_output=not warm, lr_schedule="constant",
                               fan_out_std=settings.fan_out_std)
    return trainer, smc_trainer


def _fit_rsnn(settings: Settings, model: RecurrentSNNPolicy, dataset: gps.DemoDataset,
              trainer: SMCEMTrainer, models: dict[str, nn.Module],
              histories: dict[str, dict[str, Any]], progress: bool) -> TrainingHistory:
    """Train the RSNN by SMC-EM on the demonstration trajectories, after the SNN.

    Args:
        settings: the run's settings (the RSNN's epochs, warm start, persistence).
        model: the untrained RSNN, trained in place.
        dataset: the demonstrations: per trajectory, observations ``(T_i, obs_dim)``, mean
            actions ``(T_i, m)`` and covariances ``(T_i, m, m)`` (their inverses times
            ``settings.precision_scale`` are the precisions).
        trainer: the SMC-EM trainer.
        models: the rows trained so far (with a warm start, ``SNN(epochs)`` among them).
        histories: the histories so far (the SNN's fitted ``precision_scale``, 1 without it).
        progress: show a progress bar.

    Returns:
        The RSNN's training history.

    Raises:
        TypeError: the warm start's SNN row is not an `SNNPolicy`.
    """
    if settings.rsnn_warm_start:
        feed_forward = models[f"SNN({settings.epochs})"]
        if not isinstance(feed_forward, SNNPolicy):
            raise TypeError(f"the RSNN warm start needs an SNNPolicy, got "
                            f"{type(feed_forward).__name__}")
        warm_start(model, feed_forward, settings.rsnn_persistence)
    sequence_precisions = [np.linalg.inv(c) * settings.precision_scale
                           for c in dataset.action_covariances]
    # The precision scale the SNN's EM fitted (1 without annealing).
    fitted = histories.get("SNN", {}).get("precision_scale", 1.0)
    return trainer.fit(model, list(dataset.observations), list(dataset.action_means),
                       [fitted * p for p in sequence_precisions], epochs=settings.rsnn_epochs,
                       normalize_inputs=True, progress=progress)


def _snn_checkpoints(settings: Settings, kind: str, model: nn.Module,
                     snapshots: dict[int, nn.Module]
                     ) -> Callable[[int, TrainingHistory], None]:
    """The EM callback that copies the SNN into ``snapshots`` at each of Table 1's epochs.

    It keeps nothing for another kind.
    """
    def keep(epoch: int, history: TrainingHistory) -> None:
        if kind == "SNN" and epoch in settings.checkpoints:
            snapshots[epoch] = copy.deepcopy(model)

    return keep


def _trained_rows(kind: str, model: nn.Module, snapshots: dict[int, nn.Module]
                  ) -> dict[str, nn.Module]:
    """Table 1's rows of a trained model, in eval mode: the SNN's checkpoints, else the model."""
    if kind != "SNN":
        return {kind: model.eval()}
    assert isinstance(model, SNNPolicy)
    for snapshot in snapshots.values():
        # Copied before the trainer set the noise from the precisions, after the last
        # epoch: every checkpoint samples with that noise, as the trained SNN does.
        assert isinstance(snapshot, SNNPolicy)
        snapshot.snn.copy_output_noise(model.snn)
    return {f"SNN({e})": m.eval() for e, m in snapshots.items()}


def _tune_mdn(settings: Settings, inputs: np.ndarray, targets: np.ndarray,
              precisions: np.ndarray, conditions: np.ndarray, seed: int,
              progress: bool) -> tuple[MDN, dict[str, Any]]:
    """The MDN-tuned row: `tune_mdn` on the transitions, whole conditions held out.

    Args:
        settings: the run's settings (the grids; the MDN's layers, epochs and EM settings).
        inputs: the training transitions' observations.
        targets: their controllers' mean actions.
        precisions: their precisions, as the MDN's.
        conditions: the demonstration condition of each transition (the held-out groups).
        seed: the training seed.
        progress: show the trainers' progress bars.

    Returns:
        The chosen MDN, trained on all the transitions, and its history with ``selection``.
    """
    fraction = 0.2  # tune_mdn's default share of the groups held out
    selection = tune_mdn(
        inputs, targets, precisions, hidden_sizes=settings.hidden_sizes,
        components=settings.mdn_components_grid, learning_rates=settings.mdn_lr_grid,
        groups=conditions, validation_fraction=fraction, epochs=settings.epochs, seed=seed,
        normalize_inputs=True, mdn_kwargs=dict(activation="sigmoid"),
        trainer_kwargs=dict(n_samples=settings.n_samples, weight_decay=settings.weight_decay,
                            lr_schedule=settings.lr_schedule,
                            fan_out_std=settings.fan_out_std,
                            batch_size=settings.batch_size),
        progress=progress)
    _, held_out = validation_split(len(conditions), fraction, seed, conditions)
    record = selection.history.to_dict()
    chosen = selection.to_dict()
    del chosen["history"]
    record["selection"] = {**chosen,
                           "validation_conditions": np.unique(conditions[held_out]).tolist()}
    return selection.model.eval(), record
