"""What defines a run of the paper's experiment: its `Settings` and the `Seeds` drawn from them.

`Settings` is everything a run folder's ``settings.json`` records; `Seeds` are the seeds of
every random draw of the run, derived from ``Settings.seed`` through
`numpy.random.SeedSequence`. `snnpc.pipeline.reproduce` runs them; the stages of
`snnpc.stages` read them.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from quadrotor_gym.obstacle_env import (  # importing it registers the env
    ACTION_MODES,
    QuadrotorObstacleEnv,
)
from snn_policy import DiffusionModel
from snn_policy.training import LR_SCHEDULES, check_fan_out_std, check_lr_schedule
from snnpc.actors import DRAWS, check_draws
from snnpc.setting_options import NONE, option

ENV_ID = "QuadrotorObstacle-v0"
OBS_MODES = ("full", "laser")
# The kinds of Table 1's rows (`Settings.methods`): the paper's, then the multi-modal peers.
METHOD_KINDS = ("MLP", "SNN", "MDN", "RSNN", "MDN-tuned", "Diffusion", "Flow")
# The kinds mirror-descent GPS can guide (`Settings.gps_methods`): the EM-trained Gaussians.
GPS_KINDS = ("MLP", "SNN", "MDN")
# The diffusion peer's training timesteps K (DiffusionModel's default); its steps divide K.
DIFFUSION_TIMESTEPS: int = (
    inspect.signature(DiffusionModel).parameters["train_timesteps"].default)


#: What the pipeline did before each of these settings existed: a run folder whose
#: settings.json lacks one resumes when the run asks for this value
#: (`snnpc.runfolder.open_run_folder`).
SETTINGS_BEFORE_THEY_EXISTED: dict[str, Any] = {"lr_schedule": "constant", "fan_out_std": None}


def parse_fan_out_std(text: str) -> float | object:
    """``--fan-out-std``'s value: a finite std > 0, or ``none`` (`NONE`: PyTorch's init)."""
    import argparse

    if text.lower() == "none":
        return NONE
    try:
        value = check_fan_out_std(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number > 0 or none, got {text!r}") from None
    assert value is not None
    return value


# The sizes of `Settings.quick`, the smoke run: every stage runs; nothing is trained enough.
QUICK_SIZES: dict[str, Any] = dict(
    n_conditions=2, n_rollouts=2, epochs=3, checkpoints=(1, 3), test_rollouts=4, max_steps=150,
    rsnn_epochs=1, peer_hidden_sizes=(32, 32), peer_epochs=20, mdn_components_grid=(2, 4),
    mdn_lr_grid=(3e-3, 1e-2))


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
        snn_draws: how the feed-forward SNN rows fly (`snnpc.actors.ComponentActor`):
            ``"step"`` (the paper's: a fresh configuration at every step) or ``"episode"``
            (each Bernoulli unit keeps one uniform for the episode, so the configuration
            changes only where a firing probability crosses it), in the test rollouts and
            in mirror-descent GPS's own samples of the SNN (`gps_sampling="policy"`, held
            per sample). Measured in docs/results.md#snn-draws-held-for-the-episode.
        lr, weight_decay, batch_size: Adam step, decoupled weight decay, minibatch size.
        lr_schedule: the learning-rate schedule of the EM trainers that train from scratch,
            those of the MLP, SNN and MDN rows (the tuned MDN's too)
            (`snn_policy.EMTrainer`'s ``lr_schedule``): ``"cosine"`` (the default, as the
            trainers': ``lr`` until the annealing ends, then a cosine decay towards 0) or
            ``"constant"`` (every Table 1 in the docs before 2026-12-15). The RSNN's SMC-EM and
            mirror-descent GPS's S-steps keep a constant rate.
        fan_out_std: the same trainers' ``fan_out_std``, the std of the weights from the
            SNN's Bernoulli units into its next hidden layer, drawn before EM
            (`snn_policy.SNN.initialize_bernoulli_fan_out`): 1.0 (the default, as the
            trainers'), or None for PyTorch's initialization (Table 1 before 2026-12-15).
            The two defaults were chosen on validation base seeds 5-7 (docs/em.md).
        rsnn: also train the recurrent SNN (same layers and Bernoulli units, recurrent
            connections) by SMC-EM (`snn_policy.SMCEMTrainer`, M = ``n_samples``, SIR when
            the effective sample size falls below M / 2) on the demonstration trajectories.
        rsnn_warm_start: start the RSNN from the trained SNN instead of from scratch (from
            scratch it fits the demonstrations worse and crashes more:
            docs/history/results-log.md).
        rsnn_persistence: with the warm start, the log-odds shift towards its previous value
            that each Bernoulli unit starts out with (`snn_policy.RecurrentSNN.from_snn`; 0:
            recurrent weights at zero, exactly the SNN); ignored without ``rsnn_warm_start``.
            Chosen by its crash rate on the paper's test conditions, then confirmed on fresh
            base seeds (docs/history/results-log.md).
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
            run trains on, in [0, 1]; above it `snnpc.stages.demonstrations` raises
            its `DemoCrashRateError` instead of training on them (1: never refuse). Sound
            settings rarely crash a demonstration; 0.2 leaves room for an unlucky draw.
        gps_iterations: guided policy search iterations (the paper runs 1, the default: the
            supervised phase on the demonstrations). Each later one is a mirror-descent GPS
            iteration (`gps.MDGPSPhase`, `snnpc.tasks.quadrotor.mdgps`) of every policy of
            ``gps_methods`` that the run trains: the demonstrations' iLQG controllers (one per
            condition and side) are the local controllers; the samples (``gps_sampling``) are
            flown in the env, each controller is moved to the cheapest one within
            ``gps_kl_step`` of the policy's component it follows, and the policy is fine-tuned
            on the new controllers' actions at the samples' states; Table 1 gets a row
            ``MLP itK``, ``SNN(e) itK``, ``MDN itK`` per iteration
            (`snnpc.stages.policy_search.gps_policy_search`).
        gps_sampling: what each MDGPS iteration samples: ``"policy"`` (the default; on-policy
            MDGPS): the current policy from every condition's start, ``gps_samples`` per
            controller of the condition, each sample assigned to the controller of the side
            it passed, so the policy is trained on the states it visits itself; or
            ``"controllers"``: the local controllers, ``gps_samples`` each (the policy enters
            only through the KL constraint). Chosen by measurement
            (docs/history/results-log.md, "Guided policy search beyond one iteration").
        gps_methods: the kinds the loop guides, some of ``"MLP"``, ``"SNN"`` (the SNN of
            ``epochs`` epochs), ``"MDN"`` (all three by default); those not in ``methods`` are
            skipped (`gps_kinds`).
        gps_kl_step: MDGPS's KL step, nats per time step (the Berkeley code's ``kl_step``;
            each C-step's bound is ``gps_kl_step * multiplier * T``).
        gps_samples: samples per local controller and MDGPS iteration, >= 2 (with
            ``gps_sampling="policy"``: the policy's samples of a condition are ``gps_samples``
            times its controllers, two for both sides).
        gps_target_covariances: the S-step's target covariances: ``"floor"`` (the default),
            the new controllers' floored at the demonstrations' controllers' covariances
            (`quadrotor.mdgps.floor_target_covariances`), or ``"controllers"``, their own:
            each C-step's covariance is bounded by the policy's, which the S-step sets from
            them times the fitted precision scale, so the policy's std shrinks with every
            iteration (docs/history/results-log.md).
        gps_train_on: the S-step's data: ``"all"`` (the default), the demonstrations and
            every iteration's samples so far, or ``"newest"``, the iteration's own samples.
        gps_epochs: S-step epochs (None: ``epochs``).
        gps_fitted_scale: whether the S-step's precisions carry the precision scale that the
            first iteration's EM fitted (``TrainingHistory.precision_scale``) besides
            ``precision_scale``.
    """

    seed: int = field(default=0, metadata=option(
        "base seed of every random draw"))
    n_seeds: int = field(default=1, metadata=option(
        "training/evaluation repetitions", "--seeds"))
    n_conditions: int = field(default=15, metadata=option(
        "demonstration conditions", "--conditions"))
    n_rollouts: int = field(default=5, metadata=option(
        "rollouts per condition", "--rollouts"))
    demo_temperature: float = 5e-2
    demo_lateral_weight: float = 0.0
    precision_scale: float = 1.0
    obs_mode: str = field(default="full", metadata=option(
        "env observation the policies see", choices=OBS_MODES))
    action_mode: str = field(default="rotor", metadata=option(
        "env actions: rotor thrusts, or attitude or velocity set points for an onboard loop",
        choices=ACTION_MODES))
    start_offset: float = field(default=0.3, metadata=option(
        "half-width of the lateral start offset of all conditions, m"))
    hidden_sizes: tuple[int, ...] = (20, 15)
    snn_stochastic_sizes: tuple[int, ...] = (2, 0)
    mdn_components: int = 4
    n_samples: int = 30
    epochs: int = 15
    checkpoints: tuple[int, ...] = (5, 10, 15)
    snn_draws: str = field(default="step", metadata=option(
        "how the feed-forward SNN rows draw their configurations: afresh at every step (step,"
        " the paper's) or one uniform per Bernoulli unit for the episode (episode), in the "
        "test rollouts and in GPS's samples of the SNN", choices=DRAWS))
    lr: float = 1e-2
    lr_schedule: str = field(default="cosine", metadata=option(
        "learning-rate schedule of the EM trainers of the MLP, SNN and MDN: cosine (the rate "
        "decays towards 0 after the annealing) or constant", choices=LR_SCHEDULES))
    fan_out_std: float | None = field(default=1.0, metadata=option(
        "std of the weights from the SNN's Bernoulli units into its next layer, drawn before "
        "EM: a number, or none (PyTorch's initialization)", parse=parse_fan_out_std))
    weight_decay: float = 5e-3
    batch_size: int = 100
    rsnn: bool = True
    rsnn_warm_start: bool = True
    rsnn_persistence: float = 5.0
    rsnn_epochs: int = 5
    rsnn_lr: float = 3e-3
    rsnn_batch_size: int = 8
    rsnn_unroll: int | None = 30
    methods: tuple[str, ...] = field(default=("MLP", "SNN", "MDN", "RSNN"), metadata=option(
        "Table 1's rows, in order: some of MLP SNN MDN RSNN and the multi-modal peers MDN-"
        "tuned Diffusion Flow", many=True, metavar="KIND"))
    peer_hidden_sizes: tuple[int, ...] = (256, 256, 256)
    peer_epochs: int = 100
    peer_lr: float = 1e-3
    peer_batch_size: int = 256
    diffusion_steps: int = 16
    flow_steps: int = 16
    mdn_components_grid: tuple[int, ...] = (2, 4, 8, 16)
    mdn_lr_grid: tuple[float, ...] = (1e-3, 3e-3, 1e-2)
    test_rollouts: int = field(default=150, metadata=option(
        "test rollouts per method"))
    max_steps: int = 300
    max_demo_crash_rate: float = field(default=0.2, metadata=option(
        "refuse to train when more demonstrations crash"))
    gps_iterations: int = field(default=1, metadata=option(
        "guided policy search iterations: 1 (the paper) is the supervised phase alone; 2..K "
        "run mirror-descent GPS on the --gps-methods, one Table 1 row each", metavar="K"))
    gps_kl_step: float = field(default=0.2, metadata=option(
        "MDGPS's KL step, nats per time step"))
    gps_samples: int = field(default=5, metadata=option(
        "samples per local controller and MDGPS iteration"))
    gps_sampling: str = field(default="policy", metadata=option(
        "what each MDGPS iteration samples: the current policy from each condition "
        "(on-policy) or the local controllers", choices=("policy", "controllers")))
    gps_methods: tuple[str, ...] = field(default=("MLP", "SNN", "MDN"), metadata=option(
        "the policies MDGPS guides, some of MLP SNN MDN (those not in --methods are skipped)",
        many=True, metavar="KIND"))
    gps_target_covariances: str = field(default="floor", metadata=option(
        "the S-step's target covariances: the new controllers' own, or floored at the "
        "demonstrations'", choices=("controllers", "floor")))
    gps_train_on: str = field(default="all", metadata=option(
        "the S-step's data: the newest samples, or the demonstrations and every iteration's "
        "samples so far", choices=("newest", "all")))
    gps_epochs: int | None = field(default=None, metadata=option(
        "S-step epochs (none: the SNN's epochs)"))
    gps_fitted_scale: bool = field(default=True, metadata=option(
        "whether the S-step's precisions carry the precision scale the first iteration's EM "
        "fitted"))

    @classmethod
    def quick(cls, **overrides: Any) -> Settings:
        """A minutes-long smoke run: few demonstrations, epochs and test rollouts."""
        return cls(**{**QUICK_SIZES, **overrides})

    @staticmethod
    def is_quick(settings: dict[str, Any]) -> bool:
        """Whether the settings dict (`to_dict`'s) has the sizes of a `quick` smoke run."""
        def plain(value: Any) -> Any:  # tuples as settings.json's lists
            return list(value) if isinstance(value, tuple) else value

        return all(plain(settings.get(key)) == plain(value) for key, value in QUICK_SIZES.items())

    def __post_init__(self) -> None:
        if self.obs_mode not in OBS_MODES:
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
        check_draws(self.snn_draws, "snn_draws")
        check_lr_schedule(self.lr_schedule)
        check_fan_out_std(self.fan_out_std)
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
                              ("gps_train_on", ("newest", "all")),
                              ("gps_sampling", ("policy", "controllers"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if isinstance(self.gps_methods, str):
            raise ValueError(f"gps_methods must be a sequence of kinds, got the string "
                             f"{self.gps_methods!r}")
        object.__setattr__(self, "gps_methods", tuple(self.gps_methods))
        unguided = [kind for kind in self.gps_methods if kind not in GPS_KINDS]
        if unguided or not self.gps_methods or len(set(self.gps_methods)) < len(
                self.gps_methods):
            raise ValueError(f"gps_methods must name some of {' '.join(GPS_KINDS)}, each once, "
                             f"got {self.gps_methods!r}")
        if self.gps_epochs is not None and (
                isinstance(self.gps_epochs, bool)
                or not isinstance(self.gps_epochs, (int, np.integer)) or self.gps_epochs < 1):
            raise ValueError(f"gps_epochs must be None or an integer >= 1, got "
                             f"{self.gps_epochs!r}")
        if not isinstance(self.gps_fitted_scale, bool):
            raise ValueError(f"gps_fitted_scale must be a bool, got {self.gps_fitted_scale!r}")
        if self.gps_iterations > 1 and not self.gps_kinds:
            raise ValueError(f"gps_iterations > 1 guides the {', '.join(self.gps_methods)} of "
                             f"gps_methods: add one of them to methods (now "
                             f"{' '.join(self.methods)})")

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
    def gps_kinds(self) -> tuple[str, ...]:
        """The kinds MDGPS guides: those of ``gps_methods`` in ``methods``, in that order."""
        return tuple(kind for kind in self.methods if kind in self.gps_methods)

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
