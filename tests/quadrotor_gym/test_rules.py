"""The shared rules and laser geometry: one vehicle on floats is a row of the batch, bit for bit."""

import numpy as np
import pytest

from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.laser import CAST_MARGIN, BeamFan, laser_scan
from quadrotor_gym.pybullet_world import cast_laser
from quadrotor_gym.rules import (
    ALTITUDE,
    DIVERGED,
    FLIP,
    GROUND,
    LIBM_ARRAYS,
    NUMPY_ARRAYS,
    OBSTACLE,
    ON_FLOATS,
    OUT_OF_BOUNDS,
    Rules,
    body_velocity,
)

SCENE = [(3.5, 0.0, 0.5), (6.0, 1.2, 0.3)]


@pytest.fixture(scope="module")
def env():
    env = QuadrotorObstacleEnv(obstacles=SCENE, n_beams=24, laser_fov=2 * np.pi)
    yield env
    env.close()


def rules(env, elementwise):
    return Rules(env, env.dynamics.hover_action, env.observation_space, elementwise)


def mixed(rng, n, low, high, edges):
    """n values, uniform in [low, high) or, for a third of them, on one of the edges."""
    return np.where(rng.random(n) < 0.67, rng.uniform(low, high, n), rng.choice(edges, n))


def random_batch(rng, n):
    """States, x before, actions, tilt cosines, contacts, flags and sides, many on a rule's edge."""
    states = np.zeros((n, 12))
    states[:, 0] = mixed(rng, n, -2.5, 11.0, [-2.0, 2.62, 3.5, 7.0, 9.5])
    states[:, 1] = mixed(rng, n, -3.5, 3.5, [0.0, 3.0, -3.0, 1.2])
    states[:, 2] = mixed(rng, n, -0.1, 3.2, [0.0, 3.0])
    states[:, 3:12] = rng.uniform(-1.0, 1.0, (n, 9))
    cos_tilt = mixed(rng, n, 0.3, 1.2, [np.cos(1.0), 1.0, -1.0])
    return (states, rng.uniform(-1.0, 8.0, n), rng.uniform(-1.0, 1.0, (n, 4)), cos_tilt,
            rng.choice([0, 0, 0, OBSTACLE, GROUND], n).astype(np.int8), rng.random(n) < 0.9,
            rng.random(n) < 0.95, rng.integers(0, 3, n).astype(np.int8))


@pytest.mark.parametrize("batch", [LIBM_ARRAYS, NUMPY_ARRAYS])
def test_one_vehicle_on_floats_is_its_row_of_the_batch(env, batch):
    states, x_before, actions, cos_tilt, contacts, flying, finite, sides = random_batch(
        np.random.default_rng(0), 400)
    crash, success, rewards, new_sides = rules(env, batch).judge(
        states[:, 0:3].T, x_before, actions.T, cos_tilt, contacts, flying, finite, sides)
    single = rules(env, ON_FLOATS)
    for i in range(len(states)):
        row = single.judge(states[i, 0:3].tolist(), float(x_before[i]), actions[i].tolist(),
                           float(cos_tilt[i]), int(contacts[i]), bool(flying[i]),
                           bool(finite[i]), int(sides[i]))
        assert (row[0], row[1], row[3]) == (crash[i], success[i], new_sides[i])
        if batch is LIBM_ARRAYS:  # the same functions: the same floats
            assert row[2] == rewards[i]
        else:  # numpy's squares and arc cosines may differ in the last bit
            assert row[2] == pytest.approx(rewards[i], rel=1e-14, abs=1e-14)
    assert set(crash.tolist()) == {0, OBSTACLE, GROUND, ALTITUDE, OUT_OF_BOUNDS, FLIP, DIVERGED}
    assert success.any() and (new_sides != sides).any()


def test_the_first_rule_that_holds_wins_and_a_contact_first(env):
    single = rules(env, ON_FLOATS)
    # Inside the cylinder's reach and below the ground: "obstacle"; a reported ground contact
    # beats both; and a diverged step beats everything.
    assert single.crash_code(3.5, 0.0, 0.1, 1.0, 0) == OBSTACLE
    assert single.crash_code(3.5, 0.0, 0.1, 1.0, GROUND) == GROUND
    assert single.crash_code(0.0, 5.0, 5.0, -1.0, 0) == ALTITUDE  # before out of bounds
    crash, success, reward, _ = single.judge([9.0, 0.0, 1.5], 0.0, [0.0] * 4, 1.0, GROUND,
                                             True, False, 0)
    assert (crash, success, reward) == (DIVERGED, False, -env.crash_penalty)
    # A vehicle that does not fly gets nothing.
    assert single.judge([9.0, 0.0, 1.5], 0.0, [0.0] * 4, 1.0, GROUND, False, False, 0)[:3] == (
        0, False, 0.0)


def test_body_velocity_on_floats_is_the_batchs_row():
    rng = np.random.default_rng(1)
    rotations, velocities = rng.normal(size=(50, 9)), rng.normal(size=(50, 3))
    batch = np.array(body_velocity(rotations.T, velocities.T)).T
    rows = [body_velocity(r.tolist(), v.tolist())
            for r, v in zip(rotations, velocities, strict=True)]
    assert np.array_equal(batch, rows)
    reference = np.einsum("kji,kj->ki", rotations.reshape(-1, 3, 3), velocities)
    np.testing.assert_allclose(batch, reference, rtol=1e-14, atol=1e-15)


def test_the_beams_left_out_are_those_no_cylinder_can_meet(env):
    """Every beam whose exact hit lies within CAST_MARGIN of a cylinder is cast."""
    rng = np.random.default_rng(2)
    states = np.zeros((800, 12))
    states[:, 0:2] = rng.uniform([-1.0, -3.0], [9.0, 3.0], (800, 2))
    states[:, 2], states[:, 5] = 1.5, rng.uniform(-np.pi, np.pi, 800)
    fan = BeamFan(env.laser_angles)
    cast = fan.to_cast(states, fan.ends(states, env.laser_range), env.obstacles)
    inflated = np.array(env.obstacles) + np.array([0.0, 0.0, 0.99 * CAST_MARGIN])
    near = laser_scan(states, env.laser_angles, inflated, env.laser_range) < env.laser_range
    assert near.any() and (~cast).any()
    assert not (near & ~cast).any()


def test_the_culled_cast_of_many_vehicles_is_the_single_envs_cast_of_every_beam(env):
    rng = np.random.default_rng(3)
    states = np.zeros((200, 12))
    states[:, 0:2] = rng.uniform([-1.0, -3.0], [9.0, 3.0], (200, 2))
    states[:, 2], states[:, 5] = 1.5, rng.uniform(-np.pi, np.pi, 200)
    every = []
    for state in states:  # the single env casts every beam
        env.reset(options={"initial_state": state})
        state[:] = env.state()  # as PyBullet holds it (the yaw through its quaternion)
        every.append(env._cast_laser())
    culled = cast_laser(env._client, env._fan, states, env.obstacles, env.laser_range)
    assert (culled < env.laser_range).any() and (culled == env.laser_range).any()
    assert np.array_equal(culled, every)
