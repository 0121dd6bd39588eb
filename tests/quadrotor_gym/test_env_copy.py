"""Copies and pickles of QuadrotorObstacle-v0 are independent envs that step on bit for bit alike.

Every comparison is exact (``assert_array_equal``, ``==``): the copy restores PyBullet's world
from a ``.bullet`` snapshot, which holds Bullet's own quaternion and the contact points, so
nothing is rounded on the way (setting the pose read with getBasePositionAndOrientation would
be off by an ulp in the orientation, and by millimetres in contact).
"""

import copy
import inspect
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

import quadrotor_gym  # noqa: F401  (registers QuadrotorObstacle-v0)
from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.obstacle_env import ACTION_MODES


def roll_on(env, actions):
    """Step ``env`` through ``actions``, resetting it unseeded (its own np_random) at each
    episode end; every step's and reset's outputs as arrays (the subprocess runs this too)."""
    record = {"observations": [], "rewards": [], "terminated": [], "truncated": [],
              "states": [], "lasers": [], "resets": []}
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        for key, value in [("observations", obs), ("rewards", reward), ("states", info["state"]),
                           ("terminated", terminated), ("truncated", truncated),
                           ("lasers", info["laser"])]:
            record[key].append(value)
        if terminated or truncated:
            record["resets"].append(env.reset()[0])
    return {key: np.array(values) for key, values in record.items()}


def assert_same_record(record, expected):
    assert record.keys() == expected.keys()
    for key in expected:
        np.testing.assert_array_equal(record[key], expected[key], err_msg=key)


def pybullet_base_state(env):
    """The vehicle's pose and velocities as PyBullet reports them (tuples of floats)."""
    env = env.unwrapped
    return (pb.getBasePositionAndOrientation(env._drone, physicsClientId=env._client),
            pb.getBaseVelocity(env._drone, physicsClientId=env._client))


def wrappers(env):
    """The wrappers around the env, outermost first."""
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def actions_near_hover(env, n, seed):
    rng = np.random.default_rng(seed)
    return env.unwrapped.dynamics.hover_action + rng.uniform(-0.05, 0.05, (n, 4))


@pytest.mark.parametrize("action_mode", ACTION_MODES)
def test_deepcopy_of_a_made_env_is_independent_and_steps_on_identically(action_mode):
    env = gym.make("QuadrotorObstacle-v0", action_mode=action_mode, render_mode="rgb_array",
                   render_size=(32, 24), max_episode_steps=40)
    env.reset(seed=3)
    actions = actions_near_hover(env, 120, seed=0)
    for action in actions[:15]:
        env.step(action)
    twin, stray = copy.deepcopy(env), copy.deepcopy(env)

    # The wrappers and their state are copied; each copy has a PyBullet client of its own.
    kinds = [type(wrapper) for wrapper in wrappers(twin)]
    assert kinds == [type(wrapper) for wrapper in wrappers(env)]
    assert {TimeLimit, OrderEnforcing, PassiveEnvChecker} <= set(kinds)
    assert twin._elapsed_steps == env._elapsed_steps == 15
    clients = {e.unwrapped._client for e in (env, twin, stray)}
    assert len(clients) == 3 and -1 not in clients
    assert set(vars(twin.unwrapped)) == set(vars(env.unwrapped))  # nothing left out
    assert twin.unwrapped.spec == env.unwrapped.spec and twin.unwrapped.render_mode == "rgb_array"
    assert twin.unwrapped.np_random is not env.unwrapped.np_random
    assert (twin.unwrapped.np_random.bit_generator.state
            == env.unwrapped.np_random.bit_generator.state)
    assert pybullet_base_state(twin) == pybullet_base_state(env)
    np.testing.assert_array_equal(twin.render(), env.render())

    # Stepping a copy moves neither the original nor the other copy; closing it spoils neither.
    before = pybullet_base_state(env)
    for _ in range(30):
        stray.step(np.ones(4))
    assert pybullet_base_state(stray) != before
    assert pybullet_base_state(env) == before and pybullet_base_state(twin) == before
    stray.close()

    # The same actions, through episode ends and unseeded resets (the generator was copied).
    expected, record = roll_on(env, actions[15:]), roll_on(twin, actions[15:])
    assert_same_record(record, expected)
    # The time limit's count was carried: 15 + 25 = 40 steps, then 40 each.
    np.testing.assert_array_equal(np.flatnonzero(expected["truncated"]), [24, 64, 104])
    np.testing.assert_array_equal(twin.render(), env.render())

    env.close()  # and the copy flies on
    assert twin.step(actions[0])[0] in twin.observation_space
    twin.close()


def test_pickle_round_trip_in_a_fresh_process_steps_on_identically(tmp_path):
    env = gym.make("QuadrotorObstacle-v0", action_mode="velocity", max_episode_steps=40)
    env.reset(seed=5)
    actions = actions_near_hover(env, 100, seed=1)
    for action in actions[:15]:
        env.step(action)
    data = pickle.dumps(env)
    (tmp_path / "env.pkl").write_bytes(data)
    np.save(tmp_path / "actions.npy", actions[15:])

    # A copy loaded in this process is independent too.
    before = pybullet_base_state(env)
    loaded = pickle.loads(data)
    for _ in range(30):
        loaded.step(np.ones(4))
    assert pybullet_base_state(env) == before
    loaded.close()

    code = "import pickle, sys\nimport numpy as np\n" + inspect.getsource(roll_on) + (
        "folder = sys.argv[1]\n"
        "with open(folder + '/env.pkl', 'rb') as file:\n"
        "    env = pickle.load(file)\n"
        "np.savez(folder + '/record.npz', **roll_on(env, np.load(folder + '/actions.npy')))\n"
        "env.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr
    expected = roll_on(env, actions[15:])
    with np.load(tmp_path / "record.npz") as file:
        record = dict(file)
    assert_same_record(record, expected)
    assert len(expected["resets"]) >= 2
    env.close()


def test_a_copy_made_in_contact_steps_on_identically():
    # Landing hard and staying on the ground, stepping on after the "ground" crash: the
    # contact points the solver warm-starts from are part of the copied world.
    env = QuadrotorObstacleEnv()
    env.reset(options={"initial_state": [0, 0, 0.3, 0, 0, 0, 0.5, 0, -1, 0, 0, 0]})
    low_thrust = np.array([-0.5, -0.5, -0.45, -0.5])
    for _ in range(15):
        env.step(low_thrust)
    assert pb.getContactPoints(bodyA=env._drone, physicsClientId=env._client)
    twin = copy.deepcopy(env)
    for _ in range(40):
        obs, reward, terminated, _, info = env.step(low_thrust)
        twin_obs, twin_reward, twin_terminated, _, twin_info = twin.step(low_thrust)
        np.testing.assert_array_equal(twin_obs, obs)
        np.testing.assert_array_equal(twin_info["state"], info["state"])
        assert (twin_reward, twin_terminated) == (reward, terminated)
        assert twin_info["crash_reason"] == info["crash_reason"] == "ground"
    env.close()
    twin.close()


def test_an_unseeded_env_and_its_copy_reset_alike():
    # The generator an unseeded env would make on first use is made for the copy, and copied.
    env = QuadrotorObstacleEnv()
    twin = copy.deepcopy(env)
    for _ in range(3):
        np.testing.assert_array_equal(twin.reset()[0], env.reset()[0])
    env.close()
    twin.close()


def test_copies_of_an_env_not_yet_reset_and_of_a_closed_env():
    env = QuadrotorObstacleEnv(obs_mode="laser")
    for twin in (copy.deepcopy(env), copy.copy(env), pickle.loads(pickle.dumps(env))):
        assert twin._client not in (-1, env._client)
        with pytest.raises(ResetNeeded):
            twin.step(twin.dynamics.hover_action)
        np.testing.assert_array_equal(twin.reset(seed=2)[0], env.reset(seed=2)[0])
        twin.close()
    env.close()
    closed = copy.deepcopy(env)
    assert closed._client == -1
    closed.close()  # still idempotent


def test_a_copy_keeps_its_arguments_though_the_caller_changes_them():
    obstacles = [[3.0, 0.5, 0.4]]
    env = QuadrotorObstacleEnv(obstacles=obstacles)
    obstacles[0][1] = -0.5
    twin = copy.deepcopy(env)
    assert twin.obstacles == env.obstacles == [(3.0, 0.5, 0.4)]
    env.close()
    twin.close()
