"""SB3VecEnv: a Gymnasium vector env as SB3's VecEnv, against SB3's own DummyVecEnv."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecMonitor

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from quadrotor_gym.analytic_twin import AnalyticVectorEnv
from snn_policy import SNNPolicy
from snnpc.sb3_vec import SB3VecEnv, split_infos

# Short episodes, so that time-limit truncations and crashes both happen within a few steps.
ENV_KWARGS = {"max_episode_steps": 12, "n_beams": 8, "start_velocity": 1.0}
NUM_ENVS = 3


def make_env():
    return gym.make("QuadrotorObstacle-v0", **ENV_KWARGS)


def test_split_infos_follows_the_masks():
    infos = {"a": np.array([1, 0, 3]), "_a": np.array([True, False, True]),
             "nested": {"b": np.array([5.0, 6.0, 0.0]), "_b": np.array([True, True, False])},
             "_nested": np.array([True, True, False])}
    assert split_infos(infos, 3) == [{"a": 1, "nested": {"b": 5.0}}, {"nested": {"b": 6.0}},
                                     {"a": 3}]


def test_steps_as_sb3s_dummy_vec_env():
    # The same sub-envs, seeds and actions through SB3's DummyVecEnv (the reference for SB3's
    # VecEnv semantics) and through SB3VecEnv over Gymnasium's SyncVectorEnv: the same
    # observations, rewards, dones and infos, step for step, across resets. Both reset a
    # finished sub-env without a seed, continuing its generator, so the draws agree exactly.
    reference = DummyVecEnv([make_env] * NUM_ENVS)
    adapted = SB3VecEnv(SyncVectorEnv([make_env] * NUM_ENVS))
    reference.seed(7)
    adapted.seed(7)
    np.testing.assert_array_equal(adapted.reset(), reference.reset())
    rng = np.random.default_rng(0)
    done_count, truncated_count = 0, 0
    for _ in range(60):
        actions = rng.uniform(-1, 1, (NUM_ENVS, 4)).astype(np.float32)
        obs, rewards, dones, infos = adapted.step(actions)
        ref_obs, ref_rewards, ref_dones, ref_infos = reference.step(actions)
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(rewards, ref_rewards)
        assert rewards.dtype == ref_rewards.dtype == np.float32
        np.testing.assert_array_equal(dones, ref_dones)
        for info, ref_info in zip(infos, ref_infos, strict=True):
            assert info.keys() == ref_info.keys()
            for key, value in ref_info.items():
                if isinstance(value, np.ndarray):
                    np.testing.assert_array_equal(info[key], value)
                else:
                    assert info[key] == value, key
        done_count += int(dones.sum())
        truncated_count += sum(info["TimeLimit.truncated"] for info in infos)
        for info, ref_info in zip(adapted.reset_infos, reference.reset_infos, strict=True):
            np.testing.assert_array_equal(info["state"], ref_info["state"])
    assert done_count > truncated_count > 0  # both kinds of episode end were crossed
    adapted.close()
    reference.close()


def test_trains_with_sb3_wrappers_and_ppo():
    venv = VecCheckNan(VecMonitor(SB3VecEnv(SyncVectorEnv([make_env] * 2))), raise_exception=True)
    assert venv.get_attr("render_mode") == [None, None]
    assert venv.env_is_wrapped(Monitor) == [False, False]
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    assert model.num_timesteps == 64
    assert len(model.ep_info_buffer) > 0  # VecMonitor saw episodes end through the adapter
    venv.close()


def test_refuses_same_step_autoreset_and_mixed_options():
    same_step = SyncVectorEnv([make_env] * 2, autoreset_mode=AutoresetMode.SAME_STEP)
    with pytest.raises(ValueError, match="NEXT_STEP or DISABLED"):
        SB3VecEnv(same_step)
    same_step.close()
    adapted = SB3VecEnv(SyncVectorEnv([make_env] * 2))
    adapted.set_options([{"initial_state": np.r_[0, 0, 1.5, np.zeros(9)]}, {}])
    with pytest.raises(ValueError, match="one options dict"):
        adapted.reset()
    with pytest.raises(ValueError, match="acts on the whole vector env"):
        adapted.env_method("reset", indices=[0])
    adapted.close()


def test_resets_a_vector_env_that_is_one_object_in_the_same_step():
    # The analytic twin is one VectorEnv object (no per-sub-env access). Vehicle 0 starts
    # 0.02 m short of the cylinder's reach, moving at it: its episode ends on the first step,
    # and SB3's contract wants the next episode's first observation in the same step.
    twin = AnalyticVectorEnv(3, action_mode="velocity")
    adapted = SB3VecEnv(twin)
    starts = np.zeros((3, 12))
    starts[:, 2] = 1.5
    starts[0, [0, 6]] = [2.6, 2.0]
    adapted.set_options({"initial_state": starts})
    first = adapted.reset()
    obs, _, dones, infos = adapted.step(np.zeros((3, 4), dtype=np.float32))
    assert dones.tolist() == [True, False, False]
    assert infos[0]["crash_reason"] == "obstacle" and not infos[0]["TimeLimit.truncated"]
    # The terminal observation is the crash step's; the returned one is a fresh start's (x = 0,
    # drawn lateral offset and velocity), as the vector env's own reset reports it.
    assert not np.array_equal(infos[0]["terminal_observation"], obs[0])
    assert adapted.reset_infos[0]["position"][0] == 0.0
    assert obs.shape == first.shape and np.isfinite(obs).all()
    assert adapted.get_attr("action_mode", indices=[0, 2]) == ["velocity", "velocity"]
    with pytest.raises(ValueError, match="acts on the whole vector env"):
        adapted.set_attr("crash_penalty", 5.0, indices=[1])
    adapted.set_attr("crash_penalty", 5.0)
    assert twin.crash_penalty == 5.0
    assert adapted.env_is_wrapped(Monitor) == [False] * 3
    adapted.close()


def test_ppo_with_snn_policy_on_the_twin():
    venv = VecMonitor(SB3VecEnv(gym.make_vec(
        "QuadrotorObstacle-v0", num_envs=16, vectorization_mode="vector_entry_point",
        backend="analytic", action_mode="velocity", max_episode_steps=20)))
    model = PPO(SNNPolicy, venv, n_steps=16, batch_size=128, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"hidden_sizes": (8, 8), "stochastic_sizes": (0, 2)})
    model.learn(512)
    assert model.num_timesteps == 512 and len(model.ep_info_buffer) >= 16
    venv.close()
