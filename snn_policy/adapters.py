"""What the EM trainer needs from a model, and adapters that give it for SB3 policies.

The trainer runs one algorithm on anything that implements :class:`EMModel`: the bare networks
(:class:`~snn_policy.SNN`, :class:`~snn_policy.MDN`) do so themselves; :class:`PolicyAdapter`
does it for SB3 actor-critic policies, fitting their actor (features extractor, policy branch of
the ``mlp_extractor``, action head) from observations to actions and leaving the value network
untouched. For SB3's Gaussian policies (``MlpPolicy``, the paper's deterministic baseline) the
single configuration makes the E-step trivial and the M-step maximum likelihood.
"""

from __future__ import annotations

from typing import Protocol

import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    DiagGaussianDistribution,
    SquashedDiagGaussianDistribution,
)
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from snn_policy.checks import ArrayLike, space_shape
from snn_policy.components import Components
from snn_policy.gaussian import diagonal_log_std
from snn_policy.mixture import ConditionalGaussianMixture
from snn_policy.normalization import NormalizedFlattenExtractor
from snn_policy.policy import SNNPolicy, actor_latent
from snn_policy.training import TrainedModel


class EMModel(TrainedModel, Protocol):
    """The interface :class:`~snn_policy.EMTrainer` trains through.

    It adds to :class:`~snn_policy.training.TrainedModel`, what every trainer needs.
    """

    @property
    def input_shape(self) -> tuple[int, ...]:
        """Shape of one input row (e.g. ``(input_dim,)`` or the observation shape)."""

    @property
    def output_dim(self) -> int:
        """Dimension d of the targets."""

    def components(self, inputs: torch.Tensor, n_samples: int | None,
                   generator: torch.Generator | None) -> Components:
        """Hidden configurations for inputs ``(B, *input_shape)``.

        All of them (``n_samples=None``) or ``n_samples`` draws from p(h|x).
        """

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters the M-step updates."""


class PolicyAdapter:
    """:class:`EMModel` view of an SB3 ``ActorCriticPolicy``'s actor.

    Supported: :class:`~snn_policy.SNNPolicy`, and policies with SB3's (unsquashed)
    ``DiagGaussianDistribution`` such as ``MlpPolicy`` on a ``Box`` action space. The
    observation space must be a ``Box`` (array observations).

    Args:
        policy: the policy; its parameters are trained in place.

    Raises:
        TypeError: unsupported observation space, action space or distribution.
    """

    def __init__(self, policy: ActorCriticPolicy) -> None:
        if not isinstance(policy.observation_space, spaces.Box):
            raise TypeError(
                f"EM training needs Box observations, got {policy.observation_space}"
            )
        if not isinstance(policy.action_space, spaces.Box) or len(policy.action_space.shape) != 1:
            raise TypeError(f"EM training needs a 1-D Box action space, got {policy.action_space}")
        dist = policy.action_dist
        gaussian = isinstance(dist, DiagGaussianDistribution) and not isinstance(
            dist, SquashedDiagGaussianDistribution
        )
        if not (isinstance(policy, SNNPolicy) or gaussian):
            raise TypeError(
                "EM training supports SNNPolicy and SB3 policies with a DiagGaussian action "
                f"distribution, got {type(dist).__name__}"
            )
        self.policy = policy

    @property
    def input_shape(self) -> tuple[int, ...]:
        """The observation shape."""
        return space_shape(self.policy.observation_space)

    @property
    def output_dim(self) -> int:
        """The action dimension."""
        return space_shape(self.policy.action_space)[0]

    def components(
        self,
        inputs: torch.Tensor,
        n_samples: int | None,
        generator: torch.Generator | None,
    ) -> Components:
        """Components of pi(u|x) for observations ``(B, *obs_shape)``."""
        policy = self.policy
        latent = actor_latent(policy, inputs)
        if isinstance(policy, SNNPolicy):
            return policy.snn.components(latent, n_samples, generator)
        means = policy.action_net(latent)[None]
        log_prior = means.new_zeros(means.shape[:2])
        return Components(means, policy.log_std, log_prior, exhaustive=True)

    @property
    def stochastic(self) -> bool:
        """Whether the actor is an SNN with Bernoulli units."""
        return isinstance(self.policy, SNNPolicy) and self.policy.snn.stochastic

    def learned_log_std(self) -> nn.Parameter | None:
        """The SNN's learned log std, or SB3's Gaussian ``log_std`` parameter."""
        if isinstance(self.policy, SNNPolicy):
            return self.policy.snn.learned_log_std()
        return self.policy.log_std if isinstance(self.policy.log_std, nn.Parameter) else None

    @torch.no_grad()
    def set_output_covariance(self, covariance: torch.Tensor) -> None:
        """The SNN's `~snn_policy.SNN.set_output_covariance`, or SB3's ``log_std`` from it.

        SB3's Gaussian head takes the log of the square roots of ``covariance``'s diagonal.
        """
        if isinstance(self.policy, SNNPolicy):
            self.policy.snn.set_output_covariance(covariance)
        elif isinstance(self.policy.log_std, nn.Parameter):
            self.policy.log_std.copy_(diagonal_log_std(covariance))

    def initialize_output(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator
    ) -> None:
        """Start an SNN actor's output from the targets; SB3's own heads keep their init.

        Args:
            mean: the actions' mean, ``(d,)``.
            std: the actions' std, ``(d,)``.
            generator: source of the weight draws.
        """
        if isinstance(self.policy, SNNPolicy):
            self.policy.snn.initialize_output(mean, std, generator)

    def initialize_bernoulli_fan_out(self, generator: torch.Generator, std: float) -> None:
        """An SNN actor's `~snn_policy.SNN.initialize_bernoulli_fan_out`; SB3's heads have none."""
        if isinstance(self.policy, SNNPolicy):
            self.policy.snn.initialize_bernoulli_fan_out(generator, std)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Actor parameters: features extractor, policy branch, action head (and log std)."""
        policy = self.policy
        modules: list[nn.Module] = [policy.pi_features_extractor, policy.mlp_extractor.policy_net]
        params: list[nn.Parameter] = []
        if isinstance(policy, SNNPolicy):
            modules.append(policy.snn)
        else:
            modules.append(policy.action_net)
            params.append(policy.log_std)
        for module in modules:
            params.extend(module.parameters())
        unique = {id(p): p for p in params}
        return list(unique.values())

    def set_input_normalization(self, mean: ArrayLike, std: ArrayLike) -> None:
        """Set the statistics of the policy's normalizing features extractor(s).

        Raises:
            ValueError: if the features extractor is not a
                :class:`~snn_policy.NormalizedFlattenExtractor`.
        """
        extractors = {self.policy.pi_features_extractor, self.policy.vf_features_extractor}
        for extractor in extractors:
            if not isinstance(extractor, NormalizedFlattenExtractor):
                raise ValueError(
                    "input normalization needs the policy's features extractor to be "
                    "NormalizedFlattenExtractor (policy_kwargs=dict(features_extractor_class="
                    f"NormalizedFlattenExtractor)), got {type(extractor).__name__}"
                )
            extractor.normalizer.set_statistics(mean, std)


def as_em_model(model: nn.Module) -> EMModel:
    """The :class:`EMModel` view of ``model``: itself for SNN/MDN, an adapter for SB3 policies.

    Raises:
        TypeError: for any other module.
    """
    if isinstance(model, ConditionalGaussianMixture):
        return model
    if isinstance(model, ActorCriticPolicy):
        return PolicyAdapter(model)
    raise TypeError(
        "EMTrainer trains SNN, MDN, SNNPolicy or SB3 ActorCriticPolicy models with a "
        f"Gaussian action distribution, got {type(model).__name__}"
    )
