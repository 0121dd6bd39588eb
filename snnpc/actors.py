"""Batched actors (`snnpc.evaluation.BatchActor`) for the trained models.

- `MeanActor`: an SB3 policy acting with its mean (``predict(deterministic=True)``): how the
  paper flies the deterministic MLP.
- `RecurrentActor`: a `RecurrentSNNPolicy` whose sampled stochastic units evolve with its
  recurrence through the episode (no fresh draw from scratch), acting with the current
  configuration's mean.
- `ComponentActor`: a Gaussian-mixture model (the SNN's configurations, the MDN's components)
  that draws a fresh configuration at every step and acts with that configuration's mean: how
  the paper flies the feed-forward SNN. Its draws come from a seeded generator. With
  ``draws="episode"`` an SNN's Bernoulli units keep one uniform each for the whole episode
  instead (common random numbers, as SB3's gSDE keeps its noise matrix), so a unit changes its
  state only where its firing probability crosses that uniform.
- `SampleActor`: a `GenerativePolicy` (the diffusion and flow peers) acting with one sample of
  its model per env and step, from fresh noise.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from snn_policy import (
    SNN,
    ConditionalGaussianMixture,
    GenerativePolicy,
    RecurrentSNNPolicy,
    SNNPolicy,
    actor_latent,
)

#: How `ComponentActor` draws configurations: afresh at every step, or once per episode.
DRAWS = ("step", "episode")


def check_draws(draws: str, name: str = "draws") -> str:
    """Return ``draws`` if it is one of `DRAWS`, else raise ``ValueError`` naming ``name``."""
    if draws not in DRAWS:
        raise ValueError(f"{name} must be one of {DRAWS}, got {draws!r}")
    return draws


class MeanActor:
    """Acts with an SB3 policy's deterministic action."""

    def __init__(self, policy: ActorCriticPolicy) -> None:
        self.policy = policy.eval()

    def reset(self, episode_ids: Sequence[int]) -> None:
        """Feed-forward and deterministic: nothing to reset."""

    def act(self, observations: np.ndarray, active: np.ndarray) -> np.ndarray:
        """The deterministic actions (n_envs, 4) for observations (n_envs, obs_dim)."""
        actions, _ = self.policy.predict(observations, deterministic=True)
        return actions


class ComponentActor:
    """Draws a mixture configuration per env and step (or per episode); acts with its mean.

    ``draws="step"`` (the paper's): the configuration is drawn exactly from the enumerated
    mixture weights p(h|x) by inverse CDF, with one uniform per env and step.
    ``draws="episode"`` (SNNs only): each Bernoulli unit j gets one uniform u_j per episode
    and is on while u_j < p(h_j = 1 | x, earlier layers), so the configuration follows the
    state but changes only where a firing probability crosses its uniform; each step's
    configuration is still distributed as p(h|x). The uniforms come from a generator seeded by
    ``(seed, episode id)``: a rollout's draws do not depend on which other rollouts run beside
    it.

    Args:
        mixture: the mixture model (an `SNN` or `MDN`), or None to use ``policy.snn``.
        policy: an `SNNPolicy` whose features extractor feeds its SNN; None for bare networks,
            which take the observations directly.
        seed: seed of the configuration draws.
        draws: ``"step"`` or ``"episode"``.
    """

    def __init__(
        self,
        mixture: ConditionalGaussianMixture | None = None,
        policy: SNNPolicy | None = None,
        seed: int = 0,
        draws: str = "step",
    ) -> None:
        if mixture is not None and policy is None:
            self.policy: SNNPolicy | None = None
            self.mixture = mixture.eval()
        elif policy is not None and mixture is None:
            self.policy = policy.eval()
            self.mixture = policy.snn.eval()
        else:
            raise ValueError("give exactly one of mixture or policy")
        if check_draws(draws) == "episode" and not isinstance(self.mixture, SNN):
            raise ValueError(f"draws='episode' holds an SNN's Bernoulli units; a "
                             f"{type(self.mixture).__name__} has none")
        self.seed = seed
        self.draws = draws
        self._rngs: list[np.random.Generator] = []
        self._uniforms = torch.zeros(0)

    def reset(self, episode_ids: Sequence[int]) -> None:
        """Seed one generator of draws per episode from ``(seed, episode id)``.

        With ``draws="episode"``, the episodes' uniforms ``(n_envs, k)`` are drawn from them.
        """
        self._rngs = [np.random.default_rng([self.seed, int(i)]) for i in episode_ids]
        if self.draws == "episode":
            assert isinstance(self.mixture, SNN)  # checked in __init__
            k = self.mixture.n_stochastic
            self._uniforms = torch.as_tensor(
                np.array([rng.random(k) for rng in self._rngs]).reshape(len(self._rngs), k),
                dtype=torch.float32)

    @torch.no_grad()
    def act(self, observations: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Mean actions (n_envs, 4) of one configuration drawn per env; inactive envs draw none."""
        inputs = torch.as_tensor(observations, dtype=torch.float32)
        if self.policy is not None:
            inputs = actor_latent(self.policy, inputs)
        if self.draws == "episode":
            assert isinstance(self.mixture, SNN)  # checked in __init__
            return self.mixture.components_from_uniforms(inputs, self._uniforms[None]).means[
                0].numpy()
        comps = self.mixture.components(inputs, None)
        means = comps.means.transpose(0, 1)
        cdf = torch.softmax(comps.log_prior.transpose(0, 1), dim=-1).cumsum(dim=-1).numpy()
        uniforms = np.array([rng.random() if on else 0.0
                             for rng, on in zip(self._rngs, active, strict=True)])
        index = np.minimum((cdf < uniforms[:, None]).sum(axis=1), cdf.shape[1] - 1)
        return means.numpy()[np.arange(len(index)), index]


def episode_generators(seed: int, episode_ids: Sequence[int]) -> list[torch.Generator]:
    """One torch generator per episode, seeded from ``SeedSequence([seed, episode id])``."""
    return [
        torch.Generator().manual_seed(
            int(np.random.SeedSequence([seed, int(i)]).generate_state(1)[0]))
        for i in episode_ids
    ]


class RecurrentActor:
    """Carries a `RecurrentSNNPolicy`'s state through each episode.

    It acts with the mean of the configuration it samples given that state. One torch generator
    per episode, seeded by ``(seed, episode id)``, so a rollout's draws do not depend on its
    neighbours.
    """

    def __init__(self, policy: RecurrentSNNPolicy, seed: int = 0) -> None:
        self.policy = policy.eval()
        self.seed = seed
        self._generators: list[torch.Generator] = []
        self._state: np.ndarray | None = None

    def reset(self, episode_ids: Sequence[int]) -> None:
        """Seed one torch generator per episode from ``(seed, episode id)``; clear the state."""
        self._generators = episode_generators(self.seed, episode_ids)
        self._state = None

    def act(self, observations: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Mean actions (n_envs, 4) of configurations sampled given the carried state.

        The carried state is updated.
        """
        actions, self._state = self.policy.act(observations, self._state,
                                               generator=self._generators, noise=False)
        return actions


class SampleActor:
    """Acts with one sample of a `GenerativePolicy` per env and step (diffusion, flow).

    Each step draws fresh noise, mapped to an action by the model's steps
    (`snn_policy.GenerativePolicy.act`): like `ComponentActor`'s fresh configuration per step.
    One torch generator per episode, seeded by ``(seed, episode id)`` as `RecurrentActor`'s, so
    a rollout's draws depend neither on its neighbours nor on the worker count. Every env
    draws each step, a finished one too: its generator is never read again.
    """

    def __init__(self, policy: GenerativePolicy, seed: int = 0) -> None:
        self.policy = policy.eval()
        self.seed = seed
        self._generators: list[torch.Generator] = []

    def reset(self, episode_ids: Sequence[int]) -> None:
        """Seed one torch generator per episode from ``(seed, episode id)``."""
        self._generators = episode_generators(self.seed, episode_ids)

    def act(self, observations: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Sampled actions (n_envs, 4), env i's noise from its episode's generator."""
        return self.policy.act(observations, self._generators)
