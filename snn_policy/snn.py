"""Hybrid stochastic feed-forward networks (SNN): the paper's Section 3.1."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from snn_policy.checks import ArrayLike
from snn_policy.components import Components
from snn_policy.mixture import ConditionalGaussianMixture
from snn_policy.network import (
    DEFAULT_ACTIVATION,
    DEFAULT_HIDDEN_SIZES,
    DEFAULT_OUTPUT_STD,
    DIAGONAL,
    HybridNetwork,
    bit_configurations,
)


class SNN(HybridNetwork, ConditionalGaussianMixture):
    """Feed-forward network with Bernoulli hidden units and a Gaussian output.

    Hidden layer l has ``hidden_sizes[l]`` units; the first ``stochastic_sizes[l]`` of them are
    Bernoulli(sigmoid(W h + b)), the rest ``activation(W h + b)``. A linear layer maps the last
    hidden layer to the mean of p(y|x, h) = N(mu(x, h), diag(std)^2), so p(y|x) is a mixture of
    up to 2^k Gaussians, k = sum(stochastic_sizes). Several stochastic layers are allowed: the
    firing probabilities of a later layer then depend on the states sampled before it, and
    log p(h|x) is the sum of the layers' Bernoulli log-probabilities.

    Architecture note: stochastic units in the last hidden layer reach the mean only through the
    linear output, so the configurations' means are f(x) + sum_j w_j h_j, additive offsets of
    one curve, whose weights cannot match every set of mode weights (three modes weighted 0.5,
    0.3 and 0.2 cannot be reached with two units; ``docs/em.md``); a deterministic layer after
    the stochastic units lets each configuration shape its own curve (the synthetic example
    uses hidden (32, 36, 32) with stochastic (0, 4, 0)).

    Stochastic units are numbered in layer order; configuration c of the exact enumeration sets
    unit j to bit j of c. Samples are a leading tensor dimension throughout; layers before the
    first stochastic layer are computed once per input.

    Args:
        input_dim: dimension of x.
        output_dim: dimension d of y.
        hidden_sizes: units per hidden layer (default ``(20, 15)``).
        stochastic_sizes: Bernoulli units per hidden layer (same length), e.g. ``(0, 2)``
            (the paper's); None: the default layout, three in the first layer
            (``snn_policy.network.DEFAULT_HIDDEN_SIZES``' comment says how it was chosen).
        activation: ``"tanh"`` (the default), ``"sigmoid"`` (the paper) or ``"relu"``, for
            the deterministic units.
        output_std: a float (fixed std of every output dimension, in y units),
            ``"learned"`` (one state-independent std per output dimension, a parameter: the
            paper's) or ``"predicted"`` (the default: a std per input, configuration and
            output dimension: the learned log std plus a linear head on the last hidden
            layer, starting at zero, clamped to [-7, 5]; with Bernoulli units before a
            deterministic layer each configuration then has its own std, as an MDN's
            components do). Data with
            per-sample precisions (``target_precisions``) replaces it in the likelihood; the
            trainers then set a learned std from the targets' covariances after training (a
            predicted std's head gets no gradient then and stays at zero), so
            :meth:`sample` and :meth:`mixture` always use a std fitted to the data (learned
            without precisions, set from them with), never the untouched initial value.
        log_std_init: initial log std when ``output_std`` is ``"learned"`` (or, for
            ``"predicted"``, of the part the head adds to).
        max_enumeration_bits: largest k for which exact enumeration (2^k configurations)
            is allowed; beyond it, exact methods raise ``ValueError``.
        output_covariance: ``"diagonal"`` (the default: independent output dimensions given
            the configuration) or ``"full"``: a covariance ``L L^T`` with
            ``L = diag(std) (I + U)``, U strictly lower triangular, learned (a parameter) with
            a learned std, and plus a linear head on the last hidden layer with a predicted
            one, both starting at zero (:func:`~snn_policy.gaussian.covariance_scale_tril`).
            With ``"predicted"`` each configuration then has its own full covariance, which
            stretches along data that are correlated, such as a ring, where a std per
            dimension widens across it (``docs/em.md``). Target precisions replace it in the
            likelihood, as they replace the std; after training with them it is set to
            their mean covariance, the same for every input and configuration
            (:meth:`set_output_covariance`). :meth:`mixture` refuses a full covariance (a std per
            dimension does not describe it); :meth:`mixture_distribution` has it.
    """

    log_std: torch.Tensor

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        hidden_sizes: Sequence[int] = DEFAULT_HIDDEN_SIZES,
        stochastic_sizes: Sequence[int] | None = None,
        activation: str = DEFAULT_ACTIVATION,
        output_std: float | str = DEFAULT_OUTPUT_STD,
        log_std_init: float = 0.0,
        max_enumeration_bits: int = 12,
        output_covariance: str = DIAGONAL,
    ) -> None:
        super().__init__(input_dim, output_dim)
        self._init_hybrid_layers(hidden_sizes, stochastic_sizes, activation, output_std,
                                  log_std_init, max_enumeration_bits, output_covariance)
        self._init_gaussian_output()

    @property
    def can_enumerate(self) -> bool:
        """Whether the 2^k configurations may be enumerated (k <= max_enumeration_bits)."""
        return self.n_stochastic <= self.max_enumeration_bits

    def configurations(self) -> torch.Tensor:
        """All 2^k states of the stochastic units, shape ``(2^k, k)``, row c = bits of c.

        Raises:
            ValueError: if k exceeds ``max_enumeration_bits``.
        """
        k = self.n_stochastic
        if not self.can_enumerate:
            raise ValueError(
                f"exact enumeration of the {k} stochastic units needs 2^{k} configurations, "
                f"above the limit max_enumeration_bits={self.max_enumeration_bits}; use an "
                "importance estimate (n_samples=M) or a larger max_enumeration_bits"
            )
        return bit_configurations(k, self.log_std)

    def components_from_uniforms(self, inputs: ArrayLike, uniforms: torch.Tensor) -> Components:
        """Sampled configurations h_m = [u_m < p(h|x)] from given uniforms (common random numbers).

        Unit j of a layer fires when its uniform is below its firing probability, so fixed
        uniforms make the samples a deterministic function of the parameters.

        Args:
            inputs: raw inputs, shape ``(B, input_dim)``.
            uniforms: shape ``(M, B, k)`` or ``(M, 1, k)`` (shared by all inputs), in [0, 1).

        Returns:
            M sampled (not exhaustive) components.
        """
        x = self.input_normalizer(self._inputs(inputs))
        return self._propagate(x, self.n_stochastic == 0, uniforms=uniforms)

    def mode(self, inputs: ArrayLike) -> torch.Tensor:
        """Mean of the most probable configuration, shape ``(B, output_dim)``.

        Exact (by enumeration) when k <= ``max_enumeration_bits``; otherwise each stochastic
        unit takes its more probable state in turn, layer by layer, which is exact for a single
        stochastic layer (its units are independent given x) and greedy for several.

        Args:
            inputs: shape ``(B, input_dim)``.
        """
        if self.can_enumerate:
            return super().mode(inputs)
        x = self.input_normalizer(self._inputs(inputs))
        half = torch.full((1, 1, self.n_stochastic), 0.5, dtype=x.dtype, device=x.device)
        return self._propagate(x, False, uniforms=half).means[0]

    def _components(
        self, inputs: torch.Tensor, n_samples: int | None, generator: torch.Generator | None
    ) -> Components:
        k = self.n_stochastic
        if k == 0:
            return self._propagate(inputs, True)
        if n_samples is None:
            return self._propagate(inputs, True, values=self.configurations()[:, None, :])
        uniforms = torch.rand(
            (n_samples, inputs.shape[0], k),
            generator=generator,
            dtype=inputs.dtype,
            device=inputs.device,
        )
        return self._propagate(inputs, False, uniforms=uniforms)

    def _propagate(self, inputs: torch.Tensor, exhaustive: bool,
                   values: torch.Tensor | None = None, uniforms: torch.Tensor | None = None
                   ) -> Components:
        """The components of given or uniform-driven states.

        Means are ``(S, B, d)``, log stds ``(d,)`` (or ``(S, B, d)`` when predicted), a full
        covariance's factors ``(d, d)`` (or ``(S, B, d, d)``), log p(h|x) ``(S, B)``.
        ``values`` / ``uniforms`` have shape ``(S, B or 1, k)``; with k = 0, S = 1.
        """
        out, log_prior = inputs, inputs.new_zeros(())
        states = self._layer_states(values, uniforms)
        for layer, (layer_values, layer_uniforms) in zip(self.hidden_layers, states, strict=True):
            out, log_prob = layer(out, values=layer_values, uniforms=layer_uniforms)
            log_prior = log_prior + log_prob
        if self.n_stochastic == 0:
            out, log_prior = out[None], log_prior[None]
        means, log_std = self.output(out), self._output_log_std(out)
        return Components(means, log_std, log_prior, exhaustive,
                          self._output_scale_tril(out, log_std))
