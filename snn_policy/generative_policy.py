"""``GenerativePolicy``: a diffusion or flow-matching model as an SB3 policy, for evaluation.

It subclasses SB3's ``BasePolicy`` (an actor without a critic): ``predict(obs, state=None,
episode_start=None, deterministic=False)`` is SB3's own, so ``evaluate_policy`` and VecEnvs run
it, and ``save``/``load`` are SB3's (written atomically). Each call acts with one sample per
observation.

It is not a policy for PPO or A2C: these need the log-probability of an action, which a
diffusion or flow model does not give in closed form; given to them, it raises ``TypeError``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor

from snn_policy.checks import refuse_rl_construction, space_shape
from snn_policy.diffusion import DiffusionModel
from snn_policy.flow import FlowModel
from snn_policy.generative import GenerativeModel
from snn_policy.io import write_atomic
from snn_policy.network import architecture

MODEL_KINDS: dict[str, type[GenerativeModel]] = {"diffusion": DiffusionModel, "flow": FlowModel}
Generators = torch.Generator | Sequence[torch.Generator] | None
SelfGenerativePolicy = TypeVar("SelfGenerativePolicy", bound="GenerativePolicy")

_NOT_AN_RL_POLICY = (
    "GenerativePolicy was called as SB3's RL algorithms build their policy (a third positional "
    "argument, the lr_schedule, or use_sde), but it is not a policy for PPO or A2C: they need "
    "the log-probability of an action, which a diffusion or flow model does not give in closed "
    "form. It is trained by snn_policy.GenerativeTrainer and evaluated with predict (SB3's "
    "evaluate_policy runs it). Build it as GenerativePolicy(observation_space, action_space, "
    "kind='diffusion' or 'flow', network_kwargs=...); to fine-tune with PPO use SNNPolicy"
)


class GenerativePolicy(BasePolicy):
    """SB3 policy acting with samples of a :class:`~snn_policy.DiffusionModel` or FlowModel.

    Observations (a ``Box``) are flattened and fed to the model, which normalizes them itself
    (``GenerativeTrainer.fit(policy, ..., normalize_inputs=True)``). Actions are one sample per
    observation, of any ``Box`` shape (the model generates them flattened); ``predict`` clips
    them to the action space.

    - ``deterministic=False``: a sample from fresh noise, drawn from the generator set by
      :meth:`seed` (torch's global generator before any :meth:`seed` call).
    - ``deterministic=True``: the sample from one fixed noise vector (``fixed_noise``, drawn
      from N(0, I) with ``noise_seed``, the same for every observation and call), so the action
      is a deterministic function of the observation: one of the modes the model found, not
      the mean of p(y|x) (which may lie between the modes).

    Args:
        observation_space: a ``Box``.
        action_space: a ``Box``.
        kind: ``"diffusion"`` or ``"flow"``.
        network_kwargs: keyword arguments of the model (``hidden_sizes``, ``n_steps``, ...;
            its input and output widths come from the spaces).
        noise_seed: the seed of ``fixed_noise``.
        normalize_images: divide image observations by 255 (as SB3).

    Raises:
        TypeError: called as an RL algorithm builds its policy (a third positional argument,
            ``lr_schedule`` or ``use_sde``).
        ValueError: a space that is not a ``Box``, or an unknown ``kind``.
    """

    fixed_noise: torch.Tensor

    def __new__(
        cls: type[SelfGenerativePolicy], *args: Any, **kwargs: Any
    ) -> SelfGenerativePolicy:
        """Refuse, with an explanation, the call by which SB3's algorithms build a policy."""
        refuse_rl_construction(args, kwargs, _NOT_AN_RL_POLICY)
        return super().__new__(cls)

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        kind: str = "diffusion",
        network_kwargs: dict[str, Any] | None = None,
        noise_seed: int = 0,
        normalize_images: bool = True,
    ) -> None:
        for name, space in (("observation", observation_space), ("action", action_space)):
            if not isinstance(space, spaces.Box):
                raise ValueError(f"GenerativePolicy needs a Box {name} space, got {space}")
        if kind not in MODEL_KINDS:
            raise ValueError(f"unknown kind {kind!r}; choose one of {sorted(MODEL_KINDS)}")
        super().__init__(observation_space, action_space, FlattenExtractor,
                         normalize_images=normalize_images)
        self.features_extractor = self.make_features_extractor()
        self.kind = kind
        self.network_kwargs = dict(network_kwargs or {})
        self.noise_seed = int(noise_seed)
        action_dim = int(np.prod(space_shape(action_space)))
        self.model = MODEL_KINDS[kind](self.features_extractor.features_dim, action_dim,
                                       **self.network_kwargs)
        fixed = torch.randn(action_dim, generator=torch.Generator().manual_seed(self.noise_seed))
        self.register_buffer("fixed_noise", fixed)
        self.generator: torch.Generator | None = None

    @classmethod
    def from_model(
        cls: type[SelfGenerativePolicy],
        model: GenerativeModel,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        noise_seed: int = 0,
    ) -> SelfGenerativePolicy:
        """A policy acting with (a copy of) a trained bare model.

        Raises:
            ValueError: the model's widths do not match the spaces, or its class is not one of
                the kinds.
        """
        kinds = {model_class: kind for kind, model_class in MODEL_KINDS.items()}
        if type(model) not in kinds:
            raise ValueError(f"no policy kind for a {type(model).__name__}")
        policy = cls(observation_space, action_space, kind=kinds[type(model)],
                     network_kwargs=architecture(model), noise_seed=noise_seed)
        if (policy.model.input_dim, policy.model.output_dim) != (model.input_dim,
                                                                 model.output_dim):
            raise ValueError(f"the model maps {model.input_dim} inputs to {model.output_dim} "
                             f"outputs, but the spaces need {policy.model.input_dim} to "
                             f"{policy.model.output_dim}")
        policy.model.load_state_dict(model.state_dict())
        return policy.to(model.input_normalizer.mean.device).eval()

    def seed(self, seed: int | None) -> None:
        """Draw :meth:`predict`'s noise from a generator seeded with ``seed``.

        Args:
            seed: the seed (None: torch's global generator).
        """
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator(device=self.device).manual_seed(int(seed))

    @torch.no_grad()
    def act(
        self,
        observations: np.ndarray | torch.Tensor,
        generator: Generators = None,
        deterministic: bool = False,
    ) -> np.ndarray:
        """Actions for a batch of envs, with explicit random draws (unclipped).

        Args:
            observations: ``(n_envs, *obs_shape)``.
            generator: a torch.Generator for all envs, or one per env (row i's noise from
                generator i, so a rollout's draws do not depend on the others), or None for
                torch's global generator.
            deterministic: act with ``fixed_noise`` (see the class docs).

        Returns:
            Shape ``(n_envs, *action_shape)``.
        """
        self.set_training_mode(False)
        obs = torch.as_tensor(observations, dtype=torch.float32, device=self.device)
        shape = space_shape(self.observation_space)
        if obs.ndim != len(shape) + 1 or tuple(obs.shape[1:]) != shape:
            raise ValueError(f"observations must have shape (n_envs, "
                             f"{', '.join(map(str, shape))}), got {tuple(obs.shape)}")
        actions = self._actions(obs, generator, deterministic)
        return actions.cpu().numpy().reshape(-1, *space_shape(self.action_space))

    def _predict(  # type: ignore[override]  # Box observations only (checked in __init__)
        self, observation: torch.Tensor, deterministic: bool = False
    ) -> torch.Tensor:
        """One sample per observation ``(n_envs, *obs_shape)``: ``(n_envs, action_dim)``."""
        return self._actions(observation, self.generator, deterministic)

    def _actions(
        self, observations: torch.Tensor, generator: Generators, deterministic: bool
    ) -> torch.Tensor:
        """The model's actions ``(n_envs, action_dim)`` from fresh or fixed noise."""
        features = self.extract_features(observations, self.features_extractor)
        n_envs, action_dim = features.shape[0], self.model.output_dim
        if deterministic:
            noise = self.fixed_noise.expand(n_envs, action_dim)
        elif generator is None or isinstance(generator, torch.Generator):
            noise = torch.randn((n_envs, action_dim), generator=generator, device=self.device)
        elif len(generator) == n_envs:
            noise = torch.stack([torch.randn(action_dim, generator=g, device=self.device)
                                 for g in generator])
        else:
            raise ValueError(f"need one generator per env ({n_envs}), got {len(generator)}")
        return self.model.generate(features, noise[None])[0]

    def save(self, path: str | os.PathLike) -> None:
        """Save constructor arguments and weights (SB3 format), atomically.

        Args:
            path: the file to write; an existing file is replaced.
        """
        write_atomic(path, super().save)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(kind=self.kind, network_kwargs=architecture(self.model),
                    noise_seed=self.noise_seed)
        return data
