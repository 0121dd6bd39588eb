"""RecurrentSNNPolicy with SB3: recurrent state through predict, VecEnvs, save/load."""

import copy
import os
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.torch_layers import FlattenExtractor

from snn_policy import RecurrentSNNPolicy

pytestmark = pytest.mark.usefixtures("one_torch_thread")

OBS = gym.spaces.Box(-10.0, 10.0, (3,), np.float32)
ACT = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)


def make_policy(**kwargs) -> RecurrentSNNPolicy:
    torch.manual_seed(0)
    policy = RecurrentSNNPolicy(OBS, ACT, hidden_sizes=(6, 5), stochastic_sizes=(1, 1), **kwargs)
    with torch.no_grad():  # strong recurrence, so that a state visibly matters
        for layer in policy.rsnn.recurrent_layers:
            layer.weight.mul_(6.0)
        policy.rsnn.output.weight.mul_(4.0)
    return policy


def observations(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(n, 3)).astype(np.float32)


def test_episodes_start_from_the_networks_neutral_initial_state():
    policy = make_policy()
    initial = policy.initial_state(3)
    bits = policy.rsnn._stochastic_index.numpy()
    expected = np.zeros((3, policy.state_dim), np.float32)
    expected[:, bits] = 0.5  # Bernoulli units: no decision yet; deterministic units: 0
    np.testing.assert_array_equal(initial, expected)
    obs = observations(3, 0)
    policy.seed(4)
    fresh, fresh_state = policy.predict(obs)
    policy.seed(4)
    explicit, explicit_state = policy.predict(obs, expected)
    policy.seed(4)
    zeros, _ = policy.predict(obs, np.zeros_like(expected), deterministic=True)
    policy.seed(4)
    neutral, _ = policy.predict(obs, expected, deterministic=True)
    np.testing.assert_array_equal(fresh, explicit)
    np.testing.assert_array_equal(fresh_state, explicit_state)
    assert not np.allclose(zeros, neutral)  # the recurrence sees the initial state


def test_predict_carries_one_state_per_env_and_resets_at_episode_starts():
    policy = make_policy()
    obs = observations(3, 0)
    policy.seed(0)
    actions, state = policy.predict(obs)  # state None: all envs start fresh
    assert actions.shape == (3, 1) and state.shape == (3, policy.state_dim)
    assert state.dtype == np.float32 and np.all(np.abs(actions) <= 2.0)
    policy.seed(0)
    again, state_again = policy.predict(obs, None, np.ones(3, dtype=bool))
    np.testing.assert_array_equal(again, actions)
    np.testing.assert_array_equal(state_again, state)
    # A carried state changes the next step; episode_start wipes it, row by row.
    later = np.random.default_rng(1).uniform(0, 1, size=state.shape)
    policy.seed(0)
    carried, _ = policy.predict(obs, later, np.zeros(3, dtype=bool), deterministic=True)
    policy.seed(0)
    fresh, _ = policy.predict(obs, None, None, deterministic=True)
    policy.seed(0)
    mixed, mixed_state = policy.predict(obs, later, np.array([True, False, True]),
                                        deterministic=True)
    assert not np.allclose(carried, fresh)
    np.testing.assert_array_equal(mixed[[0, 2]], fresh[[0, 2]])
    np.testing.assert_array_equal(mixed[1], carried[1])
    assert mixed_state.shape == (3, policy.state_dim)


def test_sampled_decisions_evolve_with_the_recurrence():
    policy = make_policy()
    rsnn = policy.rsnn
    with torch.no_grad():  # each Bernoulli unit keeps its previous state
        for layer, rec in zip(rsnn.layers, rsnn.recurrent_layers, strict=True):
            layer.linear.weight[0].zero_()
            layer.linear.bias[0] = -20.0
            rec.weight[0].zero_()
            rec.weight[0, 0] = 40.0
    obs = observations(50, 2)
    state = np.zeros((50, policy.state_dim), np.float32)
    bits = rsnn._stochastic_index.numpy()
    state[::2, bits] = 1.0
    policy.seed(3)
    for _ in range(5):
        _, state = policy.predict(obs, state)
        np.testing.assert_array_equal(state[::2, bits], 1.0)
        np.testing.assert_array_equal(state[1::2, bits], 0.0)
    # What each step acted on is the configuration in the returned state.
    actions, new_state = policy.act(obs, state, generator=torch.Generator().manual_seed(0))
    step = rsnn.step(torch.as_tensor(obs), torch.as_tensor(state),
                     generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(step.state.detach().numpy(), new_state)
    means = step.means.detach().numpy()
    np.testing.assert_allclose(actions, means, rtol=1e-6)


def test_act_with_one_generator_per_env_is_independent_of_the_other_envs():
    policy = make_policy()
    obs = observations(4, 4)
    generators = [torch.Generator().manual_seed(10 + i) for i in range(4)]
    actions, state = policy.act(obs, generator=generators, noise=True)
    alone, alone_state = policy.act(obs[2:3], generator=[torch.Generator().manual_seed(12)],
                                    noise=True)
    # The Bernoulli draws compare exactly: each is a uniform against a probability, and the
    # uniforms come from the same per-env generator. The float parts do not: BLAS picks its
    # kernels by batch shape, so a batch of 4 and a batch of 1 differ by float32 round-off
    # (3e-8 observed); 1e-5 is far above that and far below any other difference.
    bits = policy.rsnn._stochastic_index.numpy()
    np.testing.assert_array_equal(state[2:3, bits], alone_state[:, bits])
    np.testing.assert_allclose(state[2:3], alone_state, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(actions[2:3], alone, rtol=1e-5, atol=1e-6)
    # noise=False: the mean of the sampled configuration; noise adds N(0, std^2).
    g = [torch.Generator().manual_seed(10 + i) for i in range(4)]
    means, _ = policy.act(obs, generator=g, noise=False)
    assert not np.allclose(means, actions) and np.abs(means - actions).max() < 6.0
    first = policy._predict(torch.as_tensor(obs), deterministic=True)  # from the initial state
    np.testing.assert_array_equal(first.numpy(), policy.act(obs, deterministic=True)[0])


def test_sb3_evaluation_loop_runs_the_policy_on_a_vec_env():
    env = make_vec_env("Pendulum-v1", n_envs=3, seed=0)
    policy = RecurrentSNNPolicy(env.observation_space, env.action_space,
                                hidden_sizes=(8,), stochastic_sizes=(2,))
    policy.seed(0)
    calls = []
    original = policy.predict

    def spy(obs, state=None, episode_start=None, deterministic=False):
        calls.append((None if state is None else state.copy(), episode_start.copy()))
        return original(obs, state, episode_start, deterministic)

    policy.predict = spy
    rewards, lengths = evaluate_policy(policy, env, n_eval_episodes=3,
                                       return_episode_rewards=True, warn=False)
    env.close()
    assert len(rewards) == 3 and set(lengths) == {200} and np.isfinite(rewards).all()
    assert calls[0][0] is None and calls[0][1].all()  # first call: no state, all starting
    assert all(state.shape == (3, 8) for state, _ in calls[1:])
    assert not any(starts.any() for _, starts in calls[1:200])


def test_single_observation_and_bad_arguments():
    policy = make_policy()
    action, state = policy.predict(observations(1, 5)[0])
    assert action.shape == (1,) and state.shape == (1, policy.state_dim)
    obs = observations(2, 6)
    with pytest.raises(ValueError, match=r"state must have shape \(2, 11\)"):
        policy.predict(obs, np.zeros((3, 11)))
    with pytest.raises(ValueError, match="episode_start must have 2 entries"):
        policy.predict(obs, None, np.zeros(3, dtype=bool))
    with pytest.raises(ValueError, match="one generator per env"):
        policy.act(obs, generator=[torch.Generator()])
    with pytest.raises(ValueError, match=r"observations must have shape \(n_envs, 3\)"):
        policy.act(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="1-D Box action space"):
        RecurrentSNNPolicy(OBS, gym.spaces.Discrete(3))
    plain = RecurrentSNNPolicy(OBS, ACT, features_extractor_class=FlattenExtractor)
    with pytest.raises(ValueError, match="NormalizedFlattenExtractor"):
        plain.set_input_normalization(np.zeros(3), np.ones(3))


def test_save_and_load_round_trip_gives_identical_predictions(tmp_path):
    policy = make_policy(activation="tanh", output_std=0.2, recurrent=True)
    policy.set_input_normalization(np.array([0.5, -1.0, 2.0]), np.array([2.0, 1.0, 3.0]))
    path = tmp_path / "rsnn.pt"
    policy.save(path)
    assert os.listdir(tmp_path) == ["rsnn.pt"]  # written atomically: no temp file left
    loaded = RecurrentSNNPolicy.load(path)
    assert loaded.rsnn.activation == "tanh" and loaded.rsnn.output_std == 0.2
    assert loaded.rsnn.hidden_sizes == (6, 5) and loaded.rsnn.recurrent
    obs = observations(3, 7)
    runs = []
    for model in (policy, loaded):
        model.seed(11)
        state, actions = None, []
        for t in range(6):
            a, state = model.predict(obs + 0.1 * t, state, np.array([t == 0] * 3))
            actions.append(a)
        runs.append(np.array(actions))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("algorithm", ["PPO", "A2C", "RecurrentPPO"])
def test_rl_algorithms_are_refused_at_construction_with_what_the_class_is_for(algorithm):
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import A2C, PPO

    algorithm_class = {"PPO": PPO, "A2C": A2C, "RecurrentPPO": RecurrentPPO}[algorithm]
    message = r"trained by snn_policy\.SMCEMTrainer and rolled out with predict\(obs, state"
    with pytest.raises(TypeError, match=message):
        algorithm_class(RecurrentSNNPolicy, "Pendulum-v1", policy_kwargs=dict(hidden_sizes=(4,)))
    with pytest.raises(TypeError, match=message):  # the network arguments are keyword-only
        RecurrentSNNPolicy(OBS, ACT, (6, 5))
    # Its own construction and copies are unaffected (loading: the round-trip test above).
    policy = make_policy()
    action, _ = copy.deepcopy(policy).predict(observations(2, 8), deterministic=True)
    np.testing.assert_array_equal(action, policy.predict(observations(2, 8), deterministic=True)[0])


@pytest.mark.parametrize("copier", [copy.deepcopy, lambda p: pickle.loads(pickle.dumps(p))])
def test_a_copy_of_a_seeded_policy_draws_alike_and_independently(copier):
    """The copy carries the sampling generator's state, not a shared generator: after one
    draw from the original, the copy's first draw still equals the original's first."""
    policy = RecurrentSNNPolicy(OBS, ACT)
    policy.seed(3)
    twin = copier(policy)
    obs, start = np.zeros((64, 3), np.float32), np.ones(64, dtype=bool)
    first, state = policy.predict(obs, None, episode_start=start)
    second, _ = policy.predict(obs, state, episode_start=~start)
    twin_first, twin_state = twin.predict(obs, None, episode_start=start)
    np.testing.assert_array_equal(twin_first, first)
    np.testing.assert_array_equal(twin.predict(obs, twin_state, episode_start=~start)[0], second)
    assert twin.generator is not policy.generator
