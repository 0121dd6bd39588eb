"""``SNNPolicy``: an SNN actor as a Stable-Baselines3 actor-critic policy (PPO, A2C)."""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from functools import partial
from typing import Any, cast

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import check_for_nested_spaces, preprocess_obs
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from snn_policy.checks import space_shape
from snn_policy.distribution import SNNDistribution, sample_from_uniforms
from snn_policy.io import write_atomic
from snn_policy.network import (
    DEFAULT_ACTIVATION,
    DEFAULT_HIDDEN_SIZES,
    DEFAULT_OUTPUT_STD,
    architecture,
    default_stochastic_sizes,
)
from snn_policy.normalization import NormalizedFlattenExtractor

_OLD_NET_ARCH_WARNING = (
    "As shared layers in the mlp_extractor are removed since SB3 v1.8.0, you should now pass "
    "directly a dictionary and not a list (net_arch=dict(pi=..., vf=...) instead of "
    "net_arch=[dict(pi=..., vf=...)])"
)
_ARRAY_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)
_FLATTEN_EXTRACTORS = (FlattenExtractor, NormalizedFlattenExtractor)

NetArch = list[int] | dict[str, list[int]] | list[dict[str, list[int]]]


def actor_latent(policy: ActorCriticPolicy, observations: torch.Tensor) -> torch.Tensor:
    """What an SB3 actor-critic policy's action head (an `SNNPolicy`'s SNN) takes.

    The observations ``(B, *obs_shape)``, preprocessed as SB3 does (``preprocess_obs``), through
    the actor's features extractor (shared with the critic or not), then the actor's layers of
    the MLP extractor: ``(B, latent_dim)``.
    """
    features = policy.pi_features_extractor(
        preprocess_obs(observations, policy.observation_space, policy.normalize_images))
    return policy.mlp_extractor.forward_actor(features)


def _value_arch(
    net_arch: NetArch | None, features_extractor_class: type[BaseFeaturesExtractor]
) -> list[int]:
    """The value network's layer sizes from ``net_arch`` (the actor is the SNN).

    As SB3's ``ActorCriticPolicy``: the pre-1.8 list format ``[dict(vf=[...])]`` is converted
    with SB3's warning, and the default is ``[64, 64]``, or no layer after a ``NatureCNN``.

    Raises:
        ValueError: ``net_arch`` has other keys than ``pi`` and ``vf``, actor layers, or sizes
            that are not integers.
    """
    if isinstance(net_arch, list) and net_arch and isinstance(net_arch[0], dict):
        warnings.warn(_OLD_NET_ARCH_WARNING, UserWarning, stacklevel=3)
        net_arch = net_arch[0]
    if net_arch is None:
        return [] if features_extractor_class == NatureCNN else [64, 64]
    if isinstance(net_arch, dict):
        unknown = set(net_arch) - {"pi", "vf"}
        if unknown or net_arch.get("pi"):
            raise ValueError(
                "SNNPolicy's net_arch describes the value network only (a list, or "
                "dict(vf=[...])); set the actor with hidden_sizes/stochastic_sizes, got "
                f"{net_arch}"
            )
        net_arch = net_arch.get("vf", [])
    sizes = [int(n) for n in net_arch if isinstance(n, (int, np.integer))]
    if len(sizes) != len(net_arch):
        raise ValueError(f"SNNPolicy's net_arch must list layer sizes (integers), got {net_arch}")
    return sizes


def _check_action_space(action_space: spaces.Space) -> None:
    """Refuse action spaces that a Gaussian mixture cannot model.

    Raises:
        ValueError: ``action_space`` is not a ``Box``.
    """
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"SNNPolicy models continuous actions (a Gaussian mixture) and needs a Box action "
            f"space, got {action_space}; for Discrete, MultiDiscrete or MultiBinary actions use "
            "one of SB3's own policies (e.g. 'MlpPolicy')"
        )


def _features_extractor_class(
    observation_space: spaces.Space,
    features_extractor_class: type[BaseFeaturesExtractor] | None,
) -> type[BaseFeaturesExtractor]:
    """The features extractor for ``observation_space``, checked.

    None gives :class:`~snn_policy.NormalizedFlattenExtractor` for array observations and SB3's
    ``CombinedExtractor`` (as ``MultiInputPolicy``) for ``Dict`` observations.

    Raises:
        ValueError: an observation space SB3 cannot preprocess, or a flattening extractor for
            ``Dict`` observations.
        NotImplementedError: a nested ``Dict`` (SB3's own error).
    """
    check_for_nested_spaces(observation_space)
    if isinstance(observation_space, spaces.Dict):
        subspaces = list(observation_space.spaces.values())
    else:
        subspaces = [observation_space]
    if not all(isinstance(space, _ARRAY_SPACES) for space in subspaces):
        raise ValueError(
            "SNNPolicy takes Box, Discrete, MultiDiscrete or MultiBinary observations, or a Dict "
            f"of them (what SB3 preprocesses), got {observation_space}"
        )
    if not isinstance(observation_space, spaces.Dict):
        return features_extractor_class or NormalizedFlattenExtractor
    if features_extractor_class is None:
        return CombinedExtractor
    if issubclass(features_extractor_class, _FLATTEN_EXTRACTORS):
        raise ValueError(
            f"{features_extractor_class.__name__} flattens array observations and cannot take "
            f"the Dict observation space {observation_space}; use SB3's CombinedExtractor (the "
            "default for Dict observations, as in MultiInputPolicy) or an extractor for Dict "
            "observations"
        )
    return features_extractor_class


# What SB3's off-policy algorithms read of their policy as they set up.
OFF_POLICY_PARTS = ("actor", "critic", "critic_target", "actor_target", "q_net", "q_net_target")


class SNNPolicy(ActorCriticPolicy):
    """Actor-critic policy whose actor is a hybrid stochastic network (SNN).

    Observations pass through the features extractor (by default
    :class:`~snn_policy.NormalizedFlattenExtractor`, a flatten whose input normalization the EM
    trainer can set from demonstrations; for ``Dict`` observations SB3's ``CombinedExtractor``,
    as in ``MultiInputPolicy``), then the SNN, whose input is the extractor's output, gives the
    action distribution :class:`~snn_policy.SNNDistribution`, a Gaussian mixture over the
    stochastic units' configurations. The value function is a separate MLP (``net_arch``) on the
    same features, as in SB3 (the SNN's own input normalizer stays the identity: the policy
    normalizes in its features extractor, so that the critic sees normalized observations too).
    Used exactly like SB3's policies::

        PPO(SNNPolicy, env)  # the default layout, see `SNN`
        PPO(SNNPolicy, env, policy_kwargs=dict(stochastic_sizes=(0, 2), activation="sigmoid",
                                               output_std="learned"))  # the paper's

    The action space must be a ``Box`` (of any shape: the SNN models the flattened action);
    observations may be ``Box``, ``Discrete``, ``MultiDiscrete``, ``MultiBinary`` or a ``Dict``
    of them. Sampled actions (``deterministic=False``) come from torch's global generator, which
    the algorithms' ``seed`` / ``set_random_seed`` seed.

    When ``ortho_init`` is set, SB3's orthogonal initialization is applied to the features
    extractor, the value network and the SNN's output layer (gain 0.01, like SB3's action head);
    the SNN's hidden layers keep PyTorch's default initialization.

    Args:
        observation_space: observation space.
        action_space: a ``Box`` action space.
        lr_schedule: learning-rate schedule of the policy optimizer (RL fine-tuning).
        hidden_sizes: SNN units per hidden layer (default ``(20, 15)``).
        stochastic_sizes: Bernoulli units per hidden layer (same length as hidden_sizes);
            None: the default layout, three in the first layer (see :class:`~snn_policy.SNN`).
        activation: SNN deterministic-unit activation: ``"tanh"`` (the default),
            ``"sigmoid"`` (the paper's), ``"relu"``.
        output_std: ``"predicted"`` (the default: a std per observation and configuration,
            the learned one plus a linear head on the last hidden layer, see
            :class:`~snn_policy.SNN`), ``"learned"`` (one state-independent std per action
            dim, the paper's) or a fixed float. A learned
            std is fitted by ``EMTrainer`` (or, with ``target_precisions``, set from the
            demonstrations' covariances, the head staying at zero), so ``predict(...,
            deterministic=False)`` samples with the demonstrations' noise.
        log_std_init: initial log std of the learned std.
        max_enumeration_bits: largest number of Bernoulli units for which the action
            distribution is enumerated exactly (above it: estimated log-probabilities).
        output_covariance: ``"diagonal"`` or ``"full"`` (a learned, or with a predicted std
            predicted, correlation between action dims; see :class:`~snn_policy.SNN`).
        log_prob_samples: samples M of the estimated log-probability (large k only).
        crn_seed: seed of that estimate's common random numbers.
        hold_draws: :meth:`predict` with ``deterministic=False`` holds one uniform per
            Bernoulli unit for each env's episode (returned as the ``state``, redrawn where
            ``episode_start`` is True), so the configuration changes only where a firing
            probability crosses its uniform; the Gaussian output noise is still drawn at
            every step. False (SB3's behaviour): a fresh configuration at every call. This
            holds in :meth:`predict` only; for PPO/A2C's rollouts see ``use_sde``. Measured
            on the quadrotor (``docs/results.md#snn-draws-held-for-the-episode``).
        net_arch: value network layer sizes, a list or ``dict(vf=[...])`` (SB3's old format
            ``[dict(vf=[...])]`` is converted with SB3's warning); default ``[64, 64]``, or
            ``[]`` after a ``NatureCNN`` features extractor, as in SB3. The actor is the SNN:
            ``pi`` layers are refused.
        activation_fn: activation of the value network.
        ortho_init: orthogonal initialization (see above).
        use_sde: held draws in SB3's rollouts, through gSDE's hooks (``PPO(SNNPolicy, env,
            use_sde=True, sde_sample_freq=n)``). gSDE holds the noise of a Gaussian head's
            weights, so that exploration is a function of the state between redraws; here
            :meth:`reset_noise`, which the algorithms call at each rollout's start and every
            ``sde_sample_freq`` steps (-1: at the rollout's start only), draws one uniform per
            env and Bernoulli unit, and sampled actions take their configuration from them
            (h_j = [v_j < p(h_j = 1 | x)]) until the next redraw, as :meth:`predict` does with
            ``hold_draws`` over an episode. The Gaussian output noise is drawn at every step,
            and the log-probabilities (PPO's ratio, the entropy estimate) stay those of the
            mixture. Only the rollouts (the policy's ``forward``) hold them: :meth:`predict`
            follows ``hold_draws``, and a batch of another number of rows than the last
            ``reset_noise`` samples afresh. ``snn_policy.HeldDrawsPerEpisode`` holds them for
            each episode instead. False: a fresh configuration at every step.
        full_std: gSDE option, a no-op here; accepted and saved as SB3's policies do.
        use_expln: gSDE option, a no-op here; accepted and saved as SB3's policies do.
        squash_output: must be False: SB3 squashes only a gSDE Gaussian head; the SNN's actions are
            clipped to the action space by ``predict`` and the algorithms.
        features_extractor_class: features extractor class; None: the default above.
        features_extractor_kwargs: its keyword arguments.
        share_features_extractor: one features extractor for actor and critic.
        normalize_images: divide image observations by 255.
        optimizer_class: optimizer used by the RL algorithm.
        optimizer_kwargs: its keyword arguments (excluding the learning rate).

    Raises:
        ValueError: a non-``Box`` action space, an observation space SB3 cannot preprocess, a
            flattening features extractor for ``Dict`` observations, ``squash_output=True``,
            or ``pi`` layers in ``net_arch``.
        NotImplementedError: a nested ``Dict`` observation space (as SB3).
    """

    action_dist: SNNDistribution

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        hidden_sizes: Sequence[int] = DEFAULT_HIDDEN_SIZES,
        stochastic_sizes: Sequence[int] | None = None,
        activation: str = DEFAULT_ACTIVATION,
        output_std: float | str = DEFAULT_OUTPUT_STD,
        log_std_init: float = 0.0,
        max_enumeration_bits: int = 12,
        output_covariance: str = "diagonal",
        log_prob_samples: int = 64,
        crn_seed: int = 0,
        hold_draws: bool = False,
        net_arch: NetArch | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        use_sde: bool = False,
        full_std: bool = True,
        use_expln: bool = False,
        squash_output: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = True,
        normalize_images: bool = True,
        optimizer_class: type[torch.optim.Optimizer] = torch.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if squash_output:
            raise ValueError(
                "SNNPolicy does not support squash_output=True: SB3 squashes the actions of "
                "gSDE's Gaussian head (tanh); the SNN's actions are a Gaussian mixture, clipped "
                "to the action space instead"
            )
        _check_action_space(action_space)
        extractor_class = _features_extractor_class(observation_space, features_extractor_class)
        # Read by _build, which the parent constructor calls.
        self.hidden_sizes = tuple(int(n) for n in hidden_sizes)
        self.stochastic_sizes = (default_stochastic_sizes(hidden_sizes) if stochastic_sizes is None
                                 else tuple(int(s) for s in stochastic_sizes))
        self.activation = activation
        self.output_std = output_std
        self.max_enumeration_bits = max_enumeration_bits
        self.output_covariance = output_covariance
        self.log_prob_samples = log_prob_samples
        self.crn_seed = crn_seed
        self.hold_draws = bool(hold_draws)
        self.full_std = full_std
        self.use_expln = use_expln
        self.value_net_arch = _value_arch(net_arch, extractor_class)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=dict(pi=[], vf=self.value_net_arch),
            activation_fn=activation_fn,
            ortho_init=ortho_init,
            use_sde=False,
            log_std_init=log_std_init,
            features_extractor_class=extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            share_features_extractor=share_features_extractor,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
        # Read by SB3's algorithms (reset_noise) and saved; the parent got False so that it
        # builds no gSDE distribution of its own.
        self.use_sde = bool(use_sde)

    def reset_noise(self, n_envs: int = 1) -> None:
        """Draw the held uniforms for ``n_envs`` rows (``use_sde``; SB3's algorithms call it).

        One uniform per row and Bernoulli unit, from torch's global generator (which the
        algorithms' ``seed`` seeds), on the policy's device.

        Args:
            n_envs: rows of the batches that sample with them (the envs of a rollout).

        Raises:
            ValueError: ``use_sde`` is False (as SB3, which has this only with gSDE).
        """
        if not self.use_sde:
            raise ValueError("reset_noise() holds the SNN's draws in rollouts and needs "
                             "use_sde=True")
        self.action_dist.hold_uniforms(
            torch.rand((int(n_envs), self.snn.n_stochastic), device=self.device))

    def _build(self, lr_schedule: Schedule) -> None:
        """Create the value network, the SNN actor and the optimizer."""
        self._build_mlp_extractor()
        self.action_dist = SNNDistribution(
            int(np.prod(space_shape(self.action_space))), self.log_prob_samples, self.crn_seed
        )
        self.snn = self.action_dist.proba_distribution_net(
            self.mlp_extractor.latent_dim_pi,
            hidden_sizes=self.hidden_sizes,
            stochastic_sizes=self.stochastic_sizes,
            activation=self.activation,
            output_std=self.output_std,
            log_std_init=self.log_std_init,
            max_enumeration_bits=self.max_enumeration_bits,
            output_covariance=self.output_covariance,
        )
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        if self.ortho_init:
            module_gains = {
                self.mlp_extractor: np.sqrt(2),
                self.snn.output: 0.01,
                self.value_net: 1.0,
            }
            extractors = {self.pi_features_extractor, self.vf_features_extractor}
            module_gains.update(dict.fromkeys(extractors, np.sqrt(2)))
            for module, gain in module_gains.items():
                module.apply(partial(self.init_weights, gain=gain))
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def save(self, path: str | os.PathLike) -> None:
        """Save constructor arguments and weights (SB3 format), atomically.

        Args:
            path: the file to write; an existing file is replaced.
        """
        write_atomic(path, super().save)

    @property
    def log_std(self) -> torch.Tensor:  # type: ignore[override]  # SB3's is its head's parameter
        """The SNN's state-independent output log std, shape ``(action_dim,)`` (PPO/A2C log it).

        With a full covariance it is the factor's diagonal, not each action's marginal std.
        """
        return self.snn.log_std

    def __getattr__(self, name: str) -> torch.Tensor | nn.Module:
        """Submodules, parameters and buffers (``nn.Module``), with clear errors for misuse.

        sb3-contrib's ``RecurrentPPO`` reads its policy's ``lstm_actor``, and SB3's off-policy
        algorithms (SAC, TD3, DQN) their policy's ``actor``/``critic`` or ``q_net``,
        before any check of the policy's class; for SNNPolicy that read says which algorithms
        the policy is for.

        Raises:
            AttributeError: ``name`` is no attribute (as ``nn.Module``).
        """
        if name in OFF_POLICY_PARTS:
            raise AttributeError(
                f"SNNPolicy has no {name}: it is an ActorCriticPolicy for SB3's on-policy "
                "algorithms (PPO, A2C); SAC, TD3, DDPG and DQN build their own actor and "
                "critics and need their own policy classes"
            )
        if name == "lstm_actor":
            raise AttributeError(
                "SNNPolicy has no lstm_actor: it is a feed-forward policy for PPO and A2C, and "
                "sb3-contrib's RecurrentPPO needs a RecurrentActorCriticPolicy (a recurrent SNN "
                "is RecurrentSNNPolicy, trained by SMCEMTrainer)"
            )
        return super().__getattr__(name)

    def predict(  # type: ignore[override]  # the state is one array, as RecurrentSNNPolicy's
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: np.ndarray | tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, np.ndarray | tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``; with ``hold_draws``, the held uniforms are the state.

        Without ``hold_draws``, or with ``deterministic=True``, this is SB3's ``predict``
        (the state is passed through). Otherwise each env's configuration is
        ``h_j = [u_j < p(h_j = 1 | x)]`` with the uniforms ``u`` of the state, then Gaussian
        noise is added; actions are clipped to the action space.

        Args:
            observation: ``(n_envs, *obs_shape)``, or one observation.
            state: ``(n_envs, k)`` uniforms returned by the previous call, or None to draw
                them (from torch's global generator).
            episode_start: ``(n_envs,)``; True rows draw new uniforms.
            deterministic: the most probable configuration's mean (SB3's ``predict``).

        Returns:
            Actions ``(n_envs, *action_shape)`` (or ``action_shape`` for one observation)
            and the state.

        Raises:
            ValueError: ``state`` does not hold one row of k uniforms per env.
        """
        if not self.hold_draws or deterministic:
            return super().predict(observation, cast(Any, state), episode_start, deterministic)
        self.set_training_mode(False)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        with torch.no_grad():
            latent = actor_latent(self, cast(torch.Tensor, obs_tensor))
        n, k = latent.shape[0], self.snn.n_stochastic
        fresh = torch.rand((n, k), device=latent.device)
        if state is None:
            uniforms = fresh
        else:
            held = torch.as_tensor(np.asarray(state), dtype=fresh.dtype, device=latent.device)
            if held.shape != (n, k):
                raise ValueError(f"state must hold ({n}, {k}) uniforms (envs, Bernoulli units), "
                                 f"got shape {tuple(held.shape)}")
            restart = torch.zeros(n, dtype=torch.bool, device=latent.device)
            if episode_start is not None:
                restart = torch.as_tensor(np.asarray(episode_start, dtype=bool).reshape(n),
                                          device=latent.device)
            uniforms = torch.where(restart[:, None], fresh, held)
        with torch.no_grad():
            actions = sample_from_uniforms(self.snn, latent, uniforms)
        box = cast(spaces.Box, self.action_space)  # checked in the constructor
        array = np.clip(actions.cpu().numpy().reshape((-1, *box.shape)), box.low, box.high)
        if not vectorized:
            array = array.squeeze(axis=0)
        return array, uniforms.cpu().numpy()

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> torch.Tensor:
        """SB3's ``_predict``, sampling afresh: the draws ``use_sde`` holds are the rollouts'.

        Args:
            observation: preprocessed by SB3's ``predict``, ``(B, *obs_shape)``.
            deterministic: the most probable configuration's mean.

        Returns:
            Actions ``(B, action_dim)``.
        """
        distribution = self.get_distribution(observation)
        assert isinstance(distribution, SNNDistribution)  # _get_action_dist_from_latent's
        return distribution.mode() if deterministic else distribution.sample(held=False)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> SNNDistribution:
        """The SNN's action distribution for actor latents ``(B, features_dim)``."""
        return self.action_dist.proba_distribution(self.snn, latent_pi)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            **architecture(self.snn),
            log_prob_samples=self.log_prob_samples,
            crn_seed=self.crn_seed,
            hold_draws=self.hold_draws,
            net_arch=list(self.value_net_arch),
            full_std=self.full_std,
            use_expln=self.use_expln,
            squash_output=self.squash_output,
            share_features_extractor=self.share_features_extractor,
        )
        return data
