"""``SNNPolicy(hold_draws=True)``: SB3's ``predict`` with one uniform per Bernoulli unit held for
each env's episode, against exact enumeration and SB3's own ``evaluate_policy``."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from snn_policy import HeldDrawsPerEpisode, SNNPolicy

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


class ConstantEnv(gym.Env):
    """One observation for ever, episodes of ``length`` steps: only held draws keep a
    configuration. It records the actions it is given (``actions``), in a box so wide that
    none is clipped."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-100.0, 100.0, (1,), np.float32)

    def __init__(self, length: int = 7):
        self.length, self.actions = length, []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.2, -0.4, 0.1], np.float32), {}

    def step(self, action):
        self.actions.append(float(action[0]))
        self.t += 1
        return np.array([0.2, -0.4, 0.1], np.float32), 0.0, self.t == self.length, False, {}


def separated_model(algorithm=PPO, length: int = 7, **kwargs):
    """``algorithm`` on 4 constant envs, rollouts of 20 steps, weights that never change
    (learning rate 0) and 4 configurations whose means are told apart by their actions."""
    env = make_vec_env(ConstantEnv, n_envs=4, seed=0, env_kwargs=dict(length=length))
    extra = dict(batch_size=20, n_epochs=1) if algorithm is PPO else {}
    model = algorithm(SNNPolicy, env, n_steps=20, learning_rate=0.0, seed=0, device="cpu",
                      policy_kwargs=dict(hidden_sizes=(8, 6), stochastic_sizes=(2, 0),
                                         output_std=NOISE), **extra, **kwargs)
    model.policy.snn.initialize_bernoulli_fan_out(torch.Generator().manual_seed(0), std=3.0)
    with torch.no_grad():  # configurations 1 apart, as the orthogonal init leaves them close
        model.policy.snn.output.weight.mul_(100.0)
    return model


def fly(rollouts: int, callback=None, algorithm=PPO, length: int = 7,
        **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """The actions (20 rollouts, 4 envs) a `separated_model` flies, and its 4 means."""
    model = separated_model(algorithm, length, **kwargs)
    model.learn(rollouts * 20 * 4, callback=callback)  # SB3 counts the steps of all envs
    means = configuration_means(model.policy, np.array([[0.2, -0.4, 0.1]], np.float32))[0]
    assert len(np.unique(np.round(means, 2))) == 4  # the configurations are told apart
    return np.array([e.unwrapped.actions for e in model.get_env().envs]).T, means


def changes(actions: np.ndarray) -> np.ndarray:
    """Whether each env's configuration changed from one step to the next, (steps - 1, 4)."""
    return np.abs(np.diff(actions, axis=0)) > 1e-3  # 10 output stds; configurations are ~1 apart


@pytest.mark.parametrize("algorithm", [PPO, A2C])
def test_use_sde_holds_each_envs_configuration_between_sb3s_redraws(algorithm):
    actions, means = fly(1, algorithm=algorithm, use_sde=True, sde_sample_freq=5)
    # every action is a configuration's mean, up to the output noise (std 1e-4)
    assert np.abs(actions[..., None] - means).min(axis=-1).max() < 1e-3
    changed = changes(actions)
    redraws = np.arange(1, 20) % 5 == 0  # a change into step t, redrawn before steps 5, 10, 15
    # held within each block of 5 steps, across the episodes' ends (after steps 6 and 13) too
    assert not changed[~redraws].any()
    assert changed[redraws].any()  # 12 redraws of 4 configurations, none of them certain


def test_without_use_sde_ppos_rollouts_redraw_at_every_step():
    actions, _ = fly(1)
    assert changes(actions).mean() > 0.2  # a fresh configuration at each of 76 steps


@pytest.mark.parametrize("algorithm", [PPO, A2C])
@pytest.mark.parametrize("length", [7, 10])  # episodes across rollouts' starts, or ending there
def test_held_draws_per_episode_follow_the_episodes_across_rollouts(algorithm, length):
    actions, _ = fly(3, HeldDrawsPerEpisode(), algorithm=algorithm, length=length, use_sde=True)
    changed = changes(actions)
    ends = np.arange(1, 60) % length == 0  # a change into step t, a new episode at t
    assert not changed[~ends].any()  # held through each episode, across rollouts 20 and 40
    assert changed[ends].any()  # redrawn for each new episode


def test_held_draws_per_episode_go_on_with_the_episodes_of_a_continued_learn():
    model = separated_model(use_sde=True)
    model.learn(80, callback=HeldDrawsPerEpisode())  # steps 0-19; an episode runs 14-20
    model.learn(80, callback=HeldDrawsPerEpisode(), reset_num_timesteps=False)  # a new callback
    actions = np.array([e.unwrapped.actions for e in model.get_env().envs]).T
    changed = changes(actions)
    assert not changed[19].any()  # step 20, in the same episode as step 19, keeps its draw
    model.learn(80, callback=HeldDrawsPerEpisode())  # the envs reset: fresh episodes, draws
    restarted = np.array([e.unwrapped.actions for e in model.get_env().envs]).T[40:]
    assert (np.abs(restarted[0] - actions[-1]) > 1e-3).any()  # 4 redraws, none certain


def test_held_draws_per_episode_refuse_what_would_not_hold_them():
    with pytest.raises(ValueError, match="needs SNNPolicy with use_sde=True"):
        fly(1, HeldDrawsPerEpisode())
    with pytest.raises(ValueError, match="sde_sample_freq=5 would redraw them"):
        fly(1, HeldDrawsPerEpisode(), use_sde=True, sde_sample_freq=5)


def test_predict_samples_afresh_after_rollouts_held_the_draws(tmp_path):
    model = separated_model(use_sde=True)
    model.learn(80)
    obs = np.tile(np.array([[0.2, -0.4, 0.1]], np.float32), (4, 1))  # as many rows as held
    model.save(tmp_path / "ppo.zip")
    for predictor in (model, PPO.load(tmp_path / "ppo.zip", device="cpu")):
        actions = np.array([predictor.predict(obs, deterministic=False)[0] for _ in range(10)])
        assert changes(actions[..., 0]).mean() > 0.2  # fresh configurations, not the held ones


def test_held_rollout_draws_follow_the_mixture_and_other_batches_draw_afresh():
    policy = held_policy(use_sde=True)
    obs = torch.as_tensor(np.tile(np.array([[0.2, -0.4, 0.1]], np.float32), (20_000, 1)))
    torch.manual_seed(1)
    policy.reset_noise(20_000)
    with torch.no_grad():
        first, _, log_prob = policy(obs)
        again = policy(obs)[0]
        # the log-probabilities stay the mixture's, whose configurations are not held
        mixture = policy.get_distribution(obs).log_prob(first)
    np.testing.assert_allclose(again.numpy(), first.numpy(), atol=1e-3)  # held: the same rows
    np.testing.assert_allclose(log_prob.numpy(), mixture.numpy(), rtol=1e-6)
    means = configuration_means(policy, obs[:1].numpy())[0]
    with torch.no_grad():
        features = policy.extract_features(obs[:1], policy.pi_features_extractor)
        weights = policy.snn.mixture(policy.mlp_extractor.forward_actor(features))[0][0].exp()
    index = np.abs(first.numpy() - means[None]).argmin(axis=1)
    frequencies = np.bincount(index, minlength=len(means)) / len(index)
    # 20,000 held draws: each frequency's standard error is at most 0.0035; 0.015 is 4 of them.
    np.testing.assert_allclose(frequencies, weights.numpy(), atol=0.015)
    with torch.no_grad():  # 2,000 rows are not the held 20,000: fresh draws
        fresh = torch.stack([policy(obs[:2000])[0] for _ in range(2)])
    assert ((fresh[0] - fresh[1]).abs().numpy() > 1e-3).mean() > 0.2


def test_reset_noise_needs_use_sde_and_use_sde_is_saved(tmp_path):
    with pytest.raises(ValueError, match="needs use_sde=True"):
        held_policy().reset_noise(4)
    model = PPO(SNNPolicy, "Pendulum-v1", n_steps=16, batch_size=16, n_epochs=1, use_sde=True,
                seed=0, device="cpu", policy_kwargs=dict(hidden_sizes=(8, 6)))
    model.learn(16)
    model.save(tmp_path / "ppo.zip")
    loaded = PPO.load(tmp_path / "ppo.zip", device="cpu")
    assert loaded.use_sde and loaded.policy.use_sde
    assert loaded.policy.action_dist.held_uniforms.shape == (1, 3)  # (SB3's load redraws)
    model.policy.save(tmp_path / "policy.zip")
    assert SNNPolicy.load(tmp_path / "policy.zip").use_sde is True
