"""Stable-Baselines3's policy-generic tests, adapted to ``SNNPolicy``.

Each test names the SB3 test it adapts (``tests/<file>.py::<test>`` in DLR-RM/stable-baselines3).
They run PPO and A2C with ``policy=SNNPolicy`` and a tiny SNN. What SNNPolicy cannot model is
refused at construction, with an error that names the space or argument; the refusals are
tested here too. Stricter than SB3 where the SNN allows it: predictions after a load are
compared exactly, and the sampling path too (it draws from torch's global generator, which the
algorithms' ``set_random_seed`` seeds).
"""

import warnings
from copy import deepcopy
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.envs import (
    BitFlippingEnv,
    FakeImageEnv,
    IdentityEnvBox,
    SimpleMultiObsEnv,
)
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.sb2_compat.rmsprop_tf_like import RMSpropTFLike
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize
from torch import nn

from snn_policy import NormalizedFlattenExtractor, SNNPolicy

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ALGORITHMS = [PPO, A2C]
SNN = dict(hidden_sizes=(8,), stochastic_sizes=(2,))
BOX32 = spaces.Box(-1, 1, (2,), np.float32)
BOX64 = spaces.Box(-1, 1, (2,), np.float64)
DEVICES = ["cpu", "auto", "cuda"]


def on_policy(algorithm: type, **policy_kwargs: Any) -> dict[str, Any]:
    """Small rollouts and one epoch, the SNN above and ``policy_kwargs``."""
    kwargs: dict[str, Any] = dict(n_steps=64, policy_kwargs=dict(SNN, **policy_kwargs))
    if algorithm is PPO:
        kwargs.update(batch_size=64, n_epochs=1)
    return kwargs


def skip_unavailable(device: str) -> None:
    if device == "cuda" and not torch.cuda.is_available():
        pytest.skip("CUDA not available")


@dataclass
class DummyEnv(gym.Env):
    """Random observations of any space, zero reward (SB3's tests/test_spaces.py::DummyEnv)."""

    observation_space: spaces.Space
    action_space: spaces.Space

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            super().reset(seed=seed)
            self.observation_space.seed(seed)
        return self.observation_space.sample(), {}


def dummy_env(observation_space: spaces.Space, action_space: spaces.Space = BOX32) -> gym.Env:
    return gym.wrappers.TimeLimit(DummyEnv(observation_space, action_space), 32)


def dict_space(channel_last: bool = False, vec_only: bool = False) -> spaces.Dict:
    """The observation space of SB3's tests/test_dict_env.py::DummyDictEnv."""
    vec = spaces.Box(-1, 1, (2,), np.float32)
    if vec_only:
        return spaces.Dict({"vec": vec})
    shape = (36, 36, 1) if channel_last else (1, 36, 36)
    return spaces.Dict({
        "img": spaces.Box(0, 255, shape, np.uint8), "vec": vec, "discrete": spaces.Discrete(4)
    })


# tests/test_spaces.py


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("action_space", [
    spaces.Box(-2, 2, (1,), np.float32),
    spaces.Box(-1, 1, (2, 2), np.float32),  # DummyMultidimensionalAction
])
def test_box_action_spaces_of_any_shape(algorithm, action_space):  # test_action_spaces
    env = dummy_env(BOX32, action_space)
    model = algorithm(SNNPolicy, env, seed=0, **on_policy(algorithm)).learn(64)
    obs, _ = env.reset(seed=0)
    for deterministic in (True, False):
        action, _ = model.predict(obs, deterministic=deterministic)
        assert action.shape == action_space.shape and action_space.contains(action)
    _, log_prob, _ = model.policy.evaluate_actions(
        torch.as_tensor(obs[None]), torch.zeros(1, int(np.prod(action_space.shape)))
    )
    assert log_prob.shape == (1,)


@pytest.mark.parametrize("action_space", [
    spaces.Discrete(3), spaces.MultiDiscrete([3, 2]), spaces.MultiBinary(4),
    spaces.MultiBinary([2, 3]),
])
def test_non_box_action_spaces_are_refused_at_construction(action_space):
    # test_action_spaces (CartPole), test_multidim_binary_not_supported
    message = rf"needs a Box action space, got {type(action_space).__name__}\("
    with pytest.raises(ValueError, match=message):
        SNNPolicy(BOX32, action_space, lambda _: 1e-3)
    for algorithm in ALGORITHMS:
        env = dummy_env(BOX32, action_space)
        if isinstance(action_space, spaces.MultiBinary) and len(action_space.shape) > 1:
            # SB3 refuses it itself, before building the policy.
            with pytest.raises(AssertionError, match="Multi-dimensional MultiBinary"):
                algorithm(SNNPolicy, env)
        else:
            with pytest.raises(ValueError, match=message):
                algorithm(SNNPolicy, env)
    with pytest.raises(ValueError, match=r"got Discrete\(2\)"):
        PPO(SNNPolicy, "CartPole-v1")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("observation_space", [
    spaces.Discrete(4),  # test_discrete_obs_space
    spaces.MultiDiscrete([4, 3]),  # test_identity_spaces
    spaces.MultiBinary(8),
    spaces.MultiBinary((3, 2)),
    spaces.Box(-1, 1, (2, 3), np.float32),
    spaces.Box(0, 255, (12, 12, 1), np.uint8),  # an image, transposed by SB3
], ids=lambda space: str(space))
def test_observation_spaces(algorithm, observation_space):
    env = dummy_env(observation_space)
    model = algorithm(SNNPolicy, env, seed=0, **on_policy(algorithm)).learn(64)
    assert model.policy.snn.input_dim == model.policy.features_dim
    evaluate_policy(model, env, n_eval_episodes=2, warn=False)


def test_unsupported_observation_spaces_are_refused_at_construction():
    tuple_space = spaces.Tuple((BOX32, spaces.Discrete(2)))
    with pytest.raises(ValueError, match=r"takes Box, Discrete.*got Tuple"):
        SNNPolicy(tuple_space, BOX32, lambda _: 1e-3)
    with pytest.raises(NotImplementedError, match="observation space is not supported"):
        PPO(SNNPolicy, dummy_env(tuple_space))  # SB3's rollout buffer refuses it first
    nested = spaces.Dict({"vec": BOX32, "nested": spaces.Dict({"d": spaces.Discrete(4)})})
    with pytest.raises(NotImplementedError, match="Nested observation spaces"):  # test_dict_nested
        SNNPolicy(nested, BOX32, lambda _: 1e-3)
    with pytest.raises(NotImplementedError, match="Nested observation spaces"):
        PPO(SNNPolicy, dummy_env(nested))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("observation_space", [
    BOX32, BOX64, spaces.Dict({"a": BOX32, "b": BOX32}), spaces.Dict({"a": BOX32, "b": BOX64}),
], ids=["box32", "box64", "dict32", "dict64"])
@pytest.mark.parametrize("action_space", [BOX32, BOX64], ids=["box32", "box64"])
def test_float64_spaces(algorithm, observation_space, action_space):  # test_float64_action_space
    env = dummy_env(observation_space, action_space)
    model = algorithm(SNNPolicy, env, **on_policy(algorithm, net_arch=[12])).learn(64)
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=False)
    assert action.dtype == action_space.dtype


# tests/test_dict_env.py


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("channel_last", [False, True])
def test_dict_spaces(algorithm, channel_last):
    env = dummy_env(dict_space(channel_last))
    kwargs = on_policy(algorithm, net_arch=[16], features_extractor_kwargs=dict(cnn_output_dim=16))
    model = algorithm(SNNPolicy, env, gamma=0.5, seed=1, **kwargs).learn(64)
    policy = model.policy
    # The SNN's input is the combined extractor's output: 16 CNN features, 2 + 4 flattened.
    assert isinstance(policy.features_extractor, CombinedExtractor)
    assert policy.snn.input_dim == policy.features_dim == 16 + 2 + 4
    evaluate_policy(model, env, n_eval_episodes=2, warn=False)
    obs = model.get_env().reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1, 2)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_goal_env(algorithm):
    env = BitFlippingEnv(n_bits=4, continuous=True)
    model = algorithm(SNNPolicy, env, **on_policy(algorithm)).learn(64)
    evaluate_policy(model, model.get_env(), n_eval_episodes=2, warn=False)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_dict_consistency(algorithm):  # test_consistency
    """A Dict of one vector gives the same network and actions as that vector alone."""
    dict_env = DummyEnv(dict_space(vec_only=True), BOX32)
    dict_env.reset(seed=10)
    dict_env = gym.wrappers.TimeLimit(dict_env, 100)
    flat_env = gym.wrappers.FlattenObservation(dict_env)
    obs, _ = dict_env.reset()
    kwargs = on_policy(algorithm, net_arch=[8, 8])
    dict_model = algorithm(SNNPolicy, dict_env, gamma=0.5, seed=1, **kwargs)
    before_1, _ = dict_model.predict(obs, deterministic=True)
    dict_model.learn(128)
    flat_model = algorithm(SNNPolicy, flat_env, gamma=0.5, seed=1, **kwargs)
    before_2, _ = flat_model.predict(obs["vec"], deterministic=True)
    flat_model.learn(128)
    after_1, _ = dict_model.predict(obs, deterministic=True)
    after_2, _ = flat_model.predict(obs["vec"], deterministic=True)
    np.testing.assert_allclose(before_1, before_2)
    np.testing.assert_allclose(after_1, after_2)


def test_dict_vec_framestack_and_vec_normalize():  # test_dict_vec_framestack, test_vec_normalize
    stacked = VecFrameStack(
        DummyVecEnv([lambda: SimpleMultiObsEnv(random_start=True, discrete_actions=False)]),
        n_stack=3,
        channels_order={"vec": None, "img": "first"},
    )
    normalized = VecNormalize(DummyVecEnv([lambda: dummy_env(dict_space())]), norm_obs_keys=["vec"])
    for env in (stacked, normalized):
        kwargs = on_policy(PPO, net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=8))
        model = PPO(SNNPolicy, env, gamma=0.5, seed=1, **kwargs).learn(64)
        evaluate_policy(model, env, n_eval_episodes=2, warn=False)


@pytest.mark.parametrize("extractor", [NormalizedFlattenExtractor, FlattenExtractor])
def test_flattening_extractors_are_refused_for_dict_observations(extractor):
    with pytest.raises(ValueError, match=rf"{extractor.__name__} flattens.*CombinedExtractor"):
        SNNPolicy(dict_space(), BOX32, lambda _: 1e-3, features_extractor_class=extractor)


# tests/test_predict.py


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("device", DEVICES)
def test_predict(algorithm, device):  # test_predict, test_auto_wrap
    skip_unavailable(device)
    model = algorithm(SNNPolicy, "Pendulum-v1", device=device, **on_policy(algorithm))
    assert model.policy.device.type == get_device(device).type
    env = gym.make("Pendulum-v1")
    vec_env = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2)
    obs, _ = env.reset(seed=0)
    vec_obs = vec_env.reset()
    for deterministic in (True, False):
        action, state = model.predict(obs, deterministic=deterministic)
        assert isinstance(action, np.ndarray) and state is None
        assert action.shape == env.action_space.shape and env.action_space.contains(action)
        actions, _ = model.predict(vec_obs, deterministic=deterministic)
        assert actions.shape == (2, *env.action_space.shape)
        assert all(env.action_space.contains(a) for a in actions)
    model.learn(64)  # from the auto-wrapped gym.Env


class SubClassedBox(spaces.Box):
    """A subclass of Box (SB3's tests/test_predict.py::SubClassedBox)."""


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_subclassed_space_env(algorithm):
    space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)
    env = dummy_env(space, space)
    model = algorithm(SNNPolicy, env, **on_policy(algorithm, net_arch=[32])).learn(64)
    obs, _ = env.reset()
    env.step(model.predict(obs)[0])


def test_mixing_gym_vecenv_api():
    env = gym.make("Pendulum-v1")
    model = PPO(SNNPolicy, env, **on_policy(PPO))
    with pytest.raises(ValueError, match="mixing Gym API"):
        model.predict(env.reset())


# tests/test_save_load.py


def random_parameters(params: dict[str, dict[str, torch.Tensor]]) -> dict[str, Any]:
    """``params`` with every tensor but the last of each state dict drawn anew (optimizers kept)."""
    return {
        name: state if "optim" in name else {
            key: torch.rand_like(value) for key, value in list(state.items())[:-1]
        }
        for name, state in params.items()
    }


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_save_load(tmp_path, algorithm):
    env = DummyVecEnv([lambda: IdentityEnvBox(-10, 10)])
    model = algorithm(SNNPolicy, env, learning_rate=1e-3, **on_policy(algorithm, net_arch=[16]))
    model.learn(128)
    env.reset()
    observations = np.concatenate([env.step([env.action_space.sample()])[0] for _ in range(10)])
    original = deepcopy(model.get_parameters())
    # set_parameters refuses unknown objects, missing objects and missing tensors.
    invalid = dict(deepcopy(original), I_should_not_be_a_valid_object="invalid")
    for exact_match in (True, False):
        with pytest.raises(ValueError):
            model.set_parameters(invalid, exact_match=exact_match)
    with pytest.raises(ValueError):
        model.set_parameters(dict(list(original.items())[:-1]), exact_match=True)
    missing_tensor = {name: dict(list(state.items())[:-1]) for name, state in original.items()}
    with pytest.raises(RuntimeError):
        model.set_parameters(missing_tensor, exact_match=True)
    # Every tensor but the last of each state dict changes.
    model.set_parameters(random_parameters(original), exact_match=False)
    params = model.get_parameters()
    for name, state in original.items():
        if "optim" in name:
            continue
        *changed, last = state
        assert torch.equal(state[last], params[name][last])
        assert not any(torch.allclose(state[key], params[name][key]) for key in changed)

    expected = {}
    for deterministic in (True, False):
        model.set_random_seed(3)
        expected[deterministic], _ = model.predict(observations, deterministic=deterministic)
    model.save(tmp_path / "test_save.zip")
    del model
    for device in DEVICES:
        if device == "cuda" and not torch.cuda.is_available():
            continue
        model = algorithm.load(tmp_path / "test_save.zip", env=env, device=device)
        assert model.device.type == model.policy.device.type == get_device(device).type
        loaded = model.get_parameters()
        for name, state in params.items():
            if "optim" in name:
                continue
            for key, value in state.items():
                assert loaded[name][key].device.type == get_device(device).type
                torch.testing.assert_close(loaded[name][key].cpu(), value.cpu(), rtol=0, atol=0)
        for deterministic in (True, False):
            model.set_random_seed(3)
            got, _ = model.predict(observations, deterministic=deterministic)
            np.testing.assert_array_equal(got, expected[deterministic])
        model.learn(128)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("image", [False, True])
def test_save_load_policy(tmp_path, algorithm, image):
    kwargs = on_policy(algorithm, net_arch=[16])
    if image:
        env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=False)
        kwargs["policy_kwargs"].update(
            features_extractor_class=NatureCNN, features_extractor_kwargs=dict(features_dim=16)
        )
    else:
        env = IdentityEnvBox(-10, 10)
    env = DummyVecEnv([lambda: env])
    model = algorithm(SNNPolicy, env, learning_rate=1e-3, **kwargs).learn(64)
    env.reset()
    observations = np.concatenate([env.step([env.action_space.sample()])[0] for _ in range(10)])
    policy = model.policy
    state = deepcopy(policy.state_dict())
    policy.load_state_dict({key: torch.rand_like(value) for key, value in state.items()})
    random_state = policy.state_dict()  # aliases (a shared extractor's keys) hold one draw
    assert not any(torch.allclose(state[key], random_state[key]) for key in state)
    expected = {}
    for deterministic in (True, False):
        torch.manual_seed(7)
        expected[deterministic], _ = policy.predict(observations, deterministic=deterministic)
    policy.save(tmp_path / "policy.pkl")
    loaded = SNNPolicy.load(tmp_path / "policy.pkl")
    for key, value in loaded.state_dict().items():
        torch.testing.assert_close(value, random_state[key], rtol=0, atol=0)
    for deterministic in (True, False):
        torch.manual_seed(7)
        got, _ = loaded.predict(observations, deterministic=deterministic)
        np.testing.assert_array_equal(got, expected[deterministic])


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_set_env(tmp_path, algorithm):
    env, env2 = (DummyVecEnv([lambda: IdentityEnvBox(-10, 10)]) for _ in range(2))
    env3 = IdentityEnvBox(-10, 10)
    env4 = DummyVecEnv([lambda: IdentityEnvBox(-10, 10) for _ in range(2)])
    model = algorithm(SNNPolicy, env, **on_policy(algorithm, net_arch=[16])).learn(64)
    model.set_env(env2, force_reset=True)
    assert model._last_obs is None
    model.learn(64, reset_num_timesteps=True)
    assert model.num_timesteps == 64
    model.set_env(env3)
    model.learn(64)
    with pytest.raises(AssertionError):
        model.set_env(env4)
    model.set_env(model.get_env(), force_reset=False)
    model.learn(64, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * 64
    current_env = model.get_env()
    model.save(tmp_path / "test_save.zip")
    model = algorithm.load(tmp_path / "test_save.zip", env=current_env, force_reset=False)
    assert model._last_obs is not None
    model.learn(64, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * 64
    model = algorithm.load(tmp_path / "test_save.zip", env=env4)  # another number of envs
    model.learn(128)


def test_save_load_env_cnn(tmp_path):
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=False)
    kwargs = on_policy(A2C, net_arch=[32], features_extractor_class=NatureCNN,
                       features_extractor_kwargs=dict(features_dim=16))
    model = A2C(SNNPolicy, env, **kwargs).learn(64)
    model.save(tmp_path / "test_save")
    model = A2C.load(tmp_path / "test_save.zip", env=env, **kwargs).learn(64)
    # Models saved with SB3 < 1.7.0 (no pi_features_extractor) load with SB3's warning.
    del model.policy.pi_features_extractor
    model.save(tmp_path / "test_save")
    with pytest.warns(UserWarning, match="SB3 < 1.7.0"):
        A2C.load(tmp_path / "test_save.zip", env=env, **kwargs).learn(64)


def test_save_load_net_arch_none_and_gsde_options(tmp_path):
    model = PPO(SNNPolicy, "Pendulum-v1", **on_policy(
        PPO, net_arch=None, full_std=False, use_expln=True, squash_output=False
    ))
    model.save(tmp_path / "ppo.zip")
    model = PPO.load(tmp_path / "ppo.zip")
    policy = model.policy
    assert policy.net_arch == dict(pi=[], vf=[64, 64]) and policy.value_net_arch == [64, 64]
    assert (policy.full_std, policy.use_expln, policy.squash_output) == (False, True, False)
    # As SB3: no value layer after a NatureCNN by default.
    image = spaces.Box(0, 255, (1, 36, 36), np.uint8)
    cnn = SNNPolicy(image, BOX32, lambda _: 1e-3, features_extractor_class=NatureCNN)
    assert cnn.value_net_arch == []


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_gsde_holds_draws_and_squashing_is_refused(algorithm):  # tests/test_sde.py
    model = algorithm(SNNPolicy, "Pendulum-v1", use_sde=True, sde_sample_freq=4, seed=0,
                      device="cpu")
    model.learn(64)  # SB3's rollouts call reset_noise at their start and every 4 steps
    assert model.policy.action_dist.held_uniforms.shape == (1, 3)  # the default layout's 3 units
    with pytest.raises(ValueError, match="does not support squash_output=True"):
        algorithm(SNNPolicy, "Pendulum-v1", policy_kwargs=dict(squash_output=True))


# tests/test_deterministic.py


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_deterministic_training_common(algorithm):
    kwargs = on_policy(algorithm, net_arch=[16])
    if algorithm is PPO:
        kwargs.update(batch_size=32, n_epochs=2)
    runs = []
    for _ in range(2):
        model = algorithm(SNNPolicy, "Pendulum-v1", seed=0, **kwargs).learn(256)
        env = model.get_env()
        obs = env.reset()
        actions, rewards = [], []
        for _ in range(50):
            action, _ = model.predict(obs, deterministic=False)
            obs, reward, _, _ = env.step(action)
            actions.append(action)
            rewards.append(reward)
        runs.append((model.policy.state_dict(), np.array(actions), np.array(rewards)))
    (state_1, actions_1, rewards_1), (state_2, actions_2, rewards_2) = runs
    assert state_1.keys() == state_2.keys()
    assert all(torch.equal(state_1[key], state_2[key]) for key in state_1)
    np.testing.assert_array_equal(actions_1, actions_2)
    np.testing.assert_array_equal(rewards_1, rewards_2)


# tests/test_custom_policy.py


def value_layer_sizes(policy: SNNPolicy) -> list[int]:
    return [m.out_features for m in policy.mlp_extractor.value_net if isinstance(m, nn.Linear)]


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("net_arch, value_sizes", [
    ([], []),
    ([4], [4]),
    ([4, 4], [4, 4]),
    (dict(vf=[16]), [16]),
    (dict(pi=[], vf=[8, 4]), [8, 4]),
    ([dict(vf=[8])], [8]),  # the old format: converted with SB3's warning
], ids=str)
def test_flexible_mlp(algorithm, net_arch, value_sizes):
    kwargs = on_policy(algorithm, net_arch=net_arch)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = algorithm(SNNPolicy, "Pendulum-v1", **kwargs)
    old_format = [w for w in caught if "net_arch=[dict(pi=..., vf=...)]" in str(w.message)]
    assert len(old_format) == (1 if isinstance(net_arch, list) and net_arch and
                               isinstance(net_arch[0], dict) else 0)
    assert value_layer_sizes(model.policy) == value_sizes
    assert model.policy.mlp_extractor.latent_dim_pi == model.policy.features_dim
    model.learn(64)


@pytest.mark.parametrize("net_arch", [
    dict(vf=[16], pi=[8]), dict(vf=[8, 4], pi=[8]), dict(vf=[8], pi=[8, 4]), dict(pi=[8]),
    dict(qf=[8]), [dict(vf=[8], pi=[4])],
], ids=str)
def test_actor_layers_in_net_arch_are_refused_at_construction(net_arch):
    context = pytest.warns(UserWarning) if isinstance(net_arch, list) else warnings.catch_warnings()
    with context, pytest.raises(ValueError, match="net_arch describes the value network only"):
        PPO(SNNPolicy, "Pendulum-v1", policy_kwargs=dict(net_arch=net_arch))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("optimizer_kwargs", [None, dict(weight_decay=0.0)])
def test_custom_optimizer(algorithm, optimizer_kwargs):
    kwargs = on_policy(algorithm, net_arch=[16], optimizer_class=torch.optim.AdamW,
                       optimizer_kwargs=optimizer_kwargs)
    model = algorithm(SNNPolicy, "Pendulum-v1", **kwargs)
    assert isinstance(model.policy.optimizer, torch.optim.AdamW)
    snn_params = {id(p) for p in model.policy.snn.parameters()}
    optimized = {id(p) for group in model.policy.optimizer.param_groups for p in group["params"]}
    assert snn_params <= optimized
    model.learn(64)


def test_tf_like_rmsprop_optimizer():
    kwargs = on_policy(A2C, net_arch=[16], optimizer_class=RMSpropTFLike)
    A2C(SNNPolicy, "Pendulum-v1", **kwargs).learn(64)


@pytest.mark.parametrize("ortho_init", [True, False])
def test_activation_fn_and_ortho_init(ortho_init):
    kwargs = on_policy(PPO, net_arch=[16], activation_fn=nn.ReLU, ortho_init=ortho_init,
                       activation="tanh")
    model = PPO(SNNPolicy, "Pendulum-v1", seed=0, **kwargs)
    policy = model.policy
    value_modules = list(policy.mlp_extractor.value_net)
    assert any(isinstance(m, nn.ReLU) for m in value_modules)
    assert not any(isinstance(m, nn.Tanh) for m in value_modules)
    assert policy.snn.activation == "tanh"  # activation_fn is the value network's only
    weight = policy.snn.output.weight.detach()  # (action_dim, last hidden size)
    gram = weight @ weight.T
    if ortho_init:  # orthogonal rows of norm 0.01, like SB3's action head
        torch.testing.assert_close(gram, torch.full_like(gram, 1e-4), rtol=1e-4, atol=0)
    else:  # PyTorch's default: far larger
        assert gram.item() > 1e-2
    model.learn(64)


# sb3-contrib


def test_recurrent_ppo_refuses_a_feed_forward_policy():
    from sb3_contrib import RecurrentPPO

    with pytest.raises(AttributeError, match=r"SNNPolicy has no lstm_actor.*RecurrentActorCritic"):
        RecurrentPPO(SNNPolicy, "Pendulum-v1", policy_kwargs=SNN)


@pytest.mark.parametrize("algorithm", ["SAC", "TD3"])
def test_off_policy_algorithms_refuse_it_saying_what_it_is_for(algorithm):
    # Before, SAC failed with nn.Module's bare "'SNNPolicy' object has no attribute 'actor'".
    import stable_baselines3

    cls = getattr(stable_baselines3, algorithm)
    with pytest.raises(AttributeError, match=r"SNNPolicy has no actor.*on-policy.*PPO, A2C"):
        cls(SNNPolicy, "Pendulum-v1", policy_kwargs=SNN)
