"""Sequential Monte Carlo over the stochastic units of a recurrent SNN (the paper's Section 3.3).

For a batch of sequences (x_{0:T}, u_{0:T}) the filter rolls S particles h^i through time
together, the particle index a leading tensor dimension:

- proposal q_t = p(h_t | h_{t-1}, x_t), the network's own forward pass (h_{t-1} carries the
  whole history h_{0:t-1});
- incremental weight zeta_t^i = p(u_t | h_t^i, x_t), and normalized log weights
  log w_t^i = log w_{t-1}^i + log zeta_t^i - logsumexp_j(...), all in log space;
- SIR: before step t the particles are resampled (systematic resampling, one uniform per
  sequence) where the effective sample size 1 / sum_i (w^i)^2 is below a threshold; each
  survivor takes its ancestor's state *and* its ancestor's accumulated log p(u, h), so that
  at the end every particle holds the full sum over t of log p(u_t | h_{0:t}, x_{0:t}) +
  log p(h_t | h_{0:t-1}, x_{0:t}) of its lineage (differentiable, for the M-step);
- the log-likelihood estimate log p(u_{0:T} | x_{0:T}) = sum_t logsumexp_i(log w_{t-1}^i +
  log zeta_t^i), whose exponential is unbiased for any resampling schedule.

``n_samples=None`` instead enumerates every stochastic path h_{0:T} (2^(kT) of them, k units
per step) as the particles: log p(u|x) is then exact and the final weights are the exact
posterior p(h_{0:T} | u_{0:T}, x_{0:T}).

Path codes: particle paths are numbered like the enumeration: unit j of step t is bit
t * k + j of the code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import torch

from snn_policy.gaussian import log_normalizer, whiten
from snn_policy.normalization import InputNormalizer

NEVER, ALWAYS = "never", "always"
Resample = str | float


def resample_threshold(resample: Resample) -> float:
    """The ESS fraction below which particles are resampled.

    Args:
        resample: ``"never"`` (plain SIS: 0), ``"always"`` (every step: inf), or a float in
            (0, 1]: resample a sequence's particles when ESS < resample * M.

    Raises:
        ValueError: any other value.
    """
    if resample == NEVER:
        return 0.0
    if resample == ALWAYS:
        return math.inf
    if isinstance(resample, str) or isinstance(resample, bool) or not 0 < resample <= 1:
        raise ValueError(
            f"resample must be 'never', 'always' or an ESS fraction in (0, 1], got {resample!r}"
        )
    return float(resample)


def effective_sample_size(log_weights: torch.Tensor) -> torch.Tensor:
    """1 / sum_i w_i^2 for normalized log weights ``(S, B)``; shape ``(B,)``."""
    return torch.exp(-torch.logsumexp(2.0 * log_weights, dim=0))


def _reweight(
    log_weights: torch.Tensor, log_increments: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Multiply normalized weights ``(S, B)`` by incremental weights and renormalize.

    Returns:
        The new normalized log weights ``(S, B)``, log sum_i w_i zeta_i ``(B,)`` (the
        step's log-likelihood increment) and the new effective sample size ``(B,)``; one
        max-shifted exponential serves all three.
    """
    scores = log_weights + log_increments
    top = scores.amax(dim=0)
    shifted = torch.exp(scores - top)
    total = shifted.sum(dim=0)
    log_total = torch.log(total)
    ess = total.square() / shifted.square().sum(dim=0)
    return scores - (top + log_total), top + log_total, ess


def systematic_resample(log_weights: torch.Tensor, uniforms: torch.Tensor) -> torch.Tensor:
    """Ancestor indices by systematic resampling, one uniform per sequence.

    Particle i is copied floor(S w_i) or ceil(S w_i) times (lower variance than multinomial
    resampling).

    Args:
        log_weights: normalized log weights ``(S, B)``.
        uniforms: ``(B,)`` in [0, 1).

    Returns:
        Ancestor indices ``(S, B)`` (long).
    """
    n = log_weights.shape[0]
    cdf = torch.softmax(log_weights, dim=0).transpose(0, 1).cumsum(dim=1)
    positions = (uniforms[:, None] + torch.arange(n, device=cdf.device, dtype=cdf.dtype)) / n
    index = torch.searchsorted(cdf.contiguous(), positions, right=True)
    return index.clamp_(max=n - 1).transpose(0, 1)


@dataclass(frozen=True)
class ParticleCarry:
    """The particle system at the end of a window, to continue the next one (all detached).

    Attributes:
        state: particle states ``(S, B, state_dim)``.
        log_weights: normalized log weights ``(S, B)``.
        log_likelihood: the running estimate of log p(u_{0:t} | x_{0:t}), ``(B,)``.
    """

    state: torch.Tensor
    log_weights: torch.Tensor
    log_likelihood: torch.Tensor


@dataclass(frozen=True)
class ParticleFilterResult:
    """Output of :func:`particle_filter` for B sequences and S particles (or paths).

    Attributes:
        log_joint: per final particle, the sum over the (unmasked) steps of its lineage of
            log p(u_t | h_{0:t}, x_{0:t}) + log p(h_t | h_{0:t-1}, x_{0:t}), ``(S, B)``,
            differentiable in the network parameters.
        log_weights: normalized final log weights ``(S, B)`` (logsumexp over S is 0),
            detached: the importance weights w_T^i, or the exact path posterior.
        log_likelihood: log p(u_{0:T} | x_{0:T}) per sequence, ``(B,)``: the SMC estimate
            (detached), or exact and differentiable when ``exhaustive``.
        carry: the final particle system, for a following window.
        n_resampled: number of resampling steps per sequence, ``(B,)``.
        exhaustive: whether the particles are every path (exact enumeration).
        paths: with ``track_paths``: the 0/1 stochastic states of each final particle's
            lineage, ``(S, B, T, k)``; else None.
        means: with ``track_means``: the Gaussian means of each final particle's lineage,
            ``(S, B, T, d)``; else None.
    """

    log_joint: torch.Tensor
    log_weights: torch.Tensor
    log_likelihood: torch.Tensor
    carry: ParticleCarry
    n_resampled: torch.Tensor
    exhaustive: bool
    paths: torch.Tensor | None = None
    means: torch.Tensor | None = None

    def surrogate(self) -> torch.Tensor:
        """The M-step objective sum_i w_T^i log p(u, h^i | x) per sequence, ``(B,)``."""
        return (self.log_weights.exp() * self.log_joint).sum(dim=0)

    def path_codes(self) -> torch.Tensor:
        """Integer code of each particle's path (see the module docs), ``(S, B)``.

        Raises:
            ValueError: if the paths were not tracked.
        """
        if self.paths is None:
            raise ValueError("path codes need particle_filter(..., track_paths=True)")
        s, b, t, k = self.paths.shape
        bits = self.paths.reshape(s, b, t * k).long()
        return (bits << torch.arange(t * k, device=bits.device)).sum(dim=-1)


class ParticleModel(Protocol):
    """What the filter needs of a recurrent network (:class:`~snn_policy.RecurrentSNN`)."""

    input_normalizer: InputNormalizer
    log_std: torch.Tensor

    @property
    def n_stochastic(self) -> int:
        """k, the Bernoulli units sampled per step."""

    def initial_state(self, batch_size: int) -> torch.Tensor:
        """The state before t = 0, ``(batch_size, state_dim)``."""

    def path_configurations(self, steps: int) -> torch.Tensor:
        """Every stochastic path of ``steps`` steps, ``(2^(k steps), k steps)``."""

    def project_inputs(self, inputs: torch.Tensor) -> torch.Tensor:
        """The first layer's input projection of normalized inputs ``(..., input_dim)``."""

    def transition(self, projected: torch.Tensor, state: torch.Tensor,
                   values: torch.Tensor | None = None, uniforms: torch.Tensor | None = None,
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """New state ``(S, B, state_dim)``, means ``(S, B, d)`` and log p(h_t | ...) ``(S, B)``."""

    def stochastic_states(self, state: torch.Tensor) -> torch.Tensor:
        """The 0/1 Bernoulli states inside a state, ``(..., k)``."""


@dataclass(frozen=True)
class _Draws:
    """The filter's randomness: every path enumerated, or every particle's draws up front.

    Attributes:
        exhaustive: every path is enumerated (no particles, no resampling).
        n: the number of paths or particles.
        values: every path's stochastic states, ``(n, 1, T, k)``, when exhaustive.
        uniforms: the proposals' uniforms, ``(T, n, B, k)``, when sampling.
        resample_uniforms: systematic resampling's uniform per step and sequence, ``(T, B)``,
            when sampling with resampling.
    """

    exhaustive: bool
    n: int
    values: torch.Tensor | None = None
    uniforms: torch.Tensor | None = None
    resample_uniforms: torch.Tensor | None = None

    @classmethod
    def make(cls, net: ParticleModel, batch: int, steps: int, n_samples: int | None,
             threshold: float, generator: torch.Generator | None, carry: ParticleCarry | None,
             dtype: torch.dtype, device: torch.device) -> _Draws:
        """Enumerate when ``n_samples`` is None or ``net`` has no stochastic units; else draw."""
        k = net.n_stochastic
        if n_samples is None or k == 0:
            if carry is not None:
                raise ValueError("exact enumeration covers whole sequences; it cannot carry "
                                 "state")
            codes = net.path_configurations(steps)  # (S, steps * k)
            return cls(True, codes.shape[0], values=codes.reshape(codes.shape[0], 1, steps, k))
        uniforms = torch.rand((steps, n_samples, batch, k), generator=generator, dtype=dtype,
                              device=device)
        resample_uniforms = torch.rand((steps, batch), generator=generator, dtype=dtype,
                                       device=device) if threshold > 0 else None
        return cls(False, n_samples, uniforms=uniforms, resample_uniforms=resample_uniforms)

    def at(self, t: int) -> dict[str, torch.Tensor | None]:
        """Step ``t``'s draws, as ``ParticleModel.transition``'s keyword arguments."""
        return {"values": None if self.values is None else self.values[:, :, t],
                "uniforms": None if self.uniforms is None else self.uniforms[t]}


def _whitened_targets(net: ParticleModel, targets: torch.Tensor, factor: torch.Tensor | None,
                      mask: torch.Tensor
                      ) -> tuple[bool, Sequence[torch.Tensor], torch.Tensor, list[torch.Tensor]]:
    """The likelihood's pieces that do not depend on the particles, computed once.

    log p(u_t | h_t) = -|z_t|^2 / 2 + c_t with z_t = W_t u_t - W_t mu_t (W_t^T W_t = P_t).
    The constants c_t are the same for every particle: they leave the weights unchanged and
    enter each sum once.

    Returns:
        Whether the factors are full matrices, each step's factor W_t, the constants c_t
        ``(B, T)``, and each step's whitened targets W_t u_t ``(B, d)``.
    """
    batch, steps = mask.shape
    if factor is None:
        full, scale = False, torch.exp(-net.log_std)  # the model's std: a diagonal factor
        step_factors: Sequence[torch.Tensor] = [scale] * steps
    else:
        full, scale = factor.ndim == 4, factor
        step_factors = factor.unbind(1)
    constants = torch.broadcast_to(log_normalizer(scale, full), (batch, steps))
    return full, step_factors, constants, list(whiten(targets, scale, full).unbind(1))


def _enumerated_totals(log_joint: torch.Tensor, mask: torch.Tensor, k: int, dtype: torch.dtype
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact enumeration's log-likelihood per sequence ``(B,)`` and paths' log-weights.

    Paths that differ only on padded steps are copies of one another (those steps count
    neither likelihood nor prior): 2^(k * padding) copies of each real path.
    """
    copies = (mask.shape[1] - mask.sum(dim=1)).to(dtype) * (k * math.log(2.0))
    return (torch.logsumexp(log_joint, dim=0) - copies,
            torch.log_softmax(log_joint.detach(), dim=0))


def particle_filter(net: ParticleModel, inputs: torch.Tensor, targets: torch.Tensor,
                    factor: torch.Tensor | None, mask: torch.Tensor, n_samples: int | None,
                    threshold: float, generator: torch.Generator | None = None,
                    carry: ParticleCarry | None = None, track_paths: bool = False,
                    track_means: bool = False) -> ParticleFilterResult:
    """Run SIS/SIR (or exact enumeration) of ``net`` over validated, padded sequences.

    Args:
        net: the recurrent SNN.
        inputs: network inputs before its input normalization, ``(B, T, input_dim)``.
        targets: ``(B, T, d)``.
        factor: per-step precision factors ``(B, T, d, d)`` or ``(B, T, d)``, or None.
        mask: ``(B, T)`` boolean, True on real steps (padding at the end only).
        n_samples: particles M, or None to enumerate every path.
        threshold: ESS fraction for resampling (see :func:`resample_threshold`).
        generator: source of the proposal and resampling draws.
        carry: the particle system of a previous window (sampled filtering only).
        track_paths: keep each particle's stochastic states (for inspection and tests).
        track_means: keep each particle's Gaussian means (for the output std's M-step).
    """
    batch, steps = mask.shape
    k = net.n_stochastic
    dtype, device = targets.dtype, targets.device
    draws = _Draws.make(net, batch, steps, n_samples, threshold, generator, carry, dtype, device)
    exhaustive, n = draws.exhaustive, draws.n
    state = net.initial_state(batch)[None] if carry is None else carry.state
    log_weights = inputs.new_full((n, batch), -math.log(n)) if carry is None else carry.log_weights
    log_likelihood = inputs.new_zeros(batch) if carry is None else carry.log_likelihood
    n_resampled = torch.zeros(batch, dtype=torch.long, device=device)
    history: list[torch.Tensor] = []
    mean_history: list[torch.Tensor] = []
    particles = torch.arange(n, device=device)[:, None]
    rows = torch.arange(batch, device=device)
    padded = not bool(mask.all())
    ess = effective_sample_size(log_weights)
    full, step_factors, constants, white_targets = _whitened_targets(net, targets, factor, mask)
    projected = net.project_inputs(net.input_normalizer(inputs)).unbind(1)
    real_steps = mask.unbind(1)
    log_joint = torch.where(mask, constants, 0.0).sum(dim=1).expand(n, batch)
    if not exhaustive:
        log_likelihood = log_likelihood + log_joint[0].detach()
    for t in range(steps):
        real = real_steps[t]
        if draws.resample_uniforms is not None and (t > 0 or carry is not None):
            need = real if math.isinf(threshold) else real & (ess < threshold * n)
            if bool(need.any()):
                ancestors = systematic_resample(log_weights, draws.resample_uniforms[t])
                ancestors = torch.where(need[None], ancestors, particles)
                state = state.expand(n, -1, -1)[ancestors, rows]
                log_joint = log_joint[ancestors, rows]
                history = [h[ancestors, rows] for h in history]
                mean_history = [m[ancestors, rows] for m in mean_history]
                log_weights = torch.where(need[None], -math.log(n), log_weights)
                n_resampled = n_resampled + need
        state, means, log_prior = net.transition(projected[t], state, **draws.at(t))
        z = white_targets[t] - whiten(means, step_factors[t], full)
        log_lik = -0.5 * z.square().sum(dim=-1)
        if padded:
            log_lik = torch.where(real[None], log_lik, 0.0)
            log_prior = torch.where(real[None], log_prior, 0.0)
        log_joint = log_joint + log_lik + log_prior
        if track_paths:
            history.append(net.stochastic_states(state).expand(n, batch, k))
        if track_means:
            mean_history.append(means.expand(n, batch, means.shape[-1]))
        if not exhaustive:
            log_weights, increment, ess = _reweight(log_weights, log_lik.detach())
            log_likelihood = log_likelihood + increment
    if exhaustive:
        log_likelihood, log_weights = _enumerated_totals(log_joint, mask, k, dtype)
    return ParticleFilterResult(
        log_joint=log_joint, log_weights=log_weights,
        log_likelihood=log_likelihood if exhaustive else log_likelihood.detach(),
        carry=ParticleCarry(state.detach().expand(n, -1, -1), log_weights,
                            log_likelihood.detach()),
        n_resampled=n_resampled, exhaustive=exhaustive,
        paths=torch.stack(history, dim=2) if track_paths else None,
        means=torch.stack(mean_history, dim=2) if track_means else None)
