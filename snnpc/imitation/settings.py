"""The settings of an imitation benchmark run, and the seeds one benchmark seed spawns."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from snn_policy import GenerativeTrainer
from snn_policy.training import check_fan_out_std, check_lr_schedule
from snnpc.actors import check_draws

# The benchmark's methods, in the table's order.
METHODS = ("MLP", "SNN", "MDN", "MDN-tuned", "RSNN", "Diffusion", "Flow")

#: What the benchmark did before each of these settings existed: a run folder whose
#: settings.json lacks one resumes when the run asks for this value
#: (`snnpc.runfolder.open_run_folder`).
SETTINGS_BEFORE_THEY_EXISTED: dict[str, Any] = {"lr_schedule": "constant", "fan_out_std": None,
                                                "mdn_components": 32, "peer_residual": False,
                                                "peer_ema_decay": None,
                                                "peer_target_scaling": "range",
                                                "peer_targets": "action_means"}
#: What the diffusion and flow peers can be fitted to: the demonstrator's mean actions, or
#: the actions it executed (D3IL's agents fit those).
PEER_TARGETS = ("action_means", "actions")


@dataclass(frozen=True)
class BenchmarkSettings:
    """Everything that defines a benchmark run of one task (saved in ``results.json``).

    The defaults are those chosen on D3IL's Avoiding task; a task may start from others
    (`snnpc.imitation.ImitationTask.default_settings`).

    Args:
        n_per_mode: demonstrations per mode (D3IL's Avoiding: 96 in all, 4 per mode).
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
        mdn_components: the MDN's mixture components: 32, as many as the SNN has
            configurations of its Bernoulli units (``2 ** sum(snn_stochastic_sizes)``), so the
            two have the same number of modes to offer.
        mdn_components_grid, mdn_lr_grid: the tuned MDN's grid; 20% of the demonstrations
            (whole trajectories) held out to score it.
        rsnn_epochs, rsnn_lr, rsnn_batch_size, rsnn_unroll, rsnn_persistence: the RSNN's
            SMC-EM fine-tuning (epochs, step, trajectories per batch, window length) and the
            persistence prior of its warm start (`snn_policy.RecurrentSNN.from_snn`).
        peer_hidden_sizes, peer_epochs, peer_lr, peer_batch_size: the diffusion and flow
            models' layers and `GenerativeTrainer`'s settings (their classes' defaults).
        peer_residual, peer_ema_decay, peer_target_scaling, peer_targets: their network
            residual or not, `GenerativeTrainer`'s average of the weights and target
            scaling, and what they are fitted to (`PEER_TARGETS`); D3IL trains its agents
            with ``True``, ``0.995``, ``"standard"`` and ``"actions"``
            (``benchmarks/peer_learning_curve.py``).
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
    mdn_components: int = 32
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
    peer_residual: bool = False
    peer_ema_decay: float | None = None
    peer_target_scaling: str = "range"
    peer_targets: str = "action_means"
    diffusion_steps: int = 16
    flow_steps: int = 16
    test_rollouts: int = 480
    bootstrap: int = 2000
    methods: tuple[str, ...] = METHODS
    snn_draws: str = "step"

    @classmethod
    def quick(cls, **overrides: Any) -> BenchmarkSettings:
        """Seconds-long settings for smoke tests: one demonstration per mode, small networks."""
        return cls(**{**QUICK_SIZES, **overrides})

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
        for name in ("n_per_mode", "epochs", "batch_size", "n_samples", "mdn_components",
                     "rsnn_epochs",
                     "rsnn_batch_size", "peer_epochs", "peer_batch_size", "diffusion_steps",
                     "flow_steps", "test_rollouts", "bootstrap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.peer_targets not in PEER_TARGETS:
            raise ValueError(f"peer_targets must be one of {PEER_TARGETS}, got "
                             f"{self.peer_targets!r}")
        GenerativeTrainer(ema_decay=self.peer_ema_decay,
                          target_scaling=self.peer_target_scaling)  # checks both
        for name in ("lr", "rsnn_lr", "peer_lr"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return dataclasses.asdict(self)


#: The diffusion and flow peers trained as D3IL trains its agents (shared/reference.md,
#: section 10): a residual MLP of 6 layers of 128, batch 1024, z-scored executed actions, an
#: average of the weights; 3,000 epochs are 24,000 steps on Avoiding's 96 demonstrations
#: (``benchmarks/peer_learning_curve.py``).
D3IL_PEERS: dict[str, Any] = dict(
    peer_hidden_sizes=(128,) * 6, peer_residual=True, peer_batch_size=1024, peer_lr=1e-3,
    peer_ema_decay=0.995, peer_target_scaling="standard", peer_targets="actions",
    peer_epochs=3000)

#: The quick settings' sizes (`BenchmarkSettings.quick`): a smoke run, not a result.
QUICK_SIZES: dict[str, Any] = dict(
    n_per_mode=1, hidden_sizes=(16, 16), epochs=4, n_samples=10, mdn_components=4,
    mdn_components_grid=(2, 4),
    mdn_lr_grid=(3e-3,), rsnn_epochs=1, peer_hidden_sizes=(32, 32), peer_epochs=4,
    diffusion_steps=4, flow_steps=4, test_rollouts=48, bootstrap=200)


@dataclass(frozen=True)
class SeedValues:
    """The integer seeds of one benchmark seed.

    ``np.random.SeedSequence(seed).spawn(3)`` gives the demonstrations' seed, the training
    seed (initial weights, shuffles, E-step draws) and the evaluation seed (the test
    rollouts' reset and bootstrap draws, and the actors' per-episode generators).
    """

    demonstrations: int
    training: int
    evaluation: int

    @classmethod
    def of(cls, seed: int) -> SeedValues:
        """Spawn the three stages' seeds from benchmark seed ``seed``."""
        values = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(3)]
        return cls(*values)


__all__ = ["D3IL_PEERS", "METHODS", "PEER_TARGETS", "QUICK_SIZES", "SETTINGS_BEFORE_THEY_EXISTED",
           "BenchmarkSettings", "SeedValues"]
