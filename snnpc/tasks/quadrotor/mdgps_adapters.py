"""A trained network as MDGPS sees it: its exact action mixture, followed one component at a time.

These adapters know no system: they join the networks of `snn_policy` (and SB3's Gaussian
``MlpPolicy``) to `gps`'s `gps.GaussianPolicy` protocol, so by the package rules they live in
`snnpc`, the one package that joins those two, beside their only user, the quadrotor's MDGPS:

- :func:`policy_mixture`: a trained SNN, MDN or MLP as the function ``observations ->
  (log weights, means, stds)`` of its Gaussian mixture over configurations
  (:data:`MixtureFunction`), computed by torch without gradients, returned as numpy;
- :class:`HeldConfiguration`: an SNN's configuration picked by uniforms held for an episode;
- :class:`ComponentFollowingPolicy`: the mixture as a `gps.GaussianPolicy` that follows, along
  each local controller's samples, the one configuration those samples took.

torch, SB3 and `snn_policy` are imported only when a network is read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch and snn_policy only when a policy is read
    import torch
    from torch import nn

    from snn_policy import SNN

#: ``observations (B, obs_dim) -> (log weights (B, K), means (B, K, m), stds (B, K, m))``: a
#: Gaussian mixture over ``K`` configurations per observation (log weights sum to 1 over ``K``).
MixtureFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def require_diagonal(model: nn.Module) -> None:
    """Refuse a model with a full output covariance: MDGPS reads a std per action dimension.

    Raises:
        ValueError: ``model`` (or an `snn_policy.SNNPolicy`'s SNN) has
            ``output_covariance="full"``.
    """
    from snn_policy import SNNPolicy

    network = model.snn if isinstance(model, SNNPolicy) else model
    if getattr(network, "output_covariance", "diagonal") != "diagonal":
        raise ValueError("MDGPS's policy mixture has a std per action dimension; this model has "
                         "output_covariance='full'")


def policy_mixture(model: nn.Module) -> MixtureFunction:
    """A trained model's exact action mixture (`snn_policy.ConditionalGaussianMixture.mixture`).

    An `snn_policy.SNNPolicy` is fed through its features extractor (the observation
    normalization) as when it acts; a bare `snn_policy.SNN` or `snn_policy.MDN` takes the
    observations as they are (it normalizes them itself); an SB3 ``ActorCriticPolicy`` with a
    diagonal Gaussian action distribution (``MlpPolicy``, the MLP row) is a mixture of one
    component, its mean action and ``exp(log_std)``. Computed without gradients, returned as
    float64.

    Raises:
        TypeError: ``model`` is none of these.
        ValueError: its covariance is full (see :func:`require_diagonal`).
    """
    import torch
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    from snn_policy import ConditionalGaussianMixture, SNNPolicy, actor_latent

    if isinstance(model, ActorCriticPolicy) and not isinstance(model, SNNPolicy) and not (
            isinstance(model.action_dist, DiagGaussianDistribution)):
        raise TypeError(f"need an SB3 policy with a DiagGaussian action distribution, got "
                        f"{type(model.action_dist).__name__}")
    require_diagonal(model)
    if isinstance(model, ActorCriticPolicy):
        policy = model
        actor = partial(actor_latent, policy)
        if isinstance(policy, SNNPolicy):
            snn = policy.snn

            def network(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
                return snn.mixture(actor(x))
        else:
            def network(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
                means = policy.action_net(actor(x))[:, None]
                return (means.new_zeros(means.shape[:2]), means,
                        policy.log_std.exp().expand_as(means))
    elif isinstance(model, ConditionalGaussianMixture):
        bare = model

        def network(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            return bare.mixture(x)
    else:
        raise TypeError(f"need an SNNPolicy or a ConditionalGaussianMixture (or an SB3 "
                        f"Gaussian policy), got {type(model).__name__}")

    @torch.no_grad()
    def mixture(observations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = torch.as_tensor(np.asarray(observations), dtype=torch.float32)
        log_weights, means, stds = network(x)
        return (log_weights.double().numpy(), means.double().numpy(),
                stds.double().numpy())

    return mixture


@dataclass(frozen=True)
class HeldConfiguration:
    """An SNN's configuration picked by held uniforms, as a function of the observations.

    Unit j is on while its uniform is below its firing probability (common random numbers, as
    `snnpc.actors.ComponentActor` with ``draws="episode"``): ``observations (N, obs_dim)`` and
    ``uniforms (N, n_units)`` give the picked configuration's mean and std, ``(N, m)`` each,
    float64. Made by :meth:`of`.

    Attributes:
        network: the SNN's components for inputs ``(N, input_dim)`` and uniforms ``(1, N, k)``.
        actor: what feeds the SNN (an `snn_policy.SNNPolicy`'s features and actor layers), or
            None for a bare `snn_policy.SNN`.
        n_units: k, the Bernoulli units.
    """

    network: SNN
    actor: Callable[[torch.Tensor], torch.Tensor] | None
    n_units: int

    @classmethod
    def of(cls, model: nn.Module) -> HeldConfiguration | None:
        """An `snn_policy.SNNPolicy`'s or `snn_policy.SNN`'s, with Bernoulli units.

        None for any other model (an MDN's components have no units).

        Raises:
            ValueError: a full output covariance (see :func:`require_diagonal`).
        """
        from snn_policy import SNN, SNNPolicy, actor_latent

        require_diagonal(model)
        if isinstance(model, SNNPolicy) and model.snn.n_stochastic:
            return cls(model.snn, partial(actor_latent, model), model.snn.n_stochastic)
        if isinstance(model, SNN) and model.n_stochastic:
            return cls(model, None, model.n_stochastic)
        return None

    def __call__(self, observations: np.ndarray, uniforms: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The picked configurations' means and stds, ``(N, m)`` each, without gradients."""
        import torch

        with torch.no_grad():
            x = torch.as_tensor(np.asarray(observations), dtype=torch.float32)
            if self.actor is not None:
                x = self.actor(x)
            components = self.network.components_from_uniforms(
                x, torch.as_tensor(uniforms, dtype=torch.float32)[None])
            means, stds = components.means[0], components.log_std.exp().expand_as(
                components.means)[0]
        return means.double().numpy(), stds.double().numpy()


class ComponentFollowingPolicy:
    """A mixture policy as a `gps.GaussianPolicy`: the component its samples follow.

    MDGPS linearizes the global policy around each local controller's samples and keeps the
    controller within a KL bound of that linearization. A stochastic network's action
    distribution is a mixture over configurations ``h`` (the SNN's Bernoulli units): around
    the samples of a controller that passes the cylinder on the left, one configuration
    swerves left and another right. The mixture's mean (or a Gaussian matched to its moments)
    averages the two sides, an action straight at the cylinder, with a covariance that spans
    both: exactly the averaging of modes that a deterministic network suffers and that the
    SNN exists to avoid. The C-step would then pull every controller towards the obstacle and
    the S-step would fit that. So this policy linearizes the one component that the samples
    follow: the configuration of highest posterior given the whole trajectory,

        k* = argmax_k sum_{n, t} [log p(h_k | o_nt) + log N(u_nt; mu_k(o_nt), diag(std_k^2))],

    over the ``N`` samples ``n`` and steps ``t`` of one call (`gps.MDGPSPhase` calls once per
    local controller, with all its samples), and reports that component's mean and
    covariance at every step. A left controller is then compared with the policy's left
    mode, a right one with its right mode. With on-policy sampling the samples are the
    policy's own, split by the side they passed
    (`snnpc.tasks.quadrotor.QuadrotorPolicySampler`), so the component followed is the one the
    policy itself used on that side. The MLP is a mixture of one component, which is then
    always the one followed; the MDN's components play the SNN's configurations.

    Args:
        mixture: the policy's mixture (:func:`policy_mixture`).
        actions_of: ``observations (N, T, obs_dim) -> executed actions (N, T, m)`` for a
            :meth:`prob` called without actions (e.g. the samplers' ``actions_for``).
        model: the network ``mixture`` was made from (:meth:`of`), which
            `snnpc.tasks.quadrotor.QuadrotorPolicySampler` flies; None when only linearized.

    Attributes:
        chosen: the configuration chosen at each call so far, in order.
    """

    def __init__(self, mixture: MixtureFunction,
                 actions_of: Callable[[np.ndarray], np.ndarray] | None = None,
                 model: nn.Module | None = None) -> None:
        if not callable(mixture):
            raise ValueError(f"mixture must be callable, got {mixture!r}")
        self.mixture, self.actions_of, self.model = mixture, actions_of, model
        self.chosen: list[int] = []

    @classmethod
    def of(cls, model: nn.Module, actions_of: Callable[[np.ndarray], np.ndarray] | None = None
           ) -> ComponentFollowingPolicy:
        """The policy of a trained network (:func:`policy_mixture`), which it keeps as ``model``."""
        return cls(policy_mixture(model), actions_of, model)

    def follow(self, observations: np.ndarray, actions: np.ndarray
               ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """The component the trajectories ``(observations, actions)`` follow.

        Args:
            observations: ``(N, T, obs_dim)``.
            actions: the actions taken, ``(N, T, m)``.

        Returns:
            ``(k*, log_posterior (K,), means (N, T, m), stds (N, T, m))``: the chosen
            configuration, the normalized log posterior of every configuration, and the chosen
            one's means and standard deviations at every step.
        """
        observations, actions = np.asarray(observations, float), np.asarray(actions, float)
        if observations.ndim != 3 or actions.shape[:2] != observations.shape[:2] or (
                actions.ndim != 3):
            raise ValueError(f"need observations (N, T, obs_dim) and actions (N, T, m), got "
                             f"{observations.shape} and {actions.shape}")
        count, horizon, m = actions.shape
        log_weights, means, stds = self.mixture(observations.reshape(count * horizon, -1))
        components = log_weights.shape[1]
        if (log_weights.shape != (count * horizon, components)
                or means.shape != (count * horizon, components, m) or stds.shape != means.shape):
            raise ValueError(f"the mixture returned {log_weights.shape}, {means.shape}, "
                             f"{stds.shape} for {count * horizon} observations and {m} actions")
        u = actions.reshape(count * horizon, 1, m)
        log_normal = -0.5 * (((u - means) / stds) ** 2 + 2.0 * np.log(stds)
                             + math.log(2.0 * math.pi)).sum(axis=2)
        score = (log_weights + log_normal).sum(axis=0)
        best = int(np.argmax(score))
        shift = score.max()
        log_posterior = score - (shift + np.log(np.exp(score - shift).sum()))
        return (best, log_posterior, means[:, best].reshape(count, horizon, m),
                stds[:, best].reshape(count, horizon, m))

    def prob(self, observations: np.ndarray, actions: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Means ``(N, T, m)`` and diagonal covariances ``(N, T, m, m)`` of the followed component.

        Args:
            observations: ``(N, T, obs_dim)``.
            actions: the actions taken there, ``(N, T, m)``; default ``actions_of``'s.

        Raises:
            ValueError: no actions given and no ``actions_of``.
        """
        if actions is None:
            if self.actions_of is None:
                raise ValueError("prob needs the samples' actions: pass them, or actions_of")
            actions = self.actions_of(observations)
        best, _, means, stds = self.follow(observations, actions)
        self.chosen.append(best)
        covariances = np.einsum("ntm,mk->ntmk", stds**2, np.eye(stds.shape[-1]))
        return means, covariances

    def __repr__(self) -> str:
        return f"ComponentFollowingPolicy(chosen={self.chosen})"
