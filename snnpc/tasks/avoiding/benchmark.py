"""Every method trained on the same Avoiding demonstrations and scored by D3IL's metrics.

One benchmark seed ``s`` is a new draw of the scripted demonstrations and a new training and
evaluation seed: ``np.random.SeedSequence(s).spawn(3)`` gives the demonstrations' seed
(`collect_demonstrations`), the training seed (initial weights, shuffles, E-step draws) and the
evaluation seed (`evaluate_policy`'s reset and bootstrap draws, and the actors' per-episode
generators). Every method of a seed is trained on the same demonstrations.

The methods (`METHODS`), built and trained as the quadrotor pipeline builds and trains its
Table-1 rows (`snnpc.stages.training.build_models` and `train`), on the controllers' mean actions:

- ``"MLP"``: SB3's ``ActorCriticPolicy`` fitted by `EMTrainer` (weighted least squares, the
  demonstrations' precisions); acts with its mean.
- ``"SNN"``: `SNNPolicy` fitted by `EMTrainer` with the precisions; draws a configuration of
  its Bernoulli units at every step (or, with ``snn_draws="episode"``, holds one uniform per
  unit for the episode) and acts with its mean (`snnpc.actors.ComponentActor`).
- ``"MDN-tuned"``: `tune_mdn` (components x learning rates scored by the log-likelihood of
  whole held-out demonstrations), acting as the SNN.
- ``"RSNN"``: `RecurrentSNNPolicy` started from the seed's trained SNN
  (`snnpc.stages.training.warm_start`, with a persistence prior) and fine-tuned by `SMCEMTrainer` on
  the trajectories; carries its sampled units through the episode.
- ``"Diffusion"``, ``"Flow"``: `GenerativePolicy` fitted by `GenerativeTrainer` (no
  precisions: a denoising loss has no per-sample weights); one sample per step.

The acting rule is `snnpc.stages.evaluation.make_actor`'s, the same as in the quadrotor's Table 1,
adapted to `evaluate_policy`'s SB3-style ``predict`` by `ActorPredictor`.

`run_benchmark` runs in a run folder with `snnpc.runfolder`'s rules (locked while in use; its
``settings.json`` refuses a run of other settings unless ``force``; the methods and seeds may
change). It writes one result file per (method, seed) as it finishes (``runs/METHOD/seedS.json``,
with the rollouts' paths in ``seedS.npz`` and the model in ``models/METHOD/seedS.zip``), each a
checksummed artifact; it reuses those that match their checksums (so an interrupted run
resumes), and then writes ``results.json``, ``results.md`` and ``paths.png``. Every file is
written atomically.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import math
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import ConstantSchedule
from torch import nn
from tqdm.auto import tqdm

import gps
from avoiding_gym import ENV_ID, N_MODES
from snn_policy import (
    EMTrainer,
    GenerativePolicy,
    GenerativeTrainer,
    NormalizedFlattenExtractor,
    RecurrentSNNPolicy,
    SMCEMTrainer,
    SNNPolicy,
    tune_mdn,
)
from snn_policy.io import write_atomic
from snn_policy.model_selection import validation_split
from snn_policy.training import check_fan_out_std, check_lr_schedule
from snnpc.actors import check_draws
from snnpc.evaluation import (
    BatchActor,
    entropy_bootstrap_interval,
    mean_interval,
    wilson_interval,
)
from snnpc.policy_files import env_record_path, env_record_text
from snnpc.runfolder import (
    has_artifact,
    open_run_folder,
    write_artifact,
    write_json_artifact,
    write_json_atomic,
    write_text_atomic,
)
from snnpc.stages.evaluation import make_actor
from snnpc.stages.training import warm_start
from snnpc.tasks.avoiding.demonstrations import collect_demonstrations
from snnpc.tasks.avoiding.metrics import (
    AvoidingEvaluation,
    behaviour_entropy,
    evaluate_policy,
    plot_paths,
)
from snnpc.workers import process_pool

# The benchmark's methods, in the table's order.
METHODS = ("MLP", "SNN", "MDN-tuned", "RSNN", "Diffusion", "Flow")
INFERENCE_CALLS = 200  # batch-1 actions timed per method and seed


#: What the benchmark did before each of these settings existed: a run folder whose
#: settings.json lacks one resumes when the run asks for this value
#: (`snnpc.runfolder.open_run_folder`).
SETTINGS_BEFORE_THEY_EXISTED: dict[str, Any] = {"lr_schedule": "constant", "fan_out_std": None}


@dataclass(frozen=True)
class BenchmarkSettings:
    """Everything that defines a benchmark run (saved in ``results.json``).

    Args:
        n_per_mode: demonstrations per mode (D3IL: 96 in all, 4 per mode).
        hidden_sizes: hidden layers of the MLP, the SNN, the MDN and the RSNN.
        snn_stochastic_sizes: Bernoulli units per hidden layer of the SNN and the RSNN: 5 in
            the first layer, 32 configurations, chosen by `select_snn` on held-out
            demonstrations of a draw that is not a benchmark seed (docs/history/results-log.md).
        activation: their deterministic units' activation.
        epochs, lr, batch_size, weight_decay, n_samples: `EMTrainer`'s passes, Adam step,
            minibatch, decoupled weight decay and importance samples M (MLP, SNN, MDN-tuned).
        lr_schedule, fan_out_std: the same trainers' learning-rate schedule and the std of
            the SNN's Bernoulli fan-out (`snn_policy.EMTrainer`'s): ``"constant"`` and None
            (PyTorch's initialization), as the benchmark was measured; the trainers' own
            defaults are ``"cosine"`` and 1.0. The RSNN's fine-tuning keeps a constant rate.
        mdn_components_grid, mdn_lr_grid: the tuned MDN's grid; 20% of the demonstrations
            (whole trajectories) held out to score it.
        rsnn_epochs, rsnn_lr, rsnn_batch_size, rsnn_unroll, rsnn_persistence: the RSNN's
            SMC-EM fine-tuning (epochs, step, trajectories per batch, window length) and the
            persistence prior of its warm start (`snn_policy.RecurrentSNN.from_snn`).
        peer_hidden_sizes, peer_epochs, peer_lr, peer_batch_size: the diffusion and flow
            models' layers and `GenerativeTrainer`'s settings (their classes' defaults).
        diffusion_steps, flow_steps: DDIM and Euler steps per action (their defaults).
        test_rollouts: test rollouts per method and seed (D3IL: 480).
        bootstrap: resamples of the entropy's interval.
        methods: the methods run, some of `METHODS`, in the table's order.
        snn_draws: how the SNN draws its configurations (`snnpc.actors.ComponentActor`'s
            ``draws``): ``"step"`` (the paper's) or ``"episode"`` (one uniform per Bernoulli
            unit for the episode; docs/history/results-log.md#d3ils-avoiding-task).
    """

    n_per_mode: int = 4
    hidden_sizes: tuple[int, ...] = (64, 64)
    snn_stochastic_sizes: tuple[int, ...] = (5, 0)
    activation: str = "sigmoid"
    epochs: int = 100
    lr: float = 3e-3
    batch_size: int = 256
    weight_decay: float = 0.0
    n_samples: int = 30
    lr_schedule: str = "constant"
    fan_out_std: float | None = None
    mdn_components_grid: tuple[int, ...] = (4, 8, 16, 32)
    mdn_lr_grid: tuple[float, ...] = (3e-3, 1e-2)
    rsnn_epochs: int = 5
    rsnn_lr: float = 3e-3
    rsnn_batch_size: int = 8
    rsnn_unroll: int | None = 30
    rsnn_persistence: float = 5.0
    peer_hidden_sizes: tuple[int, ...] = (256, 256, 256)
    peer_epochs: int = 100
    peer_lr: float = 1e-3
    peer_batch_size: int = 256
    diffusion_steps: int = 16
    flow_steps: int = 16
    test_rollouts: int = 480
    bootstrap: int = 2000
    methods: tuple[str, ...] = METHODS
    snn_draws: str = "step"

    @classmethod
    def quick(cls, **overrides: Any) -> BenchmarkSettings:
        """Seconds-long settings for smoke tests: one demonstration per mode, small networks."""
        small: dict[str, Any] = dict(
            n_per_mode=1, hidden_sizes=(16, 16), epochs=4, n_samples=10,
            mdn_components_grid=(2, 4), mdn_lr_grid=(3e-3,), rsnn_epochs=1,
            peer_hidden_sizes=(32, 32), peer_epochs=4, diffusion_steps=4, flow_steps=4,
            test_rollouts=48, bootstrap=200)
        return cls(**{**small, **overrides})

    def __post_init__(self) -> None:
        for name in ("hidden_sizes", "snn_stochastic_sizes", "mdn_components_grid",
                     "mdn_lr_grid", "peer_hidden_sizes", "methods"):
            if isinstance(getattr(self, name), str):
                raise ValueError(f"{name} must be a sequence, got a string")
            object.__setattr__(self, name, tuple(getattr(self, name)))
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods or len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods must be distinct names among {' '.join(METHODS)}, got "
                             f"{self.methods}")
        if len(self.snn_stochastic_sizes) != len(self.hidden_sizes):
            raise ValueError("snn_stochastic_sizes needs one entry per hidden layer")
        check_draws(self.snn_draws, "snn_draws")
        check_lr_schedule(self.lr_schedule)
        check_fan_out_std(self.fan_out_std)
        for name in ("n_per_mode", "epochs", "batch_size", "n_samples", "rsnn_epochs",
                     "rsnn_batch_size", "peer_epochs", "peer_batch_size", "diffusion_steps",
                     "flow_steps", "test_rollouts", "bootstrap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        for name in ("lr", "rsnn_lr", "peer_lr"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SeedValues:
    """The integer seeds of one benchmark seed (see the module docstring)."""

    demonstrations: int
    training: int
    evaluation: int

    @classmethod
    def of(cls, seed: int) -> SeedValues:
        """Spawn the three stages' seeds from benchmark seed ``seed``."""
        values = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(3)]
        return cls(*values)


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
        """Actions ``(n, 2)`` for observations ``(n, 4)``; ``state`` and ``deterministic`` unused.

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


def env_spaces() -> tuple[spaces.Box, spaces.Box]:
    """``Avoiding-v0``'s observation and action spaces."""
    env = gym.make(ENV_ID)
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    assert isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)
    return observation_space, action_space


def demonstrations(settings: BenchmarkSettings, seed: int) -> gps.DemoDataset:
    """Benchmark seed ``seed``'s draw of the scripted demonstrations (all 24 modes)."""
    return collect_demonstrations(settings.n_per_mode, seed=SeedValues.of(seed).demonstrations)


def build_snn(settings: BenchmarkSettings, seed: int,
              stochastic_sizes: Sequence[int] | None = None,
              hidden_sizes: Sequence[int] | None = None) -> SNNPolicy:
    """An untrained `SNNPolicy` for ``Avoiding-v0``, its weights drawn from ``seed``."""
    observation_space, action_space = env_spaces()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return SNNPolicy(observation_space, action_space, ConstantSchedule(0.0),
                         hidden_sizes=tuple(hidden_sizes or settings.hidden_sizes),
                         stochastic_sizes=tuple(stochastic_sizes
                                                or settings.snn_stochastic_sizes),
                         activation=settings.activation)


def em_trainer(settings: BenchmarkSettings, seed: int, **overrides: Any) -> EMTrainer:
    """The `EMTrainer` of the MLP, the SNN and the tuned MDN."""
    kwargs: dict[str, Any] = dict(n_samples=settings.n_samples, lr=settings.lr,
                                  weight_decay=settings.weight_decay,
                                  batch_size=settings.batch_size, seed=seed,
                                  lr_schedule=settings.lr_schedule,
                                  fan_out_std=settings.fan_out_std)
    return EMTrainer(**{**kwargs, **overrides})


def train_snn(settings: BenchmarkSettings, dataset: gps.DemoDataset, seed: int,
              progress: bool = False) -> tuple[SNNPolicy, dict[str, Any]]:
    """The SNN of one benchmark seed, trained by EM; returns it and its history record."""
    data = dataset.transitions()
    seeds = SeedValues.of(seed)
    policy = build_snn(settings, seeds.training)
    start = time.perf_counter()
    history = em_trainer(settings, seeds.training).fit(
        policy, data["observations"], data["action_means"],
        target_precisions=data["action_precisions"], epochs=settings.epochs,
        normalize_inputs=True, progress=progress)
    return policy.eval(), {**history.to_dict(), "seconds": time.perf_counter() - start}


def train_method(method: str, settings: BenchmarkSettings, dataset: gps.DemoDataset,
                 seed: int, snn: SNNPolicy | None = None,
                 snn_history: dict[str, Any] | None = None,
                 progress: bool = False) -> tuple[nn.Module, dict[str, Any]]:
    """Train one method on benchmark seed ``seed``'s demonstrations.

    Args:
        method: one of `METHODS`.
        settings: the run's settings.
        dataset: the seed's demonstrations (`demonstrations`).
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
    observation_space, action_space = env_spaces()
    data = dataset.transitions()
    inputs, targets = data["observations"], data["action_means"]
    precisions = data["action_precisions"]
    training = SeedValues.of(seed).training
    start = time.perf_counter()
    model: nn.Module
    if method == "MLP":
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(training)
            model = ActorCriticPolicy(
                observation_space, action_space, ConstantSchedule(0.0),
                net_arch=dict(pi=list(settings.hidden_sizes), vf=[64, 64]),
                activation_fn=nn.Sigmoid, features_extractor_class=NormalizedFlattenExtractor)
        record = em_trainer(settings, training).fit(
            model, inputs, targets, target_precisions=precisions, epochs=settings.epochs,
            normalize_inputs=True, progress=progress).to_dict()
    elif method == "SNN":
        model, record = train_snn(settings, dataset, seed, progress)
    elif method == "MDN-tuned":
        fraction = 0.2
        selection = tune_mdn(
            inputs, targets, precisions, hidden_sizes=settings.hidden_sizes,
            components=settings.mdn_components_grid, learning_rates=settings.mdn_lr_grid,
            groups=data["trajectory_index"], validation_fraction=fraction,
            epochs=settings.epochs, seed=training, normalize_inputs=True,
            mdn_kwargs=dict(activation=settings.activation),
            trainer_kwargs=dict(n_samples=settings.n_samples,
                                weight_decay=settings.weight_decay,
                                batch_size=settings.batch_size,
                                lr_schedule=settings.lr_schedule),
            progress=progress)
        model = selection.model
        record = selection.history.to_dict()
        chosen = selection.to_dict()
        del chosen["history"]
        _, held_out = validation_split(len(inputs), fraction, training,
                                       data["trajectory_index"])
        record["selection"] = {**chosen, "validation_trajectories": np.unique(
            data["trajectory_index"][held_out]).tolist()}
    elif method == "RSNN":
        snn_seconds = None
        if snn is None:
            snn, snn_history = train_snn(settings, dataset, seed, progress)
        snn_seconds = (snn_history or {}).get("seconds")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(training)
            model = RecurrentSNNPolicy(observation_space, action_space,
                                       hidden_sizes=settings.hidden_sizes,
                                       stochastic_sizes=settings.snn_stochastic_sizes,
                                       activation=settings.activation)
        warm_start(model, snn, settings.rsnn_persistence)
        fitted = (snn_history or {}).get("precision_scale", 1.0)
        start = time.perf_counter()
        record = SMCEMTrainer(
            n_samples=settings.n_samples, resample=0.5, unroll=settings.rsnn_unroll,
            lr=settings.rsnn_lr, weight_decay=settings.weight_decay,
            batch_size=settings.rsnn_batch_size, seed=training, annealing=None,
            init_output=False, lr_schedule="constant",
        ).fit(model, list(dataset.observations), list(dataset.action_means),
              [fitted * np.linalg.inv(c) for c in dataset.action_covariances],
              epochs=settings.rsnn_epochs, normalize_inputs=True, progress=progress).to_dict()
        record["snn_seconds"] = snn_seconds
    elif method in ("Diffusion", "Flow"):
        kind, n_steps = (("diffusion", settings.diffusion_steps) if method == "Diffusion"
                         else ("flow", settings.flow_steps))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(training)
            model = GenerativePolicy(observation_space, action_space, kind=kind,
                                     network_kwargs=dict(hidden_sizes=settings.peer_hidden_sizes,
                                                         n_steps=n_steps),
                                     noise_seed=training)
        record = GenerativeTrainer(lr=settings.peer_lr, batch_size=settings.peer_batch_size,
                                   seed=training).fit(
            model, inputs, targets, epochs=settings.peer_epochs, normalize_inputs=True,
            progress=progress).to_dict()
    else:
        raise ValueError(f"unknown method {method!r}: expected one of {' '.join(METHODS)}")
    record["seconds"] = time.perf_counter() - start
    return model.eval(), record


def inference_seconds(actor: BatchActor, observation: np.ndarray,
                      calls: int = INFERENCE_CALLS) -> float:
    """Median wall time of one batch-1 action of ``actor`` at ``observation`` (4,), in s."""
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


def evaluate_model(model: nn.Module, settings: BenchmarkSettings,
                   seed: int) -> tuple[AvoidingEvaluation, dict[str, float]]:
    """D3IL's metrics of ``model`` over ``settings.test_rollouts`` rollouts, and its timings.

    Returns:
        The evaluation and ``{"evaluation_seconds": ..., "inference_seconds": ...}`` (the
        lockstep evaluation's wall time; the median time of one batch-1 action).
    """
    seeds = SeedValues.of(seed)
    _, action_space = env_spaces()
    predictor = ActorPredictor(make_actor(model, seeds.evaluation, settings.snn_draws),
                               action_space.low, action_space.high)
    start = time.perf_counter()
    evaluation = evaluate_policy(predictor, n_rollouts=settings.test_rollouts,
                                 seed=seeds.evaluation, bootstrap=settings.bootstrap)
    seconds = time.perf_counter() - start
    start_obs = np.concatenate([evaluation.paths[0][0]] * 2)
    inference = inference_seconds(make_actor(model, seeds.evaluation, settings.snn_draws),
                                  start_obs)
    return evaluation, {"evaluation_seconds": seconds, "inference_seconds": inference}


# -- files ------------------------------------------------------------------------------------


def result_path(out: Path, method: str, seed: int) -> Path:
    """The result file of one (method, seed); written last, it marks the pair as done."""
    return Path(out) / "runs" / method / f"seed{seed}.json"


def model_path(out: Path, method: str, seed: int) -> Path:
    """Where one (method, seed)'s trained model is saved."""
    return Path(out) / "models" / method / f"seed{seed}.zip"


def evaluation_bytes(evaluation: AvoidingEvaluation) -> bytes:
    """The rollouts' outcomes and paths as the bytes of a compressed ``.npz``."""
    lengths = np.array([len(p) for p in evaluation.paths])
    buffer = io.BytesIO()
    np.savez_compressed(buffer, successes=evaluation.successes, modes=evaluation.modes,
                        crashed=np.array([r is not None for r in evaluation.crash_reasons]),
                        lengths=lengths, points=np.concatenate(evaluation.paths))
    return buffer.getvalue()


def load_evaluation(path: Path, summary: dict[str, Any]) -> AvoidingEvaluation:
    """The evaluation that `run_method` saved at ``path``, with its summary's metrics."""
    with np.load(path) as data:
        successes, modes, crashed = data["successes"], data["modes"], data["crashed"]
        paths = np.split(data["points"], np.cumsum(data["lengths"])[:-1])
    return AvoidingEvaluation(
        success_rate=summary["success_rate"],
        success_interval=tuple(summary["success_interval"]),
        entropy=summary["entropy"],
        entropy_interval=tuple(summary["entropy_interval"]),
        mode_counts=np.array(summary["mode_counts"]), successes=successes, modes=modes,
        crash_reasons=["obstacle" if c else None for c in crashed], paths=list(paths))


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


def compute_method(method: str, seed: int, settings: BenchmarkSettings, out: Path,
                   progress: bool = False) -> MethodOutcome:
    """Train and evaluate one (method, seed); write nothing.

    The RSNN starts from the seed's SNN saved in ``out`` when there is one (else it trains
    the same SNN itself, from the same seed).

    Returns:
        The result (``method``, ``seed``, the seeds, the demonstrations' sizes, the
        evaluation's ``summary``, ``timings`` in s: training, evaluation and one batch-1
        action; the ``training`` record), the saved model's and the rollouts' bytes.
    """
    dataset = demonstrations(settings, seed)
    snn, snn_history = None, None
    if method == "RSNN":
        snn_file, snn_result = model_path(out, "SNN", seed), result_path(out, "SNN", seed)
        if has_artifact(out, snn_file) and has_artifact(out, snn_result):
            snn = SNNPolicy.load(str(snn_file), device="cpu").eval()
            snn_history = json.loads(snn_result.read_text())["training"]
    model, record = train_method(method, settings, dataset, seed, snn, snn_history,
                                 progress)
    with tempfile.TemporaryDirectory() as folder:
        saved = Path(folder) / "model.zip"
        model.save(str(saved))  # type: ignore[operator]
        model_bytes = saved.read_bytes()
    evaluation, timings = evaluate_model(model, settings, seed)
    result = {"method": method, "seed": seed, "seeds": dataclasses.asdict(SeedValues.of(seed)),
              "demonstrations": {"trajectories": len(dataset),
                                 "transitions": int(sum(len(o) for o in
                                                        dataset.observations)),
                                 "success_rate": float(np.mean(dataset.success))},
              "summary": evaluation.summary(),
              "timings": {"training_seconds": record["seconds"], **timings},
              "training": record}
    return MethodOutcome(result, model_bytes, evaluation_bytes(evaluation),
                         env_record_text(model, {"env_id": ENV_ID, "env_kwargs": {}}))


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


def run_method(method: str, seed: int, settings: BenchmarkSettings, out: Path,
               progress: bool = False) -> dict[str, Any]:
    """Train, evaluate and store one (method, seed) in the run folder ``out``, or load it.

    Returns:
        The result (see `compute_method`).

    Raises:
        snnpc.runfolder.ArtifactError: a file of the pair is corrupt or was not written by
            the run.
    """
    if not is_done(out, method, seed):
        store_method(out, compute_method(method, seed, settings, out, progress))
    return dict(json.loads(result_path(out, method, seed).read_text()))


def _compute_job(args: tuple[str, int, BenchmarkSettings, str]) -> MethodOutcome:
    method, seed, settings, out = args
    torch.set_num_threads(1)
    return compute_method(method, seed, settings, Path(out))


# -- the whole run ------------------------------------------------------------------------------


def aggregate(results: Sequence[dict[str, Any]], methods: Sequence[str]) -> dict[str, Any]:
    """Per method: means over seeds of success, entropy, score and timings, with spreads.

    Each metric gets ``mean``, ``std`` (over seeds, ddof 1; 0 for one seed), ``min``,
    ``max``, ``interval`` (normal-approximation 95% interval of the mean over seeds) and
    ``per_seed``; success and entropy also the pooled rollouts' 95% intervals (``pooled``:
    Wilson's for success, the basic bootstrap for entropy, both over all seeds' rollouts,
    each seed's modes kept apart).
    """
    table: dict[str, Any] = {}
    for method in methods:
        rows = sorted((r for r in results if r["method"] == method), key=lambda r: r["seed"])
        if not rows:
            continue

        def stats(values: list[float]) -> dict[str, Any]:
            mean, low, high = mean_interval(values)
            return {"mean": mean, "std": float(np.std(values, ddof=1)) if len(values) > 1
                    else 0.0, "min": float(np.min(values)), "max": float(np.max(values)),
                    "interval": [low, high], "per_seed": values}

        entry: dict[str, Any] = {"seeds": [r["seed"] for r in rows]}
        for key in ("success_rate", "entropy", "score"):
            entry[key] = stats([float(r["summary"][key]) for r in rows])
        for key in ("training_seconds", "evaluation_seconds", "inference_seconds"):
            entry[key] = stats([float(r["timings"][key]) for r in rows])
        entry["per_seed_intervals"] = {
            "success": [r["summary"]["success_interval"] for r in rows],
            "entropy": [r["summary"]["entropy_interval"] for r in rows]}
        table[method] = entry
    return table


def _cell(stats: dict[str, Any], digits: int = 2) -> str:
    low, high = stats["interval"]
    return (f"{stats['mean']:.{digits}f} [{max(low, 0.0):.{digits}f}, "
            f"{min(high, 1.0):.{digits}f}] (min {stats['min']:.{digits}f}, max "
            f"{stats['max']:.{digits}f})")


def _seconds(stats: dict[str, Any]) -> str:
    return f"{stats['mean']:.1f} +- {stats['std']:.1f}"


def markdown_table(table: dict[str, Any], settings: BenchmarkSettings) -> str:
    """The results as a Markdown table (means over seeds, 95% intervals, timings)."""
    seeds = sorted({s for entry in table.values() for s in entry["seeds"]})
    lines = [
        f"Avoiding-v0, {24 * settings.n_per_mode} scripted demonstrations per seed, "
        f"{settings.test_rollouts} test rollouts per method and seed, seeds {seeds}. "
        "Success and entropy: mean over seeds [normal 95% interval of that mean] (min, max "
        "over seeds). Times: mean +- std over seeds.",
        "",
        "| method | success | behaviour entropy | D3IL score | modes reached (of 24) | "
        "training (s) | evaluation (s) | one action, batch 1 (us) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, entry in table.items():
        modes = entry.get("modes_reached", [])
        reached = "-" if not modes else f"{np.mean(modes):.1f} ({min(modes)}-{max(modes)})"
        inference = entry["inference_seconds"]
        lines.append(
            f"| {method} | {_cell(entry['success_rate'])} | {_cell(entry['entropy'])} | "
            f"{entry['score']['mean']:.2f} | {reached} | "
            f"{_seconds(entry['training_seconds'])} | {_seconds(entry['evaluation_seconds'])} | "
            f"{1e6 * inference['mean']:.0f} +- {1e6 * inference['std']:.0f} |")
    lines += ["", "Per seed (success / entropy):", "",
              "| method | " + " | ".join(f"seed {s}" for s in seeds) + " |",
              "|---|" + "---|" * len(seeds)]
    for method, entry in table.items():
        cells = dict(zip(entry["seeds"], zip(entry["success_rate"]["per_seed"],
                                             entry["entropy"]["per_seed"], strict=True),
                         strict=True))
        lines.append(f"| {method} | " + " | ".join(
            f"{cells[s][0]:.2f} / {cells[s][1]:.2f}" if s in cells else "-" for s in seeds)
            + " |")
    return "\n".join(lines) + "\n"


def _write_png(path: Path, evaluations: dict[str, AvoidingEvaluation],
               max_paths: int | None) -> None:
    def write(tmp: str) -> None:
        # matplotlib picks the format from the suffix: draw beside, then move onto ``tmp``.
        png = Path(tmp).with_suffix(".png")
        plot_paths(evaluations, png, max_paths)
        png.replace(tmp)

    write_atomic(path, write)


def _run_jobs(settings: BenchmarkSettings, seeds: Sequence[int], out: Path, workers: int,
              progress: bool, on_result: Callable[[dict[str, Any]], None] | None
              ) -> list[dict[str, Any]]:
    """Every (method, seed) result of `run_benchmark`, run or loaded."""
    jobs = [(m, s) for s in seeds for m in settings.methods]
    done = {job for job in jobs if is_done(out, *job)}
    results: list[dict[str, Any]] = []
    with tqdm(total=len(jobs), desc="avoiding benchmark", disable=not progress) as bar:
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
                finish(run_method(*job, settings, out))
        pending = [job for job in jobs if job not in done]
        if workers <= 1:
            for method, seed in pending:
                finish(run_method(method, seed, settings, out))
        else:
            # RSNN jobs wait for their seed's SNN (its saved model); all others go at once.
            # The workers compute; this process stores, so only it writes checksums.json.
            with process_pool(workers) as pool:
                futures: dict[tuple[str, int], Future[MethodOutcome]] = {}
                waiting = [j for j in pending if j[0] == "RSNN" and ("SNN", j[1]) in pending]
                for job in pending:
                    if job not in waiting:
                        futures[job] = pool.submit(_compute_job, (*job, settings, str(out)))
                collected: set[tuple[str, int]] = set()
                while len(collected) < len(pending):
                    for job, future in list(futures.items()):
                        if job in collected or not future.done():
                            continue
                        collected.add(job)
                        store_method(out, future.result())
                        finish(run_method(*job, settings, out))
                        for rsnn in [w for w in waiting if ("SNN", w[1]) == job]:
                            waiting.remove(rsnn)
                            futures[rsnn] = pool.submit(_compute_job,
                                                        (*rsnn, settings, str(out)))
                    time.sleep(0.2)
    return results


def folder_settings(settings: BenchmarkSettings) -> dict[str, Any]:
    """What a run folder records in its ``settings.json``: the settings but the methods.

    A run may add or leave out methods, or seeds, in the same folder (each (method, seed) has
    its own files); nothing else may differ.
    """
    return {k: v for k, v in settings.to_dict().items() if k != "methods"}


def run_benchmark(settings: BenchmarkSettings, seeds: Sequence[int], out: Path,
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
            results = _run_jobs(settings, seeds, run, workers, progress, on_result)
        finally:
            torch.set_num_threads(threads)
        report = write_report(settings, seeds, run, results, max_paths)
        report["wall_seconds"] = time.perf_counter() - start
        report["workers"] = workers
        write_json_atomic(run / "results.json", report)
    return report


def write_report(settings: BenchmarkSettings, seeds: Sequence[int], out: Path,
                 results: Sequence[dict[str, Any]],
                 max_paths: int | None = 100) -> dict[str, Any]:
    """``results.json``, ``results.md`` and ``paths.png`` (the first seed's rollouts)."""
    table = aggregate(results, settings.methods)
    evaluations: dict[str, list[AvoidingEvaluation]] = {}
    for method in table:
        for result in sorted((r for r in results if r["method"] == method),
                             key=lambda r: r["seed"]):
            npz = result_path(out, method, result["seed"]).with_suffix(".npz")
            evaluations.setdefault(method, []).append(load_evaluation(npz, result["summary"]))
    for method, entry in table.items():
        runs = evaluations[method]
        entry["modes_reached"] = [int(np.count_nonzero(e.mode_counts)) for e in runs]
        successes = int(sum(int(e.successes.sum()) for e in runs))
        total = int(sum(e.n_rollouts for e in runs))
        entry["pooled"] = {"success_interval": list(wilson_interval(successes, total)),
                           "entropy_interval": list(entropy_bootstrap_interval(
                               [(e.successes, e.modes) for e in runs], behaviour_entropy,
                               bootstrap=min(settings.bootstrap, 500)))}
    report = {"env_id": ENV_ID, "n_modes": N_MODES, "settings": settings.to_dict(),
              "seeds": list(seeds), "methods": table,
              "results": sorted(results, key=lambda r: (r["seed"], settings.methods.index(
                  r["method"])))}
    write_json_atomic(out / "results.json", report)
    write_text_atomic(out / "results.md", markdown_table(table, settings))
    first = {method: runs[0] for method, runs in evaluations.items()}
    if first:
        _write_png(out / "paths.png", first, max_paths)
    return report


# -- choosing the SNN's size ----------------------------------------------------------------


def select_snn(dataset: gps.DemoDataset, settings: BenchmarkSettings,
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
        policy = build_snn(settings, seed, stochastic, hidden)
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
    "METHODS",
    "ActorPredictor",
    "BenchmarkSettings",
    "MethodOutcome",
    "SeedValues",
    "aggregate",
    "compute_method",
    "demonstrations",
    "evaluate_model",
    "folder_settings",
    "markdown_table",
    "run_benchmark",
    "run_method",
    "select_snn",
    "store_method",
    "train_method",
    "write_report",
]
