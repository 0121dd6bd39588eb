"""Sequential Monte Carlo generalized EM for recurrent SNNs (the paper's Algorithm 1).

For a minibatch of demonstration sequences (x_{0:T}, u_{0:T}, Sigma_u):

- E-step: run the particle filter of :mod:`snn_policy.smc` with M particles: proposal
  q_t = p(h_t | h_{0:t-1}, x_{0:t}), incremental weights p(u_t | h_{0:t}, x_{0:t}), SIR
  resampling when the effective sample size drops below a threshold (``resample``); the final
  normalized weights w_T^i are held constant.
- M-step: one AdamW step on sum_i w_T^i sum_t [log p(u_t | h_{0:t}^i, x_{0:t}) +
  log p(h_t^i | h_{0:t-1}^i, x_{0:t})] summed over the batch's sequences and divided by its
  number of steps (nats per step, like the feed-forward trainer's mean over points), with the
  gradient clipped.

Sequences are trained whole (``unroll=None``: Algorithm 1 exactly, backpropagation through all
T steps, one update per minibatch) or in windows of ``unroll`` steps: the particle system
(states, weights and running log-likelihood) is carried from one window into the next without
gradient, and each window gets its own M-step with the weights at the window's end (truncated
backpropagation through time; the weights are filtering weights up to the window's end rather
than smoothing weights over the whole sequence). Windows give T / unroll times more updates per
epoch at the same cost.

``exact=True`` replaces the particles by every stochastic path (2^(k T), tiny models only):
exact EM, whose surrogate gradient equals the gradient of the exact log-likelihood.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from typing import NamedTuple

import torch
from torch import nn

from snn_policy.annealing import DEFAULT_ANNEALING, OutputAnnealing, annealed_factor
from snn_policy.checks import ArrayLike, check_positive_int, space_shape
from snn_policy.collapse import COLLAPSE_SEQUENCES, spread_indices
from snn_policy.gaussian import whiten
from snn_policy.network import BERNOULLI_FAN_OUT_STD
from snn_policy.optimization import gradient_step
from snn_policy.recurrent import RecurrentSNN
from snn_policy.recurrent_policy import RecurrentSNNPolicy
from snn_policy.sequences import PaddedSequences, SequenceData, pad_sequences
from snn_policy.smc import (
    ParticleCarry,
    ParticleFilterResult,
    Resample,
    particle_filter,
    resample_threshold,
)
from snn_policy.training import BatchObjective, Trainer


class RecurrentModel(NamedTuple):
    """What the trainer needs from a recurrent model.

    Attributes:
        net: the recurrent SNN.
        features: maps observations ``(B, T, *input_shape)`` to the net's inputs
            ``(B, T, net.input_dim)``.
        input_shape: shape of one observation.
        set_input_normalization: sets the input normalization from flattened statistics.
    """

    net: RecurrentSNN
    features: Callable[[torch.Tensor], torch.Tensor]
    input_shape: tuple[int, ...]
    set_input_normalization: Callable[[ArrayLike, ArrayLike], None]

    @property
    def stochastic(self) -> bool:
        """Whether the net has Bernoulli units."""
        return self.net.n_stochastic > 0

    def learned_log_std(self) -> nn.Parameter | None:
        """The net's learned output log std, or None."""
        return self.net.learned_log_std()

    def set_output_covariance(self, covariance: torch.Tensor) -> None:
        """The net's `~snn_policy.RecurrentSNN.set_output_covariance`."""
        self.net.set_output_covariance(covariance)

    def initialize_output(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator
    ) -> None:
        """Start the net's output layer from the targets (see ``HybridNetwork``)."""
        self.net.initialize_output(mean, std, generator)

    def initialize_bernoulli_fan_out(self, generator: torch.Generator, std: float) -> None:
        """The net's `~snn_policy.RecurrentSNN.initialize_bernoulli_fan_out`."""
        self.net.initialize_bernoulli_fan_out(generator, std)


def as_recurrent_model(model: nn.Module) -> RecurrentModel:
    """The trainer's :class:`RecurrentModel` view of a recurrent SNN or its SB3 policy.

    ``model`` is a :class:`~snn_policy.RecurrentSNN` or a :class:`~snn_policy.RecurrentSNNPolicy`
    (observations pass its features extractor).

    Raises:
        TypeError: for any other module.
    """
    if isinstance(model, RecurrentSNN):
        return RecurrentModel(model, lambda x: x, model.input_shape, model.set_input_normalization)
    if isinstance(model, RecurrentSNNPolicy):
        return RecurrentModel(
            model.rsnn,
            model.sequence_features,
            space_shape(model.observation_space),
            model.set_input_normalization,
        )
    raise TypeError(
        f"SMCEMTrainer trains RecurrentSNN or RecurrentSNNPolicy, got {type(model).__name__}"
    )


class SMCEMTrainer(Trainer[RecurrentModel, PaddedSequences]):
    """Trains a recurrent SNN (or its SB3 policy) by SIS/SIR generalized EM.

    ``fit(model, inputs, targets, target_precisions, epochs, ...)`` (see
    :meth:`~snn_policy.training.Trainer.fit`) trains on demonstration trajectories: ``model``
    a :class:`~snn_policy.RecurrentSNN` (inputs are its x) or a
    :class:`~snn_policy.RecurrentSNNPolicy` (inputs are observations); ``inputs`` a list of N
    arrays ``(T_i, *input_shape)`` (variable lengths T_i) or one array ``(N, T, *input_shape)``;
    ``targets`` a list of ``(T_i, d)`` arrays or ``(N, T, d)``, the actions;
    ``target_precisions`` a list of ``(T_i, d, d)`` (e.g. inverse iLQG control covariances) or
    ``(T_i, d)`` arrays, or ``(N, T, d, d)`` / ``(N, T, d)``. Normalization statistics cover
    the real steps only, and the history is in nats per time step.

    Args:
        n_samples: M, the particles per sequence.
        resample: ``"never"`` (plain SIS), ``"always"`` (SIR at every step), or an ESS
            fraction in (0, 1]: resample a sequence's particles when ESS < resample * M.
        unroll: None to train on whole sequences, or the window length in steps (state
            carried between windows, see the module docs).
        lr: AdamW learning rate.
        weight_decay: decoupled weight decay of the weight matrices.
        batch_size: sequences per minibatch.
        exact: enumerate every stochastic path instead of sampling (tiny models; needs
            ``unroll=None``).
        seed: seed of the shuffles, particle draws and resampling; None draws one from
            torch's global generator (recorded in the history).
        device: device to train on; ``fit`` moves the model there.
        max_grad_norm: clip the gradient norm to this (None: no clipping).
        validation_samples: M of the held-out log-likelihood estimate (same resampling
            rule); None evaluates it exactly by enumeration.
        annealing: the deterministic annealing of the likelihood's scale
            (:class:`~snn_policy.annealing.OutputAnnealing`; None: none). When it ends, a
            learned output std starts from the last scale.
        init_output: start the output layer from the targets (see
            :class:`~snn_policy.training.Trainer`).
        lr_schedule, fan_out_std: the learning-rate schedule (``"cosine"`` or ``"constant"``)
            and the Bernoulli fan-out's std (None: PyTorch's initialization), as in
            :class:`~snn_policy.training.Trainer`.
    """

    label = "SMC-EM"

    def __init__(
        self,
        n_samples: int = 30,
        resample: Resample = 0.5,
        unroll: int | None = None,
        lr: float = 3e-3,
        weight_decay: float = 0.0,
        batch_size: int = 16,
        exact: bool = False,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        max_grad_norm: float | None = 10.0,
        validation_samples: int | None = 100,
        annealing: OutputAnnealing | None = DEFAULT_ANNEALING,
        init_output: bool = True,
        lr_schedule: str = "cosine",
        fan_out_std: float | None = BERNOULLI_FAN_OUT_STD,
    ) -> None:
        super().__init__(n_samples, lr, weight_decay, batch_size, exact, seed, device,
                         max_grad_norm, validation_samples, annealing, init_output,
                         lr_schedule, fan_out_std)
        self.resample = resample
        self.threshold = resample_threshold(resample)
        self.unroll = None if unroll is None else check_positive_int(unroll, "unroll")
        if self.exact and self.unroll is not None:
            raise ValueError("exact=True enumerates whole sequences; use unroll=None")

    def _objective(
        self, view: RecurrentModel, data: PaddedSequences, generator: torch.Generator | None
    ) -> BatchObjective:
        """Per sequence: the surrogate (weights held constant) and log p(u_{0:T} | x_{0:T})."""
        result = self._filter(view, data, None if self.exact else self.n_samples, generator)
        return BatchObjective(result.surrogate(), result.log_likelihood.detach())

    def _filter(
        self,
        view: RecurrentModel,
        data: PaddedSequences,
        n_samples: int | None,
        generator: torch.Generator | None,
        carry: ParticleCarry | None = None,
    ) -> ParticleFilterResult:
        """The particle filter (or enumeration, ``n_samples=None``) over ``data``."""
        return particle_filter(view.net, view.features(data.inputs), data.targets, data.factor,
                               data.mask, n_samples, self.threshold, generator, carry)

    def _view(self, model: nn.Module) -> RecurrentModel:
        return as_recurrent_model(model)

    def _n_points(self, data: PaddedSequences) -> int:
        return data.n_steps

    def _spread(self, data: PaddedSequences, n: int) -> PaddedSequences:
        return data.select(spread_indices(data.n_sequences, n, data.mask.device))

    def _collapse_rows(self) -> int:
        """`COLLAPSE_SEQUENCES` sequences: each is a particle filter's pass over its steps."""
        return COLLAPSE_SEQUENCES

    def _flat_inputs(self, data: PaddedSequences) -> torch.Tensor:
        return data.inputs[data.mask].reshape(data.n_steps, -1)

    def _targets(self, data: PaddedSequences) -> torch.Tensor:
        return data.targets

    def _flat_targets(self, data: PaddedSequences) -> torch.Tensor:
        return data.targets[data.mask]

    def _flat_factor(self, data: PaddedSequences) -> torch.Tensor:
        assert data.factor is not None  # called only with precisions
        return data.factor[data.mask]

    def _with_factor(self, data: PaddedSequences, factor: torch.Tensor) -> PaddedSequences:
        return dataclasses.replace(data, factor=factor)

    def _release(self, view: RecurrentModel, data: PaddedSequences,
                 scale: torch.Tensor, generator: torch.Generator) -> float:
        """End the annealing with the two closed-form M-steps of ``EMTrainer``.

        Over every real step, weighted by the particles' final (smoothing) weights at the last
        annealed scale: a learned std is set to the root mean square residual per output
        dimension, and, with precisions, their scale c to ``n d / sum w r' P r``.

        Returns:
            The fitted precision scale c (1 without precisions).
        """
        log_std = view.learned_log_std()
        annealed = self._with_factor(data, annealed_factor(data.factor, scale, data.targets.shape))
        n_samples = None if self.exact else self.n_samples
        total = torch.zeros_like(scale)
        mahalanobis = torch.zeros((), dtype=scale.dtype, device=scale.device)
        with torch.no_grad():
            for first in range(0, data.n_sequences, self.batch_size):
                index = torch.arange(first, min(first + self.batch_size, data.n_sequences),
                                     device=data.mask.device)
                batch = annealed.select(index)
                result = particle_filter(view.net, view.features(batch.inputs), batch.targets,
                                         batch.factor, batch.mask, n_samples, self.threshold,
                                         generator, track_means=True)
                assert result.means is not None
                weights = result.log_weights.exp()[..., None, None]  # (S, B, 1, 1)
                residual = (batch.targets - result.means) * batch.mask[..., None]
                total += (weights * residual.square()).sum((0, 1, 2))
                plain = data.select(index).factor
                if plain is not None:
                    white = whiten(residual, plain, plain.ndim == 4)
                    mahalanobis += (weights[..., 0] * white.square().sum(-1)).sum()
            if log_std is not None:
                log_std.copy_(0.5 * torch.log(total / data.n_steps))
        if data.factor is None:
            return 1.0
        return float(data.n_steps * scale.numel() / mahalanobis.clamp_min(1e-30))

    def _parameters(self, view: RecurrentModel, model: nn.Module) -> Iterator[nn.Parameter]:
        return model.parameters()

    def _epoch(self, view: RecurrentModel, optimizer: torch.optim.Optimizer,
               data: PaddedSequences, generator: torch.Generator) -> tuple[float, float]:
        """One pass over shuffled minibatches of sequences, window by window.

        Returns:
            The mean surrogate and the mean log-likelihood estimate per step.
        """
        n_samples = None if self.exact else self.n_samples
        order = torch.randperm(data.n_sequences, generator=generator, device=data.mask.device)
        total_objective = total_log_likelihood = 0.0
        for first in range(0, data.n_sequences, self.batch_size):
            batch = data.select(order[first : first + self.batch_size])
            steps = batch.mask.shape[1]
            window = steps if self.unroll is None else self.unroll
            carry = None
            for start in range(0, steps, window):
                part = batch.window(slice(start, start + window))
                result = self._filter(view, part, n_samples, generator, carry)
                surrogate = result.surrogate().sum()
                gradient_step(optimizer, -surrogate / part.mask.sum(), self.max_grad_norm)
                total_objective += float(surrogate.detach())
                carry = result.carry
            total_log_likelihood += float(result.log_likelihood.detach().sum())
        return total_objective / data.n_steps, total_log_likelihood / data.n_steps

    def _mean_log_likelihood(
        self,
        view: RecurrentModel,
        model: nn.Module,
        data: PaddedSequences,
        seed: int,
        max_elements: int = 2**22,
    ) -> float:
        """Held-out mean log p(u|x) per step, with the same random numbers at every call."""
        generator = torch.Generator(device=data.mask.device).manual_seed(seed)
        n_samples, steps = self.validation_samples, data.mask.shape[1]
        paths = 2 ** (view.net.n_stochastic * steps) if n_samples is None else n_samples
        rows = max(1, max_elements // (paths * steps))
        total = 0.0
        was_training = model.training
        model.eval()
        with torch.no_grad():
            for first in range(0, data.n_sequences, rows):
                batch = data.select(torch.arange(first, min(first + rows, data.n_sequences)))
                result = self._filter(view, batch, n_samples, generator)
                total += float(result.log_likelihood.sum())
        model.train(was_training)
        return total / data.n_steps

    def _data(
        self,
        view: RecurrentModel,
        inputs: SequenceData,
        targets: SequenceData,
        target_precisions: SequenceData | None = None,
        prefix: str = "",
    ) -> PaddedSequences:
        ref = view.net.log_std
        return pad_sequences(
            inputs,
            targets,
            target_precisions,
            view.input_shape,
            view.net.output_dim,
            ref.dtype,
            ref.device,
            prefix,
        )

