"""``RecurrentSNNPolicy``: a recurrent SNN actor as a stateful Stable-Baselines3 policy.

It subclasses SB3's ``BasePolicy`` (an actor without a critic) and carries its recurrent
state through ``predict(obs, state, episode_start, deterministic)`` the way sb3-contrib's
recurrent policies do: ``state`` is None at the first call (the network's initial state), rows
where ``episode_start`` is True are reset to it before the step, and the new state comes back as
a numpy array ``(n_envs, state_dim)``. SB3's own evaluation loop
(``stable_baselines3.common.evaluation.evaluate_policy``) therefore runs it unchanged.

The state holds the *sampled* states of the Bernoulli units, so a rollout's stochastic
decision evolves with the recurrence: the h_t drawn at step t feeds step t + 1, it is not
redrawn from scratch.

Why not sb3-contrib's ``RecurrentActorCriticPolicy`` (for ``RecurrentPPO``): that algorithm
requires the policy to own an ``nn.LSTM``/``nn.RNN`` (``lstm_actor.num_layers`` and
``.hidden_size`` size its state buffers), stores (h, c) pairs of one width, and recomputes
log-probabilities in ``evaluate_actions`` by re-running the recurrence from each sequence's
first state. For a recurrent SNN that re-run would redraw the Bernoulli states, so PPO's ratio
would not be one before an update; the per-step sampled states it would need are in the
rollout buffer but are not passed to ``evaluate_actions``. Fine-tuning with RecurrentPPO would
need its own buffer and algorithm changes, not just a policy class.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, TypeVar, cast

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from snn_policy.checks import ArrayLike, refuse_rl_construction, space_shape
from snn_policy.io import write_atomic
from snn_policy.network import LEARNED, architecture
from snn_policy.normalization import NormalizedFlattenExtractor
from snn_policy.recurrent import RecurrentSNN

Generators = torch.Generator | Sequence[torch.Generator] | None
SelfRecurrentSNNPolicy = TypeVar("SelfRecurrentSNNPolicy", bound="RecurrentSNNPolicy")

_NOT_AN_RL_POLICY = (
    "RecurrentSNNPolicy was called as SB3's RL algorithms build their policy (a third "
    "positional argument, the lr_schedule, or use_sde), but it is not a policy for PPO, A2C or "
    "sb3-contrib's RecurrentPPO: it is trained by snn_policy.SMCEMTrainer and rolled out with "
    "predict(obs, state, episode_start) (SB3's evaluate_policy runs it), and RecurrentPPO "
    "cannot keep PPO's ratio exact for it (see the snn_policy.recurrent_policy docstring). "
    "Build it as RecurrentSNNPolicy(observation_space, action_space, hidden_sizes=..., "
    "stochastic_sizes=..., ...) (network arguments by keyword); to fine-tune an SNN with PPO "
    "or A2C use SNNPolicy"
)


class RecurrentSNNPolicy(BasePolicy):
    """Stateful SB3 policy whose actor is a :class:`~snn_policy.RecurrentSNN`.

    Observations pass through the features extractor (by default
    :class:`~snn_policy.NormalizedFlattenExtractor`, whose normalization
    ``SMCEMTrainer.fit(..., normalize_inputs=True)`` sets), then the recurrent SNN. Trained by
    :class:`~snn_policy.SMCEMTrainer`; saved and loaded with SB3's ``save``/``load``
    (written atomically).

    Random draws (Bernoulli states, output noise) of :meth:`predict` come from the generator
    set by :meth:`seed`, or from torch's global generator before any :meth:`seed` call;
    :meth:`act` takes explicit generators.

    It is not a policy for SB3's RL algorithms: given to PPO, A2C or sb3-contrib's
    ``RecurrentPPO``, it raises ``TypeError`` at construction, saying so. Its network arguments
    are keyword-only.

    Args:
        observation_space: observation space (a ``Box``).
        action_space: a 1-D ``Box`` action space.
        hidden_sizes: units per hidden layer of the recurrent SNN.
        stochastic_sizes: Bernoulli units per hidden layer (same length).
        activation: ``"sigmoid"``, ``"tanh"`` or ``"relu"`` for the deterministic units.
        output_std: ``"learned"`` (state-independent std per action dim) or a fixed float.
        log_std_init: initial log std of the learned std.
        recurrent: False removes the recurrent weights (a feed-forward SNN).
        max_enumeration_bits: limit of exact path enumeration (see RecurrentSNN).
        persistence: the Bernoulli units' initial log-odds shift towards their previous value
            (see :class:`~snn_policy.RecurrentSNN`).
        features_extractor_class: features extractor class.
        features_extractor_kwargs: its keyword arguments.
        normalize_images: divide image observations by 255.

    Raises:
        TypeError: called as an RL algorithm builds its policy (a third positional argument,
            ``lr_schedule`` or ``use_sde``).
        ValueError: a non-``Box`` observation space, or an action space that is not a 1-D
            ``Box``.
    """

    def __new__(
        cls: type[SelfRecurrentSNNPolicy], *args: Any, **kwargs: Any
    ) -> SelfRecurrentSNNPolicy:
        """Refuse, with an explanation, the call by which SB3's algorithms build a policy."""
        refuse_rl_construction(args, kwargs, _NOT_AN_RL_POLICY)
        return super().__new__(cls)

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        hidden_sizes: Sequence[int] = (20, 15),
        stochastic_sizes: Sequence[int] = (0, 2),
        activation: str = "sigmoid",
        output_std: float | str = LEARNED,
        log_std_init: float = 0.0,
        recurrent: bool = True,
        max_enumeration_bits: int = 16,
        persistence: float = 5.0,
        features_extractor_class: type[BaseFeaturesExtractor] = NormalizedFlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
    ) -> None:
        if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
            raise ValueError(
                "RecurrentSNNPolicy needs a 1-D Box action space (continuous actions), got "
                f"{action_space}"
            )
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(f"RecurrentSNNPolicy needs Box observations, got {observation_space}")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images=normalize_images,
        )
        self.features_extractor = self.make_features_extractor()
        self.rsnn = RecurrentSNN(
            self.features_extractor.features_dim, int(action_space.shape[0]), hidden_sizes,
            stochastic_sizes, activation=activation, output_std=output_std,
            log_std_init=log_std_init, recurrent=recurrent,
            max_enumeration_bits=max_enumeration_bits, persistence=persistence,
        )
        self.generator: torch.Generator | None = None

    @property
    def state_dim(self) -> int:
        """Width of the per-env recurrent state."""
        return self.rsnn.state_dim

    @property
    def log_std(self) -> torch.Tensor:
        """The output log std, shape ``(action_dim,)``."""
        return self.rsnn.log_std

    def seed(self, seed: int | None) -> None:
        """Draw :meth:`predict`'s random numbers from a generator seeded with ``seed``.

        Args:
            seed: the seed (None: torch's global generator).
        """
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator(device=self.device).manual_seed(int(seed))

    def initial_state(self, n_envs: int) -> np.ndarray:
        """The state at an episode start, ``(n_envs, state_dim)`` float32.

        The network's initial state (deterministic units 0, Bernoulli units 0.5).
        """
        return self.rsnn.initial_state(n_envs).detach().cpu().numpy().astype(np.float32)

    def sequence_features(self, observations: torch.Tensor) -> torch.Tensor:
        """Features of observation sequences ``(B, T, *obs_shape)``: ``(B, T, features_dim)``."""
        batch, steps = observations.shape[:2]
        flat = observations.reshape(batch * steps, *observations.shape[2:])
        features = self.extract_features(flat, self.features_extractor)
        return features.reshape(batch, steps, -1)

    def set_input_normalization(self, mean: ArrayLike, std: ArrayLike) -> None:
        """Set the statistics of the normalizing features extractor.

        Raises:
            ValueError: if the features extractor is not a NormalizedFlattenExtractor.
        """
        if not isinstance(self.features_extractor, NormalizedFlattenExtractor):
            raise ValueError(
                "input normalization needs features_extractor_class=NormalizedFlattenExtractor, "
                f"got {type(self.features_extractor).__name__}"
            )
        self.features_extractor.normalizer.set_statistics(mean, std)

    @torch.no_grad()
    def act(
        self,
        observations: np.ndarray | torch.Tensor,
        state: np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        generator: Generators = None,
        noise: bool = False,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step for a batch of envs, with explicit random draws (unclipped actions).

        The Bernoulli states are drawn given each env's previous state (or take their more
        probable value when ``deterministic``); the action is the mean of that configuration,
        plus Gaussian output noise when ``noise``.

        Args:
            observations: ``(n_envs, *obs_shape)``.
            state: ``(n_envs, state_dim)`` from the previous call, or None (the initial
                state).
            episode_start: ``(n_envs,)`` booleans; True rows restart from the initial state.
            generator: a torch.Generator for all envs, one per env (a rollout's draws then
                do not depend on the others), or None for torch's global generator.
            noise: add the Gaussian output noise.
            deterministic: most probable Bernoulli states (and no noise).

        Returns:
            Actions ``(n_envs, action_dim)`` and the new state ``(n_envs, state_dim)``.
        """
        self.set_training_mode(False)
        obs = torch.as_tensor(observations, dtype=torch.float32, device=self.device)
        shape = space_shape(self.observation_space)
        if obs.ndim != len(shape) + 1 or tuple(obs.shape[1:]) != shape:
            raise ValueError(
                f"observations must have shape (n_envs, {', '.join(map(str, shape))}), got "
                f"{tuple(obs.shape)}"
            )
        n_envs = obs.shape[0]
        h = self._reset_rows(state, episode_start, n_envs)
        k, d = self.rsnn.n_stochastic, self.rsnn.output_dim
        uniforms = None if deterministic else _draw(generator, n_envs, k, torch.rand, self.device)
        features = self.extract_features(obs, self.features_extractor)
        step = self.rsnn.step(features, h, deterministic=deterministic, uniforms=uniforms)
        actions = step.means
        if noise and not deterministic:
            draws = _draw(generator, n_envs, d, torch.randn, self.device)
            actions = actions + draws * step.log_std.exp()
        return actions.cpu().numpy(), step.state.cpu().numpy()

    def predict(  # type: ignore[override]  # the state is one array, not SB3's tuple of arrays
        self,
        observation: np.ndarray,
        state: np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """SB3's ``predict`` with a recurrent state (the sb3-contrib convention).

        ``deterministic=False`` samples the Bernoulli states and the Gaussian output noise;
        ``deterministic=True`` takes the more probable Bernoulli states and the mean. Actions
        are clipped to the action space.

        Args:
            observation: ``(n_envs, *obs_shape)``, or one observation ``obs_shape``.
            state: the state returned by the previous call, or None at the start.
            episode_start: ``(n_envs,)``; True rows restart from the initial state.
            deterministic: see above.

        Returns:
            Actions ``(n_envs, action_dim)`` (or ``(action_dim,)`` for one observation)
            and the new state ``(n_envs, state_dim)``.
        """
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        if not isinstance(obs_tensor, torch.Tensor):
            raise TypeError("RecurrentSNNPolicy takes array observations, not a dict")
        actions, new_state = self.act(
            obs_tensor,
            state,
            episode_start,
            self.generator,
            noise=not deterministic,
            deterministic=deterministic,
        )
        box = cast(spaces.Box, self.action_space)  # checked in the constructor
        actions = np.clip(actions, box.low, box.high)
        if not vectorized:
            actions = actions.squeeze(axis=0)
        return actions, new_state

    def _predict(  # type: ignore[override]  # array observations only (checked in __init__)
        self, observation: torch.Tensor, deterministic: bool = False
    ) -> torch.Tensor:
        """Actions at the first step of an episode (initial state).

        :meth:`predict` carries the state between steps.

        Args:
            observation: ``(n_envs, *obs_shape)`` tensor.
            deterministic: most probable Bernoulli states and no output noise (False: both
                sampled).
        """
        actions, _ = self.act(observation, None, None, self.generator, not deterministic,
                              deterministic)
        return torch.as_tensor(actions, device=self.device)

    def save(self, path: str | os.PathLike) -> None:
        """Save constructor arguments and weights (SB3 format), atomically.

        Args:
            path: the file to write; an existing file is replaced.
        """
        write_atomic(path, super().save)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            **architecture(self.rsnn),
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
        )
        return data

    def _reset_rows(
        self,
        state: np.ndarray | None,
        episode_start: np.ndarray | None,
        n_envs: int,
    ) -> torch.Tensor:
        """The previous state as a tensor, the initial state where an episode starts."""
        initial = self.initial_state(n_envs)
        h = initial if state is None else np.asarray(state)
        if h.shape != (n_envs, self.state_dim):
            raise ValueError(
                f"state must have shape ({n_envs}, {self.state_dim}) (n_envs, state_dim), got "
                f"{h.shape}"
            )
        if episode_start is not None:
            starts = np.asarray(episode_start).reshape(-1).astype(bool)
            if starts.shape != (n_envs,):
                raise ValueError(
                    f"episode_start must have {n_envs} entries, got shape {starts.shape}"
                )
            h = np.where(starts[:, None], initial, h)
        return torch.as_tensor(h, dtype=self.rsnn.log_std.dtype, device=self.device)


def _draw(
    generators: Generators, n_envs: int, size: int, sampler, device: torch.device
) -> torch.Tensor:
    """``(n_envs, size)`` draws of ``sampler`` (torch.rand or torch.randn).

    From one generator or from one generator per env (row i from generator i).
    """
    if generators is None or isinstance(generators, torch.Generator):
        return sampler((n_envs, size), generator=generators, device=device)
    if len(generators) != n_envs:
        raise ValueError(f"need one generator per env ({n_envs}), got {len(generators)}")
    return torch.stack([sampler(size, generator=g, device=device) for g in generators])
