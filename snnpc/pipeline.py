"""The paper's Section 4.3 experiment, end to end: demonstrations -> EM training -> evaluation.

1. Demonstrations: iLQG controllers from ``n_conditions`` initial states, each rolled out
   ``n_rollouts`` times in PyBullet (`quadrotor.collect_demonstrations`), cached in the run folder.
2. Training, every model by the same `snn_policy.EMTrainer` on the same transitions (controller
   mean actions as targets, the inverse control covariances as per-sample precisions):
   MLP (SB3's ``ActorCriticPolicy``, the paper's deterministic network), SNN (`SNNPolicy` with
   Bernoulli units, checkpoints at 5, 10 and 15 epochs as in Table 1) and MDN (mixture density
   network, maximum likelihood).
3. Evaluation in PyBullet from fresh test conditions (`snnpc.evaluation`): the MLP acts with
   its mean; the stochastic models draw their configuration at every step and act with its
   mean. The recurrent SNN (RSNN, trained by SMC-EM, the paper's Algorithm 1) carries its
   sampled units through the episode.
4. ``n_seeds`` repetitions of training and evaluation with their own seeds (shuffles, initial
   weights, configuration draws), reported as mean and std over seeds.

Every random draw flows from ``Settings.seed`` through `numpy.random.SeedSequence`. Every stage
writes its outputs into the run folder atomically and is skipped when they are already there,
so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import time
from collections.abc import Sequence
from concurrent.futures import Executor, as_completed
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel
from stable_baselines3.common.utils import ConstantSchedule
from torch import nn
from tqdm.auto import tqdm

import gps
from quadrotor_gym.obstacle_env import (  # importing it registers the env
    ACTION_MODES,
    QuadrotorObstacleEnv,
)
from snn_policy import (
    MDN,
    ConditionalGaussianMixture,
    DiffusionModel,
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
from snnpc.actors import ComponentActor, MeanActor, RecurrentActor, SampleActor
from snnpc.evaluation import BatchActor, PolicyRollout, run_rollouts, summarize
from snnpc.runfolder import (
    ArtifactError,
    has_artifact,
    open_run_folder,
    write_artifact,
    write_json_artifact,
    write_json_atomic,
    write_text_atomic,
)
from snnpc.tasks import quadrotor
from snnpc.tasks.quadrotor.mdgps import floor_target_covariances
from snnpc.workers import process_pool

ENV_ID = "QuadrotorObstacle-v0"
EVALUATION_BATCH = 32  # test episodes flown in lockstep (one PyBullet client each)
# The kinds of Table 1's rows (`Settings.methods`): the paper's, then the multi-modal peers.
METHOD_KINDS = ("MLP", "SNN", "MDN", "RSNN", "MDN-tuned", "Diffusion", "Flow")
# The diffusion peer's training timesteps K (DiffusionModel's default); its steps divide K.
DIFFUSION_TIMESTEPS: int = (
    inspect.signature(DiffusionModel).parameters["train_timesteps"].default)


@dataclass(frozen=True)
class Settings:
    """Everything that defines a run (saved as the run folder's ``settings.json``).

    Args:
        seed: base seed of every random draw.
        n_seeds: training/evaluation repetitions.
        n_conditions, n_rollouts: demonstrations (the paper: 15 x 5).
        demo_temperature: iLQG controller covariance scale, ``Sigma = T inv(Quu)``: the
            demonstrations' action noise and the targets' precisions.
        demo_lateral_weight: iLQG cost weight on the lateral offset from the flight line
            ``y = 0``: the demonstrations swerve around the cylinder and come back to the
            line, as in the paper's Figure 4 (0: they hold their side once chosen).
        precision_scale: factor on the targets' precisions in the likelihood (the targets'
            covariance is that of temperature ``demo_temperature / precision_scale``). 1, the
            default, uses the controllers' own covariances: the trainers' deterministic
            annealing (``snn_policy.annealing``) makes the E-step sharp enough by itself,
            where a hand-set 10 was needed before. Scale-free for the MLP's weighted least
            squares.
        obs_mode: the env's observation, ``"full"`` (laser + proprioception) or ``"laser"``.
        action_mode: the env's actions: ``"rotor"`` (rotor thrusts), ``"attitude"`` (thrust
            and attitude set points) or ``"velocity"`` (velocity and yaw set points), the last
            two for an onboard loop (`quadrotor_gym.onboard_control`).
        start_offset: half-width in metres of the uniform lateral start offset of the
            training and test conditions (the env's ``start_offset``; 0.1 starts the vehicle
            straight in front of the cylinder, whose radius is 0.5 m); below the env's
            ``lateral_bound`` (3 m), beyond which a start is out of bounds at once.
        hidden_sizes: hidden layers of every network (the paper: 20, 15).
        snn_stochastic_sizes: Bernoulli units per hidden layer of the SNN (two units).
        mdn_components: mixture components of the MDN.
        n_samples: importance samples M of the SNN's E-step.
        epochs: training epochs (the paper: 15).
        checkpoints: SNN epochs evaluated (Table 1: 5, 10, 15).
        lr, weight_decay, batch_size: Adam step, decoupled weight decay, minibatch size.
        rsnn: also train the recurrent SNN (same layers and Bernoulli units, recurrent
            connections) by SMC-EM (`snn_policy.SMCEMTrainer`, M = ``n_samples``, SIR when
            the effective sample size falls below M / 2) on the demonstration trajectories.
        rsnn_warm_start: start the RSNN from the trained SNN instead of from scratch. From
            scratch, 15 SMC-EM epochs fit the demonstrations worse (6.5 vs 7.4 nats per step)
            and crash 23-50%.
        rsnn_persistence: with the warm start, the log-odds shift towards its previous value
            that each Bernoulli unit starts out with (`snn_policy.RecurrentSNN.from_snn`; 0:
            recurrent weights at zero, exactly the SNN); ignored without ``rsnn_warm_start``.
            Measured with the laser-only observation, velocity set points and starts within
            +-0.3 m, 3 seeds: 0 crashes 28%, 3 crashes 13%, 5 crashes 4% (chosen on those test
            conditions; confirmed on four fresh base seeds).
        rsnn_epochs, rsnn_lr: SMC-EM epochs and Adam step.
        rsnn_batch_size: trajectories per SMC-EM minibatch.
        rsnn_unroll: SMC-EM window length in steps (state carried between windows; None:
            whole trajectories, one update per minibatch).
        methods: the kinds of Table 1's rows, in the table's order (`METHOD_KINDS`): today's
            ``"MLP"``, ``"SNN"`` (one row per checkpoint), ``"MDN"``, ``"RSNN"`` (the
            default), and the multi-modal peers ``"MDN-tuned"`` (`snn_policy.tune_mdn`),
            ``"Diffusion"`` and ``"Flow"`` (`snn_policy.GenerativePolicy`). The RSNN row
            also needs ``rsnn`` (False drops it), and its warm start the SNN.
        peer_hidden_sizes: hidden layers of the diffusion and flow networks (Chi et al.:
            256 x 3).
        peer_epochs, peer_lr, peer_batch_size: their training (`snn_policy.GenerativeTrainer`,
            AdamW): passes over the transitions, step and minibatch size.
        diffusion_steps: DDIM steps per action of the diffusion policy; divides its 16
            training timesteps.
        flow_steps: Euler steps per action of the flow policy.
        mdn_components_grid, mdn_lr_grid: the tuned MDN's grid of component counts and
            learning rates, each point scored by the log-likelihood of held-out whole
            demonstration conditions (other settings as the MDN's).
        test_rollouts: evaluation rollouts per method and seed.
        max_steps: evaluation episode limit in control steps.
        max_demo_crash_rate: the largest fraction of crashed demonstration trajectories the
            run trains on, in [0, 1]; above it `demonstrations` raises
            `DemoCrashRateError` instead of training on them (1: never refuse). Sound
            settings rarely crash a demonstration; 0.2 leaves room for an unlucky draw.
        gps_iterations: guided policy search iterations (the paper runs 1, the default: the
            supervised phase on the demonstrations). Each later one is a mirror-descent GPS
            iteration (`gps.MDGPSPhase`, `snnpc.tasks.quadrotor.mdgps`) guided by the SNN of
            ``epochs`` epochs: the demonstrations' iLQG controllers (one per condition and
            side) are flown in the env, each is moved to the cheapest controller within
            ``gps_kl_step`` of the SNN's component it follows, and the SNN is fine-tuned on
            them; Table 1 gets a row ``SNN(e) itK`` per iteration (`gps_policy_search`).
        gps_kl_step: MDGPS's KL step, nats per time step (the Berkeley code's ``kl_step``;
            each C-step's bound is ``gps_kl_step * multiplier * T``).
        gps_samples: samples of each local controller per MDGPS iteration, >= 2.
        gps_target_covariances: the S-step's target covariances: ``"floor"`` (the default),
            the new controllers' floored at the demonstrations' controllers' covariances
            (`quadrotor.mdgps.floor_target_covariances`), or ``"controllers"``, their own:
            each C-step's covariance is bounded by the policy's, which the S-step sets from
            them times the fitted precision scale, so the policy's std shrinks 3-10x per
            iteration (docs/results.md).
        gps_train_on: the S-step's data: ``"all"`` (the default), the demonstrations and
            every iteration's samples so far, or ``"newest"``, the iteration's own samples.
        gps_epochs: S-step epochs (None: ``epochs``).
        gps_fitted_scale: whether the S-step's precisions carry the precision scale that the
            first iteration's EM fitted (``TrainingHistory.precision_scale``) besides
            ``precision_scale``.
    """

    seed: int = 0
    n_seeds: int = 1
    n_conditions: int = 15
    n_rollouts: int = 5
    demo_temperature: float = 5e-2
    demo_lateral_weight: float = 0.0
    precision_scale: float = 1.0
    obs_mode: str = "full"
    action_mode: str = "rotor"
    start_offset: float = 0.3
    hidden_sizes: tuple[int, ...] = (20, 15)
    snn_stochastic_sizes: tuple[int, ...] = (2, 0)
    mdn_components: int = 4
    n_samples: int = 30
    epochs: int = 15
    checkpoints: tuple[int, ...] = (5, 10, 15)
    lr: float = 1e-2
    weight_decay: float = 5e-3
    batch_size: int = 100
    rsnn: bool = True
    rsnn_warm_start: bool = True
    rsnn_persistence: float = 5.0
    rsnn_epochs: int = 5
    rsnn_lr: float = 3e-3
    rsnn_batch_size: int = 8
    rsnn_unroll: int | None = 30
    methods: tuple[str, ...] = ("MLP", "SNN", "MDN", "RSNN")
    peer_hidden_sizes: tuple[int, ...] = (256, 256, 256)
    peer_epochs: int = 100
    peer_lr: float = 1e-3
    peer_batch_size: int = 256
    diffusion_steps: int = 16
    flow_steps: int = 16
    mdn_components_grid: tuple[int, ...] = (2, 4, 8, 16)
    mdn_lr_grid: tuple[float, ...] = (1e-3, 3e-3, 1e-2)
    test_rollouts: int = 150
    max_steps: int = 300
    max_demo_crash_rate: float = 0.2
    gps_iterations: int = 1
    gps_kl_step: float = 0.2
    gps_samples: int = 5
    gps_target_covariances: str = "floor"
    gps_train_on: str = "all"
    gps_epochs: int | None = None
    gps_fitted_scale: bool = True

    @classmethod
    def quick(cls, **overrides: Any) -> Settings:
        """A minutes-long smoke run: few demonstrations, epochs and test rollouts."""
        small = dict(n_conditions=2, n_rollouts=2, epochs=3, checkpoints=(1, 3), test_rollouts=4,
                     max_steps=150, rsnn_epochs=1, peer_hidden_sizes=(32, 32), peer_epochs=20,
                     mdn_components_grid=(2, 4), mdn_lr_grid=(3e-3, 1e-2))
        return cls(**{**small, **overrides})

    def __post_init__(self) -> None:
        if self.obs_mode not in ("full", "laser"):
            raise ValueError(f"unknown obs_mode {self.obs_mode!r}: expected 'full' or 'laser'")
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"unknown action_mode {self.action_mode!r}: expected one of "
                             f"{ACTION_MODES}")
        if self.epochs not in self.checkpoints or any(
            not 1 <= c <= self.epochs for c in self.checkpoints
        ):
            raise ValueError(f"checkpoints {self.checkpoints} must lie in 1..epochs and "
                             f"include epochs={self.epochs}")
        if len(self.snn_stochastic_sizes) != len(self.hidden_sizes):
            raise ValueError("snn_stochastic_sizes needs one entry per hidden layer")
        for name in ("n_seeds", "n_conditions", "n_rollouts", "test_rollouts", "epochs",
                     "rsnn_epochs", "max_steps", "batch_size", "rsnn_batch_size", "n_samples",
                     "mdn_components"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not (np.isfinite(self.start_offset) and self.start_offset >= 0):
            raise ValueError(f"start_offset must be a finite number >= 0, got "
                             f"{self.start_offset}")
        lateral_bound = self._env_default("lateral_bound")
        if self.start_offset >= lateral_bound:
            raise ValueError(f"start_offset must be below the env's lateral_bound of "
                             f"{lateral_bound} m, got {self.start_offset}: starts are drawn at "
                             f"|y| <= start_offset, and one beyond the bound is out of bounds "
                             f"at its first step")
        if not 0 <= self.max_demo_crash_rate <= 1:
            raise ValueError(f"max_demo_crash_rate must be a fraction in [0, 1], got "
                             f"{self.max_demo_crash_rate}")
        if not (np.isfinite(self.rsnn_persistence) and self.rsnn_persistence >= 0):
            raise ValueError(f"rsnn_persistence must be a finite number >= 0, got "
                             f"{self.rsnn_persistence}")
        for name in ("lr", "rsnn_lr", "demo_temperature", "precision_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        self._check_methods()
        self._check_peers()
        self._check_gps()

    def _check_methods(self) -> None:
        """Refuse unknown, repeated or unrunnable method kinds (``methods`` kept as a tuple)."""
        if isinstance(self.methods, str):
            raise ValueError(f"methods must be a sequence of method kinds, got the string "
                             f"{self.methods!r}")
        object.__setattr__(self, "methods", tuple(self.methods))
        unknown = [kind for kind in self.methods if kind not in METHOD_KINDS]
        if unknown:
            raise ValueError(f"unknown method {unknown[0]!r}: expected some of "
                             f"{' '.join(METHOD_KINDS)} (SNN gives one row per checkpoint)")
        if not self.methods:
            raise ValueError(f"methods must name at least one of {' '.join(METHOD_KINDS)}")
        repeated = sorted({kind for kind in self.methods if self.methods.count(kind) > 1})
        if repeated:
            raise ValueError(f"methods names {repeated[0]} more than once")
        if ("RSNN" in self.methods and self.rsnn and self.rsnn_warm_start
                and "SNN" not in self.methods):
            raise ValueError("the RSNN's warm start (rsnn_warm_start) needs the SNN: add SNN "
                             "to methods, or set rsnn_warm_start=False")
        if "MDN-tuned" in self.methods and self.n_conditions < 2:
            raise ValueError(f"MDN-tuned holds out whole demonstration conditions to choose "
                             f"its grid point: it needs n_conditions >= 2, got "
                             f"{self.n_conditions}")

    def _check_peers(self) -> None:
        """Refuse peer settings that cannot train (the grids kept as tuples)."""
        for name in ("peer_hidden_sizes", "mdn_components_grid", "mdn_lr_grid"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
            if not getattr(self, name):
                raise ValueError(f"{name} must not be empty")
        for name in ("peer_hidden_sizes", "mdn_components_grid"):
            values = getattr(self, name)
            if any(not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1
                   for v in values):
                raise ValueError(f"{name} must hold integers >= 1, got {values}")
        for name in ("peer_epochs", "peer_batch_size", "diffusion_steps", "flow_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name, values in (("peer_lr", (self.peer_lr,)), ("mdn_lr_grid", self.mdn_lr_grid)):
            if not all(np.isfinite(v) and v > 0 for v in values):
                shown = self.peer_lr if name == "peer_lr" else values
                raise ValueError(f"{name} must be finite and > 0, got {shown}")
        if DIFFUSION_TIMESTEPS % self.diffusion_steps:
            raise ValueError(f"diffusion_steps must divide the diffusion model's "
                             f"{DIFFUSION_TIMESTEPS} training timesteps (DDIM steps of equal "
                             f"length), got {self.diffusion_steps}")

    def _check_gps(self) -> None:
        """Refuse MDGPS settings that cannot run."""
        for name, least in (("gps_iterations", 1), ("gps_samples", 2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or (
                    value < least):
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        if isinstance(self.gps_kl_step, bool) or not (
                np.isfinite(self.gps_kl_step) and self.gps_kl_step > 0):
            raise ValueError(f"gps_kl_step must be a positive finite number (nats per step), "
                             f"got {self.gps_kl_step!r}")
        for name, allowed in (("gps_target_covariances", ("controllers", "floor")),
                              ("gps_train_on", ("newest", "all"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.gps_epochs is not None and (
                isinstance(self.gps_epochs, bool)
                or not isinstance(self.gps_epochs, (int, np.integer)) or self.gps_epochs < 1):
            raise ValueError(f"gps_epochs must be None or an integer >= 1, got "
                             f"{self.gps_epochs!r}")
        if not isinstance(self.gps_fitted_scale, bool):
            raise ValueError(f"gps_fitted_scale must be a bool, got {self.gps_fitted_scale!r}")
        if self.gps_iterations > 1 and f"SNN({self.epochs})" not in self.method_names:
            raise ValueError(f"gps_iterations > 1 guides the SNN of {self.epochs} epochs: add "
                             f"SNN to methods")

    @staticmethod
    def _env_default(name: str) -> Any:
        """What the run's env takes for its argument ``name``, which the settings do not set.

        The registered kwargs of `ENV_ID`, else the constructor's default.
        """
        registered = gym.spec(ENV_ID).kwargs
        if name in registered:
            return registered[name]
        return inspect.signature(QuadrotorObstacleEnv).parameters[name].default

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-serializable dict (``settings.json``)."""
        return dataclasses.asdict(self)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of every env of the run (demonstrations and evaluation)."""
        return {"obs_mode": self.obs_mode, "action_mode": self.action_mode,
                "start_offset": self.start_offset}

    @property
    def method_names(self) -> list[str]:
        """Table rows, in the order of ``methods``: ``SNN(e)`` per checkpoint, else the kind.

        The default: ``MLP``, ``SNN(e)`` per checkpoint, ``MDN``, ``RSNN`` (unless ``rsnn`` is
        False).
        """
        names: list[str] = []
        for kind in self.methods:
            if kind == "SNN":
                names += [f"SNN({c})" for c in self.checkpoints]
            elif kind != "RSNN" or self.rsnn:
                names.append(kind)
        return names


@dataclass(frozen=True)
class Seeds:
    """Integer seeds of each stage, all spawned from the base seed."""

    demonstrations: int
    test_conditions: int
    training: tuple[int, ...]
    evaluation: tuple[int, ...]

    @classmethod
    def from_settings(cls, settings: Settings) -> Seeds:
        """Spawn every stage's seed from ``settings.seed`` (numpy's SeedSequence)."""
        root = np.random.SeedSequence(settings.seed)
        demos, test, *per_seed = root.spawn(2 + settings.n_seeds)
        pairs = [s.spawn(2) for s in per_seed]

        def value(s: np.random.SeedSequence) -> int:
            return int(s.generate_state(1)[0])

        return cls(value(demos), value(test), tuple(value(t) for t, _ in pairs),
                   tuple(value(e) for _, e in pairs))


# -- stage 1: demonstrations -------------------------------------------------------------------


class DemoCrashRateError(RuntimeError):
    """More demonstrations crashed than `Settings.max_demo_crash_rate` allows."""


def _checked_crash_rate(settings: Settings, dataset: gps.DemoDataset,
                        path: Path) -> gps.DemoDataset:
    """``dataset`` (saved at ``path``), if it crashes no more than the settings allow.

    Raises:
        DemoCrashRateError: its crash rate exceeds ``settings.max_demo_crash_rate``.
    """
    summary = quadrotor.demonstration_summary(dataset)
    if summary["crash_rate"] > settings.max_demo_crash_rate:
        reasons = ", ".join(f"{reason} {count}" for reason, count in
                            summary["crash_reasons"].items())
        crashed = sum(summary["crash_reasons"].values())
        raise DemoCrashRateError(
            f"{crashed} of {len(dataset)} demonstrations in {path} crashed ({reasons}): crash "
            f"rate {summary['crash_rate']:.2f} exceeds max_demo_crash_rate = "
            f"{settings.max_demo_crash_rate}, so nothing is trained on them. Check the "
            f"settings that shape them (start_offset, action_mode, demo_temperature, ...), or "
            f"set max_demo_crash_rate up to 1 to train on them anyway (other settings: use "
            f"another run folder, or --force)")
    return dataset


def _check_parallelism(workers: int, executor: Executor | None) -> None:
    """Refuse a worker count below 1, or one above 1 beside an executor."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if executor is not None and workers != 1:
        raise ValueError(f"pass either workers > 1 or an executor, not both (workers = "
                         f"{workers}, executor {type(executor).__name__})")


def demonstrations(settings: Settings, run: Path, seeds: Seeds, workers: int = 1,
                   progress: bool = True, executor: Executor | None = None) -> gps.DemoDataset:
    """The cached demonstrations of the run, collected (and cached) on first use.

    Args:
        settings: the run's settings.
        run: the run folder.
        seeds: the run's seeds.
        workers: processes (`snnpc.workers.process_pool`) for one condition each; 1: this
            process, or ``executor``.
        progress: show a progress bar over conditions.
        executor: any `concurrent.futures.Executor` (a Dask or Ray one, see `snnpc.executors`)
            to solve and roll out the conditions on; then ``workers`` stays 1. The dataset is
            the same whatever runs it.

    Raises:
        DemoCrashRateError: more of them crashed than ``settings.max_demo_crash_rate``; they
            stay cached in the run folder.
    """
    _check_parallelism(workers, executor)
    path = run / "demos.npz"
    if has_artifact(run, path):
        return _checked_crash_rate(settings, gps.DemoDataset.load(path), path)
    dataset = quadrotor.collect_demonstrations(
        ENV_ID, n_conditions=settings.n_conditions, n_rollouts=settings.n_rollouts,
        seed=seeds.demonstrations, n_workers=workers, executor=executor, progress=progress,
        settings=quadrotor.DemoSettings(
            temperature=settings.demo_temperature,
            weights=quadrotor.ObstacleCostWeights(lateral_position=settings.demo_lateral_weight),
        ),
        **settings.env_kwargs,
    )
    write_artifact(run, path, dataset.save)
    return _checked_crash_rate(settings, dataset, path)


# -- stage 2: training ---------------------------------------------------------------------------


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

    In the order of `METHOD_KINDS` (the order `train` fits them in). MLP, SNN, MDN and RSNN
    are always drawn in that order from torch's global generator seeded with ``seed`` (those
    not asked for are dropped), so each starts the same whichever others run; the diffusion
    and flow policies are drawn after, each from its own generator seeded with ``seed``,
    leaving the global one as it was. ``"MDN-tuned"`` has none here: `tune_mdn` builds it.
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


def save_model(model: nn.Module, run: Path, path: Path) -> None:
    """Save as a checksummed artifact of run folder ``run``, atomically, as its ``save`` does.

    That is SB3's format for policies, and constructor arguments and weights for bare networks
    (see `snnpc.runfolder.write_artifact` for the checksum).

    Raises:
        TypeError: ``model`` is neither an SB3 policy nor an `snn_policy` mixture network.
    """
    if not isinstance(model, (BaseModel, ConditionalGaussianMixture)):
        raise TypeError(f"cannot save a {type(model).__name__}: not an SB3 policy or an "
                        f"snn_policy mixture network")
    write_artifact(run, path, lambda tmp: model.save(str(tmp)))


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
    """Train (or load) every model of one seed.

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
    folder = run / "models" / f"seed{seed_index}"
    names = settings.method_names
    paths = {name: folder / f"{name}.pt" for name in names}
    histories_path = folder / "histories.json"
    if all(has_artifact(run, p) for p in [*paths.values(), histories_path]):
        return {"models": {n: load_model(n, p) for n, p in paths.items()},
                "histories": json.loads(histories_path.read_text())}

    data = dataset.transitions()
    inputs, targets = data["observations"], data["action_means"]
    precisions = data["action_precisions"] * settings.precision_scale
    seed = seeds.training[seed_index]
    trainer = EMTrainer(n_samples=settings.n_samples, lr=settings.lr,
                        weight_decay=settings.weight_decay, batch_size=settings.batch_size,
                        seed=seed)
    # A warm-started RSNN is fine-tuned: its output layer and the modes its SNN found stay
    # (no data-driven output start, no annealing); from scratch it gets the defaults.
    warm = settings.rsnn_warm_start
    smc_trainer = SMCEMTrainer(n_samples=settings.n_samples, resample=0.5,
                               unroll=settings.rsnn_unroll, lr=settings.rsnn_lr,
                               weight_decay=settings.weight_decay,
                               batch_size=settings.rsnn_batch_size, seed=seed,
                               annealing=None if warm else DEFAULT_ANNEALING,
                               init_output=not warm)
    sequence_precisions = [np.linalg.inv(c) * settings.precision_scale
                           for c in dataset.action_covariances]
    models: dict[str, nn.Module] = {}
    histories: dict[str, dict[str, Any]] = {}
    for kind, model in build_models(settings, seed).items():
        snapshots: dict[int, nn.Module] = {}

        def keep(epoch: int, history, kind=kind, model=model, snapshots=snapshots) -> None:
            if kind == "SNN" and epoch in settings.checkpoints:
                snapshots[epoch] = copy.deepcopy(model)

        start = time.perf_counter()
        history: TrainingHistory | GenerativeHistory
        if isinstance(model, RecurrentSNNPolicy):
            if settings.rsnn_warm_start:
                feed_forward = models[f"SNN({settings.epochs})"]
                if not isinstance(feed_forward, SNNPolicy):
                    raise TypeError(f"the RSNN warm start needs an SNNPolicy, got "
                                    f"{type(feed_forward).__name__}")
                warm_start(model, feed_forward, settings.rsnn_persistence)
            # The precision scale the SNN's EM fitted (1 without annealing).
            fitted = histories.get("SNN", {}).get("precision_scale", 1.0)
            history = smc_trainer.fit(model, list(dataset.observations),
                                      list(dataset.action_means),
                                      [fitted * p for p in sequence_precisions],
                                      epochs=settings.rsnn_epochs, normalize_inputs=True,
                                      progress=progress)
        elif isinstance(model, GenerativePolicy):
            history = GenerativeTrainer(
                lr=settings.peer_lr, batch_size=settings.peer_batch_size, seed=seed,
            ).fit(model, inputs, targets, epochs=settings.peer_epochs, normalize_inputs=True,
                  progress=progress)
        else:
            history = trainer.fit(model, inputs, targets, target_precisions=precisions,
                                  epochs=settings.epochs, normalize_inputs=True,
                                  progress=progress, callback=keep)
        record = history.to_dict()
        record["seconds"] = time.perf_counter() - start
        histories[kind] = record
        if kind == "SNN":
            models.update({f"SNN({e})": m.eval() for e, m in snapshots.items()})
        else:
            models[kind] = model.eval()
    if "MDN-tuned" in settings.methods:
        start = time.perf_counter()
        models["MDN-tuned"], histories["MDN-tuned"] = _tune_mdn(
            settings, inputs, targets, precisions,
            dataset.condition_ids[data["trajectory_index"]], seed, progress)
        histories["MDN-tuned"]["seconds"] = time.perf_counter() - start
    for name, model in models.items():
        save_model(model, run, paths[name])
    write_json_artifact(run, histories_path, histories)
    return {"models": models, "histories": histories}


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
                            batch_size=settings.batch_size),
        progress=progress)
    _, held_out = validation_split(len(conditions), fraction, seed, conditions)
    record = selection.history.to_dict()
    chosen = selection.to_dict()
    del chosen["history"]
    record["selection"] = {**chosen,
                           "validation_conditions": np.unique(conditions[held_out]).tolist()}
    return selection.model.eval(), record


# -- stage 3: evaluation ---------------------------------------------------------------------------


def make_actor(model: nn.Module, seed: int) -> BatchActor:
    """The evaluation actor for a trained model, by the model's type.

    Raises:
        TypeError: no actor flies this kind of model.
    """
    if isinstance(model, RecurrentSNNPolicy):
        return RecurrentActor(model, seed=seed)
    if isinstance(model, GenerativePolicy):
        return SampleActor(model, seed=seed)
    if isinstance(model, SNNPolicy):
        return ComponentActor(policy=model, seed=seed)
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
    _check_parallelism(workers, executor)
    env_kwargs = settings.env_kwargs
    ids = np.arange(len(test_states))
    if executor is None and workers == 1:
        return run_rollouts(actor, test_states, env_kwargs, settings.max_steps,
                            episode_ids=ids.tolist(), batch_size=EVALUATION_BATCH,
                            progress=progress, desc=desc)
    groups = [ids[i:i + EVALUATION_BATCH] for i in range(0, len(ids), EVALUATION_BATCH)]
    jobs = [(actor, test_states[g], g.tolist(), env_kwargs, settings.max_steps) for g in groups]
    if executor is not None:
        return _run_chunks(executor, jobs, len(ids), progress, desc)
    with process_pool(workers) as pool:
        return _run_chunks(pool, jobs, len(ids), progress, desc)


def _run_chunks(executor: Executor, jobs: Sequence[tuple], total: int, progress: bool,
                desc: str) -> list[PolicyRollout]:
    """The rollouts of `_rollout_chunk` over ``jobs`` on ``executor``, in the jobs' order.

    The progress bar follows the tasks as they finish; the results are read in the order they
    were submitted. When one fails, the others are cancelled and its error raised.
    """
    futures = [executor.submit(_rollout_chunk, job) for job in jobs]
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

    Each model is flown by `evaluate` (``workers`` and ``executor`` as there). The summaries
    are always computed afresh from the rollouts (so a resumed run never reports stale
    metrics).
    """
    folder = run / "evaluation" / f"seed{seed_index}"
    results = {}
    for name in tqdm(settings.method_names, desc=f"evaluate seed {seed_index}",
                     disable=not progress):
        path = folder / f"{name}.json"
        if has_artifact(run, path):
            saved = json.loads(path.read_text())["rollouts"]
            rollouts = [PolicyRollout.from_dict(r) for r in saved]
        else:
            actor = make_actor(models[name], seeds.evaluation[seed_index])
            rollouts = evaluate(settings, actor, test_states, workers, progress, desc=name,
                                executor=executor)
            write_json_artifact(run, path, {"rollouts": [r.to_dict() for r in rollouts]})
        results[name] = {"summary": summarize(rollouts),
                         "rollouts": [r.to_dict() for r in rollouts]}
    return results


# -- stage 4: guided policy search beyond one iteration ---------------------------------------


def gps_method_name(settings: Settings, iteration: int) -> str:
    """Table 1's row of the SNN after MDGPS iteration ``iteration`` >= 2: ``SNN(e) itK``."""
    return f"SNN({settings.epochs}) it{iteration}"


def _initial_controllers(settings: Settings, run: Path, dataset: gps.DemoDataset,
                         executor: Executor | None, progress: bool
                         ) -> quadrotor.LocalControllers:
    """The demonstrations' iLQG controllers (``gps/controllers_it1.npz``), re-solved once."""
    path = run / "gps" / "controllers_it1.npz"
    if has_artifact(run, path):
        return quadrotor.LocalControllers.load(path)
    controllers = quadrotor.LocalControllers.solve(dataset, executor=executor,
                                                   progress=progress)
    write_artifact(run, path, controllers.save)
    return controllers


def _mdgps_seed(settings: Settings, run: Path, dataset: gps.DemoDataset,
                controllers: quadrotor.LocalControllers, trained: dict[str, Any],
                seed_index: int, progress: bool) -> tuple[dict[int, SNNPolicy], list[dict]]:
    """MDGPS iterations 2.. of one seed, from its trained SNN; each one cached as it ends.

    Iteration ``k`` writes into ``gps/seed{r}/it{k}/``: ``samples.npz`` (the samples, with the
    new controllers' targets and the episodes' outcomes), ``controllers.npz`` (after the
    C-step), ``SNN.pt`` and ``history.json`` (the S-step) and ``record.json``
    (`quadrotor.mdgps.iteration_record`). A rerun replays the saved samples through the phase,
    which recomputes its local models and C-steps (cheap and deterministic) and must find the
    saved controllers again, and reloads the saved policy. Its draws come from
    ``SeedSequence(seed, spawn_key=(2 + r, 2, k, 0))`` (sampling, one child per controller) and
    ``(2 + r, 2, k, 1)`` (training): beside seed ``r``'s training and evaluation seeds
    (`Seeds`), whatever ``n_seeds``.

    Returns:
        The policy after each iteration ``k`` and the iterations' records, in order.
    """
    name = f"SNN({settings.epochs})"
    policy = trained["models"][name]
    if not isinstance(policy, SNNPolicy):
        raise TypeError(f"MDGPS guides an SNNPolicy, got {type(policy).__name__}")
    scale = settings.precision_scale * (trained["histories"]["SNN"].get("precision_scale", 1.0)
                                        if settings.gps_fitted_scale else 1.0)
    epochs = settings.epochs if settings.gps_epochs is None else settings.gps_epochs
    history_of_targets: list[gps.DemoDataset] = [dataset]  # the S-step's data so far

    def seed_of(iteration: int, stage: int) -> np.random.SeedSequence:
        return np.random.SeedSequence(settings.seed,
                                      spawn_key=(2 + seed_index, 2, iteration, stage))

    sampler = quadrotor.QuadrotorSampler(controllers, settings.gps_samples, ENV_ID,
                                         **settings.env_kwargs)
    phase = quadrotor.mdgps_phase(controllers, sampler, quadrotor.demo_settings(dataset),
                                  settings.gps_kl_step)
    policies: dict[int, SNNPolicy] = {}
    records = []
    try:
        for k in tqdm(range(2, settings.gps_iterations + 1), desc=f"MDGPS seed {seed_index}",
                      disable=not progress):
            folder = run / "gps" / f"seed{seed_index}" / f"it{k}"
            samples_path, controllers_path = folder / "samples.npz", folder / "controllers.npz"
            policy_path, history_path = folder / "SNN.pt", folder / "history.json"
            replay = (gps.DemoDataset.load(samples_path) if has_artifact(run, samples_path)
                      else None)
            sampler.begin(seed_of(k, 0), replay)
            follower = quadrotor.ComponentFollowingPolicy(quadrotor.policy_mixture(policy),
                                                          sampler.actions_for)
            output = phase(k - 1, follower)
            samples = replay if replay is not None else sampler.dataset(
                output.dataset, {"iteration": k, "seed_index": seed_index})
            if replay is None:
                write_artifact(run, samples_path, samples.save)
            updated = controllers.replace(phase.controllers)
            if not has_artifact(run, controllers_path):
                write_artifact(run, controllers_path, updated.save)
            elif not quadrotor.LocalControllers.load(controllers_path).matches(updated):
                raise ArtifactError(f"{controllers_path} differs from the controllers that its "
                                    f"saved samples give again; delete {folder} to recompute "
                                    f"it, or rerun with --force to start the run afresh")
            targets = quadrotor.episode_targets(
                samples if settings.gps_target_covariances == "controllers"
                else floor_target_covariances(samples, controllers))
            history_of_targets.append(targets)
            if has_artifact(run, policy_path) and has_artifact(run, history_path):
                policy = load_model(name, policy_path)
            else:
                trainer = EMTrainer(n_samples=settings.n_samples, lr=settings.lr,
                                    weight_decay=settings.weight_decay,
                                    batch_size=settings.batch_size,
                                    seed=int(seed_of(k, 1).generate_state(1)[0]),
                                    annealing=None, init_output=False)
                start = time.perf_counter()
                policy, history = quadrotor.s_step(
                    policy, history_of_targets if settings.gps_train_on == "all" else targets,
                    trainer, epochs, scale, progress)
                write_json_artifact(run, history_path, {**history.to_dict(),
                                                        "seconds": time.perf_counter() - start})
                save_model(policy, run, policy_path)
            record = quadrotor.iteration_record(output.record, sampler.outcomes,
                                                follower.chosen, k)
            if not has_artifact(run, folder / "record.json"):
                write_json_artifact(run, folder / "record.json", record)
            policies[k] = policy
            records.append(record)
    finally:
        sampler.close()
    return policies, records


def gps_policy_search(settings: Settings, run: Path, dataset: gps.DemoDataset,
                      test_states: np.ndarray, seeds: Seeds, results: dict[str, Any],
                      progress: bool = True, executor: Executor | None = None
                      ) -> dict[str, Any]:
    """Iterations 2 to ``settings.gps_iterations``: MDGPS after the supervised phase.

    Per seed, from its trained SNN of ``epochs`` epochs (`_mdgps_seed`): the demonstrations'
    iLQG controllers, one per condition and side (re-solved once, ``gps/controllers_it1.npz``),
    are sampled in the env, each C-step keeps a controller within the KL step of the SNN's
    component that its samples follow (`quadrotor.ComponentFollowingPolicy`, the env's
    analytic model as the local dynamics), and the SNN is fine-tuned on the new controllers by
    EM. Each iteration's SNN is flown from the test states like the other rows
    (``gps/seed{r}/it{k}/evaluation.json``).

    The report written by `snnpc.report.write_report` is amended: ``results.json`` gets the
    rows ``SNN(e) itK`` in ``methods`` (after ``SNN(e)``) and a ``gps`` entry (per iteration,
    means over seeds and per seed: the samples' mean cost and crash rate, KL and its bound,
    eta, the step multiplier, the policy's test crash rate and side entropy; iteration 1 is the
    supervised phase, with the demonstrations' crash rate and no C-step); ``table1.md`` gets
    the same rows and a per-iteration table; ``gps_iterations.png`` plots cost, crash rate and
    KL per iteration.

    Args:
        settings: the run's settings (``gps_iterations`` > 1).
        run: the run folder, with the first iteration's models and report.
        dataset: the demonstrations.
        test_states: the test conditions' initial states, ``(n, 12)``.
        seeds: the run's seeds.
        results: what `write_report` returned.
        progress: show progress bars.
        executor: where the controllers are solved and the test rollouts flown (as in
            `reproduce`); the MDGPS samples are drawn here.

    Returns:
        The amended results.
    """
    from snnpc.report import aggregate, table1_markdown  # matplotlib only when reporting

    start = time.perf_counter()
    controllers = _initial_controllers(settings, run, dataset, executor, progress)
    first = f"SNN({settings.epochs})"
    per_seed_rows, per_seed_evaluations = [], []
    for r in range(settings.n_seeds):
        trained = train(settings, run, dataset, r, seeds, progress)
        policies, records = _mdgps_seed(settings, run, dataset, controllers, trained, r,
                                        progress)
        summary = results["methods"][first]["per_seed"][r]
        rows = [{"iteration": 1, "method": first, "cost": None,
                 "crash_rate": results["demonstrations"]["crash_rate"], "kl": None,
                 "kl_bound": None, "eta": None, "step_multiplier": None,
                 "policy_crash_rate": summary["crash_rate"],
                 "policy_side_entropy": summary["side_entropy"]}]
        evaluations: dict[str, dict[str, Any]] = {}
        for record, (k, policy) in zip(records, policies.items(), strict=True):
            name = gps_method_name(settings, k)
            path = run / "gps" / f"seed{r}" / f"it{k}" / "evaluation.json"
            if has_artifact(run, path):
                rollouts = [PolicyRollout.from_dict(item)
                            for item in json.loads(path.read_text())["rollouts"]]
            else:
                rollouts = evaluate(settings, make_actor(policy, seeds.evaluation[r]),
                                    test_states, progress=progress, desc=name,
                                    executor=executor)
                write_json_artifact(run, path, {"rollouts": [x.to_dict() for x in rollouts]})
            evaluations[name] = {"summary": summarize(rollouts),
                                 "rollouts": [x.to_dict() for x in rollouts]}
            rows.append({**record, "method": name,
                         "policy_crash_rate": evaluations[name]["summary"]["crash_rate"],
                         "policy_side_entropy": evaluations[name]["summary"]["side_entropy"]})
        per_seed_rows.append(rows)
        per_seed_evaluations.append(evaluations)

    names = [gps_method_name(settings, k) for k in range(2, settings.gps_iterations + 1)]
    # Means over seeds of each iteration's numbers (per controller lists: per seed only).
    rows = [{key: (value if key == "iteration" or not isinstance(value, (int, float)) else
                   float(np.mean([seed_rows[i][key] for seed_rows in per_seed_rows])))
             for key, value in row.items() if not isinstance(value, list)}
            for i, row in enumerate(per_seed_rows[0])]
    iterated = aggregate(per_seed_evaluations, names)
    methods: dict[str, Any] = {}
    for name, row in results["methods"].items():
        methods[name] = row
        if name == first:
            methods.update(iterated)
    results = {**results, "methods": methods,
               "gps": {"iterations": rows, "per_seed": per_seed_rows,
                       "kl_step": settings.gps_kl_step, "samples": settings.gps_samples,
                       "controllers": {"conditions": controllers.condition_ids.tolist(),
                                       "sides": list(controllers.sides)},
                       "dynamics": "analytic (QuadrotorDynamics linearized along the samples)",
                       "seconds": time.perf_counter() - start}}
    write_json_atomic(run / "results.json", results)
    write_text_atomic(run / "table1.md", table1_markdown(methods, settings.to_dict()) + "\n"
                      + quadrotor.iterations_markdown(rows))
    quadrotor.plot_iterations(run / "gps_iterations.png", rows)
    return results


# -- the whole run ---------------------------------------------------------------------------------


def record_videos(settings: Settings, run: Path, models: dict[str, nn.Module],
                  test_states: np.ndarray, seeds: Seeds, progress: bool = True) -> None:
    """One GIF per method (``videos/NAME.gif``): its first test rollout of seed 0.

    The rollout starts from the same initial state with the same draws as in evaluation (flown
    alone, so float rounding in the batched forward pass can make it differ slightly from the
    evaluated flight).
    """
    from snnpc.video import record_rollout  # PIL only when asked for

    for name in tqdm(settings.method_names, desc="videos", disable=not progress):
        path = run / "videos" / f"{name}.gif"
        if not path.exists():
            actor = make_actor(models[name], seeds.evaluation[0])
            record_rollout(actor, test_states[0], path, episode_id=0,
                           env_kwargs=settings.env_kwargs,
                           max_steps=settings.max_steps)


def reproduce(settings: Settings, out: Path, workers: int = 1, force: bool = False,
              progress: bool = True, videos: bool = False,
              executor: Executor | None = None) -> dict[str, Any]:
    """Run (or resume) the experiment in the folder ``out``.

    The demonstrations and the evaluation rollouts run on ``executor``, or on one pool of
    ``workers`` processes (`snnpc.workers.process_pool`) for the whole run, or here; training
    always runs here. The results are the same whichever: every random draw follows from
    ``settings.seed``, and the tasks' results are read in the order they were submitted.

    Args:
        settings: everything that defines the run.
        out: the run folder.
        workers: processes of the run's pool; 1: this process, or ``executor``.
        force: overwrite a run folder with other settings.
        progress: show progress bars.
        videos: also save a GIF of one test rollout per method.
        executor: any `concurrent.futures.Executor` to run the demonstrations and rollouts on,
            e.g. ``distributed.Client(address).get_executor()`` or a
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
    from snnpc.report import write_report  # matplotlib only when reporting

    _check_parallelism(workers, executor)
    torch.set_num_threads(1)
    seeds = Seeds.from_settings(settings)
    # Locked from here to the end, so a second run into ``out`` is refused at once.
    with open_run_folder(out, settings.to_dict(), force=force) as run, ExitStack() as stack:
        if executor is None and workers > 1:
            executor = stack.enter_context(process_pool(workers))
        timings: dict[str, float] = {}
        start = time.perf_counter()
        dataset = demonstrations(settings, run, seeds, progress=progress, executor=executor)
        timings["demonstrations"] = time.perf_counter() - start
        states = test_conditions(settings, seeds)
        per_seed, histories = [], []
        for r in range(settings.n_seeds):
            start = time.perf_counter()
            trained = train(settings, run, dataset, r, seeds, progress)
            timings[f"training_seed{r}"] = time.perf_counter() - start
            start = time.perf_counter()
            per_seed.append(evaluate_seed(settings, run, trained["models"], states, r, seeds,
                                          progress=progress, executor=executor))
            timings[f"evaluation_seed{r}"] = time.perf_counter() - start
            histories.append(trained["histories"])
            if videos and r == 0:
                record_videos(settings, run, trained["models"], states, seeds, progress)
        results = write_report(run, ENV_ID, settings, seeds, dataset, per_seed, histories,
                               timings)
        if settings.gps_iterations > 1:
            results = gps_policy_search(settings, run, dataset, states, seeds, results,
                                        progress=progress, executor=executor)
        return results
