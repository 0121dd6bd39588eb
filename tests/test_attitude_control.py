"""The onboard attitude loop: its wrench, exact derivatives, closed-loop response, and the
env's attitude action mode."""

import math

import gymnasium as gym
import numpy as np
import pytest

from quadrotor_gym import IRIS, AttitudeController, QuadrotorDynamics, QuadrotorParams

CONTROLLER = AttitudeController()


def random_inputs(rng: np.random.Generator, n: int):
    euler = rng.uniform([-0.3, -0.3, -3.0], [0.3, 0.3, 3.0], (n, 3))
    rates = rng.uniform(-1.0, 1.0, (n, 3))
    u = rng.uniform([-0.2, -0.6, -0.6, -0.6], [0.2, 0.6, 0.6, 0.6], (n, 4))
    return euler, rates, u


def wrench(thrusts: np.ndarray) -> np.ndarray:
    """[collective thrust, body torque] of rotor thrusts (..., 4), from the mixer directly."""
    return np.concatenate([thrusts.sum(-1, keepdims=True), thrusts @ IRIS.mixer.T], axis=-1)


def test_unsaturated_thrusts_realise_the_pd_wrench():
    kp = np.asarray(IRIS.inertia) * np.asarray(CONTROLLER.bandwidth) ** 2
    kd = 2 * CONTROLLER.damping * np.asarray(CONTROLLER.bandwidth) * np.asarray(IRIS.inertia)
    euler = np.array([0.05, -0.1, 0.2])
    rates = np.array([0.3, -0.2, 0.1])
    u = np.array([0.1, 0.2, -0.1, 0.3])
    thrusts = CONTROLLER.rotor_thrusts(euler, rates, u)
    assert np.all((thrusts > 0) & (thrusts < IRIS.max_thrust))
    expected = np.concatenate([[(u[0] + 1) * 2 * IRIS.max_thrust],
                               kp * (u[1:] * CONTROLLER.max_angle - euler) - kd * rates])
    np.testing.assert_allclose(wrench(thrusts), expected, atol=1e-12)


def test_hover_set_point_gives_equal_hover_thrusts():
    thrusts = CONTROLLER.rotor_thrusts(np.zeros(3), np.zeros(3), CONTROLLER.hover_action)
    np.testing.assert_allclose(thrusts, np.full(4, IRIS.hover_thrust), rtol=1e-12)


def test_yaw_error_is_wrapped():
    # Yaw 3.1 rad towards a set point of -0.5 rad: the short way is +2.68 rad, not -3.6. (A
    # soft yaw loop, so that the torque stays within the rotors' authority.)
    controller = AttitudeController(bandwidth=(15.0, 15.0, 1.5))
    thrusts = controller.rotor_thrusts(np.array([0, 0, 3.1]), np.zeros(3), np.array([0, 0, 0, -1]))
    error = -controller.max_angle - 3.1 + 2 * math.pi
    kp_yaw = IRIS.inertia[2] * controller.bandwidth[2] ** 2
    assert np.all((thrusts > 0) & (thrusts < IRIS.max_thrust))
    assert wrench(thrusts)[3] == pytest.approx(kp_yaw * error, rel=1e-9)


def test_single_state_path_matches_batched():
    euler, rates, u = random_inputs(np.random.default_rng(0), 20)
    batched = CONTROLLER.rotor_thrusts(euler, rates, u)
    for i in range(20):
        single = CONTROLLER.rotor_thrusts_single(euler[i].tolist(), rates[i].tolist(),
                                                 u[i].tolist())
        np.testing.assert_allclose(single, batched[i], atol=1e-12)


def test_jacobians_match_finite_differences_and_vanish_when_saturated():
    euler, rates, u = random_inputs(np.random.default_rng(1), 10)
    u[0] = [0.99, 0.5, 0.5, 0.0]  # near full collective: some rotors saturate
    d_euler, d_rates, d_u = CONTROLLER.jacobians(euler, rates, u)
    eps = 1e-6
    for analytic, argument in ((d_euler, 0), (d_rates, 1), (d_u, 2)):
        inputs = [euler, rates, u]
        columns = []
        for j in range(inputs[argument].shape[-1]):
            step = np.zeros_like(inputs[argument])
            step[:, j] = eps
            plus = [v + step if k == argument else v for k, v in enumerate(inputs)]
            minus = [v - step if k == argument else v for k, v in enumerate(inputs)]
            columns.append((CONTROLLER.rotor_thrusts(*plus) - CONTROLLER.rotor_thrusts(*minus))
                           / (2 * eps))
        np.testing.assert_allclose(analytic, np.stack(columns, -1), atol=1e-6)
    saturated = CONTROLLER.rotor_thrusts(euler[0], rates[0], u[0]) >= IRIS.max_thrust
    assert saturated.any() and np.all(d_u[0][saturated] == 0)


def test_roll_step_is_the_designed_second_order_response():
    """From level hover, a roll set point evolves as the damped oscillator of natural frequency
    ``bandwidth[0]`` and damping ratio ``damping`` (no coupling: pitch and yaw stay zero)."""
    model = QuadrotorDynamics(controller=CONTROLLER)
    x = np.zeros(12)
    x[2] = 1.5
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
    with pytest.raises(ValueError, match="other vehicle"):
        QuadrotorDynamics(controller=AttitudeController(QuadrotorParams(mass=1.0)))
    with pytest.raises(ValueError, match="pass x"):
        QuadrotorDynamics(controller=CONTROLLER).thrusts(np.zeros(4))
    with pytest.raises(ValueError, match="action_mode"):
        gym.make("QuadrotorObstacle-v0", action_mode="velocity")


def test_env_attitude_mode_levels_a_tilted_vehicle_in_pybullet():
    env = gym.make("QuadrotorObstacle-v0", action_mode="attitude")
    start = np.zeros(12)
    start[2], start[3:6], start[9:12] = 1.5, [0.3, -0.2, 0.2], [1.0, -1.0, 0.5]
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
