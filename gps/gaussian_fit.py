"""Time-varying linear-Gaussian regression with a pooled normal-inverse-Wishart prior.

At each step ``t``, ``N`` samples of an input ``z`` (length ``p``) and an output ``y`` (length
``q``) give ``y = F_t z + f_t + e``, ``e ~ N(0, S_t)``, by conditioning a joint Gaussian of
``(z, y)`` at that step. Its mean and covariance are the posterior estimates under a
normal-inverse-Wishart prior centred on the pooled fit (all steps together: a time-invariant
model), worth ``n0`` samples:

    mean_t  = (N m_t + n0 mu) / (N + n0)
    Sigma_t = (N C_t + n0 Sigma + N n0 / (N + n0) (m_t - mu)(m_t - mu)') / (N + n0)

where ``m_t``, ``C_t`` are the step's sample mean and (``1/N``) covariance and ``mu``, ``Sigma``
the pooled ones. With ``n0 = 0`` this is ordinary least squares at every step; with ``n0 > 0`` a
step with fewer than ``p + 1`` samples borrows the shape of the others (the Berkeley GPS code's
prior, with a single Gaussian instead of a mixture). A small ridge, relative to the pooled
inputs' variance so that it does not depend on their units, keeps a constant input solvable.
"""

from __future__ import annotations

import numpy as np

from gps.checks import finite_array

#: The default ridge, relative to the pooled inputs' mean variance: a float64 safety net for a
#: constant input, too small to bias a fit whose steps vary far less than the pool.
RIDGE = 1e-12


def fit_linear_gaussian(inputs: np.ndarray, outputs: np.ndarray, prior_strength: float = 0.1,
                        regularization: float = RIDGE
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step linear-Gaussian fit of ``outputs`` on ``inputs``.

    Args:
        inputs: ``z``, shape ``(N, T, p)``: ``N`` samples of ``T`` steps.
        outputs: ``y``, shape ``(N, T, q)``.
        prior_strength: ``n0 >= 0``, the pooled prior's weight in samples.
        regularization: ``>= 0``, a ridge: this fraction of the pooled inputs' mean variance
            is added to the diagonal of every step's input covariance.

    Returns:
        ``F (T, q, p)``, ``f (T, q)`` and the residual covariances ``S (T, q, q)``.
    """
    z = finite_array(inputs, "inputs", (None, None, None))
    count, horizon, p = z.shape
    y = finite_array(outputs, "outputs", (count, horizon, None))
    if count == 0 or horizon == 0 or p == 0 or y.shape[2] == 0:
        raise ValueError(f"inputs and outputs need N, T and widths >= 1, got {z.shape} and "
                         f"{y.shape}")
    for name, value in (("prior_strength", prior_strength), ("regularization", regularization)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    data = np.concatenate([z, y], axis=2)  # (N, T, p + q)
    pooled = data.reshape(-1, data.shape[2])
    mu = pooled.mean(axis=0)
    sigma = np.cov(pooled, rowvar=False, bias=True).reshape(data.shape[2], data.shape[2])

    means = data.mean(axis=0)  # (T, p + q)
    centred = data - means
    covs = np.einsum("sti,stj->tij", centred, centred) / count
    shift = means - mu
    n0 = float(prior_strength)
    mean = (count * means + n0 * mu) / (count + n0)
    cov = (count * covs + n0 * sigma
           + (count * n0 / (count + n0)) * np.einsum("ti,tj->tij", shift, shift)) / (count + n0)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))

    ridge = regularization * max(float(np.trace(sigma[:p, :p])) / p, 1e-300)
    zz = cov[:, :p, :p] + ridge * np.eye(p)
    zy = cov[:, :p, p:]
    try:
        F = np.swapaxes(np.linalg.solve(zz, zy), 1, 2)
    except np.linalg.LinAlgError:
        raise ValueError("the inputs are degenerate at some step (fewer than p + 1 distinct "
                         "samples): use prior_strength > 0 or regularization > 0") from None
    f = mean[:, p:] - np.einsum("tqp,tp->tq", F, mean[:, :p])
    # positive semidefinite in exact arithmetic (a Schur complement): clip the round-off
    values, vectors = np.linalg.eigh(cov[:, p:, p:] - F @ zy)
    residual = (vectors * np.maximum(values, 0.0)[:, None, :]) @ np.swapaxes(vectors, 1, 2)
    return F, f, 0.5 * (residual + np.swapaxes(residual, 1, 2))
