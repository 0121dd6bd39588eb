"""Trajectory distributions of linear-Gaussian controllers under local linear-Gaussian dynamics.

A local model is time-varying: ``x_{t+1} = A_t x_t + B_t u_t + c_t + w_t`` with
``w_t ~ N(0, W_t)`` and ``x_0 ~ N(mu_0, Sigma_0)``. Under a controller
``u_t ~ N(K_t x_t + k_t, S_t)`` (a :class:`gps.LinearGaussianController`) every state stays
Gaussian and its marginal follows in closed form (the forward pass); the expected cost under a
local quadratic cost model needs only those marginals.

A local model is indexed by time, so it is not a :class:`gps.Dynamics` (whose ``step`` knows no
time step); it is the model MDGPS's C-step optimizes in, fitted from samples or linearized from a
model (:mod:`gps.local_models`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gps.checks import finite_array
from gps.controller import LinearGaussianController
from gps.protocols import CostDerivatives


def _covariances(value: np.ndarray, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Finite, symmetric (exactly, after symmetrizing) positive semidefinite matrices."""
    matrices = finite_array(value, name, shape)
    scale = max(float(np.abs(matrices).max(initial=0.0)), 1e-300)
    if not np.allclose(matrices, np.swapaxes(matrices, -1, -2), rtol=0.0, atol=1e-10 * scale):
        raise ValueError(f"{name} must be symmetric")
    matrices = 0.5 * (matrices + np.swapaxes(matrices, -1, -2))
    if np.linalg.eigvalsh(matrices).min() < -1e-10 * scale:
        raise ValueError(f"{name} must be positive semidefinite")
    return matrices


@dataclass(frozen=True, eq=False)
class LinearGaussianDynamics:
    """A time-varying local model with its initial-state distribution (float64 arrays).

    Attributes:
        A: state matrices, shape ``(T, n, n)``.
        B: input matrices, shape ``(T, n, m)``.
        c: offsets, shape ``(T, n)``, in state units.
        noise: process-noise covariances ``W_t``, shape ``(T, n, n)``, positive semidefinite.
        x0_mean: mean initial state, shape ``(n,)``.
        x0_cov: initial-state covariance, shape ``(n, n)``, positive semidefinite.
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    noise: np.ndarray
    x0_mean: np.ndarray
    x0_cov: np.ndarray

    def __post_init__(self) -> None:
        A = finite_array(self.A, "A", (None, None, None))
        horizon, n = A.shape[0], A.shape[1]
        if horizon == 0 or n == 0 or A.shape[2] != n:
            raise ValueError(f"A must have shape (T, n, n) with T, n >= 1, got {A.shape}")
        B = finite_array(self.B, "B", (horizon, n, None))
        if B.shape[2] == 0:
            raise ValueError("B must have at least one column (m >= 1)")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "c", finite_array(self.c, "c", (horizon, n)))
        object.__setattr__(self, "noise", _covariances(self.noise, "noise", (horizon, n, n)))
        object.__setattr__(self, "x0_mean", finite_array(self.x0_mean, "x0_mean", (n,)))
        object.__setattr__(self, "x0_cov", _covariances(self.x0_cov, "x0_cov", (n, n)))

    @property
    def horizon(self) -> int:
        """``T``, the number of transitions."""
        return self.A.shape[0]

    @property
    def state_dim(self) -> int:
        """``n``."""
        return self.A.shape[1]

    @property
    def action_dim(self) -> int:
        """``m``."""
        return self.B.shape[2]

    def check_controller(self, controller: LinearGaussianController, name: str) -> None:
        """Raise a ValueError naming ``name`` unless ``controller`` has this model's T, n, m."""
        if not isinstance(controller, LinearGaussianController):
            raise TypeError(f"{name} must be a gps.LinearGaussianController, got "
                            f"{type(controller).__name__}")
        have = (controller.horizon, controller.state_dim, controller.action_dim)
        want = (self.horizon, self.state_dim, self.action_dim)
        if have != want:
            raise ValueError(f"{name} has (T, n, m) = {have}, the dynamics {want}")


def forward_pass(dynamics: LinearGaussianDynamics, controller: LinearGaussianController
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Marginal state distributions under ``controller``.

    Args:
        dynamics: the local model, with the initial-state distribution.
        controller: ``u_t ~ N(K_t x_t + k_t, S_t)`` for ``t < T``.

    Returns:
        State means ``(T + 1, n)`` and covariances ``(T + 1, n, n)``.
    """
    dynamics.check_controller(controller, "controller")
    horizon, n = dynamics.horizon, dynamics.state_dim
    means = np.empty((horizon + 1, n))
    covs = np.empty((horizon + 1, n, n))
    means[0], covs[0] = dynamics.x0_mean, dynamics.x0_cov
    for t in range(horizon):
        # x_{t+1} = (A + B K) x_t + B (k + e_t) + c + w_t
        closed = dynamics.A[t] + dynamics.B[t] @ controller.K[t]
        means[t + 1] = closed @ means[t] + dynamics.B[t] @ controller.k[t] + dynamics.c[t]
        cov = (closed @ covs[t] @ closed.T + dynamics.B[t] @ controller.covariance[t]
               @ dynamics.B[t].T + dynamics.noise[t])
        covs[t + 1] = 0.5 * (cov + cov.T)
    return means, covs


def expected_cost(dynamics: LinearGaussianDynamics, controller: LinearGaussianController,
                  cost: CostDerivatives) -> float:
    """Expected total cost of ``controller``'s trajectory distribution under a quadratic cost.

    ``cost`` is a local quadratic cost model given by its derivatives at ``x = 0``, ``u = 0``
    (as :func:`gps.local_models.local_cost` returns it): ``l_t(x, u) = l + lx'x + lu'u +
    0.5 x'lxx x + 0.5 u'luu u + u'lux x``, and ``l_T(x)`` from the last rows. Exact for that
    model (the Laplace estimate of the Berkeley GPS code).

    Returns:
        ``E[sum_t l_t(x_t, u_t) + l_T(x_T)]``, in cost units.
    """
    if cost.horizon != dynamics.horizon:
        raise ValueError(f"cost has T={cost.horizon}, the dynamics T={dynamics.horizon}")
    means, covs = forward_pass(dynamics, controller)
    K, k = controller.K, controller.k
    mean_u = np.einsum("tmn,tn->tm", K, means[:-1]) + k
    cov_xu = covs[:-1] @ np.swapaxes(K, 1, 2)
    cov_uu = K @ cov_xu + controller.covariance

    def quadratic(H: np.ndarray, mean_a: np.ndarray, mean_b: np.ndarray, cov_ab: np.ndarray
                  ) -> np.ndarray:
        """``E[b'H a]`` per step for jointly Gaussian ``a``, ``b``; ``H (T, dim b, dim a)``."""
        return (np.einsum("ta,tba,tb->t", mean_a, H, mean_b)
                + np.einsum("tba,tab->t", H, cov_ab))

    stage = (cost.l[:-1] + np.einsum("tn,tn->t", cost.lx[:-1], means[:-1])
             + np.einsum("tm,tm->t", cost.lu, mean_u)
             + 0.5 * quadratic(cost.lxx[:-1], means[:-1], means[:-1], covs[:-1])
             + 0.5 * quadratic(cost.luu, mean_u, mean_u, cov_uu)
             + quadratic(cost.lux, means[:-1], mean_u, cov_xu))
    terminal = (cost.l[-1] + cost.lx[-1] @ means[-1]
                + 0.5 * (means[-1] @ cost.lxx[-1] @ means[-1])
                + 0.5 * np.sum(cost.lxx[-1] * covs[-1]))
    return float(stage.sum() + terminal)
