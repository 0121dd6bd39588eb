"""``SNNPolicy(hold_draws=True)``: SB3's ``predict`` with one uniform per Bernoulli unit held for
each env's episode, against exact enumeration and SB3's own ``evaluate_policy``."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from snn_policy import SNNPolicy

pytestmark = pytest.mark.usefixtures("one_torch_thread")

NOISE = 1e-4  # a fixed output std far below the configurations' spacing: actions name them


def held_policy(**kwargs) -> SNNPolicy:
    torch.manual_seed(0)
    policy = SNNPolicy(gym.spaces.Box(-1.0, 1.0, (3,), np.float32),
                       gym.spaces.Box(-5.0, 5.0, (1,), np.float32), lambda _: 3e-4,
                       hidden_sizes=(8, 6), stochastic_sizes=(2, 0), output_std=NOISE,
                       hold_draws=True, **kwargs)
    policy.snn.initialize_bernoulli_fan_out(torch.Generator().manual_seed(0), std=3.0)
    return policy


def configuration_means(policy: SNNPolicy, obs: np.ndarray) -> np.ndarray:
    """The 2^k configurations' action means at ``obs`` ``(n, 3)``: ``(n, 2^k)``."""
    with torch.no_grad():
        features = policy.extract_features(torch.as_tensor(obs), policy.pi_features_extractor)
        latent = policy.mlp_extractor.forward_actor(features)
        return policy.snn.mixture(latent)[1][..., 0].numpy()


def test_held_draws_keep_each_envs_configuration_until_its_episode_restarts():
    policy = held_policy()
    obs = np.tile(np.array([[0.2, -0.4, 0.1]], dtype=np.float32), (64, 1))
    actions, state = policy.predict(obs)
    assert state.shape == (64, 2) and ((state >= 0) & (state < 1)).all()
    restart = np.zeros(64, dtype=bool)
    restart[:32] = True
    for _ in range(5):
        again, state_again = policy.predict(obs, state, episode_start=np.zeros(64, bool))
        # the same configuration; only the output noise (std 1e-4) differs
        np.testing.assert_allclose(again, actions, atol=1e-3)
        np.testing.assert_array_equal(state_again, state)
    redrawn, new_state = policy.predict(obs, state, episode_start=restart)
    np.testing.assert_array_equal(new_state[32:], state[32:])
    assert (new_state[:32] != state[:32]).all()
    means = configuration_means(policy, obs[:1])[0]
    changed = np.abs(redrawn[:32, 0] - actions[:32, 0]) > 1e-3
    assert changed.any() and len(np.unique(np.round(actions[:, 0], 2))) > 1
    assert np.abs(redrawn[:, :1] - means[None]).min(axis=1).max() < 1e-3  # always a configuration


def test_each_call_is_still_a_draw_of_the_policys_mixture():
    policy = held_policy()
    obs = np.tile(np.array([[0.2, -0.4, 0.1]], dtype=np.float32), (20_000, 1))
    torch.manual_seed(1)
    actions, _ = policy.predict(obs)
    with torch.no_grad():
        features = policy.extract_features(torch.as_tensor(obs[:1]), policy.pi_features_extractor)
        log_weights, means, _ = policy.snn.mixture(policy.mlp_extractor.forward_actor(features))
    index = np.abs(actions[:, :1] - means[0, :, 0].numpy()[None]).argmin(axis=1)
    frequencies = np.bincount(index, minlength=means.shape[1]) / len(index)
    # 20,000 draws: each frequency's standard error is at most 0.0035; 0.015 is 4 of them.
    np.testing.assert_allclose(frequencies, log_weights[0].exp().numpy(), atol=0.015)


def test_without_hold_draws_or_when_deterministic_predict_is_sb3s():
    policy = held_policy()
    obs = np.tile(np.array([[0.2, -0.4, 0.1]], dtype=np.float32), (8, 1))
    actions, state = policy.predict(obs, deterministic=True)
    assert state is None
    assert np.allclose(actions, actions[0])  # the most probable configuration's mean
    policy.hold_draws = False
    _, state = policy.predict(obs)
    assert state is None


def test_a_bad_state_is_refused():
    policy = held_policy()
    with pytest.raises(ValueError, match=r"state must hold \(4, 2\) uniforms"):
        policy.predict(np.zeros((4, 3), np.float32), state=np.zeros((4, 3)))


def test_save_load_and_sb3s_evaluate_policy_carry_the_held_draws(tmp_path):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = PPO(SNNPolicy, env, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu",
                policy_kwargs=dict(hidden_sizes=(8, 6), stochastic_sizes=(2, 0),
                                   hold_draws=True))
    states_seen = []
    predict = model.policy.predict

    def spy(observation, state=None, episode_start=None, deterministic=False):
        actions, new_state = predict(observation, state, episode_start, deterministic)
        states_seen.append((state, new_state))
        return actions, new_state

    model.policy.predict = spy
    mean_reward, _ = evaluate_policy(model, env, n_eval_episodes=2, deterministic=False)
    env.close()
    assert np.isfinite(mean_reward)
    # SB3's loop hands each call the state the previous call returned.
    assert all(np.array_equal(given, returned)
               for (given, _), (_, returned) in zip(states_seen[1:], states_seen[:-1],
                                                    strict=False))
    path = tmp_path / "policy.zip"
    model.policy.save(path)
    assert SNNPolicy.load(path).hold_draws is True
