"""Local models around sample trajectories, which MDGPS's C-step optimizes in.

- :func:`fit_dynamics`: time-varying linear-Gaussian dynamics fitted to the samples by
  regressing ``x_{t+1}`` on ``(x_t, u_t)`` (:func:`gps.gaussian_fit.fit_linear_gaussian`): no
  analytic model needed.
- :func:`linearize_dynamics`: a :class:`gps.Dynamics` model's Jacobians along the samples' mean
  trajectory, through the protocol only.
- :func:`local_cost`: a quadratic model of a :class:`gps.Cost`, its expansion around each sample
  re-expressed at the origin and averaged over the samples (as the Berkeley GPS code does).

Samples are ``X (N, T + 1, n)`` and ``U (N, T, m)``: ``N`` trajectories of ``T`` actions. Both
dynamics take the initial-state distribution from the samples' ``x_0`` (mean and ``1/N``
covariance).
"""

from __future__ import annotations

import numpy as np

from gps.checks import checked_derivatives, finite_array
from gps.gaussian_fit import RIDGE, fit_linear_gaussian
from gps.protocols import Cost, CostDerivatives, Dynamics
from gps.trajectory_distribution import LinearGaussianDynamics


def _samples(X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    X = finite_array(X, "X", (None, None, None))
    if X.shape[0] == 0 or X.shape[1] < 2 or X.shape[2] == 0:
        raise ValueError(f"X must have shape (N, T + 1, n) with N, T, n >= 1, got {X.shape}")
    U = finite_array(U, "U", (X.shape[0], X.shape[1] - 1, None))
    if U.shape[2] == 0:
        raise ValueError("U must have at least one action dimension (m >= 1)")
    return X, U


def _initial_state(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centred = X[:, 0] - X[:, 0].mean(axis=0)
    return X[:, 0].mean(axis=0), centred.T @ centred / X.shape[0]


def fit_dynamics(X: np.ndarray, U: np.ndarray, prior_strength: float = 0.1,
                 regularization: float = RIDGE) -> LinearGaussianDynamics:
    """Time-varying linear-Gaussian dynamics fitted to sample trajectories.

    Args:
        X: sample states, shape ``(N, T + 1, n)``.
        U: sample actions, shape ``(N, T, m)``.
        prior_strength: weight, in samples, of the prior centred on the time-invariant fit
            over all steps (see :mod:`gps.gaussian_fit`); it lets ``N < n + m + 1`` samples fit
            a model, and ``0`` gives per-step least squares.
        regularization: ridge, relative to the pooled ``(x, u)`` variance (see
            :func:`gps.gaussian_fit.fit_linear_gaussian`).

    Returns:
        ``A_t, B_t, c_t`` from the regression, the residual covariances as ``noise``.
    """
    X, U = _samples(X, U)
    n = X.shape[2]
    F, f, noise = fit_linear_gaussian(np.concatenate([X[:, :-1], U], axis=2), X[:, 1:],
                                      prior_strength, regularization)
    return LinearGaussianDynamics(F[:, :, :n], F[:, :, n:], f, noise, *_initial_state(X))


def linearize_dynamics(dynamics: Dynamics, X: np.ndarray, U: np.ndarray
                       ) -> LinearGaussianDynamics:
    """A model's linearization along the samples' mean trajectory ``(Xbar, Ubar)``.

    ``A_t, B_t = dynamics.linearize(Xbar_t, Ubar_t)`` and
    ``c_t = dynamics.step(Xbar_t, Ubar_t) - A_t Xbar_t - B_t Ubar_t`` (one batched call each); the
    noise is the samples' mean squared one-step residual ``r r'`` under that linearization
    (process noise and linearization error together; zero for exact linear samples).

    Args:
        dynamics: a :class:`gps.Dynamics`.
        X: sample states, shape ``(N, T + 1, n)``.
        U: sample actions, shape ``(N, T, m)``.
    """
    if not isinstance(dynamics, Dynamics):
        raise TypeError("dynamics must implement the gps.Dynamics protocol (state_dim, "
                        "action_dim, dt, step, linearize)")
    X, U = _samples(X, U)
    horizon, n, m = U.shape[1], X.shape[2], U.shape[2]
    if (n, m) != (dynamics.state_dim, dynamics.action_dim):
        raise ValueError(f"samples have (n, m) = {(n, m)}, the dynamics "
                         f"{(dynamics.state_dim, dynamics.action_dim)}")
    x_bar, u_bar = X[:, :-1].mean(axis=0), U.mean(axis=0)
    A, B = (np.asarray(J, dtype=float) for J in dynamics.linearize(x_bar, u_bar))
    if A.shape != (horizon, n, n) or B.shape != (horizon, n, m):
        raise ValueError(f"dynamics.linearize returned A {A.shape}, B {B.shape} for {horizon} "
                         f"steps: expected {(horizon, n, n)} and {(horizon, n, m)}")
    c = (np.asarray(dynamics.step(x_bar, u_bar), dtype=float)
         - np.einsum("tij,tj->ti", A, x_bar) - np.einsum("tij,tj->ti", B, u_bar))
    residual = (X[:, 1:] - np.einsum("tij,stj->sti", A, X[:, :-1])
                - np.einsum("tij,stj->sti", B, U) - c)
    noise = np.einsum("sti,stj->tij", residual, residual) / X.shape[0]
    return LinearGaussianDynamics(A, B, c, noise, *_initial_state(X))


def local_cost(cost: Cost, X: np.ndarray, U: np.ndarray) -> CostDerivatives:
    """A quadratic model of ``cost`` around the samples, as its derivatives at the origin.

    Each sample's second-order expansion ``l + g'(z - zbar) + 0.5 (z - zbar)' H (z - zbar)``,
    ``z = (x, u)``, is rewritten as ``l0 + g0'z + 0.5 z'H z`` (the derivatives of the same
    quadratic at ``z = 0``) and the coefficients are averaged over the samples. Exact for a
    quadratic cost. This is the form :func:`gps.trajectory_distribution.expected_cost` and
    :func:`gps.c_step.c_step` take.

    Args:
        cost: a :class:`gps.Cost`; ``derivatives`` is called once per sample.
        X: sample states, shape ``(N, T + 1, n)``.
        U: sample actions, shape ``(N, T, m)``.

    Returns:
        The averaged model: ``l (T + 1,)``, ``lx (T + 1, n)``, ``lu (T, m)``, ``lxx``,
        ``luu``, ``lux``.

    Raises:
        ValueError: the derivatives are non-finite or of the wrong horizon or width.
    """
    if not isinstance(cost, Cost):
        raise TypeError("cost must implement the gps.Cost protocol (evaluate, derivatives)")
    X, U = _samples(X, U)
    models = []
    for x, u in zip(X, U, strict=True):
        d = checked_derivatives(cost, x, u, "a sample")
        stage = x[:-1]  # the states the actions are taken in
        lx = d.lx - np.einsum("tij,tj->ti", d.lxx, x)
        lx[:-1] -= np.einsum("tji,tj->ti", d.lux, u)
        lu = d.lu - np.einsum("tij,tj->ti", d.luu, u) - np.einsum("tij,tj->ti", d.lux, stage)
        l0 = d.l - np.einsum("ti,ti->t", d.lx, x) + 0.5 * np.einsum("ti,tij,tj->t", x, d.lxx, x)
        l0[:-1] += (0.5 * np.einsum("ti,tij,tj->t", u, d.luu, u) - np.einsum("ti,ti->t", d.lu, u)
                    + np.einsum("ti,tij,tj->t", u, d.lux, stage))
        models.append((l0, lx, lu, d.lxx, d.luu, d.lux))
    l0, lx, lu, lxx, luu, lux = (np.mean(arrays, axis=0) for arrays in zip(*models, strict=True))
    return CostDerivatives(l=l0, lx=lx, lu=lu, lxx=0.5 * (lxx + np.swapaxes(lxx, 1, 2)),
                           luu=0.5 * (luu + np.swapaxes(luu, 1, 2)), lux=lux)
