"""KL divergence between the trajectory distributions of two linear-Gaussian controllers.

Two controllers ``p`` and ``q`` run under the same local model
(:class:`gps.trajectory_distribution.LinearGaussianDynamics`) share the initial-state
distribution and the transition densities, so those cancel in the log-ratio of the trajectory
densities and

    KL(p(tau) || q(tau)) = sum_t E_{x_t ~ p}[ KL(p(u_t | x_t) || q(u_t | x_t)) ].

With Gaussian action conditionals the inner KL is a quadratic in ``x_t``, whose expectation under
``p``'s Gaussian state marginal (the forward pass) is closed-form: the result is exact.
"""

from __future__ import annotations

import numpy as np

from gps.controller import LinearGaussianController
from gps.trajectory_distribution import LinearGaussianDynamics, forward_pass


def trajectory_kl(dynamics: LinearGaussianDynamics, controller: LinearGaussianController,
                  reference: LinearGaussianController) -> float:
    """``KL(p || q)`` in nats between the trajectory distributions of two controllers.

    ``p`` is ``controller``'s, ``q`` is ``reference``'s, both under ``dynamics``.

    Per step, with ``P = inv(S_q)``, ``dK = K_p - K_q`` and ``d(x) = dK x + k_p - k_q``:
    ``0.5 [tr(P S_p) - m + log det S_q - log det S_p + E[d' P d]]``, and
    ``E[d' P d] = d(mu_t)' P d(mu_t) + tr(dK' P dK Sigma_t)`` for ``x_t ~ N(mu_t, Sigma_t)``.

    Args:
        dynamics: the local model both run under (with its initial-state distribution).
        controller: ``p``, whose state marginals the expectation is over.
        reference: ``q`` (e.g. a linearized global policy, ``pi(u | x) = N(K x + k, S)``).

    Returns:
        The KL summed over the ``T`` steps, ``>= 0``.
    """
    dynamics.check_controller(reference, "reference")
    means, covs = forward_pass(dynamics, controller)
    m = controller.action_dim
    P = reference.precision
    dK = controller.K - reference.K
    d_mean = np.einsum("tmn,tn->tm", dK, means[:-1]) + controller.k - reference.k
    logdet_p = 2.0 * np.log(np.diagonal(controller.chol, axis1=1, axis2=2)).sum(axis=1)
    logdet_q = 2.0 * np.log(np.diagonal(reference.chol, axis1=1, axis2=2)).sum(axis=1)
    per_step = 0.5 * (np.einsum("tij,tji->t", P, controller.covariance) - m + logdet_q - logdet_p
                      + np.einsum("ti,tij,tj->t", d_mean, P, d_mean)
                      + np.sum((np.swapaxes(dK, 1, 2) @ P @ dK) * covs[:-1], axis=(1, 2)))
    return float(max(per_step.sum(), 0.0))
