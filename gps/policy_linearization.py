"""A global policy's time-varying linear-Gaussian approximation around a local trajectory.

MDGPS's C-step keeps each local controller close to the global policy ``pi(u | x)`` where that
controller goes; for the KL to be closed-form it replaces the policy by
``pi_lin(u_t | x_t) = N(K_t x_t + k_t, S_t)``, returned as a
:class:`gps.LinearGaussianController` (the same form as a local controller):

- :func:`fit_policy_linearization`: from the policy's action distributions at sample states, by
  regression (no Jacobians needed; the Berkeley GPS code's approach).
- :func:`linearize_policy`: from the policy's Jacobian and covariance along one trajectory.
"""

from __future__ import annotations

import numpy as np

from gps.checks import finite_array
from gps.controller import LinearGaussianController
from gps.gaussian_fit import RIDGE, fit_linear_gaussian


def fit_policy_linearization(states: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                             prior_strength: float = 0.1, regularization: float = RIDGE
                             ) -> LinearGaussianController:
    """Fit ``pi_lin`` to the policy's action distributions at sample states.

    Per step, the mean action is regressed on the state
    (:func:`gps.gaussian_fit.fit_linear_gaussian`); the covariance is the regression's residual
    covariance (what the linear fit misses of the policy's mean) plus the policy's average
    covariance.

    Args:
        states: sample states, shape ``(N, T, n)``.
        means: the policy's mean actions at them, shape ``(N, T, m)``.
        covariances: the policy's action covariances at them, shape ``(N, T, m, m)``,
            symmetric positive definite.
        prior_strength: weight, in samples, of the time-invariant (all steps) fit as a prior;
            ``0`` gives per-step least squares.
        regularization: ridge, relative to the pooled state variance (see
            :func:`gps.gaussian_fit.fit_linear_gaussian`).

    Returns:
        ``pi_lin`` for ``T`` steps.
    """
    K, k, residual = fit_linear_gaussian(states, means, prior_strength, regularization)
    covariances = finite_array(covariances, "covariances",
                               (*np.shape(means), np.shape(means)[-1]))
    return LinearGaussianController(K, k, residual + covariances.mean(axis=0))


def linearize_policy(states: np.ndarray, means: np.ndarray, jacobians: np.ndarray,
                     covariances: np.ndarray) -> LinearGaussianController:
    """``pi_lin`` from a first-order expansion of the policy's mean along one trajectory.

    ``K_t = d mean / dx`` at ``x_t`` and ``k_t = mean(x_t) - K_t x_t``, with the policy's
    covariance at ``x_t``.

    Args:
        states: the trajectory's states ``x_t``, shape ``(T, n)``.
        means: the policy's mean actions at them, shape ``(T, m)``.
        jacobians: ``d mean / dx`` at them, shape ``(T, m, n)``.
        covariances: the policy's action covariances at them, shape ``(T, m, m)``.
    """
    x = finite_array(states, "states", (None, None))
    K = finite_array(jacobians, "jacobians", (x.shape[0], None, x.shape[1]))
    mean = finite_array(means, "means", K.shape[:2])
    return LinearGaussianController(K, mean - np.einsum("tmn,tn->tm", K, x), covariances,
                                    u_nominal=mean)
