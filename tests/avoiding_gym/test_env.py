"""Avoiding-v0: gymnasium's checker, D3IL's geometry, modes and crashes on hand-made paths."""

import copy
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import avoiding_gym
from avoiding_gym import START_POSITION, AvoidingEnv, mode_gaps, mode_index

# Gap centres by hand: halfway between obstacles, or 0.075 m outside the outermost one.
GAP_X = ((0.425, 0.575), (0.35, 0.5, 0.65), (0.275, 0.425, 0.575, 0.725))


def drive(env, waypoints, max_steps=1000):
    """Move the desired position straight to each waypoint in turn, at full speed.

    Returns the infos of every step; stops when the episode terminates.
    """
    infos = []
    targets = list(waypoints)
    desired = np.array(env.unwrapped._desired)
    for _ in range(max_steps):
        while targets and np.allclose(desired, targets[0], atol=1e-12):
            targets.pop(0)
        if not targets:
            break
        step = np.clip(np.subtract(targets[0], desired), -env.max_step, env.max_step)
        _, _, terminated, truncated, info = env.step(step)
        infos.append(info)
        desired = info["desired_position"]
        if terminated or truncated:
            break
    return infos


def gap_path(gaps):
    """Waypoints through the gaps ``gaps``: lateral moves only between rows, away from obstacles."""
    x1, x2, x3 = (GAP_X[row][gap] for row, gap in enumerate(gaps))
    return [(x1, -0.28), (x1, -0.03), (x2, -0.03), (x2, 0.15), (x3, 0.15), (x3, 0.40)]


def test_gymnasium_env_checker_passes():
    check_env(gym.make("Avoiding-v0").unwrapped, skip_render_check=False)
    check_env(gym.make("Avoiding-v0", render_mode="rgb_array", start_noise=0.05).unwrapped,
              skip_render_check=False)


def test_registration_and_time_limit():
    spec = gym.spec("Avoiding-v0")
    assert spec.max_episode_steps == avoiding_gym.MAX_EPISODE_STEPS == 150
    env = gym.make("avoiding_gym:Avoiding-v0")
    env.reset(seed=0)
    for step in range(1, 151):
        _, reward, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        assert not terminated and reward == 0.0
        assert truncated == (step == 150)


def test_d3il_geometry():
    assert avoiding_gym.OBSTACLES == (
        (0.5, -0.1, 0.03), (0.425, 0.08, 0.025), (0.575, 0.08, 0.025),
        (0.35, 0.26, 0.025), (0.5, 0.26, 0.025), (0.65, 0.26, 0.025))
    assert START_POSITION == (0.525, -0.28)
    assert avoiding_gym.GOAL_Y == pytest.approx(-0.1 + 2.5 * 0.18)
    assert avoiding_gym.N_MODES == 24


@pytest.mark.parametrize(("gaps", "mode"), [((0, 0, 0), 0), ((0, 0, 3), 3), ((0, 1, 0), 4),
                                            ((0, 2, 1), 9), ((1, 0, 0), 12), ((1, 0, 2), 14),
                                            ((1, 2, 3), 23)])
def test_mode_index_by_hand(gaps, mode):
    assert mode_index(gaps) == mode
    assert mode_gaps(mode) == gaps


def test_mode_index_round_trip_and_range():
    assert [mode_index(mode_gaps(m)) for m in range(24)] == list(range(24))
    for bad in [(2, 0, 0), (0, 3, 0), (0, 0, 4), (0, 0), (-1, 0, 0)]:
        with pytest.raises(ValueError, match="gaps"):
            mode_index(bad)
    for bad in [-1, 24, 1.0, True]:
        with pytest.raises(ValueError, match="mode"):
            mode_gaps(bad)


def test_start_is_d3ils_fixed_start_by_default():
    obs, info = AvoidingEnv().reset(seed=5)
    np.testing.assert_array_equal(obs, np.array(START_POSITION * 2, dtype=np.float32))
    assert info["gaps"] == (-1, -1, -1) and info["mode"] is None and not info["crashed"]


def test_seeded_start_distribution():
    env = AvoidingEnv(start_noise=0.05)
    first = env.reset(seed=1)[0]
    np.testing.assert_array_equal(env.reset(seed=1)[0], first)
    assert not np.array_equal(env.reset(seed=2)[0], first)
    starts = np.array([env.reset(seed=s)[0] for s in range(50)])
    np.testing.assert_array_equal(starts[:, :2], starts[:, 2:])  # d_0 = p_0
    offsets = starts[:, :2] - np.array(START_POSITION)
    assert np.abs(offsets).max() <= 0.05 + 1e-6 and np.abs(offsets).max() > 0.03


def test_dynamics_first_order_lag_and_clipping():
    env = AvoidingEnv(tracking_gain=0.5, max_step=0.02)
    env.reset()
    obs, *_ = env.step(np.array([0.01, 0.005]))
    np.testing.assert_allclose(obs, [0.535, -0.275, 0.53, -0.2775], atol=1e-7)
    obs, *_ = env.step(np.array([1.0, -1.0]))  # clipped to +-max_step
    np.testing.assert_allclose(obs[:2], [0.555, -0.295], atol=1e-7)
    np.testing.assert_allclose(obs[2:], [0.53 + 0.5 * 0.025, -0.2775 + 0.5 * (-0.0175)],
                               atol=1e-7)


def test_desired_position_stays_in_the_workspace():
    env = AvoidingEnv(tracking_gain=1.0)
    env.reset()
    for _ in range(40):
        obs, _, terminated, _, _ = env.step(np.array([-0.02, -0.02]))
        assert env.observation_space.contains(obs) and not terminated
    np.testing.assert_allclose(obs, [0.0, -0.5, 0.0, -0.5], atol=1e-7)


@pytest.mark.parametrize("gaps", [(0, 0, 0), (1, 2, 3), (0, 2, 1), (1, 0, 2), (0, 1, 3)])
def test_a_path_through_known_gaps_records_that_mode(gaps):
    env = AvoidingEnv(tracking_gain=1.0)
    env.reset()
    infos = drive(env, gap_path(gaps))
    last = infos[-1]
    assert last["success"] and not last["crashed"] and last["crash_reason"] is None
    assert last["gaps"] == gaps
    assert last["mode"] == 12 * gaps[0] + 4 * gaps[1] + gaps[2]
    assert last["position"][1] > 0.35 >= infos[-2]["position"][1]


def test_each_row_is_read_at_d3ils_window():
    # Straight up at x = 0.3, left of every obstacle, in 5 mm steps: rows 1 and 2 are read
    # 0.03 m before their y, row 3 at its y.
    env = AvoidingEnv(tracking_gain=1.0, max_step=0.005)
    env.reset()
    infos = drive(env, [(0.3, -0.28), (0.3, 0.40)])
    assert infos[-1]["success"] and infos[-1]["mode"] == 0
    for row, threshold in enumerate([-0.13, 0.05, 0.26]):
        read = [info["gaps"][row] >= 0 for info in infos]
        first = read.index(True)
        assert infos[first]["position"][1] >= threshold - 1e-12
        assert infos[first - 1]["position"][1] < threshold - 1e-12
        assert all(read[first:])


def test_touching_an_obstacle_is_a_crash():
    # Straight up from x = 0.525: within 0.03 + 0.01 m of (0.5, -0.1) once y >= -0.1312.
    env = AvoidingEnv(tracking_gain=1.0, max_step=0.01)
    env.reset()
    for step in range(1, 16):
        _, reward, terminated, _, info = env.step(np.array([0.0, 0.01]))
        assert terminated == (step == 15)
    assert info["crashed"] and info["crash_reason"] == "obstacle" and info["obstacle"] == 0
    assert not info["success"] and reward == 0.0


def test_passing_just_clear_of_an_obstacle_is_no_crash():
    env = AvoidingEnv(tracking_gain=1.0, max_step=0.005)
    env.reset()
    x = 0.5 - 0.04 - 1e-6
    infos = drive(env, [(x, -0.28), (x, 0.0)])
    assert not any(info["crashed"] for info in infos)
    assert infos[-1]["gaps"][0] == 0


def test_a_step_through_an_obstacle_is_a_crash():
    env = AvoidingEnv(tracking_gain=1.0, max_step=0.3)
    env.reset()
    env.step(np.array([0.005, 0.0]))  # to x = 0.53
    _, _, terminated, _, info = env.step(np.array([0.0, 0.3]))  # ends clear, past the obstacle
    assert terminated and info["obstacle"] == 0
    assert math.dist(info["position"], (0.5, -0.1)) > 0.04


def test_copies_continue_alike():
    env = AvoidingEnv(start_noise=0.05)
    env.reset(seed=3)
    env.step(np.array([0.01, 0.02]))
    twin = copy.deepcopy(env)
    for _ in range(5):
        np.testing.assert_array_equal(env.step(np.array([0.0, 0.02]))[0],
                                      twin.step(np.array([0.0, 0.02]))[0])
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])


def test_rgb_array_render():
    assert AvoidingEnv().render() is None
    env = AvoidingEnv(render_mode="rgb_array", render_size=(200, 160))
    with pytest.raises(ResetNeeded):
        env.render()
    env.reset()
    frame = env.render()
    assert frame.shape == (160, 200, 3) and frame.dtype == np.uint8
    # The first obstacle's centre (0.5, -0.1) is at column (0.5 - 0.1) / 0.8 * 200 = 100, row
    # (0.45 + 0.1) / 0.8 * 160 = 110.
    assert tuple(frame[110, 100]) == (200, 60, 50)
    for _ in range(5):
        env.step(np.array([0.02, 0.02]))
    assert not np.array_equal(env.render(), frame)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"max_step": 0.0}, "max_step"), ({"max_step": math.nan}, "max_step"),
    ({"max_step": True}, "max_step"), ({"max_step": "0.1"}, "max_step"),
    ({"tracking_gain": 0.0}, "tracking_gain"), ({"tracking_gain": 1.5}, "tracking_gain"),
    ({"start_noise": -0.01}, "start_noise"), ({"start_noise": 0.2}, "start_noise"),
    ({"render_mode": "human"}, "render_mode"), ({"render_size": (0, 10)}, "render_size"),
    ({"render_size": (10,)}, "render_size"), ({"render_size": (1.5, 2)}, "render_size"),
])
def test_constructor_arguments_are_validated(kwargs, name):
    with pytest.raises(ValueError, match=name):
        AvoidingEnv(**kwargs)


def test_actions_and_options_are_validated():
    env = AvoidingEnv()
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"start": (0.5, -0.3)})
    env.reset()
    for bad in [np.zeros(3), np.array([np.nan, 0.0]), np.array([1j, 0]), ["a", "b"],
                [[0.0], [0.0, 1.0]]]:
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
