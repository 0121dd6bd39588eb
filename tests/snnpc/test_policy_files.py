"""A saved policy carries the env it was trained for, and refuses to be flown in another."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.utils import ConstantSchedule

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snn_policy import SNNPolicy
from snnpc.policy_files import PolicyEnvError, env_record_path, load_policy, save_policy

METADATA = {"env_id": "QuadrotorObstacle-v0",
            "env_kwargs": {"obs_mode": "laser", "action_mode": "velocity", "start_offset": 0.1}}


@pytest.fixture
def saved(tmp_path):
    env = gym.make(METADATA["env_id"], **METADATA["env_kwargs"])
    torch.manual_seed(0)
    policy = SNNPolicy(env.observation_space, env.action_space, ConstantSchedule(1e-3),
                       hidden_sizes=(8,), stochastic_sizes=(1,))
    obs, _ = env.reset(seed=0)
    env.close()
    path = tmp_path / "policy.pt"
    save_policy(policy, path, METADATA)
    return path, policy, obs


def test_the_policy_comes_back_with_its_env(saved):
    path, policy, obs = saved
    loaded, env_id, env_kwargs = load_policy(path)
    assert (env_id, env_kwargs) == (METADATA["env_id"], METADATA["env_kwargs"])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                  policy.predict(obs, deterministic=True)[0])
    env = gym.make(env_id, **env_kwargs)
    assert env.unwrapped.action_mode == "velocity" and env.unwrapped.obs_mode == "laser"
    env.close()


def test_settings_that_agree_with_the_record_are_accepted(saved):
    path, _, _ = saved
    assert load_policy(path, env_kwargs={"action_mode": "velocity"})[2] == METADATA["env_kwargs"]


def test_other_env_settings_are_refused(saved):
    path, _, _ = saved
    with pytest.raises(PolicyEnvError, match=r"action_mode='rotor' \(trained with 'velocity'\)"):
        load_policy(path, env_kwargs={"action_mode": "rotor"})
    with pytest.raises(PolicyEnvError, match=r"lateral_bound=2.0 \(trained with the default\)"):
        load_policy(path, env_kwargs={"lateral_bound": 2.0})


def test_a_policy_without_its_record_is_refused(saved):
    path, _, _ = saved
    env_record_path(path).unlink()
    with pytest.raises(PolicyEnvError, match="the env it was trained for is unknown"):
        load_policy(path)


def test_a_malformed_record_is_named(saved):
    path, _, _ = saved
    env_record_path(path).write_text("{not json")
    with pytest.raises(PolicyEnvError, match=r"policy\.pt\.env\.json is malformed"):
        load_policy(path)
    env_record_path(path).write_text('{"env_id": 3}')
    with pytest.raises(PolicyEnvError, match="must hold 'env_id' and 'env_kwargs'"):
        load_policy(path)


def test_training_data_without_an_env_id_is_refused(tmp_path, saved):
    _, policy, _ = saved
    with pytest.raises(PolicyEnvError, match="'env_id'"):
        save_policy(policy, tmp_path / "other.pt", {"env_kwargs": {}})
    assert not (tmp_path / "other.pt").exists()


def test_an_env_that_renders_is_the_same_env(saved):
    path, _, _ = saved
    env = gym.make(METADATA["env_id"], **METADATA["env_kwargs"], render_mode="rgb_array",
                   render_size=(16, 12))
    assert load_policy(path, env=env)[1] == METADATA["env_id"]
    env.close()


def test_an_env_of_other_spaces_is_refused(tmp_path, saved):
    # The same id and recorded settings, but a record that lies about the observation:
    # the spaces tell.
    _, policy, _ = saved
    other = tmp_path / "full.pt"
    save_policy(policy, other, {"env_id": METADATA["env_id"],
                                "env_kwargs": {**METADATA["env_kwargs"], "obs_mode": "full"}})
    env = gym.make(METADATA["env_id"], **{**METADATA["env_kwargs"], "obs_mode": "full"})
    with pytest.raises(PolicyEnvError, match="observation space"):
        load_policy(other, env=env)
    env.close()


def test_a_missing_policy_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no policy file"):
        load_policy(tmp_path / "nothing.pt")
