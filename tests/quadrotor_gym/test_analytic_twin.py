"""The analytic twin: its kernels against geometry and PyBullet, its vector env against the env."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from quadrotor_gym import AttitudeController, QuadrotorObstacleEnv
from quadrotor_gym.analytic_twin import AnalyticVectorEnv, laser_scan, step_states
from quadrotor_gym.dynamics import quaternion_from_euler, rotation_matrix
from quadrotor_gym.obstacle_env import OBSTACLE_HEIGHT

# PyBullet casts a ray at a cylinder with Bullet's btGjkConvexCast, which stops advancing
# along the ray once the ray point is within `radius = 0.001` m of the shape: its hits lie up
# to 1 mm outside the cylinder (measured: 0.999 mm over 1e5 rays, radii 0.1-2 m), so it reports
# a distance between the exact one to the cylinder inflated by 1 mm and the exact one. GJK's
# closest points are themselves accurate only to a few micrometres (measured: hits up to 6e-6
# m inside the surface), hence the slack.
GJK_RADIUS = 1e-3
GJK_SLACK = 1e-5

SCENE = [(3.5, 0.0, 0.5), (6.0, 1.2, 0.3), (6.5, -1.5, 0.8)]


def level_states(rng, n, low=(-1.0, -3.0), high=(9.0, 3.0)):
    """n states at random positions (z in [0.2, 2.9]), attitudes and velocities."""
    x = np.zeros((n, 12))
    x[:, 0:2] = rng.uniform(low, high, (n, 2))
    x[:, 2] = rng.uniform(0.2, 2.9, n)
    x[:, 3:5] = rng.uniform(-0.5, 0.5, (n, 2))
    x[:, 5] = rng.uniform(-np.pi, np.pi, n)
    x[:, 6:12] = rng.uniform(-2, 2, (n, 6))
    return x


def test_laser_scan_matches_hand_geometry():
    # A vehicle at the origin, yaw 0, one cylinder of radius 0.5 at x = 3.5: the beam straight
    # ahead hits at 3.0; a beam at angle t meets the circle at 3.5 cos t - sqrt(r^2 - (3.5
    # sin t)^2); beams past the tangent (sin t > 0.5 / 3.5) miss.
    angles = np.array([0.0, 0.1, 0.14, 0.15, np.pi / 2, np.pi])
    cylinder = np.array([[3.5, 0.0, 0.5]])
    state = np.zeros((1, 12))
    state[0, 2] = 1.5

    def scan(state, laser_range=5.0, obstacles=cylinder):  # one beam at a time
        return np.array([laser_scan(state, [a], obstacles, laser_range)[0, 0] for a in angles])

    hits = 3.5 * np.cos(angles[:3]) - np.sqrt(0.25 - (3.5 * np.sin(angles[:3])) ** 2)
    np.testing.assert_allclose(scan(state), [*hits, 5.0, 5.0, 5.0], rtol=1e-14)
    # Evenly spaced beams at once: the same distances as one at a time.
    fan = np.linspace(-0.14, 0.14, 5)
    np.testing.assert_allclose(laser_scan(state, fan, cylinder, 5.0)[0],
                               [laser_scan(state, [a], cylinder, 5.0)[0, 0] for a in fan],
                               rtol=1e-15)
    # Yawed by pi / 2 and moved to (3.5, -3.5), the same beams see the same cylinder.
    moved = state.copy()
    moved[0, [0, 1, 5]] = [3.5, -3.5, np.pi / 2]
    np.testing.assert_allclose(scan(moved), scan(state), rtol=1e-13)
    # Out of range, above the cylinders' top or below the ground: nothing is seen.
    assert scan(state, laser_range=2.9)[0] == 2.9
    for z in (OBSTACLE_HEIGHT, -0.01):
        high = state.copy()
        high[0, 2] = z
        assert scan(high)[0] == 5.0
    # No cylinders: every beam at range; the nearest of two cylinders on one beam.
    assert (scan(state, obstacles=np.zeros((0, 3))) == 5.0).all()
    two = np.array([[4.0, 0.0, 0.5], [2.0, 0.0, 0.25]])
    assert scan(state, obstacles=two)[0] == pytest.approx(1.75, rel=1e-14)


def test_laser_scan_from_inside_a_cylinder_sees_past_it():
    # PyBullet's ray test reports nothing for the cylinder a beam starts in (checked against
    # PyBullet in the next test); the twin the same: the next cylinder along the beam, or range.
    state = np.zeros((1, 12))
    state[0, [0, 2]] = [3.5, 1.5]
    scan = laser_scan(state, np.array([0.0, np.pi]), np.array([[3.5, 0.0, 0.5],
                                                                 [6.0, 0.0, 0.5]]), 5.0)
    np.testing.assert_allclose(scan[0], [2.0, 5.0], rtol=1e-14)


def test_laser_scan_matches_pybullet_within_its_ray_test_tolerance():
    rng = np.random.default_rng(0)
    states = level_states(rng, 600)
    # A fifth of the starts inside a cylinder, to check the rule for beams starting there.
    inside = rng.integers(0, len(SCENE), 120)
    angle, depth = rng.uniform(-np.pi, np.pi, 120), rng.uniform(0.0, 0.9, 120)
    centres, radii = np.array(SCENE)[inside, :2], np.array(SCENE)[inside, 2]
    states[:120, 0:2] = centres + (depth * radii)[:, None] * np.stack(
        [np.cos(angle), np.sin(angle)], axis=1)
    obstacles = np.array(SCENE)
    # Starts within 2 mm of a surface are left out: there PyBullet's 1 mm band (see GJK_RADIUS)
    # decides whether a beam sees the cylinder it starts next to.
    gap = np.abs(np.hypot(states[:, None, 0] - obstacles[:, 0],
                          states[:, None, 1] - obstacles[:, 1]) - obstacles[:, 2])
    states = states[gap.min(axis=1) > 2 * GJK_RADIUS]
    env = QuadrotorObstacleEnv(obstacles=SCENE, n_beams=40, laser_fov=2 * np.pi)
    try:
        reference = []
        for state in states:
            env.reset(options={"initial_state": state})
            reference.append(env._cast_laser())
            # The env holds the state PyBullet holds: the scan is cast from that one.
            state[:] = env.state()
        reference = np.array(reference)
        exact = laser_scan(states, env.laser_angles, obstacles, env.laser_range)
        inflated = obstacles + np.array([0.0, 0.0, GJK_RADIUS])
        outer = laser_scan(states, env.laser_angles, inflated, env.laser_range)
    finally:
        env.close()
    assert (reference <= exact + GJK_SLACK).all()
    assert (reference >= outer - GJK_SLACK).all()
    hits = exact < env.laser_range
    assert hits.sum() > 2000  # the scene is seen, not only ranged out
    # Most beams meet a cylinder near head-on, where the 1 mm band is 1 mm along the beam too.
    assert np.median(np.abs(reference - exact)[hits]) < GJK_RADIUS


@pytest.mark.parametrize("mode", ["rotor", "attitude", "velocity"])
def test_step_states_is_the_models_step(mode):
    rng = np.random.default_rng(1)
    env = QuadrotorObstacleEnv(action_mode=mode)
    model = env.dynamics
    env.close()
    states = level_states(rng, 257)
    states[:, 5] = rng.uniform(-7, 7, 257)  # yaw errors wrap
    actions = rng.uniform(-1.3, 1.3, (257, 4))  # out of range entries clip
    # The model's arithmetic on a column layout; only the rotor allocation's summation order
    # (a BLAS product in both) may differ: round-off, 1e-15 relative per physics step.
    np.testing.assert_allclose(step_states(model, states, actions), model.step(states, actions),
                               rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="expected states"):
        step_states(model, states[:, :11], actions)


def brute_force_scan(states, angles, obstacles, laser_range):
    """Every beam against every cylinder, with the beam's world direction cos/sin(yaw + a)."""
    yaw = states[:, 5:6] + angles
    d = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)  # (N, B, 2)
    scan = np.full(yaw.shape, laser_range)
    z_ok = ((states[:, 2] >= 0) & (states[:, 2] < OBSTACLE_HEIGHT))[:, None]
    for cx, cy, r in obstacles:
        f = (states[:, 0:2] - [cx, cy])[:, None, :]
        b = (f * d).sum(-1)
        c = (f**2).sum(-1) - r * r
        ok = (b * b >= c) & (b <= 0) & (c >= 0) & z_ok
        scan = np.minimum(scan, np.where(ok, -b - np.sqrt(np.where(ok, b * b - c, 0)),
                                         laser_range))
    return scan


def test_laser_scan_matches_a_brute_force_scan():
    # Random scenes: any evenly spaced beams (a fan, a full circle, any first angle and spacing,
    # spanning several turns), 0-4 cylinders, any range, vehicles at any yaw and at heights
    # above and below the cylinders.
    rng = np.random.default_rng(3)
    for trial in range(90):
        states = level_states(rng, 200, low=(-2, -4), high=(10, 4))
        states[:, 2] = rng.uniform(-0.5, 9, 200)
        states[:, 5] = rng.uniform(-10, 10, 200)
        n_beams = int(rng.integers(1, 60))
        fov = rng.uniform(0.1, 2 * np.pi)
        angles = [np.linspace(-fov / 2, fov / 2, n_beams),
                  np.linspace(-np.pi, np.pi, n_beams, endpoint=False),
                  rng.uniform(-8, 8) + rng.uniform(-0.5, 0.5) * np.arange(n_beams)][trial % 3]
        m = int(rng.integers(0, 5))
        obstacles = np.column_stack([rng.uniform(0, 8, m), rng.uniform(-3, 3, m),
                                     rng.uniform(0.05, 2, m)])
        laser_range = rng.uniform(0.5, 10)
        # The two compute the beam direction differently (rotating the heading's frame, or
        # the sine and cosine of yaw + angle): round-off of a few ulps of 10 m.
        np.testing.assert_allclose(laser_scan(states, angles, obstacles, laser_range),
                                   brute_force_scan(states, angles, obstacles, laser_range),
                                   rtol=0, atol=1e-11)
    with pytest.raises(ValueError, match="evenly spaced"):
        laser_scan(states, np.array([0.0, 0.1, 0.3]), obstacles, 5.0)


# -- the vector env ------------------------------------------------------------------------

N_ENVS = 6


def test_make_vec_gives_the_twin_with_the_vector_api():
    env = gym.make_vec("QuadrotorObstacle-v0", num_envs=N_ENVS,
                       vectorization_mode="vector_entry_point", backend="analytic",
                       action_mode="velocity")
    assert isinstance(env, AnalyticVectorEnv) and env.action_mode == "velocity"
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    single = QuadrotorObstacleEnv(action_mode="velocity")
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    obs, infos = env.reset(seed=3)
    assert obs.shape == (N_ENVS, 50) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    _, single_info = single.reset(seed=3)
    assert {k for k in infos if not k.startswith("_")} == set(single_info)
    assert all(infos["_" + k].all() for k in single_info)
    rng = np.random.default_rng(0)
    obs, rewards, terminated, truncated, infos = env.step(rng.uniform(-1, 1, (N_ENVS, 4)))
    assert obs.shape == (N_ENVS, 50) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert rewards.shape == (N_ENVS,) and rewards.dtype == np.float64
    assert terminated.dtype == truncated.dtype == np.bool_
    assert infos["state"].shape == (N_ENVS, 12) and infos["laser"].shape == (N_ENVS, 40)
    env.close()
    single.close()


def test_starts_are_the_single_envs_draws():
    # reset(seed=s) gives vehicle i the start QuadrotorObstacleEnv.reset(seed=s + i) draws.
    env = AnalyticVectorEnv(N_ENVS)
    _, infos = env.reset(seed=11)
    single = QuadrotorObstacleEnv()
    for i in range(N_ENVS):
        _, info = single.reset(seed=11 + i)
        # The single env's start is PyBullet's read-back of the drawn state (to round-off).
        np.testing.assert_allclose(infos["state"][i], info["state"], rtol=0, atol=1e-15)
    single.close()
    env.close()


def test_starts_follow_the_single_envs_draws_over_many_resets():
    # Vehicle i's k-th start is the k-th of a single env seeded s + i, for more resets than
    # the base class takes from a generator at a time (16), whichever vehicles reset together;
    # a new seed starts that vehicle over, the others go on.
    env = AnalyticVectorEnv(2)
    singles = [QuadrotorObstacleEnv(), QuadrotorObstacleEnv()]

    def expect(infos, mask, seeds=(None, None)):
        for i in np.flatnonzero(mask):
            _, info = singles[i].reset(seed=seeds[i])
            # The single env's start is PyBullet's read-back of the drawn state (round-off).
            np.testing.assert_allclose(infos["state"][i], info["state"], rtol=0, atol=1e-15)

    _, infos = env.reset(seed=5)
    expect(infos, [True, True], (5, 6))
    for k in range(40):
        mask = np.array([True, k % 3 == 0])
        _, infos = env.reset(options={"reset_mask": mask})
        expect(infos, mask)
    _, infos = env.reset(seed=[7, None])
    expect(infos, [True, True], (7, None))
    _, infos = env.reset(options={"reset_mask": np.array([True, False])})
    expect(infos, [True, False])
    for single in singles:
        single.close()
    env.close()


def test_observations_and_infos_are_the_reference_functions_of_the_state():
    # The base class builds them on numpy from the state with its own copies of
    # quadrotor_gym.dynamics' rotation_matrix and quaternion_from_euler: the same floats.
    env = AnalyticVectorEnv(64)
    rng = np.random.default_rng(4)
    env.reset(seed=0)
    for _ in range(20):
        obs, _, _, _, infos = env.step(rng.uniform(-1, 1, (64, 4)))
    state = infos["state"]
    assert (infos["quaternion"] == quaternion_from_euler(state[:, 3:6])).all()
    body_velocity = np.einsum("kji,kj->ki", rotation_matrix(state[:, 3:6]), state[:, 6:9])
    proprio = np.concatenate([state[:, 3:6], body_velocity, state[:, 9:12], state[:, 2:3]],
                             axis=1)
    low, high = env.single_observation_space.low[40:], env.single_observation_space.high[40:]
    expected = np.concatenate([infos["laser"] / env.laser_range,
                               np.clip(proprio, low.astype(float), high.astype(float))], axis=1)
    assert (obs == expected.astype(np.float32)).all()
    env.close()


def test_autoreset_is_next_step():
    # Vehicle 0 starts just in front of the cylinder, moving into it: it crashes on the first
    # step; the next step resets it (reward 0, not terminated) while the others fly on.
    env = AnalyticVectorEnv(3, action_mode="velocity")
    starts = np.zeros((3, 12))
    starts[:, 2] = 1.5
    starts[0, [0, 6]] = [2.6, 2.0]  # 0.02 m from its reach, 3.5 - 0.5 - 0.38 m
    env.reset(seed=0, options={"initial_state": starts})
    _, rewards, terminated, _, infos = env.step(np.zeros((3, 4)))
    assert terminated.tolist() == [True, False, False]
    assert infos["crash_reason"][0] == "obstacle" and rewards[0] < -9
    _, rewards, terminated, truncated, infos = env.step(np.zeros((3, 4)))
    assert rewards[0] == 0.0 and not terminated[0] and not truncated[0]
    assert infos["state"][0, 0] == 0.0 and infos["state"][0, 2] == env.cruise_altitude
    assert infos["state"][1, 0] != 0.0 or infos["state"][1, 6] != 0.0  # the others moved on
    env.close()


# The twin against PyBullet's single env on the same actions from the same starts, 10 steps.
# Measured here (8 flights, max over the 10 steps): rotor mode under the attitude loop's
# thrusts (near hover): position 2.5e-7 m, angles 1.3e-5 rad, velocity 2.3e-6 m/s, rates 6e-16
# rad/s; velocity mode under random set points: 2.2e-5 m, 1.0e-3 rad, 2.7e-4 m/s, 1.6e-3 rad/s.
# Tolerances: the model's documented one-step error against PyBullet (quadrotor_gym.dynamics:
# position 1e-5 m, angles 2e-3 rad, velocity 5e-4 m/s, rates 1e-9 rad/s) where it holds over
# the 10 steps; else 3x the measured maximum: in the velocity mode the loop turns the
# orientation error of the model (Euler rates against Bullet's exponential map) into rate and,
# integrated, position errors.
AGREEMENT_TOLERANCES = {
    "rotor": {"position": 1e-5, "angles": 2e-3, "velocity": 5e-4, "rates": 1e-9},
    "velocity": {"position": 7e-5, "angles": 2e-3, "velocity": 5e-4, "rates": 5e-3},
}
BLOCKS = {"position": slice(0, 3), "angles": slice(3, 6), "velocity": slice(6, 9),
          "rates": slice(9, 12)}


@pytest.mark.parametrize("mode", ["rotor", "velocity"])
def test_states_agree_with_pybullet_over_a_short_horizon(mode):
    flights, horizon = 8, 10
    rng = np.random.default_rng(5)
    single = QuadrotorObstacleEnv(action_mode=mode)
    hold = AttitudeController(single.params)
    reference, actions = [], []
    for flight in range(flights):
        _, info = single.reset(seed=flight)
        states, applied = [info["state"]], []
        for _ in range(horizon):
            if mode == "rotor":  # the attitude loop's rotor levels, on PyBullet's state
                set_point = hold.hover_action + np.r_[0.0, rng.uniform(-0.1, 0.1, 3)]
                action = 2.0 * hold.rotor_thrusts(states[-1], set_point) / hold.params.max_thrust
                action -= 1.0
            else:
                action = rng.uniform(-1, 1, 4)
            _, _, terminated, _, info = single.step(action)
            assert not terminated
            states.append(info["state"])
            applied.append(action)
        reference.append(states)
        actions.append(applied)
    single.close()
    reference, actions = np.array(reference), np.array(actions)
    twin = AnalyticVectorEnv(flights, action_mode=mode)
    _, infos = twin.reset(seed=0)  # the same draws as the single env's seeds 0-7
    twin_states = [infos["state"]]
    for k in range(horizon):
        _, _, terminated, _, infos = twin.step(actions[:, k])
        assert not terminated.any()
        twin_states.append(infos["state"])
    twin.close()
    difference = np.abs(np.array(twin_states).transpose(1, 0, 2) - reference)
    for name, block in BLOCKS.items():
        assert difference[..., block].max() <= AGREEMENT_TOLERANCES[mode][name], name


@pytest.mark.parametrize(("mode", "start", "action", "reason", "step"), [
    # Straight at the cylinder at 2.5 m/s, commanded on at full speed: contact on step 13.
    ("velocity", [1.5, 0, 1.5, 0, 0, 0, 2.5, 0, 0, 0, 0, 0], [1.0, 0, 0, 0], "obstacle", 13),
    # Off the axis by 0.5 m (its reach is 0.5 + 0.38): a glancing hit, on step 15.
    ("velocity", [1.5, 0.5, 1.5, 0, 0, 0, 2.5, 0, 0, 0, 0, 0], [1.0, 0, 0, 0], "obstacle", 15),
    # Rotors off from 0.6 m: free fall to the ground, on step 10.
    ("rotor", [0, 0, 0.6, 0, 0, 0, 0, 0, 0, 0, 0, 0], [-1.0] * 4, "ground", 10),
    # Climbing at 1.5 m/s from 2 m: above max_altitude (3 m) on step 30.
    ("velocity", [0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 1.0, 0], "altitude", 30),
])
def test_crashes_as_pybullet_does(mode, start, action, reason, step):
    single = QuadrotorObstacleEnv(action_mode=mode)
    twin = AnalyticVectorEnv(1, action_mode=mode)
    single.reset(options={"initial_state": start})
    twin.reset(options={"initial_state": np.array([start])})
    for k in range(1, step + 1):
        _, _, single_end, _, single_info = single.step(np.array(action))
        _, _, twin_end, _, twin_info = twin.step(np.array([action]))
        assert single_end == twin_end[0] == (k == step), k
    assert single_info["crash_reason"] == twin_info["crash_reason"][0] == reason
    single.close()
    twin.close()


def test_a_diverging_vehicle_ends_its_episode_without_warnings():
    # Rates of 1e200 rad/s overflow the model within a step: a "diverged" crash on the last
    # finite state, reward -crash_penalty; the others fly on.
    env = AnalyticVectorEnv(2, action_mode="velocity")
    starts = np.zeros((2, 12))
    starts[:, 2] = 1.5
    starts[0, 9:12] = 1e200
    env.reset(options={"initial_state": starts})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs, rewards, terminated, _, infos = env.step(np.zeros((2, 4)))
    assert infos["crash_reason"][0] == "diverged" and terminated.tolist() == [True, False]
    assert rewards[0] == -env.crash_penalty and np.isfinite(obs).all()
    np.testing.assert_array_equal(infos["state"][0], starts[0])
    env.close()


def test_autoreset_disabled_waits_for_a_masked_reset():
    env = AnalyticVectorEnv(2, action_mode="velocity", autoreset_mode="Disabled")
    assert env.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    starts = np.zeros((2, 12))
    starts[:, 2] = 1.5
    starts[0, [0, 6]] = [2.6, 2.0]  # crashes into the cylinder on the first step
    env.reset(seed=0, options={"initial_state": starts})
    _, _, terminated, _, infos = env.step(np.zeros((2, 4)))
    assert terminated.tolist() == [True, False]
    crashed_at = infos["state"][0].copy()
    # It waits: reward 0, not terminated, its info masked out, until a masked reset.
    _, rewards, terminated, _, infos = env.step(np.zeros((2, 4)))
    assert rewards[0] == 0.0 and not terminated[0] and not infos["_state"][0]
    _, infos = env.reset(options={"reset_mask": np.array([True, False])})
    assert infos["_state"].tolist() == [True, False] and infos["state"][0, 0] == 0.0
    assert not np.array_equal(infos["state"][0], crashed_at)
    env.close()
