"""Base class of the networks that model p(y|x) as a Gaussian mixture over hidden configurations.

Subclasses (:class:`~snn_policy.SNN`, :class:`~snn_policy.MDN`) only say how to produce the
:class:`~snn_policy.components.Components` of a batch; likelihoods, exact mixtures, sampling and
the most probable prediction are shared here, all batched over inputs and samples.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import nn
from torch.distributions import (
    Categorical,
    Distribution,
    Independent,
    MixtureSameFamily,
    MultivariateNormal,
    Normal,
)

from snn_policy.checks import ArrayLike, as_tensor, check_positive_int
from snn_policy.components import Components, chunked_log_marginal
from snn_policy.gaussian import diagonal_log_std, precision_factor
from snn_policy.network import SavableNetwork
from snn_policy.normalization import InputNormalizer


class ConditionalGaussianMixture(SavableNetwork, ABC):
    """p(y|x) = sum_h p(h|x) N(y; mu(x, h), Sigma(x, h)), with input normalization.

    ``Sigma`` is ``diag(std(x, h))^2``, or a full covariance for a model with
    ``output_covariance="full"`` (:class:`~snn_policy.SNN`, :class:`~snn_policy.MDN`).

    Args:
        input_dim: dimension of x.
        output_dim: dimension d of y.
    """

    def __init__(self, input_dim: int, output_dim: int) -> None:
        super().__init__()
        self.input_dim = check_positive_int(input_dim, "input_dim")
        self.output_dim = check_positive_int(output_dim, "output_dim")
        self.input_normalizer = InputNormalizer(self.input_dim)

    @property
    def input_shape(self) -> tuple[int, ...]:
        """Shape of one input row, ``(input_dim,)``."""
        return (self.input_dim,)

    @property
    @abstractmethod
    def stochastic(self) -> bool:
        """Whether the model has more than one hidden configuration."""

    @abstractmethod
    def learned_log_std(self) -> nn.Parameter | None:
        """The learned state-independent output log std ``(d,)``, or None."""

    @torch.no_grad()
    def set_output_std(self, log_std: torch.Tensor) -> None:
        """Make a learned or predicted output std ``exp(log_std)`` for every input and config.

        After fitting with target precisions, under which the model's own std never enters
        the likelihood, the trainers set it from the targets' covariances through
        :meth:`set_output_covariance`. A fixed std (a float ``output_std``) stays as it is.

        Args:
            log_std: the log std per output dimension, ``(d,)``.
        """
        learned = self.learned_log_std()
        if learned is not None:
            learned.copy_(log_std)

    @torch.no_grad()
    def set_output_covariance(self, covariance: torch.Tensor) -> None:
        """Make the output covariance ``covariance`` ``(d, d)`` for every input and config.

        What the trainers call after fitting with target precisions, with the targets' mean
        covariance. A diagonal model takes the square roots of its diagonal as its std
        (:meth:`set_output_std`); a model with a full covariance takes its Cholesky factor.
        """
        self.set_output_std(diagonal_log_std(covariance))

    @abstractmethod
    def initialize_output(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator
    ) -> None:
        """Set the output layer from the targets' ``mean`` and ``std`` ``(d,)`` before EM."""

    def initialize_bernoulli_fan_out(self, generator: torch.Generator, std: float) -> None:
        """Nothing here: a network without Bernoulli units before its last layer has no fan-out.

        :class:`~snn_policy.SNN` draws it (``HybridNetwork.initialize_bernoulli_fan_out``).
        """

    @abstractmethod
    def _components(
        self, inputs: torch.Tensor, n_samples: int | None, generator: torch.Generator | None
    ) -> Components:
        """Components for already normalized ``inputs`` of shape ``(B, input_dim)``."""

    def components(
        self,
        inputs: ArrayLike,
        n_samples: int | None = None,
        generator: torch.Generator | None = None,
    ) -> Components:
        """Hidden configurations for a batch: all of them, or samples from p(h|x).

        Args:
            inputs: raw (unnormalized) inputs, shape ``(B, input_dim)``.
            n_samples: None for every configuration (exact), else the number of samples
                M drawn from p(h|x) (models whose configurations are few may enumerate anyway and
                say so with ``exhaustive=True``).
            generator: source of the random draws (default: torch's global generator).

        Returns:
            The :class:`~snn_policy.components.Components`, S configurations.
        """
        if n_samples is not None:
            check_positive_int(n_samples, "n_samples")
        return self._components(self.input_normalizer(self._inputs(inputs)), n_samples, generator)

    def log_likelihood(self, inputs: ArrayLike, targets: ArrayLike, n_samples: int | None = 100,
                       target_precisions: ArrayLike | None = None,
                       generator: torch.Generator | None = None) -> torch.Tensor:
        """Log p(y|x) per point, in nats (units of y as given).

        With ``n_samples=M``: the importance estimate log (1/M) sum_m p(y|h_m, x), h_m ~ p(h|x)
        (biased low for finite M, consistent as M grows). With ``n_samples=None``: exact, by
        enumerating every configuration. Rows are processed in chunks to bound memory.

        Args:
            inputs: shape ``(N, input_dim)``.
            targets: shape ``(N, output_dim)``.
            n_samples: M, or None for the exact value.
            target_precisions: per-sample precisions replacing the model's std:
                ``(N, d, d)`` or ``(N, d)`` (see :func:`~snn_policy.gaussian.precision_factor`).
            generator: source of the samples.

        Returns:
            Shape ``(N,)``.
        """
        x = self._inputs(inputs)
        y = self._targets(targets, x.shape[0])
        factor = None
        if target_precisions is not None:
            factor = precision_factor(
                target_precisions, y.shape[0], self.output_dim, y.dtype, y.device
            )
        return chunked_log_marginal(
            lambda chunk: self.components(chunk, n_samples, generator), x, y, factor
        )

    def mixture(self, inputs: ArrayLike) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The exact Gaussian mixture p(y|x) over all K configurations.

        Args:
            inputs: shape ``(B, input_dim)``.

        Returns:
            ``(log_weights, means, std)``: log p(h_k|x) ``(B, K)`` (logsumexp over K is 0),
            component means ``(B, K, d)`` and standard deviations ``(B, K, d)``.

        Raises:
            ValueError: the model has a full covariance, which a std per dimension does not
                describe; :meth:`mixture_distribution` has it.
        """
        comps = self.components(inputs, None)
        if comps.scale_tril is not None:
            raise ValueError("this model has a full output covariance; mixture() gives a std "
                             "per dimension only, use mixture_distribution()")
        shape = comps.means.shape
        std = torch.exp(torch.broadcast_to(comps.log_std, shape))
        return (
            comps.log_prior.transpose(0, 1),
            comps.means.transpose(0, 1),
            std.transpose(0, 1),
        )

    def mixture_distribution(self, inputs: ArrayLike) -> MixtureSameFamily:
        """The exact mixture p(y|x) over all K configurations, as a torch distribution.

        Its components are ``Independent(Normal)`` (diagonal) or ``MultivariateNormal`` (full
        covariance); it has batch shape ``(B,)`` and event shape ``(d,)``.

        Args:
            inputs: shape ``(B, input_dim)``.
        """
        comps = self.components(inputs, None)
        means = comps.means.transpose(0, 1)
        component: Distribution
        if comps.scale_tril is None:
            std = torch.exp(torch.broadcast_to(comps.log_std, comps.means.shape))
            component = Independent(Normal(means, std.transpose(0, 1)), 1)
        else:
            tril = torch.broadcast_to(comps.scale_tril, (*comps.means.shape, means.shape[-1]))
            component = MultivariateNormal(means, scale_tril=tril.transpose(0, 1))
        return MixtureSameFamily(Categorical(logits=comps.log_prior.transpose(0, 1)), component)

    def sample(
        self,
        inputs: ArrayLike,
        n: int = 1,
        generator: torch.Generator | None = None,
        noise: bool = True,
    ) -> torch.Tensor:
        """Draw y ~ p(y|x): first a hidden configuration h ~ p(h|x), then the Gaussian.

        Args:
            inputs: shape ``(B, input_dim)``.
            n: samples per input.
            generator: source of the random draws.
            noise: if False, return the mean of each sampled configuration (the chosen
                mode) without the Gaussian output noise.

        Returns:
            Shape ``(n, B, output_dim)``.
        """
        check_positive_int(n, "n")
        comps = self.components(inputs, n, generator)
        if comps.exhaustive:
            probs = comps.log_prior.transpose(0, 1).exp()
            index = torch.multinomial(probs, n, replacement=True, generator=generator)
            comps = comps.select(index.transpose(0, 1))
        return comps.draw(generator) if noise else comps.means

    def mode(self, inputs: ArrayLike) -> torch.Tensor:
        """Mean of the most probable hidden configuration argmax_h p(h|x).

        Args:
            inputs: shape ``(B, input_dim)``.

        Returns:
            Shape ``(B, output_dim)``.
        """
        comps = self.components(inputs, None)
        best = comps.log_prior.argmax(dim=0)
        index = best[None, :, None].expand(1, *comps.means.shape[1:])
        return torch.gather(comps.means, 0, index)[0]

    def forward(self, inputs: ArrayLike) -> torch.Tensor:
        """The deterministic prediction :meth:`mode`, shape ``(B, output_dim)``."""
        return self.mode(inputs)

    def set_input_normalization(self, mean: ArrayLike, std: ArrayLike) -> None:
        """Normalize inputs as (x - mean) / std from now on (saved in the state dict).

        Args:
            mean: shape ``(input_dim,)``.
            std: shape ``(input_dim,)``.
        """
        self.input_normalizer.set_statistics(mean, std)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """All parameters of the network (the EM trainer fits them all)."""
        return list(self.parameters())

    def _inputs(self, inputs: ArrayLike) -> torch.Tensor:
        ref = self.input_normalizer.mean
        return as_tensor(inputs, "inputs", (self.input_dim,), ref.dtype, ref.device)

    def _targets(self, targets: ArrayLike, n_rows: int) -> torch.Tensor:
        ref = self.input_normalizer.mean
        return as_tensor(targets, "targets", (self.output_dim,), ref.dtype, ref.device, n_rows)
