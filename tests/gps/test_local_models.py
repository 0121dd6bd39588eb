"""Local models from samples: fitted dynamics recover known linear systems (exactly without
noise, within 5 standard errors with it, and from fewer samples than unknowns with the pooled
prior); linearized dynamics match finite differences; the cost model is exact for a quadratic
cost with cross terms; the policy linearization recovers a linear-Gaussian policy."""

import numpy as np
import pytest

import gps
from tests.gps.helpers import random_model, rollouts, spd

HORIZON, N, M = 5, 3, 2


def exploring(horizon=HORIZON, n=N, m=M, scale=1.0):
    """Open-loop random actions, u_t ~ N(0, scale^2 I): they excite every direction."""
    return gps.LinearGaussianController(np.zeros((horizon, m, n)), np.zeros((horizon, m)),
                                        np.broadcast_to(scale**2 * np.eye(m), (horizon, m, m)))


def noiseless(model):
    return gps.LinearGaussianDynamics(model.A, model.B, model.c, np.zeros_like(model.noise),
                                      model.x0_mean, np.eye(model.state_dim))


def test_fitted_dynamics_recover_a_noiseless_time_varying_system():
    truth = noiseless(random_model(seed=20, horizon=HORIZON))
    X, U = rollouts(truth, exploring(), 12, np.random.default_rng(21))  # 12 >= n + m + 1
    fitted = gps.fit_dynamics(X, U, prior_strength=0.0)
    for name in ("A", "B", "c"):
        np.testing.assert_allclose(getattr(fitted, name), getattr(truth, name), atol=1e-6)
    assert np.abs(fitted.noise).max() < 1e-6  # what the 1e-9 ridge leaves
    np.testing.assert_allclose(fitted.x0_mean, X[:, 0].mean(axis=0))


def test_fitted_dynamics_with_process_noise_are_within_their_standard_errors():
    truth = random_model(seed=22, horizon=HORIZON)
    count = 4000
    X, U = rollouts(truth, exploring(), count, np.random.default_rng(23))
    fitted = gps.fit_dynamics(X, U, prior_strength=0.0)
    for t in range(HORIZON):
        z = np.hstack([X[:, t], U[:, t]])
        # least squares: Cov(row i of [A B]) = W_ii inv(Cov z) / count
        inverse = np.linalg.inv(np.cov(z, rowvar=False, bias=True))
        error = np.sqrt(np.outer(np.diag(truth.noise[t]), np.diag(inverse)) / count)
        estimate = np.hstack([fitted.A[t], fitted.B[t]])
        np.testing.assert_array_less(np.abs(estimate - np.hstack([truth.A[t], truth.B[t]])),
                                     5 * error)
        W = truth.noise[t]
        cov_error = np.sqrt((np.outer(np.diag(W), np.diag(W)) + W**2) / count)
        np.testing.assert_array_less(np.abs(fitted.noise[t] - W), 5 * cov_error)


def test_the_pooled_prior_fits_a_time_invariant_system_from_few_samples():
    rng = np.random.default_rng(24)
    A = np.eye(N) + 0.2 * rng.standard_normal((N, N))
    B = rng.standard_normal((N, M))
    truth = gps.LinearGaussianDynamics(np.broadcast_to(A, (HORIZON, N, N)),
                                       np.broadcast_to(B, (HORIZON, N, M)),
                                       np.zeros((HORIZON, N)), np.zeros((HORIZON, N, N)),
                                       np.zeros(N), np.eye(N))
    X, U = rollouts(truth, exploring(), 4, rng)  # 4 samples < n + m + 1 = 6 unknowns per row
    fitted = gps.fit_dynamics(X, U, prior_strength=1.0)
    np.testing.assert_allclose(fitted.A, truth.A, atol=1e-6)
    np.testing.assert_allclose(fitted.B, truth.B, atol=1e-6)
    alone = gps.fit_dynamics(X, U, prior_strength=0.0)  # each step alone is underdetermined
    assert np.abs(alone.A - truth.A).max() > 1e-2


class Pendulum:
    """x = (angle, rate), u = torque: a nonlinear gps.Dynamics with exact Jacobians."""

    state_dim, action_dim, dt = 2, 1, 0.05

    def step(self, x, u):
        angle, rate = x[..., 0], x[..., 1]
        return np.stack([angle + self.dt * rate,
                         rate + self.dt * (-np.sin(angle) + u[..., 0])], axis=-1)

    def linearize(self, x, u):
        batch = x.shape[:-1]
        A = np.zeros((*batch, 2, 2))
        A[..., 0, 0] = A[..., 1, 1] = 1.0
        A[..., 0, 1] = self.dt
        A[..., 1, 0] = -self.dt * np.cos(x[..., 0])
        B = np.zeros((*batch, 2, 1))
        B[..., 1, 0] = self.dt
        return A, B


def test_linearized_dynamics_are_the_models_jacobians_at_the_mean_trajectory():
    pendulum = Pendulum()
    rng = np.random.default_rng(25)
    X = np.empty((8, HORIZON + 1, 2))
    U = rng.standard_normal((8, HORIZON, 1))
    X[:, 0] = np.array([1.0, 0.0]) + 0.1 * rng.standard_normal((8, 2))
    for t in range(HORIZON):
        X[:, t + 1] = pendulum.step(X[:, t], U[:, t])
    local = gps.linearize_dynamics(pendulum, X, U)
    x_bar, u_bar = X[:, :-1].mean(axis=0), U.mean(axis=0)
    A, B = gps.finite_difference_linearize(pendulum.step, x_bar, u_bar)
    np.testing.assert_allclose(local.A, A, atol=1e-8)
    np.testing.assert_allclose(local.B, B, atol=1e-8)
    prediction = (np.einsum("tij,tj->ti", local.A, x_bar) + np.einsum("tij,tj->ti", local.B, u_bar)
                  + local.c)
    np.testing.assert_allclose(prediction, pendulum.step(x_bar, u_bar), atol=1e-12)
    assert 0 < np.abs(local.noise).max() < 1e-3  # the curvature the samples see

    exact = gps.LinearDynamics(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]))
    for t in range(HORIZON):
        X[:, t + 1] = exact.step(X[:, t], U[:, t])
    local = gps.linearize_dynamics(exact, X, U)
    np.testing.assert_allclose(local.c, 0.0, atol=1e-15)
    np.testing.assert_allclose(local.noise, 0.0, atol=1e-25)


class CrossQuadraticCost:
    """sum_t 0.5 z_t'H z_t + g'z_t + 0.5 x_T'H_T x_T with z = (x, u) and a cross term lux."""

    def __init__(self, rng):
        self.H, self.g = spd(rng, 1, N + M)[0], rng.standard_normal(N + M)
        self.H_final = spd(rng, 1, N)[0]

    def evaluate(self, X, U):
        Z = np.concatenate([X[..., :-1, :], U], axis=-1)
        stage = 0.5 * np.einsum("...ti,ij,...tj->...", Z, self.H, Z) + Z.sum(axis=-2) @ self.g
        return stage + 0.5 * np.einsum("...i,ij,...j->...", X[..., -1, :], self.H_final,
                                       X[..., -1, :])

    def derivatives(self, X, U):
        Z = np.concatenate([X[:-1], U], axis=-1)
        grad = Z @ self.H + self.g
        values = 0.5 * np.einsum("ti,ij,tj->t", Z, self.H, Z) + Z @ self.g
        return gps.CostDerivatives(
            l=np.append(values, 0.5 * X[-1] @ self.H_final @ X[-1]),
            lx=np.vstack([grad[:, :N], X[-1] @ self.H_final]), lu=grad[:, N:],
            lxx=np.concatenate([np.broadcast_to(self.H[:N, :N], (HORIZON, N, N)),
                                self.H_final[None]]),
            luu=np.broadcast_to(self.H[N:, N:], (HORIZON, M, M)),
            lux=np.broadcast_to(self.H[N:, :N], (HORIZON, M, N)))


def quadratic_model_value(model, X, U):
    stage = (model.l[:-1] + np.einsum("ti,ti->t", model.lx[:-1], X[:-1])
             + np.einsum("ti,ti->t", model.lu, U)
             + 0.5 * np.einsum("ti,tij,tj->t", X[:-1], model.lxx[:-1], X[:-1])
             + 0.5 * np.einsum("ti,tij,tj->t", U, model.luu, U)
             + np.einsum("ti,tij,tj->t", U, model.lux, X[:-1]))
    final = model.l[-1] + model.lx[-1] @ X[-1] + 0.5 * X[-1] @ model.lxx[-1] @ X[-1]
    return stage.sum() + final


def test_the_cost_model_of_a_quadratic_cost_is_the_cost_everywhere():
    rng = np.random.default_rng(26)
    cost = CrossQuadraticCost(rng)
    model = gps.local_cost(cost, rng.standard_normal((3, HORIZON + 1, N)),
                           rng.standard_normal((3, HORIZON, M)))
    for _ in range(5):
        X, U = 3 * rng.standard_normal((HORIZON + 1, N)), 3 * rng.standard_normal((HORIZON, M))
        np.testing.assert_allclose(quadratic_model_value(model, X, U), cost.evaluate(X, U),
                                   rtol=1e-12)


def test_a_non_finite_cost_derivative_is_refused():
    class Broken(CrossQuadraticCost):
        def derivatives(self, X, U):
            d = super().derivatives(X, U)
            return gps.CostDerivatives(d.l, d.lx, d.lu * np.nan, d.lxx, d.luu, d.lux)

    rng = np.random.default_rng(27)
    with pytest.raises(ValueError, match=r"cost\.derivatives returned non-finite lu"):
        gps.local_cost(Broken(rng), np.zeros((2, HORIZON + 1, N)), np.zeros((2, HORIZON, M)))


def test_the_policy_linearization_recovers_a_linear_gaussian_policy():
    rng = np.random.default_rng(28)
    K, k = rng.standard_normal((HORIZON, M, N)), rng.standard_normal((HORIZON, M))
    S = spd(rng, HORIZON, M)
    states = rng.standard_normal((6, HORIZON, N))
    means = np.einsum("tmn,stn->stm", K, states) + k
    fit = gps.fit_policy_linearization(states, means, np.broadcast_to(S, (6, HORIZON, M, M)),
                                       prior_strength=0.0)
    np.testing.assert_allclose(fit.K, K, atol=1e-7)
    np.testing.assert_allclose(fit.k, k, atol=1e-7)
    np.testing.assert_allclose(fit.covariance, S, atol=1e-7)
    exact = gps.linearize_policy(states[0], means[0], K, S)
    np.testing.assert_allclose(exact.k, k, atol=1e-12)
    np.testing.assert_allclose(exact.u_nominal, means[0])


def test_a_degenerate_fit_says_what_to_do():
    with pytest.raises(ValueError, match="use prior_strength > 0 or regularization > 0"):
        gps.gaussian_fit.fit_linear_gaussian(np.zeros((3, 2, 2)), np.zeros((3, 2, 1)),
                                             prior_strength=0.0, regularization=0.0)
    with pytest.raises(ValueError, match="prior_strength must be a finite number >= 0"):
        gps.fit_dynamics(np.zeros((3, 3, 2)), np.zeros((3, 2, 1)), prior_strength=-1.0)
