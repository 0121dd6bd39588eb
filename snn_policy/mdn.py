"""Mixture density network (Bishop 1994): today's standard multi-modal regression baseline."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from snn_policy.checks import check_positive_int
from snn_policy.components import Components
from snn_policy.gaussian import covariance_factors, covariance_scale_tril
from snn_policy.layers import check_activation
from snn_policy.mixture import ConditionalGaussianMixture
from snn_policy.network import (
    DIAGONAL,
    FULL,
    LOG_STD_MAX,
    LOG_STD_MIN,
    PREDICTED,
    check_output_covariance,
    check_output_std,
    hybrid_layers,
    register_log_std,
    zero_linear,
)


class MDN(ConditionalGaussianMixture):
    """Deterministic hidden layers feeding a K-component Gaussian mixture head.

    p(y|x) = sum_k pi_k(x) N(y; mu_k(x), Sigma_k(x)), with Sigma_k(x) = diag(std_k(x))^2 (or
    full, ``output_covariance``) and the mixing weights from a softmax. Trained by
    :class:`~snn_policy.EMTrainer` like the SNN: its K components are always enumerated, so the
    E-step is the exact posterior over components and the M-step gradient is exactly the
    gradient of the log-likelihood (maximum likelihood).

    Args:
        input_dim: dimension of x.
        output_dim: dimension d of y.
        hidden_sizes: units per hidden layer (all deterministic), e.g. ``(20, 15)``.
        n_components: K, the number of mixture components.
        activation: ``"sigmoid"``, ``"tanh"`` or ``"relu"``.
        output_std: ``"predicted"`` (one std per component and dimension, a function of x,
            log std clamped to [-7, 5]), ``"learned"`` (state-independent, shared by the
            components) or a fixed float. Data with per-sample precisions
            (``target_precisions``) replaces it in the likelihood; the trainers then set a
            predicted or learned std from the targets' covariances after training, the same
            for every input and component (:meth:`set_output_covariance`), so that :meth:`sample`
            and :meth:`mixture` use a std fitted to the data, never the initial one.
        log_std_init: initial log std (the bias of the predicted log std, or the learned
            parameter).
        output_covariance: ``"diagonal"`` or ``"full"``: ``Sigma_k = L_k L_k^T`` with
            ``L_k = diag(std_k) (I + U_k)``, U_k strictly lower triangular
            (:func:`~snn_policy.gaussian.covariance_scale_tril`): a head per component with a
            predicted std, one parameter shared by the components with a learned one, both
            starting at zero (a diagonal covariance); :meth:`set_output_covariance` sets them
            from the targets' mean covariance after training with precisions.
            :meth:`mixture` refuses it; :meth:`mixture_distribution` has it.
    """

    log_std: torch.Tensor

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        hidden_sizes: Sequence[int],
        n_components: int,
        activation: str = "sigmoid",
        output_std: float | str = PREDICTED,
        log_std_init: float = 0.0,
        output_covariance: str = DIAGONAL,
    ) -> None:
        super().__init__(input_dim, output_dim)
        self.hidden_sizes = tuple(check_positive_int(n, "hidden size") for n in hidden_sizes)
        if len(self.hidden_sizes) == 0:
            raise ValueError("hidden_sizes must be non-empty")
        self.n_components = check_positive_int(n_components, "n_components")
        self.activation = check_activation(activation)
        self.output_std = check_output_std(output_std)
        self.output_covariance = check_output_covariance(output_covariance, self.output_std)
        self.log_std_init = float(log_std_init)
        self.layers = hybrid_layers(self.input_dim, self.hidden_sizes,
                                    (0,) * len(self.hidden_sizes), self.activation)
        k, d, width = self.n_components, self.output_dim, self.hidden_sizes[-1]
        self.logits = nn.Linear(width, k)
        self.means = nn.Linear(width, k * d)
        if self.output_std == PREDICTED:
            self.log_stds = nn.Linear(width, k * d)
            nn.init.constant_(self.log_stds.bias, self.log_std_init)
        else:
            register_log_std(self, d, self.output_std, self.log_std_init)
        entries = d * (d - 1) // 2
        self.trils: nn.Linear | None = None
        self.tril: nn.Parameter | None = None
        if self.output_covariance == FULL and self.output_std == PREDICTED:
            self.trils = zero_linear(width, k * entries)
        elif self.output_covariance == FULL:
            self.tril = nn.Parameter(torch.zeros(entries))

    @property
    def stochastic(self) -> bool:
        """Whether there is more than one component."""
        return self.n_components > 1

    def learned_log_std(self) -> nn.Parameter | None:
        """The shared output log std if ``output_std="learned"``, else None."""
        log_std = getattr(self, "log_std", None)
        return log_std if isinstance(log_std, nn.Parameter) else None

    @torch.no_grad()
    def set_output_std(self, log_std: torch.Tensor) -> None:
        """Make the std ``exp(log_std)`` ``(d,)`` for every input and component.

        A predicted std's head gets zero weights and ``log_std`` as every component's bias; a
        learned one is set; a fixed one stays (see
        `snn_policy.ConditionalGaussianMixture.set_output_std`). A full covariance's factors
        are zeroed.
        """
        if self.trils is not None:
            self.trils.weight.zero_()
            self.trils.bias.zero_()
        if self.tril is not None:
            self.tril.zero_()
        if self.output_std == PREDICTED:
            self.log_stds.weight.zero_()
            self.log_stds.bias.copy_(log_std.repeat(self.n_components))
        else:
            super().set_output_std(log_std)

    @torch.no_grad()
    def set_output_covariance(self, covariance: torch.Tensor) -> None:
        """Make the covariance ``covariance`` ``(d, d)`` for every input and component.

        A diagonal MDN takes the square roots of its diagonal as its std; a full one its
        Cholesky factor (:func:`~snn_policy.gaussian.covariance_factors`), as every
        component's bias with zero weights, or as the shared parameter.
        """
        if self.output_covariance != FULL:
            super().set_output_covariance(covariance)
            return
        log_std, entries = covariance_factors(covariance)
        self.set_output_std(log_std)
        if self.trils is not None:
            self.trils.bias.copy_(entries.repeat(self.n_components))
        if self.tril is not None:
            self.tril.copy_(entries)

    def initialize_output(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator
    ) -> None:
        """Keep PyTorch's initialization: the components' own stds break their symmetry.

        Args:
            mean: the targets' mean (unused).
            std: the targets' std (unused).
            generator: unused.
        """

    def _components(
        self, inputs: torch.Tensor, n_samples: int | None, generator: torch.Generator | None
    ) -> Components:
        """All K components (``n_samples`` is ignored: enumeration is always exact here)."""
        hidden = inputs
        for layer in self.layers:
            hidden = layer(hidden)[0]
        batch, k, d = inputs.shape[0], self.n_components, self.output_dim
        log_prior = torch.log_softmax(self.logits(hidden), dim=-1).transpose(0, 1)
        means = self.means(hidden).reshape(batch, k, d).transpose(0, 1)
        if self.output_std == PREDICTED:
            raw = self.log_stds(hidden).reshape(batch, k, d).transpose(0, 1)
            log_std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX)
        else:
            log_std = self.log_std
        scale_tril = None
        if self.trils is not None:
            entries = self.trils(hidden).reshape(batch, k, -1).transpose(0, 1)
            scale_tril = covariance_scale_tril(log_std, entries)
        elif self.tril is not None:
            scale_tril = covariance_scale_tril(log_std, self.tril)
        return Components(means, log_std, log_prior, exhaustive=True, scale_tril=scale_tril)
