"""The C-step against independent truth: the Riccati recursion and the dense LQ solution as
eta -> 0, the reference as eta -> inf, optimality of the Lagrangian at any eta (perturbing the
solution never lowers E[cost]/eta + KL, both computed by other code), and the dual search's KL
bound."""

import dataclasses
import re

import numpy as np
import pytest

import gps
from tests.gps.helpers import random_controller, random_model, spd

HORIZON, N, M = 6, 3, 2


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(11)
    model = random_model(seed=10, horizon=HORIZON, n=N, m=M)
    Q, R, Qf = spd(rng, 1, N)[0], spd(rng, 1, M)[0], spd(rng, 1, N)[0]
    x_target, u_target = rng.standard_normal(N), rng.standard_normal(M)
    cost = gps.QuadraticCost(Q, R, Qf, x_target=x_target, u_target=u_target)
    # the quadratic model of a quadratic cost is exact: expand it anywhere
    cost_model = gps.local_cost(cost, rng.standard_normal((2, HORIZON + 1, N)),
                                rng.standard_normal((2, HORIZON, M)))
    reference = random_controller(seed=12, horizon=HORIZON, n=N, m=M)
    return model, cost, cost_model, reference


def riccati_gains(model, Q, R, Qf):
    """Time-varying finite-horizon LQR gains by the textbook recursion (u = K_t x + ...)."""
    P, gains = Qf, []
    for t in range(model.horizon - 1, -1, -1):
        A, B = model.A[t], model.B[t]
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A + B @ K)
        gains.append(K)
    return np.array(gains[::-1])


def dense_optimal_actions(model, cost, x0):
    """The deterministic optimal actions from x0, as one least-squares problem in all actions."""
    n, m, horizon = model.state_dim, model.action_dim, model.horizon
    # X_{t+1} = Phi_t x0 + sum_s G_ts U_s + h_t, built step by step
    Phi, G, h = [np.eye(n)], [np.zeros((n, horizon * m))], [np.zeros(n)]
    for t in range(horizon):
        G_next = model.A[t] @ G[-1]
        G_next[:, t * m:(t + 1) * m] += model.B[t]
        Phi.append(model.A[t] @ Phi[-1])
        G.append(G_next)
        h.append(model.A[t] @ h[-1] + model.c[t])
    rows, targets = [], []
    for t in range(1, horizon + 1):
        W = np.linalg.cholesky(cost.Qf if t == horizon else cost.Q).T
        rows.append(W @ G[t])
        targets.append(W @ (cost.x_target - Phi[t] @ x0 - h[t]))
    W_u = np.linalg.cholesky(cost.R).T
    for t in range(horizon):
        row = np.zeros((m, horizon * m))
        row[:, t * m:(t + 1) * m] = W_u
        rows.append(row)
        targets.append(W_u @ cost.u_target)
    return np.linalg.lstsq(np.vstack(rows), np.concatenate(targets), rcond=None)[0].reshape(
        horizon, m)


def lagrangian(model, cost_model, reference, controller, eta):
    return (gps.expected_cost(model, controller, cost_model) / eta
            + gps.trajectory_kl(model, controller, reference))


def test_a_vanishing_eta_gives_the_lqr_solution(problem):
    model, cost, cost_model, reference = problem
    controller = gps.kl_regularized_lqr(model, cost_model, reference, eta=1e-10)
    # the reference's weight relative to the cost is ~1e-10: the gains agree to ~1e-9
    np.testing.assert_allclose(controller.K, riccati_gains(model, cost.Q, cost.R, cost.Qf),
                               rtol=1e-7, atol=1e-8)
    means, _ = gps.forward_pass(model, controller)
    U = np.einsum("tmn,tn->tm", controller.K, means[:-1]) + controller.k
    np.testing.assert_allclose(U, dense_optimal_actions(model, cost, model.x0_mean), rtol=1e-7,
                               atol=1e-8)
    # and the covariance is the maximum-entropy one, eta * inv(Quu): vanishing
    assert controller.covariance.max() < 1e-9


def test_a_huge_eta_gives_the_reference(problem):
    model, _, cost_model, reference = problem
    controller = gps.kl_regularized_lqr(model, cost_model, reference, eta=1e12)
    for name in ("K", "k", "covariance"):
        np.testing.assert_allclose(getattr(controller, name), getattr(reference, name),
                                   rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("eta", [0.1, 3.0])
def test_the_solution_minimizes_the_lagrangian(problem, eta):
    model, _, cost_model, reference = problem
    best = gps.kl_regularized_lqr(model, cost_model, reference, eta)
    value = lagrangian(model, cost_model, reference, best, eta)
    rng = np.random.default_rng(13)
    for _ in range(10):
        dK = rng.standard_normal(best.K.shape)
        dk = rng.standard_normal(best.k.shape)
        dL = rng.standard_normal(best.covariance.shape)
        for step in (1e-1, -1e-1, 1e-3, -1e-3):
            root = best.chol @ (np.eye(M) + step * dL)
            other = gps.LinearGaussianController(best.K + step * dK, best.k + step * dk,
                                                 root @ np.swapaxes(root, 1, 2))
            assert lagrangian(model, cost_model, reference, other, eta) > value


def test_the_kl_falls_as_eta_grows(problem):
    model, _, cost_model, reference = problem
    kls = [gps.trajectory_kl(model, gps.kl_regularized_lqr(model, cost_model, reference, eta),
                             reference) for eta in np.logspace(-4, 4, 17)]
    assert np.all(np.diff(kls) < 0)


@pytest.mark.parametrize("kl_bound", [0.05, 1.0, 20.0])
@pytest.mark.parametrize("eta", [1e-6, 1.0, 1e6])
def test_the_dual_search_meets_the_bound_within_its_tolerance(problem, kl_bound, eta):
    model, _, cost_model, reference = problem
    result = gps.c_step(model, cost_model, reference, kl_bound, eta, tolerance=0.1)
    assert 0.9 * kl_bound <= result.kl <= kl_bound
    assert result.kl_bound == kl_bound and result.evaluations <= 30
    np.testing.assert_allclose(gps.trajectory_kl(model, result.controller, reference),
                               result.kl, rtol=1e-12)
    at_eta = gps.kl_regularized_lqr(model, cost_model, reference, result.eta)
    np.testing.assert_allclose(result.controller.K, at_eta.K, rtol=1e-12)
    means, _ = gps.forward_pass(model, result.controller)
    np.testing.assert_allclose(result.controller.x_nominal, means)


def test_an_inactive_constraint_stops_at_the_smallest_eta(problem):
    model, _, cost_model, reference = problem
    result = gps.c_step(model, cost_model, reference, kl_bound=1e9, eta_range=(1e-3, 1e3))
    assert result.eta == 1e-3 and result.kl < 1e9


@pytest.mark.parametrize("kwargs, message", [
    ({"kl_bound": 0.0}, "kl_bound must be > 0, finite, got 0.0"),
    ({"kl_bound": -1.0}, "kl_bound must be > 0, finite, got -1.0"),
    ({"kl_bound": float("nan")}, "kl_bound must be > 0, finite, got nan"),
    ({"kl_bound": 1.0, "eta": 0.0}, "eta must be > 0, finite, got 0.0"),
    ({"kl_bound": 1.0, "tolerance": 1.0}, "tolerance must be in"),
    ({"kl_bound": 1.0, "eta_range": (1.0, 1.0)}, "eta_range must be 0 < eta_min < eta_max"),
])
def test_bad_arguments_name_themselves(problem, kwargs, message):
    model, _, cost_model, reference = problem
    with pytest.raises(ValueError, match=re.escape(f"c_step: {message}")):
        gps.c_step(model, cost_model, reference, **kwargs)


def test_a_non_finite_cost_model_is_refused(problem):
    model, _, cost_model, reference = problem
    lx = cost_model.lx.copy()
    lx[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"cost\.lx contains NaN"):
        gps.c_step(model, dataclasses.replace(cost_model, lx=lx), reference, 1.0)
