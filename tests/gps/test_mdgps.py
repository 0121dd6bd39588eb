"""MDGPS end to end on a linear-quadratic system whose policy class holds the optimum, against
the discrete algebraic Riccati equation; the step-size rule against its formula; bad input.

The system is a double integrator with the infinite-horizon cost: its terminal weight is the
DARE solution P, so the finite-horizon optimum is the stationary gain K = -(R + B'PB)^-1 B'PA at
every step (checked against the textbook recursion), and a time-invariant linear policy
u = K x + k, fitted by least squares in the S-step, can represent it exactly."""

import itertools

import numpy as np
import pytest
import scipy.linalg

import gps

DT, HORIZON, SAMPLES, KL_STEP = 0.1, 30, 20, 0.5
A = np.array([[1.0, DT], [0.0, 1.0]])
B = np.array([[0.5 * DT**2], [DT]])
Q, R = np.eye(2), 0.1 * np.eye(1)
P = scipy.linalg.solve_discrete_are(A, B, Q, R)
K_LQR = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
COST = gps.QuadraticCost(Q, R, P)
STARTS = (np.array([1.0, 0.0]), np.array([-0.5, 1.0]))
ETA_MIN = 1e-8  # c_step's default eta_range[0]


def test_the_terminal_weight_makes_the_finite_horizon_optimum_stationary():
    gain, value = [], P
    for _ in range(HORIZON):
        gain.append(-np.linalg.solve(R + B.T @ value @ B, B.T @ value @ A))
        value = Q + A.T @ value @ (A + B @ gain[-1])
    np.testing.assert_allclose(np.array(gain), np.broadcast_to(K_LQR, (HORIZON, 1, 2)),
                               rtol=1e-10)


def make_sampler(seed, process_noise, actuator_noise):
    """Runs controller ``index`` from STARTS[index] (+ N(0, 0.1^2) per coordinate) with
    N(0, process_noise^2) on each state and N(0, actuator_noise^2) on each executed action."""
    rng = np.random.default_rng(seed)
    model = gps.LinearDynamics(A, B, DT)

    def sample(index, controller):
        X = np.empty((SAMPLES, HORIZON + 1, 2))
        U = np.empty((SAMPLES, HORIZON, 1))
        X[:, 0] = STARTS[index] + 0.1 * rng.standard_normal((SAMPLES, 2))
        for t in range(HORIZON):
            U[:, t] = (controller.act(t, X[:, t], rng)
                       + actuator_noise * rng.standard_normal((SAMPLES, 1)))
            X[:, t + 1] = (model.step(X[:, t], U[:, t])
                           + process_noise * rng.standard_normal((SAMPLES, 2)))
        return gps.TrajectorySamples(X, U)

    return sample


class LinearPolicy:
    """u ~ N(K x + k, S): a gps.GaussianPolicy."""

    def __init__(self, K, k, S):
        self.K, self.k, self.S = K, k, S

    def prob(self, observations):
        means = observations @ self.K.T + self.k
        return means, np.broadcast_to(self.S, (*means.shape, means.shape[-1])).copy()


def least_squares(dataset):
    """The S-step: the controllers' mean actions by least squares on (x, 1); the covariance
    minimizing sum KL(pi || p), the inverse of the mean precision."""
    flat = dataset.transitions()
    inputs = np.hstack([flat["observations"], np.ones((len(flat["observations"]), 1))])
    weights = np.linalg.lstsq(inputs, flat["action_means"], rcond=None)[0]
    return LinearPolicy(weights[:-1].T, weights[-1],
                        np.linalg.inv(flat["action_precisions"].mean(axis=0)))


def initial_controllers():
    """Open loop, u ~ N(0, 1): far from the optimum and exploring."""
    return [gps.LinearGaussianController(np.zeros((HORIZON, 1, 2)), np.zeros((HORIZON, 1)),
                                         np.ones((HORIZON, 1, 1))) for _ in STARTS]


def run(dynamics, sampler, iterations):
    phase = gps.MDGPSPhase(initial_controllers(), sampler, COST, kl_step=KL_STEP,
                           dynamics=dynamics)
    return phase, gps.GuidedPolicySearch(least_squares, phase, n_iterations=iterations).run()


def gain_errors(result):
    return np.array([np.linalg.norm(policy.K - K_LQR) / np.linalg.norm(K_LQR)
                     for policy in result.policies])


def check_kl_bounds(result):
    """Every C-step meets kl_step * multiplier * T, within the dual search's 10 % below it,
    unless the constraint was inactive at the smallest eta."""
    assert result.records[0].c_steps == ()
    for record in result.records[1:]:
        assert len(record.c_steps) == len(STARTS)  # one per controller, never merged
        for step in record.c_steps:
            assert step.kl_bound == pytest.approx(KL_STEP * record.step_multiplier * HORIZON)
            assert step.kl <= step.kl_bound
            assert step.kl >= 0.9 * step.kl_bound or step.eta == ETA_MIN


def test_mdgps_with_the_analytic_model_converges_to_the_lqr_gain():
    phase, result = run(gps.LinearDynamics(A, B, DT), make_sampler(0, 1e-2, 0.0), 8)
    errors = gain_errors(result)
    # Measured (seeds 0-3): 1, 0.18-0.20, 5-7e-4, 5e-8, 2.5e-8, ... 1e-8. The local model, the
    # cost model and the linearization of a linear policy are exact and the S-step fits linear
    # targets exactly, so only the mirror-descent iteration limits the error: 1e-6 leaves a 20x
    # margin after 3 C-steps, and fails after 2 (5e-4).
    assert errors[1] > 0.1 and np.all(errors[3:] < 1e-6)
    for controller in phase.controllers:
        np.testing.assert_allclose(controller.K, np.broadcast_to(K_LQR, controller.K.shape),
                                   rtol=1e-5)
    np.testing.assert_allclose(result.policy.k, 0.0, atol=1e-6)
    check_kl_bounds(result)
    costs = np.array([record.costs for record in result.records])
    assert np.all(costs[-1] < 0.2 * costs[0])


def test_mdgps_with_fitted_dynamics_converges_without_a_model():
    # Noise-free transitions and noisy actuators: regressing the next state on the executed
    # action is exact (up to the 1e-12 ridge), so the fitted model is the true one and the loop
    # converges as with the analytic model: measured (seeds 0-3) 1, 0.18-0.20, 5-7e-4, 5e-8,
    # ... 1.5e-8; the same 1e-6 bound. (With process noise the fit is only as good as its
    # samples: the gain stalls at the model's few-percent error.)
    _, result = run(None, make_sampler(1, 0.0, 0.1), 8)
    errors = gain_errors(result)
    assert errors[1] > 0.1 and np.all(errors[3:] < 1e-6)
    check_kl_bounds(result)


def test_the_step_multiplier_follows_the_rule_from_the_recorded_improvements():
    _, result = run(gps.LinearDynamics(A, B, DT), make_sampler(2, 1e-2, 0.0), 5)
    records = result.records
    assert records[1].predicted_improvement is None and records[1].step_multiplier == 1.0
    for previous, record in itertools.pairwise(records[1:]):
        assert record.step_multiplier == gps.step_multiplier(
            record.predicted_improvement, record.actual_improvement, previous.step_multiplier)
    assert records[2].predicted_improvement > 0  # the first C-step's predicted gain is real


@pytest.mark.parametrize("predicted, actual, previous, expected", [
    (1.0, 0.5, 1.0, 1.0),  # 1 / (2 * 0.5)
    (1.0, -1.0, 1.0, 0.25),  # 1 / (2 * 2)
    (1.0, 0.8, 2.0, 5.0),  # 1 / (2 * 0.2) = 2.5, times 2
    (1.0, 1.0, 1.0, 5.0),  # 1 / (2 * 1e-4), clipped to 5
    (-1.0, 0.0, 1.0, 0.1),  # negative, clipped to 0.1
    (1.0, 1.0, 4.0, 10.0),  # 5 * 4, clipped to the largest multiplier
    (-1.0, 0.0, 0.05, 0.01),  # 0.1 * 0.05, clipped to the smallest
])
def test_the_step_rule_is_the_berkeley_formula(predicted, actual, previous, expected):
    assert gps.step_multiplier(predicted, actual, previous) == pytest.approx(expected,
                                                                             rel=1e-12)


def test_iteration_zero_hands_the_initial_controllers_to_the_s_step():
    controllers = initial_controllers()
    phase = gps.MDGPSPhase(controllers, make_sampler(3, 1e-2, 0.0), COST, kl_step=KL_STEP)
    output = phase(0, None)
    assert isinstance(output, gps.PhaseOutput)
    data = output.dataset
    assert len(data) == 2 * SAMPLES
    np.testing.assert_array_equal(data.condition_ids, np.repeat([0, 1], SAMPLES))
    np.testing.assert_allclose(data.transitions()["action_means"], 0.0)
    np.testing.assert_allclose(data.transitions()["action_covariances"], 1.0)
    assert output.record.iteration == 0 and output.record.c_steps == ()
    assert output.record.costs.shape == (2,)


def test_a_phase_returning_a_bare_dataset_records_none():
    phase = gps.MDGPSPhase(initial_controllers(), make_sampler(4, 1e-2, 0.0), COST,
                           kl_step=KL_STEP)
    data = phase(0, None).dataset
    result = gps.GuidedPolicySearch(least_squares, lambda iteration, policy: data).run()
    assert result.records == (None,) and result.datasets == (data,)


@pytest.mark.parametrize("kl_step", [0.0, -0.5, float("nan"), float("inf")])
def test_a_bad_kl_step_is_refused(kl_step):
    with pytest.raises(ValueError, match="kl_step must be a positive finite number"):
        gps.MDGPSPhase(initial_controllers(), make_sampler(0, 0.0, 0.0), COST, kl_step=kl_step)


@pytest.mark.parametrize("iterations", [0, -1])
def test_fewer_than_one_iteration_is_refused(iterations):
    phase = gps.MDGPSPhase(initial_controllers(), make_sampler(0, 0.0, 0.0), COST,
                           kl_step=KL_STEP)
    with pytest.raises(ValueError, match="n_iterations must be a positive integer"):
        gps.GuidedPolicySearch(least_squares, phase, n_iterations=iterations)


class NaNCost(gps.QuadraticCost):
    def evaluate(self, X, U):
        totals = np.array(super().evaluate(X, U), dtype=float)
        totals[..., 0] = np.nan
        return totals


def test_non_finite_costs_are_refused_naming_the_cost():
    phase = gps.MDGPSPhase(initial_controllers(), make_sampler(0, 0.0, 0.0),
                           NaNCost(Q, R, P), kl_step=KL_STEP)
    with pytest.raises(ValueError, match=r"cost\.evaluate must return finite totals .* "
                                         r"controller 0"):
        phase(0, None)


def test_other_bad_input_is_refused_clearly():
    sampler = make_sampler(0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"cost must be a gps\.Cost or one per controller"):
        gps.MDGPSPhase(initial_controllers(), sampler, [COST], kl_step=KL_STEP)
    with pytest.raises(ValueError, match="controllers must be a non-empty sequence"):
        gps.MDGPSPhase([], sampler, COST, kl_step=KL_STEP)
    phase = gps.MDGPSPhase(initial_controllers(), sampler, COST, kl_step=KL_STEP)
    with pytest.raises(TypeError, match=r"must implement gps\.GaussianPolicy"):
        phase(1, object())
    with pytest.raises(ValueError, match="states contains NaN"):
        gps.TrajectorySamples(np.full((2, 3, 2), np.nan), np.zeros((2, 2, 1)))
    broken = gps.MDGPSPhase(initial_controllers(), lambda index, controller: None, COST,
                            kl_step=KL_STEP)
    with pytest.raises(TypeError, match=r"sampler must return gps\.TrajectorySamples"):
        broken(0, None)
