"""The hidden configurations of a conditional Gaussian mixture, and the quantities EM needs.

Every model the trainer fits (an :class:`~snn_policy.SNN`, an :class:`~snn_policy.MDN`, an SB3
Gaussian policy) describes p(y|x) = sum_h p(h|x) N(y; mu(x, h), Sigma(x, h)) through a set of
S candidate configurations h_1..h_S for each input of a batch:

- *exhaustive*: every configuration (all 2^k patterns of k Bernoulli units, all K components of
  an MDN, the single one of a deterministic network), with its exact log prior log p(h_s|x);
- *sampled*: S draws h_s ~ p(h|x) (the proposal of the paper's importance sampler).

From these, :class:`Components` gives the marginal log-likelihood (exact, or the importance
estimate log (1/S) sum_s p(y|h_s, x)) and the posterior weights of the E-step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from snn_policy.gaussian import gaussian_log_prob


@dataclass(frozen=True)
class Components:
    """S candidate hidden configurations for each of B inputs.

    Attributes:
        means: Gaussian means of the configurations, shape ``(S, B, d)``.
        log_std: log standard deviations, broadcastable to ``(S, B, d)`` (the model's own
            output noise; replaced by per-sample precisions when the data supplies them, as
            is ``scale_tril``).
        log_prior: log p(h_s|x), shape ``(S, B)``; differentiable (the M-step uses it).
        exhaustive: True if the S configurations are all of them (``log_prior`` then sums,
            in probability, to one over S); False if they are S samples from p(h|x).
        scale_tril: for a full covariance, its lower Cholesky factors, broadcastable to
            ``(S, B, d, d)``, with diagonal ``exp(log_std)``
            (:func:`~snn_policy.gaussian.covariance_scale_tril`); None for a diagonal one.
    """

    means: torch.Tensor
    log_std: torch.Tensor
    log_prior: torch.Tensor
    exhaustive: bool
    scale_tril: torch.Tensor | None = None

    def log_likelihoods(
        self, targets: torch.Tensor, factor: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Log p(y|h_s, x) for every configuration, shape ``(S, B)``.

        Args:
            targets: shape ``(B, d)``.
            factor: per-sample precision factors from
                :func:`~snn_policy.gaussian.precision_factor`, or None for the model's own
                covariance.
        """
        return gaussian_log_prob(targets, self.means, self.log_std, factor, self.scale_tril)

    def draw(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """One draw from each configuration's Gaussian, shape ``(S, B, d)``.

        Args:
            generator: source of the noise (default: torch's global generator).
        """
        eps = torch.randn(self.means.shape, generator=generator, dtype=self.means.dtype,
                          device=self.means.device)
        if self.scale_tril is None:
            return self.means + eps * torch.exp(self.log_std)
        return self.means + (self.scale_tril @ eps.unsqueeze(-1)).squeeze(-1)

    def select(self, index: torch.Tensor) -> Components:
        """The configurations ``index`` ``(n, B)`` of each input, as n sampled components.

        Args:
            index: for each of n draws and B inputs, a configuration in ``range(S)``.
        """
        n, batch = index.shape
        dim = self.means.shape[-1]

        def take(values: torch.Tensor, trailing: tuple[int, ...]) -> torch.Tensor:
            full = torch.broadcast_to(values, (self.means.shape[0], batch, *trailing))
            where = index.reshape(n, batch, *(1,) * len(trailing)).expand(n, batch, *trailing)
            return torch.gather(full, 0, where)

        scale_tril = None if self.scale_tril is None else take(self.scale_tril, (dim, dim))
        return Components(take(self.means, (dim,)), take(self.log_std, (dim,)),
                          take(self.log_prior, ()), exhaustive=False, scale_tril=scale_tril)

    def log_marginal(self, log_likelihoods: torch.Tensor) -> torch.Tensor:
        """Log p(y|x), shape ``(B,)``: exact if exhaustive, else the importance estimate.

        Args:
            log_likelihoods: output of :meth:`log_likelihoods`, shape ``(S, B)``.
        """
        if self.exhaustive:
            return torch.logsumexp(log_likelihoods + self.log_prior, dim=0)
        n = log_likelihoods.shape[0]
        return torch.logsumexp(log_likelihoods, dim=0) - math.log(n)

    def posterior_weights(self, log_likelihoods: torch.Tensor) -> torch.Tensor:
        """E-step weights, shape ``(S, B)``, summing to one over S, with no gradient.

        Exhaustive: the exact posterior p(h_s|x, y). Sampled (proposal p(h|x)): the
        self-normalized importance weights, proportional to p(y|h_s, x).

        Args:
            log_likelihoods: output of :meth:`log_likelihoods`, shape ``(S, B)``.
        """
        with torch.no_grad():
            scores = log_likelihoods + self.log_prior if self.exhaustive else log_likelihoods
            return torch.softmax(scores, dim=0)


def chunked_log_marginal(
    components: Callable[[torch.Tensor], Components],
    inputs: torch.Tensor,
    targets: torch.Tensor,
    factor: torch.Tensor | None = None,
    max_elements: int = 2**20,
) -> torch.Tensor:
    """Log p(y|x) for many points, evaluated in row chunks to bound memory.

    Args:
        components: maps an input chunk ``(b, *input_shape)`` to its :class:`Components`.
        inputs: shape ``(N, *input_shape)``.
        targets: shape ``(N, d)``.
        factor: per-sample precision factors for the N targets, or None.
        max_elements: bound on S * b, the configurations times rows held at once.

    Returns:
        Shape ``(N,)``, nats.
    """
    probe = components(inputs[:1])
    rows = max(1, max_elements // probe.means.shape[0])
    out = []
    for start in range(0, inputs.shape[0], rows):
        stop = start + rows
        comps = components(inputs[start:stop])
        chunk_factor = None if factor is None else factor[start:stop]
        out.append(comps.log_marginal(comps.log_likelihoods(targets[start:stop], chunk_factor)))
    return torch.cat(out)
