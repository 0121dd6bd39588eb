"""How the imitation benchmark builds and trains each method, on any task's spaces.

The methods (`snnpc.imitation.settings.METHODS`), built and trained as the quadrotor pipeline
builds and trains its Table-1 rows (`snnpc.stages.training.build_models` and `train`), on the
demonstrators' mean actions:

- ``"MLP"``: SB3's ``ActorCriticPolicy`` fitted by `EMTrainer` (weighted least squares, the
  demonstrations' precisions); acts with its mean.
- ``"SNN"``: `SNNPolicy` fitted by `EMTrainer` with the precisions; draws a configuration of
  its Bernoulli units at every step (or, with ``snn_draws="episode"``, holds one uniform per
  unit for the episode) and acts with its mean (`snnpc.actors.ComponentActor`).
- ``"MDN"``: a mixture density network with as many components as the SNN has
  configurations, fitted by `EMTrainer` as the SNN is; acting as the SNN.
- ``"MDN-tuned"``: `tune_mdn` (components x learning rates scored by the log-likelihood of
  whole held-out demonstrations), acting as the SNN.
- ``"RSNN"``: `RecurrentSNNPolicy` started from the seed's trained SNN
  (`snnpc.stages.training.warm_start`, with a persistence prior) and fine-tuned by `SMCEMTrainer` on
  the trajectories; carries its sampled units through the episode.
- ``"Diffusion"``, ``"Flow"``: `GenerativePolicy` fitted by `GenerativeTrainer` (no
  precisions: a denoising loss has no per-sample weights); one sample per step.

The acting rule is `snnpc.stages.evaluation.make_actor`'s, the same as in the quadrotor's Table 1,
adapted to SB3-style ``predict`` by `ActorPredictor`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import ConstantSchedule
from torch import nn

import gps
from snn_policy import (
    MDN,
    EMTrainer,
    GenerativePolicy,
    GenerativeTrainer,
    NormalizedFlattenExtractor,
    RecurrentSNNPolicy,
    SMCEMTrainer,
    SNNPolicy,
    tune_mdn,
)
from snn_policy.model_selection import validation_split
from snnpc.evaluation import BatchActor
from snnpc.imitation.settings import METHODS, BenchmarkSettings, SeedValues
from snnpc.stages.training import warm_start

INFERENCE_CALLS = 200  # batch-1 actions timed per method and seed
Spaces = tuple[spaces.Box, spaces.Box]  # a task's observation and action spaces


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """Torch's global generator seeded by ``seed`` inside, as it was outside (new weights)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


class ActorPredictor:
    """SB3's ``predict`` over a batch actor (`snnpc.evaluation.BatchActor`).

    `evaluate_policy` starts every episode together (``episode_start`` all True at the first
    step): the actor is then reset with episode ids ``0..n-1``, so each rollout's draws come
    from its own generator, seeded by ``(seed, episode id)``.

    Args:
        actor: what acts.
        low, high: the action bounds, to which actions are clipped.
    """

    def __init__(self, actor: BatchActor, low: np.ndarray, high: np.ndarray) -> None:
        self.actor = actor
        self.low, self.high = low, high

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, None]:
        """Actions ``(n, action_dim)`` for observations ``(n, obs_dim)``.

        ``state`` and ``deterministic`` are unused.

        Raises:
            ValueError: if only some episodes start (the actors reset all envs together).
        """
        obs = np.asarray(observation, dtype=np.float32)
        if episode_start is not None and np.any(episode_start):
            if not np.all(episode_start):
                raise ValueError("ActorPredictor resets all episodes together: episode_start "
                                 "must be all True or all False")
            self.actor.reset(list(range(len(obs))))
        actions = self.actor.act(obs, np.ones(len(obs), dtype=bool))
        return np.clip(actions, self.low, self.high).astype(np.float32), None


def build_snn(task_spaces: Spaces, settings: BenchmarkSettings, seed: int,
              stochastic_sizes: Sequence[int] | None = None,
              hidden_sizes: Sequence[int] | None = None) -> SNNPolicy:
    """An untrained `SNNPolicy` for a task's ``(observation, action)`` spaces, from ``seed``."""
    observation_space, action_space = task_spaces
    with _seeded(seed):
        return SNNPolicy(observation_space, action_space, ConstantSchedule(0.0),
                         hidden_sizes=tuple(hidden_sizes or settings.hidden_sizes),
                         stochastic_sizes=tuple(stochastic_sizes
                                                or settings.snn_stochastic_sizes),
                         activation=settings.activation, output_std="learned")


def em_trainer(settings: BenchmarkSettings, seed: int, **overrides: Any) -> EMTrainer:
    """The `EMTrainer` of the MLP, the SNN and the tuned MDN."""
    kwargs: dict[str, Any] = dict(n_samples=settings.n_samples, lr=settings.lr,
                                  weight_decay=settings.weight_decay,
                                  batch_size=settings.batch_size, seed=seed,
                                  lr_schedule=settings.lr_schedule,
                                  fan_out_std=settings.fan_out_std)
    return EMTrainer(**{**kwargs, **overrides})


def train_snn(task_spaces: Spaces, settings: BenchmarkSettings, dataset: gps.DemoDataset,
              seed: int, progress: bool = False) -> tuple[SNNPolicy, dict[str, Any]]:
    """The SNN of one benchmark seed, trained by EM; returns it and its history record."""
    data = dataset.transitions()
    seeds = SeedValues.of(seed)
    policy = build_snn(task_spaces, settings, seeds.training)
    start = time.perf_counter()
    record = _fit(em_trainer(settings, seeds.training),
                  policy, data["observations"], data["action_means"],
                  target_precisions=data["action_precisions"], epochs=settings.epochs,
                  normalize_inputs=True, progress=progress)
    return policy.eval(), {**record, "seconds": time.perf_counter() - start}


def _fit(trainer: Any, model: nn.Module, *args: Any, **kwargs: Any) -> dict[str, Any]:
    """``trainer.fit(model, ...)``'s history as a record.

    A fit that diverges (the trainers' collapse check, or a non-finite loss) leaves the model
    with its weights from before the epoch that diverged; the record then says so
    (``"diverged"``: the trainer's message), and the method is evaluated as it stands, so one
    method's collapse on one seed does not end the benchmark (the report lists it).
    """
    try:
        return trainer.fit(model, *args, **kwargs).to_dict()
    except FloatingPointError as error:
        return {"diverged": str(error)}


def train_method(task_spaces: Spaces, method: str, settings: BenchmarkSettings,
                 dataset: gps.DemoDataset, seed: int, snn: SNNPolicy | None = None,
                 snn_history: dict[str, Any] | None = None,
                 progress: bool = False) -> tuple[nn.Module, dict[str, Any]]:
    """Train one method on benchmark seed ``seed``'s demonstrations.

    Args:
        task_spaces: the task's observation and action spaces.
        method: one of `METHODS`.
        settings: the run's settings.
        dataset: the seed's demonstrations.
        seed: the benchmark seed (its training seed is `SeedValues.of(seed).training`).
        snn: for ``"RSNN"``, the seed's trained SNN to start from (trained here if None).
        snn_history: that SNN's history record (for its fitted precision scale).
        progress: show the trainers' progress bars.

    Returns:
        The trained model (in eval mode) and a record: the trainer's history and
        ``seconds`` (training time; for the RSNN its SMC-EM alone, the SNN's in
        ``snn_seconds``).

    Raises:
        ValueError: an unknown method.
    """
    training = SeedValues.of(seed).training
    start = time.perf_counter()
    model: nn.Module
    if method == "MLP":
        model, record = _train_mlp(task_spaces, settings, dataset, training, progress)
    elif method == "SNN":
        model, record = train_snn(task_spaces, settings, dataset, seed, progress)
    elif method == "MDN":
        model, record = _train_mdn(task_spaces, settings, dataset, training, progress)
    elif method == "MDN-tuned":
        model, record = _train_tuned_mdn(settings, dataset, training, progress)
    elif method == "RSNN":
        if snn is None:
            snn, snn_history = train_snn(task_spaces, settings, dataset, seed, progress)
        start = time.perf_counter()
        model, record = _train_rsnn(task_spaces, settings, dataset, training, snn,
                                    snn_history or {}, progress)
    elif method in ("Diffusion", "Flow"):
        model, record = _train_generative(task_spaces, method, settings, dataset, training,
                                          progress)
    else:
        raise ValueError(f"unknown method {method!r}: expected one of {' '.join(METHODS)}")
    record["seconds"] = time.perf_counter() - start
    return model.eval(), record


def _train_mlp(task_spaces: Spaces, settings: BenchmarkSettings, dataset: gps.DemoDataset,
               training: int, progress: bool) -> tuple[nn.Module, dict[str, Any]]:
    """SB3's ``ActorCriticPolicy`` fitted by weighted least squares (`EMTrainer`)."""
    observation_space, action_space = task_spaces
    data = dataset.transitions()
    with _seeded(training):
        model = ActorCriticPolicy(
            observation_space, action_space, ConstantSchedule(0.0),
            net_arch=dict(pi=list(settings.hidden_sizes), vf=[64, 64]),
            activation_fn=nn.Sigmoid, features_extractor_class=NormalizedFlattenExtractor)
    record = _fit(em_trainer(settings, training),
                  model, data["observations"], data["action_means"],
                  target_precisions=data["action_precisions"], epochs=settings.epochs,
                  normalize_inputs=True, progress=progress)
    return model, record


def _train_mdn(task_spaces: Spaces, settings: BenchmarkSettings, dataset: gps.DemoDataset,
               training: int, progress: bool) -> tuple[nn.Module, dict[str, Any]]:
    """An `MDN` of ``mdn_components`` fitted by `EMTrainer` with the precisions."""
    observation_space, action_space = task_spaces
    data = dataset.transitions()
    with _seeded(training):
        model = MDN(int(np.prod(observation_space.shape)), int(np.prod(action_space.shape)),
                    settings.hidden_sizes, settings.mdn_components,
                    activation=settings.activation)
    record = _fit(em_trainer(settings, training),
                  model, data["observations"], data["action_means"],
                  target_precisions=data["action_precisions"], epochs=settings.epochs,
                  normalize_inputs=True, progress=progress)
    return model, record


def _train_tuned_mdn(settings: BenchmarkSettings, dataset: gps.DemoDataset, training: int,
                     progress: bool) -> tuple[nn.Module, dict[str, Any]]:
    """`tune_mdn` over the settings' grid, scored on 20% of the trajectories held out."""
    data = dataset.transitions()
    inputs = data["observations"]
    fraction = 0.2
    selection = tune_mdn(
        inputs, data["action_means"], data["action_precisions"],
        hidden_sizes=settings.hidden_sizes, components=settings.mdn_components_grid,
        learning_rates=settings.mdn_lr_grid, groups=data["trajectory_index"],
        validation_fraction=fraction, epochs=settings.epochs, seed=training,
        normalize_inputs=True, mdn_kwargs=dict(activation=settings.activation),
        trainer_kwargs=dict(n_samples=settings.n_samples, weight_decay=settings.weight_decay,
                            batch_size=settings.batch_size, lr_schedule=settings.lr_schedule),
        progress=progress)
    record = selection.history.to_dict()
    chosen = selection.to_dict()
    del chosen["history"]
    _, held_out = validation_split(len(inputs), fraction, training, data["trajectory_index"])
    record["selection"] = {**chosen, "validation_trajectories": np.unique(
        data["trajectory_index"][held_out]).tolist()}
    return selection.model, record


def _train_rsnn(task_spaces: Spaces, settings: BenchmarkSettings, dataset: gps.DemoDataset,
                training: int, snn: SNNPolicy, snn_history: dict[str, Any],
                progress: bool) -> tuple[nn.Module, dict[str, Any]]:
    """`RecurrentSNNPolicy` warm-started from ``snn``, fine-tuned by `SMCEMTrainer`."""
    observation_space, action_space = task_spaces
    with _seeded(training):
        model = RecurrentSNNPolicy(observation_space, action_space,
                                   hidden_sizes=settings.hidden_sizes,
                                   stochastic_sizes=settings.snn_stochastic_sizes,
                                   activation=settings.activation)
    warm_start(model, snn, settings.rsnn_persistence)
    fitted = snn_history.get("precision_scale", 1.0)
    trainer = SMCEMTrainer(
        n_samples=settings.n_samples, resample=0.5, unroll=settings.rsnn_unroll,
        lr=settings.rsnn_lr, weight_decay=settings.weight_decay,
        batch_size=settings.rsnn_batch_size, seed=training, annealing=None,
        init_output=False, lr_schedule="constant")
    record = _fit(trainer, model, list(dataset.observations), list(dataset.action_means),
                  [fitted * np.linalg.inv(c) for c in dataset.action_covariances],
                  epochs=settings.rsnn_epochs, normalize_inputs=True, progress=progress)
    record["snn_seconds"] = snn_history.get("seconds")
    return model, record


def _train_generative(task_spaces: Spaces, method: str, settings: BenchmarkSettings,
                      dataset: gps.DemoDataset, training: int,
                      progress: bool) -> tuple[nn.Module, dict[str, Any]]:
    """`GenerativePolicy` (``"Diffusion"`` or ``"Flow"``) fitted by `GenerativeTrainer`."""
    observation_space, action_space = task_spaces
    data = dataset.transitions()
    kind, n_steps = (("diffusion", settings.diffusion_steps) if method == "Diffusion"
                     else ("flow", settings.flow_steps))
    network = dict(hidden_sizes=settings.peer_hidden_sizes, n_steps=n_steps)
    if settings.peer_residual:  # only when asked: a default run saves what it did before
        network["residual"] = True
    with _seeded(training):
        model = GenerativePolicy(observation_space, action_space, kind=kind,
                                 network_kwargs=network, noise_seed=training)
    trainer = GenerativeTrainer(lr=settings.peer_lr, batch_size=settings.peer_batch_size,
                                seed=training, ema_decay=settings.peer_ema_decay,
                                target_scaling=settings.peer_target_scaling)
    record = _fit(trainer, model, data["observations"], data[settings.peer_targets],
                  epochs=settings.peer_epochs, normalize_inputs=True, progress=progress)
    return model, record


def inference_seconds(actor: BatchActor, observation: np.ndarray,
                      calls: int = INFERENCE_CALLS) -> float:
    """Median wall time of one batch-1 action of ``actor`` at ``observation`` (obs_dim,), in s."""
    actor.reset([0])
    obs = np.asarray(observation, dtype=np.float32)[None]
    on = np.ones(1, dtype=bool)
    actor.act(obs, on)  # warm up
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        actor.act(obs, on)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def select_snn(task_spaces: Spaces, dataset: gps.DemoDataset, settings: BenchmarkSettings,
               candidates: Sequence[tuple[Sequence[int], Sequence[int]]],
               seed: int = 0, fraction: float = 0.2,
               progress: bool = False) -> list[dict[str, Any]]:
    """Score SNN sizes by the log-likelihood of held-out whole demonstrations.

    Each candidate ``(hidden_sizes, stochastic_sizes)`` is trained by `EMTrainer` (the
    settings' epochs, lr, batch) on the demonstrations less ``fraction`` of its trajectories
    and scored by the exact mean log-likelihood of the held-out ones (under the targets'
    precisions scaled by the fitted scale) after every epoch. No rollout enters.

    Returns:
        Per candidate: the sizes, the validation log-likelihood after the last epoch and its
        best, the fitted precision scale and the training time.
    """
    data = dataset.transitions()
    x, y, p = data["observations"], data["action_means"], data["action_precisions"]
    fit, val = validation_split(len(x), fraction, seed, data["trajectory_index"])
    scores = []
    for hidden, stochastic in candidates:
        policy = build_snn(task_spaces, settings, seed, stochastic, hidden)
        start = time.perf_counter()
        history = em_trainer(settings, seed).fit(
            policy, x[fit], y[fit], target_precisions=p[fit], epochs=settings.epochs,
            validation=(x[val], y[val], p[val]), normalize_inputs=True, progress=progress)
        curve = history.validation_log_likelihood
        scores.append({"hidden_sizes": list(hidden), "stochastic_sizes": list(stochastic),
                       "configurations": 2 ** int(sum(stochastic)),
                       "validation_log_likelihood": curve[-1], "best": max(curve),
                       "best_epoch": int(np.argmax(curve)) + 1,
                       "precision_scale": history.precision_scale,
                       "seconds": time.perf_counter() - start})
    return scores


__all__ = [
    "INFERENCE_CALLS",
    "ActorPredictor",
    "build_snn",
    "em_trainer",
    "inference_seconds",
    "select_snn",
    "train_method",
    "train_snn",
]
