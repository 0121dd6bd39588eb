"""Generalized EM with importance sampling (the paper's Section 3.2-3.4, feed-forward case).

For each data point (x, y) and S hidden configurations h_s of the model (see
:mod:`snn_policy.components`):

- E-step: weights w_s proportional to p(y|h_s, x) for samples h_s ~ p(h|x) (self-normalized
  importance sampling with the prior as proposal), or the exact posterior p(h_s|x, y) when the
  configurations are enumerated; computed in log space and held constant.
- M-step: one Adam step on the mean over the batch of the surrogate
  sum_s w_s [log p(y|h_s, x) + log p(h_s|x)].

With exact weights the surrogate's gradient equals the gradient of log p(y|x) (Fisher's
identity), so ``exact=True`` is exact gradient ascent on the marginal log-likelihood, and an
MDN or a deterministic network (whose configurations are always enumerated) is trained by
maximum likelihood through the same code.

Weight decay is decoupled (AdamW): every step multiplies each weight matrix by
(1 - lr * weight_decay). Biases and log standard deviations are not decayed.
"""


from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from snn_policy.adapters import EMModel, as_em_model
from snn_policy.annealing import DEFAULT_ANNEALING, OutputAnnealing, annealed_factor
from snn_policy.checks import ArrayLike, as_tensor
from snn_policy.collapse import spread_indices
from snn_policy.components import chunked_log_marginal
from snn_policy.gaussian import precision_factor, whiten
from snn_policy.network import BERNOULLI_FAN_OUT_STD
from snn_policy.optimization import gradient_step
from snn_policy.training import BatchObjective, Trainer


class PointData(NamedTuple):
    """Validated training data, one row per data point.

    Attributes:
        x: inputs ``(N, *input_shape)``.
        y: targets ``(N, d)``.
        factor: precision factors ``(N, d, d)`` or ``(N, d)``, or None.
    """

    x: torch.Tensor
    y: torch.Tensor
    factor: torch.Tensor | None


class EMTrainer(Trainer[EMModel, PointData]):
    """Trains an SNN, MDN, SNNPolicy or SB3 Gaussian policy by generalized EM.

    ``fit(model, inputs, targets, target_precisions, epochs, ...)`` takes ``model`` an
    :class:`~snn_policy.SNN`, :class:`~snn_policy.MDN`, :class:`~snn_policy.SNNPolicy` or SB3
    ``ActorCriticPolicy`` with a DiagGaussian action distribution (its actor is fitted,
    observations to actions); ``inputs`` ``(N, *input_shape)`` (inputs, or observations),
    ``targets`` ``(N, output_dim)`` (outputs, or actions) and ``target_precisions``
    ``(N, d, d)`` or ``(N, d)``; see :meth:`~snn_policy.training.Trainer.fit`.

    Args:
        n_samples: M, the importance samples per data point of the E-step.
        lr: Adam(W) learning rate.
        weight_decay: decoupled weight decay of the weight matrices (see module docs).
        batch_size: data points per M-step.
        exact: enumerate all 2^k configurations instead of sampling (exact EM; k small).
        seed: seed of the shuffles and hidden-unit samples; None draws one from torch's
            global generator (recorded in the history).
        device: device to train on; ``fit`` moves the model there.
        max_grad_norm: clip the gradient norm to this (None: no clipping).
        validation_samples: M of the held-out log-likelihood estimate; None evaluates it
            exactly by enumeration.
        annealing: the deterministic annealing of the likelihood's scale
            (:class:`~snn_policy.annealing.OutputAnnealing`; None: none).
        init_output: start the output layer from the targets (see
            :class:`~snn_policy.training.Trainer`).
        lr_schedule, fan_out_std: the learning-rate schedule (``"cosine"`` or ``"constant"``)
            and the Bernoulli fan-out's std (None: PyTorch's initialization), as in
            :class:`~snn_policy.training.Trainer`.
    """

    def __init__(
        self,
        n_samples: int = 30,
        lr: float = 3e-3,
        weight_decay: float = 0.0,
        batch_size: int = 100,
        exact: bool = False,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        max_grad_norm: float | None = 10.0,
        validation_samples: int | None = None,
        annealing: OutputAnnealing | None = DEFAULT_ANNEALING,
        init_output: bool = True,
        lr_schedule: str = "cosine",
        fan_out_std: float | None = BERNOULLI_FAN_OUT_STD,
    ) -> None:
        super().__init__(n_samples, lr, weight_decay, batch_size, exact, seed, device,
                         max_grad_norm, validation_samples, annealing, init_output,
                         lr_schedule, fan_out_std)

    def _view(self, model: nn.Module) -> EMModel:
        return as_em_model(model)

    def _n_points(self, data: PointData) -> int:
        return int(data.x.shape[0])

    def _spread(self, data: PointData, n: int) -> PointData:
        rows = spread_indices(data.x.shape[0], n, data.x.device)
        return PointData(data.x[rows], data.y[rows],
                         None if data.factor is None else data.factor[rows])

    def _flat_inputs(self, data: PointData) -> torch.Tensor:
        return data.x.reshape(data.x.shape[0], -1)

    def _targets(self, data: PointData) -> torch.Tensor:
        return data.y

    _flat_targets = _targets

    def _flat_factor(self, data: PointData) -> torch.Tensor:
        assert data.factor is not None  # called only with precisions
        return data.factor

    def _with_factor(self, data: PointData, factor: torch.Tensor) -> PointData:
        return data._replace(factor=factor)

    def _release(self, view: EMModel, data: PointData, scale: torch.Tensor,
                 generator: torch.Generator) -> float:
        """End the annealing with two maximum-likelihood M-steps in closed form.

        Given the configurations' current means and the posteriors of the last annealed
        scale: a learned std is set to the posterior-weighted root mean square residual per
        output dimension (its maximum-likelihood value while a predicted std's head and a
        full covariance's factor are zero, as ``init_output`` starts them), and, with
        precisions, their scale c to
        ``N d / sum_i sum_s w_is r_is' P_i r_is`` (the temperature at which the targets'
        own covariances fit the residuals; the controllers' covariances of guided policy
        search are exploration noise, wider than the spread of their mean actions).

        Returns:
            The fitted precision scale c (1 without precisions).
        """
        log_std = view.learned_log_std()
        factor = annealed_factor(data.factor, scale, data.y.shape)
        squares = torch.zeros_like(scale)
        mahalanobis = torch.zeros((), dtype=scale.dtype, device=scale.device)
        with torch.no_grad():
            for first in range(0, data.x.shape[0], self.batch_size):
                rows = slice(first, first + self.batch_size)
                comps = view.components(data.x[rows], None if self.exact else self.n_samples,
                                        generator)
                weights = comps.posterior_weights(comps.log_likelihoods(data.y[rows],
                                                                        factor[rows]))
                residual = data.y[rows] - comps.means  # (S, b, d)
                squares += (weights[..., None] * residual.square()).sum((0, 1))
                if data.factor is not None:
                    white = whiten(residual, data.factor[rows], data.factor.ndim == 3)
                    mahalanobis += (weights * white.square().sum(-1)).sum()
            if log_std is not None:
                log_std.copy_(0.5 * torch.log(squares / data.x.shape[0]))
        if data.factor is None:
            return 1.0
        return float(data.y.numel() / mahalanobis.clamp_min(1e-30))

    def _parameters(self, view: EMModel, model: nn.Module) -> list[nn.Parameter]:
        return view.trainable_parameters()

    def _epoch(self, view: EMModel, optimizer: torch.optim.Optimizer, data: PointData,
               generator: torch.Generator) -> tuple[float, float]:
        """One pass of E- and M-steps over shuffled minibatches.

        Returns:
            The mean surrogate and the mean log-likelihood estimate per data point.
        """
        n = data.x.shape[0]
        order = torch.randperm(n, generator=generator, device=data.x.device)
        total_objective = total_log_likelihood = 0.0
        for first in range(0, n, self.batch_size):
            index = order[first : first + self.batch_size]
            batch = PointData(data.x[index], data.y[index],
                              None if data.factor is None else data.factor[index])
            result = self._objective(view, batch, generator)
            gradient_step(optimizer, -result.surrogate.mean(), self.max_grad_norm)
            total_objective += float(result.surrogate.detach().sum())
            total_log_likelihood += float(result.log_likelihood.sum())
        return total_objective / n, total_log_likelihood / n

    def _objective(
        self, em: EMModel, data: PointData, generator: torch.Generator | None
    ) -> BatchObjective:
        comps = em.components(data.x, None if self.exact else self.n_samples, generator)
        log_lik = comps.log_likelihoods(data.y, data.factor)
        weights = comps.posterior_weights(log_lik)
        surrogate = (weights * (log_lik + comps.log_prior)).sum(dim=0)
        return BatchObjective(surrogate, comps.log_marginal(log_lik).detach())

    def _mean_log_likelihood(
        self, view: EMModel, model: nn.Module, data: PointData, seed: int
    ) -> float:
        """Held-out mean log p(y|x), with the same random numbers at every call."""
        generator = torch.Generator(device=data.x.device).manual_seed(seed)
        was_training = model.training
        model.eval()
        with torch.no_grad():
            values = chunked_log_marginal(
                lambda chunk: view.components(chunk, self.validation_samples, generator),
                data.x,
                data.y,
                data.factor,
            )
        model.train(was_training)
        return float(values.mean())

    def _data(
        self,
        view: EMModel,
        inputs: ArrayLike,
        targets: ArrayLike,
        target_precisions: ArrayLike | None = None,
        prefix: str = "",
    ) -> PointData:
        """Validated tensors on the model's device and dtype."""
        ref = next(iter(view.trainable_parameters()), None)
        dtype = torch.float32 if ref is None else ref.dtype
        device = self.device if ref is None else ref.device
        x = as_tensor(inputs, f"{prefix}inputs", view.input_shape, dtype, device)
        y = as_tensor(targets, f"{prefix}targets", (view.output_dim,), dtype, device, x.shape[0])
        factor = None
        if target_precisions is not None:
            factor = precision_factor(target_precisions, x.shape[0], view.output_dim, dtype,
                                      device)
        return PointData(x, y, factor)
