"""The action distribution of an SNN policy, as a Stable-Baselines3 ``Distribution``."""

from __future__ import annotations

import math
from typing import Any, TypeVar

import torch
from stable_baselines3.common.distributions import Distribution
from torch.distributions import MixtureSameFamily

from snn_policy.checks import check_positive_int
from snn_policy.snn import SNN

SelfSNNDistribution = TypeVar("SelfSNNDistribution", bound="SNNDistribution")


def sample_from_uniforms(snn: SNN, latent: torch.Tensor, uniforms: torch.Tensor) -> torch.Tensor:
    """Actions of the configurations h_j = [v_j < p(h_j = 1 | x)], plus Gaussian noise.

    Args:
        snn: the network.
        latent: its inputs, shape ``(B, snn.input_dim)``.
        uniforms: ``(B, k)``, one per row and Bernoulli unit, in [0, 1).

    Returns:
        Shape ``(B, d)``; the noise comes from torch's global generator.
    """
    components = snn.components_from_uniforms(
        latent, uniforms.to(device=latent.device, dtype=latent.dtype)[None])
    return components.draw()[0]


class SNNDistribution(Distribution):
    """Gaussian mixture over the stochastic configurations of an :class:`~snn_policy.SNN`.

    pi(u|x) = sum_h p(h|x) N(u; mu(x, h), Sigma(x, h)), Sigma diagonal or full (the SNN's
    ``output_covariance``). Two regimes, by the SNN's number k of
    Bernoulli units:

    - k <= ``snn.max_enumeration_bits``: the exact mixture over all 2^k configurations, a
      ``torch.distributions.MixtureSameFamily``. ``log_prob`` is exact and deterministic, so
      PPO's probability ratio is exactly one before an update.
    - larger k: ``log_prob`` is the importance estimate log (1/M) sum_m p(u|h_m, x) with
      M = ``log_prob_samples`` configurations h_m = [u_m < p(h|x)] driven by common random
      numbers u_m (fixed by ``crn_seed`` and shared by every row), so it is a deterministic
      function of the parameters and of (x, u) alone, and the ratio is one before an update.
      Its value is biased low (Jensen); its gradient is the paper's generalized-EM gradient
      sum_m w_m grad[log p(u|h_m, x) + log p(h_m|x)] with self-normalized weights w_m.

    ``sample()`` draws h ~ p(h|x), then u ~ N(mu(x, h), Sigma(x, h)); ``mode()`` is the mean of the
    most probable configuration. After :meth:`hold_uniforms` (an ``SNNPolicy``'s ``reset_noise``,
    which SB3's algorithms call with ``use_sde=True``), ``sample()`` takes each row's configuration
    from its held uniforms instead, h_j = [v_j < p(h_j = 1 | x)], so it changes only where a firing
    probability crosses its uniform; the Gaussian noise is drawn afresh. The held rows apply to
    batches of as many rows; other batch sizes sample afresh. ``entropy()`` returns None (no closed
    form; SB3's PPO/A2C then use -log_prob as a one-sample estimate); :meth:`entropy_bounds` gives
    exact bounds. ``exact_mixture`` holds the ``MixtureSameFamily`` in the first regime and is None
    in the second.

    Args:
        action_dim: dimension of the action.
        log_prob_samples: M for the estimated log-probability (large k only).
        crn_seed: seed of the common random numbers of that estimate.
    """

    exact_mixture: MixtureSameFamily | None

    def __init__(self, action_dim: int, log_prob_samples: int = 64, crn_seed: int = 0) -> None:
        super().__init__()
        self.action_dim = check_positive_int(action_dim, "action_dim")
        self.log_prob_samples = check_positive_int(log_prob_samples, "log_prob_samples")
        self.crn_seed = int(crn_seed)
        self.snn: SNN | None = None
        self.latent: torch.Tensor | None = None
        self.exact_mixture = None
        self.held_uniforms: torch.Tensor | None = None

    def hold_uniforms(self, uniforms: torch.Tensor | None) -> None:
        """Hold one uniform per Bernoulli unit and row for :meth:`sample` (None: stop holding).

        Args:
            uniforms: shape ``(B, k)``, values in [0, 1) (not checked: that would synchronize
                a GPU at every redraw), for batches of ``B`` rows; or None.

        Raises:
            ValueError: ``uniforms`` is not 2-D.
        """
        if uniforms is not None and uniforms.ndim != 2:
            raise ValueError("held uniforms must be a (rows, Bernoulli units) tensor, got shape "
                             f"{tuple(uniforms.shape)}")
        self.held_uniforms = uniforms

    def proba_distribution_net(self, latent_dim: int, **snn_kwargs: Any) -> SNN:
        """Create the SNN that maps the policy latent to this distribution's parameters.

        Args:
            latent_dim: width of the policy latent (the features, for an SNN policy).
            **snn_kwargs: the :class:`~snn_policy.SNN`'s other arguments (``hidden_sizes``,
                ``stochastic_sizes``, ``activation``, ``output_std``, ``log_std_init``,
                ``max_enumeration_bits``, ``output_covariance``).

        Returns:
            An :class:`~snn_policy.SNN` from ``latent_dim`` to ``action_dim``.
        """
        return SNN(latent_dim, self.action_dim, **snn_kwargs)

    def proba_distribution(
        self: SelfSNNDistribution, snn: SNN, latent: torch.Tensor
    ) -> SelfSNNDistribution:
        """Set the distribution to pi(.|x) for a batch.

        Args:
            snn: the network.
            latent: its inputs, shape ``(B, snn.input_dim)``.

        Returns:
            Self.
        """
        self.snn, self.latent = snn, latent
        self.exact_mixture = None
        if snn.can_enumerate:
            self.exact_mixture = snn.mixture_distribution(latent)
        return self

    @property
    def exact(self) -> bool:
        """Whether the mixture is enumerated (exact log-probabilities)."""
        return self.exact_mixture is not None

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        """Log pi(u|x): exact, or the common-random-number estimate (see the class).

        Args:
            actions: shape ``(B, action_dim)``.

        Returns:
            Shape ``(B,)``.
        """
        if self.exact_mixture is not None:
            return self.exact_mixture.log_prob(actions)
        snn, latent = self._require()
        generator = torch.Generator(device=latent.device).manual_seed(self.crn_seed)
        uniforms = torch.rand(
            (self.log_prob_samples, 1, snn.n_stochastic),
            generator=generator,
            dtype=latent.dtype,
            device=latent.device,
        )
        comps = snn.components_from_uniforms(latent, uniforms)
        log_lik = comps.log_likelihoods(actions)
        # Adds zero to the value; makes the gradient the importance-weighted EM gradient.
        score = comps.log_prior - comps.log_prior.detach()
        return torch.logsumexp(log_lik + score, dim=0) - math.log(self.log_prob_samples)

    def entropy(self) -> None:
        """None: a Gaussian mixture has no closed-form entropy (see :meth:`entropy_bounds`)."""
        return None

    def entropy_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Bounds on the mixture entropy, nats, each shape ``(B,)`` (exact regime only).

        sum_h p(h|x) H(N_h) <= H(pi(.|x)) <= sum_h p(h|x) H(N_h) + H(p(h|x)).
        """
        if self.exact_mixture is None:
            raise ValueError("entropy bounds need the enumerated mixture (k too large)")
        mixing = self.exact_mixture.mixture_distribution
        component_entropy = self.exact_mixture.component_distribution.entropy()
        lower = (mixing.probs * component_entropy).sum(-1)
        return lower, lower + mixing.entropy()

    def sample(self, held: bool = True) -> torch.Tensor:
        """Sample u ~ pi(.|x): a configuration h ~ p(h|x), then Gaussian noise. Shape ``(B, d)``.

        Args:
            held: with held uniforms of as many rows as the batch (:meth:`hold_uniforms`),
                take each row's configuration from its uniforms; False: draw afresh.
        """
        snn, latent = self._require()
        uniforms = self.held_uniforms
        if held and uniforms is not None and uniforms.shape == (latent.shape[0], snn.n_stochastic):
            return sample_from_uniforms(snn, latent, uniforms)
        if self.exact_mixture is not None:
            return self.exact_mixture.sample()
        return snn.sample(latent, 1)[0]

    def sample_component_means(self) -> torch.Tensor:
        """The mean of a configuration h ~ p(h|x), without output noise. Shape ``(B, d)``."""
        snn, latent = self._require()
        return snn.sample(latent, 1, noise=False)[0]

    def mode(self) -> torch.Tensor:
        """Mean of the most probable configuration, shape ``(B, d)``."""
        if self.exact_mixture is not None:
            mixing = self.exact_mixture.mixture_distribution.logits
            means = self.exact_mixture.component_distribution.mean
            best = mixing.argmax(dim=-1)
            return means[torch.arange(means.shape[0], device=means.device), best]
        snn, latent = self._require()
        return snn.mode(latent)

    def actions_from_params(
        self, snn: SNN, latent: torch.Tensor, deterministic: bool = False
    ) -> torch.Tensor:
        """Set the distribution from (snn, latent) and return actions ``(B, d)``."""
        self.proba_distribution(snn, latent)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(
        self, snn: SNN, latent: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampled actions ``(B, d)`` and their log-probabilities ``(B,)``."""
        actions = self.actions_from_params(snn, latent)
        return actions, self.log_prob(actions)

    def _require(self) -> tuple[SNN, torch.Tensor]:
        if self.snn is None or self.latent is None:
            raise RuntimeError("call proba_distribution(snn, latent) first")
        return self.snn, self.latent
