"""The onboard loops (attitude, and velocity cascaded on it): their wrench and geometry, exact
derivatives, closed-loop responses, and the env's action modes on PyBullet."""

import math

import gymnasium as gym
import numpy as np
import pytest

from quadrotor_gym import (
    IRIS,
    AttitudeController,
    QuadrotorDynamics,
    QuadrotorParams,
    VelocityController,
)
from quadrotor_gym.dynamics import rotation_matrix

CONTROLLER = AttitudeController()
VELOCITY = VelocityController()


def state(euler=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)) -> np.ndarray:
    x = np.zeros(12)
    x[2], x[3:6], x[6:9], x[9:12] = 1.5, euler, velocity, rates
    return x


def random_inputs(rng: np.random.Generator, n: int):
    x = np.zeros((n, 12))
    x[:, 3:6] = rng.uniform([-0.3, -0.3, -3.0], [0.3, 0.3, 3.0], (n, 3))
    x[:, 6:9] = rng.uniform(-1.5, 1.5, (n, 3))
    x[:, 9:12] = rng.uniform(-1.0, 1.0, (n, 3))
    u = rng.uniform([-0.2, -0.6, -0.6, -0.6], [0.2, 0.6, 0.6, 0.6], (n, 4))
    return x, u


def finite_difference(function, x: np.ndarray, u: np.ndarray, eps: float = 1e-6):
    """Central differences of ``function(x, u)`` (n, 4): d/dx (n, 4, 12) and d/du (n, 4, 4)."""
    columns = []
    for argument in (x, u):
        for j in range(argument.shape[-1]):
            step = np.zeros_like(argument)
            step[:, j] = eps
            if argument is x:
                columns.append((function(x + step, u) - function(x - step, u)) / (2 * eps))
            else:
                columns.append((function(x, u + step) - function(x, u - step)) / (2 * eps))
    return np.stack(columns[:12], -1), np.stack(columns[12:], -1)


def wrench(thrusts: np.ndarray) -> np.ndarray:
    """[collective thrust, body torque] of rotor thrusts (..., 4), from the mixer directly."""
    return np.concatenate([thrusts.sum(-1, keepdims=True), thrusts @ IRIS.mixer.T], axis=-1)


def test_unsaturated_thrusts_realise_the_pd_wrench():
    kp = np.asarray(IRIS.inertia) * np.asarray(CONTROLLER.bandwidth) ** 2
    kd = 2 * CONTROLLER.damping * np.asarray(CONTROLLER.bandwidth) * np.asarray(IRIS.inertia)
    euler = np.array([0.05, -0.1, 0.2])
    rates = np.array([0.3, -0.2, 0.1])
    u = np.array([0.1, 0.2, -0.1, 0.3])
    thrusts = CONTROLLER.rotor_thrusts(state(euler, rates), u)
    assert np.all((thrusts > 0) & (thrusts < IRIS.max_thrust))
    expected = np.concatenate([[(u[0] + 1) * 2 * IRIS.max_thrust],
                               kp * (u[1:] * CONTROLLER.max_angle - euler) - kd * rates])
    np.testing.assert_allclose(wrench(thrusts), expected, atol=1e-12)


def test_hover_set_point_gives_equal_hover_thrusts():
    for controller in (CONTROLLER, VELOCITY):
        thrusts = controller.rotor_thrusts(state(), controller.hover_action)
        np.testing.assert_allclose(thrusts, np.full(4, IRIS.hover_thrust), rtol=1e-12)


def test_yaw_error_is_wrapped():
    # Yaw 3.1 rad towards a set point of -0.5 rad: the short way is +2.68 rad, not -3.6. (A
    # soft yaw loop, so that the torque stays within the rotors' authority.)
    controller = AttitudeController(bandwidth=(15.0, 15.0, 1.5))
    thrusts = controller.rotor_thrusts(state(euler=(0, 0, 3.1)), np.array([0, 0, 0, -1]))
    error = -controller.max_angle - 3.1 + 2 * math.pi
    kp_yaw = IRIS.inertia[2] * controller.bandwidth[2] ** 2
    assert np.all((thrusts > 0) & (thrusts < IRIS.max_thrust))
    assert wrench(thrusts)[3] == pytest.approx(kp_yaw * error, rel=1e-9)


@pytest.mark.parametrize("controller", [CONTROLLER, VELOCITY], ids=["attitude", "velocity"])
def test_single_state_path_matches_batched(controller):
    x, u = random_inputs(np.random.default_rng(0), 20)
    batched = controller.rotor_thrusts(x, u)
    for i in range(20):
        single = controller.rotor_thrusts_single(x[i].tolist(), u[i].tolist())
        np.testing.assert_allclose(single, batched[i], atol=1e-12)


@pytest.mark.parametrize("controller", [CONTROLLER, VELOCITY], ids=["attitude", "velocity"])
def test_held_loop_is_the_single_state_path_bit_for_bit(controller):
    """``hold(u)(x)`` (the env's loop) gives the floats of ``rotor_thrusts_single(x, u)``.

    Exactly: the env's trajectories are compared bit for bit with the model's fast path and the
    vector env's, and the laser turns an ulp into millimetres. Also where the paths branch:
    actions beyond [-1, 1], saturated and vanishing thrusts, yaw errors wrapped past pi, the
    vertical force floor, and a NaN state (no thrust, as min/max gave it).
    """
    rng = np.random.default_rng(4)
    x, u = random_inputs(rng, 200)
    u[:60] *= 3.0  # clipped actions; thrusts at T_max and at 0
    x[60:100, 5] = rng.choice([-1.0, 1.0], 40) * rng.uniform(3.2, 9.0, 40)  # wrapped yaw errors
    x[100:110, 8] = 6.0  # climbing far faster than asked: the vertical force floor
    x[110] = np.nan
    held = np.array([controller.hold(ui)(xi) for xi, ui in zip(x.tolist(), u.tolist(),
                                                                 strict=True)])
    single = np.array([controller.rotor_thrusts_single(xi, ui)
                       for xi, ui in zip(x.tolist(), u.tolist(), strict=True)])
    np.testing.assert_array_equal(held.view(np.int64), single.view(np.int64))  # the bits
    np.testing.assert_array_equal(held[110], 0.0)
    assert (held == IRIS.max_thrust).any() and (held[:110] == 0.0).any()
    assert ((held > 0) & (held < IRIS.max_thrust)).mean() > 0.3
    # Against the batched numpy path, independent code: to round-off (its sums run in another
    # order; thrusts are about 1-7 N, so 1e-12 N is a few hundred ulps).
    np.testing.assert_allclose(held[:110], controller.rotor_thrusts(x[:110], u[:110]), atol=1e-12)


@pytest.mark.parametrize("controller", [CONTROLLER, VELOCITY], ids=["attitude", "velocity"])
def test_jacobians_match_finite_differences_and_vanish_when_saturated(controller):
    x, u = random_inputs(np.random.default_rng(1), 12)
    u[0] = [0.99, 0.5, 0.5, 0.0]  # attitude: near full collective, some rotors saturate
    u[1] = [0.9, -0.9, 0.5, 0.3]  # velocity: a hard demand, the tilt set point clips
    x[2, 8] = 6.0  # velocity: climbing far faster than asked, the vertical force floor holds
    d_x, d_u = controller.jacobians(x, u)
    fd_x, fd_u = finite_difference(controller.rotor_thrusts, x, u)
    np.testing.assert_allclose(d_x, fd_x, atol=1e-6)
    np.testing.assert_allclose(d_u, fd_u, atol=1e-6)
    if controller is CONTROLLER:
        saturated = controller.rotor_thrusts(x[0], u[0]) >= IRIS.max_thrust
        assert saturated.any() and np.all(d_u[0][saturated] == 0)
    else:
        assert abs(VELOCITY.attitude_set_point(x[1], u[1])[1]) > 1  # roll set point clipped
        collective, roll, pitch, _ = VELOCITY.attitude_set_point(x[2], u[2])
        angle = CONTROLLER.max_angle
        vertical = ((collective + 1) * 2 * IRIS.max_thrust * math.cos(roll * angle)
                    * math.cos(pitch * angle))  # the force's vertical part: the floor
        assert vertical == pytest.approx(0.2 * IRIS.mass * IRIS.gravity, rel=1e-9)


def test_velocity_set_point_points_the_thrust_axis_along_the_desired_force():
    rng = np.random.default_rng(2)
    x, u = random_inputs(rng, 10)
    u[:, :3] *= 0.3  # moderate demands: no tilt clipping
    x[:, 6:9] *= 0.3
    set_point = VELOCITY.attitude_set_point(x, u)
    gain = np.asarray(VELOCITY.gain)
    scale = np.array([VELOCITY.max_speed, VELOCITY.max_speed, VELOCITY.max_climb])
    force = IRIS.mass * (gain * (u[:, :3] * scale - x[:, 6:9]) + [0, 0, IRIS.gravity])
    angles = set_point[:, 1:] * CONTROLLER.max_angle
    assert np.all(np.abs(set_point[:, 1:3]) < 1)
    axis = rotation_matrix(angles)[..., :, 2]
    np.testing.assert_allclose(axis, force / np.linalg.norm(force, axis=1)[:, None], atol=1e-12)
    collective = (set_point[:, 0] + 1) * 2 * IRIS.max_thrust
    np.testing.assert_allclose(collective, np.linalg.norm(force, axis=1), rtol=1e-12)
    np.testing.assert_allclose(angles[:, 2], u[:, 3] * CONTROLLER.max_angle)


def test_velocity_loop_reaches_its_set_point():
    model = QuadrotorDynamics(controller=VELOCITY)
    x = state()
    u = np.array([2.0 / 3.0, -0.2, 0.2, 0.0])  # 2 m/s forward, 0.6 m/s right, 0.3 m/s up
    for _ in range(90):  # 3 s
        x = model.step(x, u)
    np.testing.assert_allclose(x[6:9], [2.0, -0.6, 0.3], atol=2e-3)
    np.testing.assert_allclose(x[3:6], 0.0, atol=2e-3)  # no drag: level once at speed


def test_roll_step_is_the_designed_second_order_response():
    """From level hover, a roll set point evolves as the damped oscillator of natural frequency
    ``bandwidth[0]`` and damping ratio ``damping`` (no coupling: pitch and yaw stay zero)."""
    model = QuadrotorDynamics(controller=CONTROLLER)
    x = state()
    u = CONTROLLER.hover_action + np.array([0, 0.2, 0, 0])
    target = 0.2 * CONTROLLER.max_angle
    omega, zeta = CONTROLLER.bandwidth[0], CONTROLLER.damping
    omega_d = omega * math.sqrt(1 - zeta**2)
    for step in range(1, 31):
        x = model.step(x, u)
        t = step * model.dt
        analytic = target * (1 - math.exp(-zeta * omega * t) * (
            math.cos(omega_d * t) + zeta / math.sqrt(1 - zeta**2) * math.sin(omega_d * t)))
        assert x[3] == pytest.approx(analytic, abs=0.03 * target)
        assert abs(x[4]) < 1e-12 and abs(x[5]) < 1e-12
    assert x[3] == pytest.approx(target, abs=1e-4)


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="max_angle"):
        AttitudeController(max_angle=2.0)
    with pytest.raises(ValueError, match="bandwidth"):
        AttitudeController(bandwidth=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="velocity gains"):
        VelocityController(gain=(1.0, 1.0))
    with pytest.raises(ValueError, match="max_speed"):
        VelocityController(max_speed=0.0)
    light = QuadrotorParams(mass=1.0)
    with pytest.raises(ValueError, match="other vehicle"):
        QuadrotorDynamics(controller=AttitudeController(light))
    with pytest.raises(ValueError, match="other vehicle"):
        VelocityController(light, attitude=CONTROLLER)
    with pytest.raises(ValueError, match="pass x"):
        QuadrotorDynamics(controller=CONTROLLER).thrusts(None, np.zeros(4))
    with pytest.raises(ValueError, match="action_mode"):
        gym.make("QuadrotorObstacle-v0", action_mode="rates")


def test_env_velocity_mode_flies_its_set_velocity_in_pybullet():
    env = gym.make("QuadrotorObstacle-v0", action_mode="velocity", n_obstacles=0, goal_x=50.0)
    env.reset(seed=0)
    np.testing.assert_array_equal(env.unwrapped.dynamics.hover_action, np.zeros(4))
    for _ in range(90):  # 3 s
        _, _, terminated, _, info = env.step(np.array([0.5, 0.2, 0.0, 0.0]))
        assert not terminated
    env.close()
    np.testing.assert_allclose(info["velocity"], [1.5, 0.6, 0.0], atol=5e-3)


def test_env_attitude_mode_levels_a_tilted_vehicle_in_pybullet():
    env = gym.make("QuadrotorObstacle-v0", action_mode="attitude")
    start = state(euler=(0.3, -0.2, 0.2), rates=(1.0, -1.0, 0.5))
    env.reset(seed=0, options={"initial_state": start})
    hover = env.unwrapped.dynamics.hover_action
    np.testing.assert_allclose(hover, CONTROLLER.hover_action)
    for _ in range(60):  # 2 s
        _, _, terminated, _, info = env.step(hover)
        assert not terminated
    env.close()
    np.testing.assert_allclose(info["state"][3:5], 0.0, atol=1e-4)  # roll, pitch: 15 rad/s loop
    np.testing.assert_allclose(info["state"][5], 0.0, atol=2e-3)  # yaw: a 4 rad/s loop
    np.testing.assert_allclose(info["state"][9:12], 0.0, atol=2e-3)
