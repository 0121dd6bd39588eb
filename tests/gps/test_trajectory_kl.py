"""The closed-form trajectory distribution, expected cost and KL against Monte Carlo.

Every Monte-Carlo comparison allows 5 standard errors of the estimate (a false failure has
probability below 1e-6 per quantity; the seeds are fixed, so a run is repeatable)."""

import numpy as np
import pytest
import scipy.stats

import gps
from tests.gps.helpers import random_controller, random_model, rollouts, spd

COUNT = 40_000


@pytest.fixture(scope="module")
def case():
    model = random_model(seed=1)
    controller = random_controller(seed=2)
    X, U = rollouts(model, controller, COUNT, np.random.default_rng(3))
    return model, controller, X, U


def test_the_forward_pass_gives_the_sampled_state_marginals(case):
    model, controller, X, _ = case
    means, covs = gps.forward_pass(model, controller)
    assert means.shape == (7, 3) and covs.shape == (7, 3, 3)
    variances = np.diagonal(covs, axis1=1, axis2=2)
    np.testing.assert_array_less(np.abs(X.mean(axis=0) - means), 5 * np.sqrt(variances / COUNT))
    sampled = np.einsum("sti,stj->tij", X - X.mean(axis=0), X - X.mean(axis=0)) / (COUNT - 1)
    # standard error of a sample covariance entry: sqrt((S_ii S_jj + S_ij^2) / COUNT)
    error = np.sqrt((variances[:, :, None] * variances[:, None, :] + covs**2) / COUNT)
    np.testing.assert_array_less(np.abs(sampled - covs), 5 * error)


def test_the_expected_cost_of_a_quadratic_cost_matches_the_sampled_mean(case):
    model, controller, X, U = case
    rng = np.random.default_rng(4)
    cost = gps.QuadraticCost(Q=spd(rng, 1, 3)[0], R=spd(rng, 1, 2)[0], Qf=spd(rng, 1, 3)[0],
                             x_target=rng.standard_normal(3), u_target=rng.standard_normal(2))
    # a quadratic model is exact wherever it is expanded: expand it far from the samples
    model_of_cost = gps.local_cost(cost, X[:3] + 5.0, U[:3] - 2.0)
    totals = cost.evaluate(X, U)
    expected = gps.expected_cost(model, controller, model_of_cost)
    assert abs(totals.mean() - expected) < 5 * totals.std() / np.sqrt(COUNT)


def test_the_trajectory_kl_matches_the_sampled_log_ratio(case):
    model, controller, X, U = case
    reference = random_controller(seed=5)
    log_ratio = np.zeros(COUNT)
    for t in range(model.horizon):
        for pi, sign in ((controller, 1.0), (reference, -1.0)):
            log_ratio += sign * scipy.stats.multivariate_normal.logpdf(
                U[:, t] - pi.mean(t, X[:, t]), mean=np.zeros(2), cov=pi.covariance[t])
    kl = gps.trajectory_kl(model, controller, reference)
    standard_error = log_ratio.std() / np.sqrt(COUNT)
    assert kl > 1.0 and abs(log_ratio.mean() - kl) < 5 * standard_error


def test_the_kl_is_zero_for_the_same_controller_and_a_sum_of_gaussian_kls_for_fixed_gains():
    model = random_model(seed=6)
    controller = random_controller(seed=7)
    assert gps.trajectory_kl(model, controller, controller) == 0.0
    wider = gps.LinearGaussianController(controller.K, controller.k, 2.0 * controller.covariance)
    # same means, covariance ratio 1/2 per step: KL = 0.5 m (1/2 - 1 + log 2) per step
    np.testing.assert_allclose(gps.trajectory_kl(model, controller, wider),
                               6 * 0.5 * 2 * (0.5 - 1 + np.log(2)), rtol=1e-12)


def test_mismatched_controllers_are_refused():
    model = random_model(seed=8)
    with pytest.raises(ValueError, match=r"reference has \(T, n, m\)"):
        gps.trajectory_kl(model, random_controller(), random_controller(horizon=5))
    with pytest.raises(TypeError, match=r"controller must be a gps\.LinearGaussianController"):
        gps.forward_pass(model, "not a controller")
    with pytest.raises(ValueError, match="noise must be positive semidefinite"):
        gps.LinearGaussianDynamics(model.A, model.B, model.c, -model.noise, model.x0_mean,
                                   model.x0_cov)
