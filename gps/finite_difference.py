"""Central finite-difference Jacobians of a batched step function.

Used to check analytic Jacobians in tests and as the naive derivative baseline in benchmarks.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gps.protocols import Dynamics


def finite_difference_linearize(step_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
                                x: np.ndarray, u: np.ndarray, eps: float = 1e-6
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``(A, B) = (df/dx, df/du)`` of ``step_fn`` by central differences.

    All ``2 (n + m)`` perturbed inputs are evaluated in a single batched call of ``step_fn``
    (shape ``(..., 2 (n + m), n)`` and ``(..., 2 (n + m), m)``). Coordinate ``i`` is perturbed by
    ``eps * max(1, |z_i|)``; the truncation error is ``O(eps^2)``.

    Args:
        step_fn: ``f(x (..., n), u (..., m)) -> (..., n)``, batched over leading dimensions.
        x: states, shape ``(..., n)``.
        u: actions, shape ``(..., m)``; leading dimensions broadcast against ``x``'s.
        eps: relative perturbation size, positive.

    Returns:
        ``A`` of shape ``(..., n, n)`` and ``B`` of shape ``(..., n, m)``.
    """
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be a positive finite number, got {eps}")
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.ndim == 0 or u.ndim == 0:
        raise ValueError(f"x and u must have shapes (..., n) and (..., m), got {x.shape} and "
                         f"{u.shape}")
    n, m = x.shape[-1], u.shape[-1]
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    z = np.concatenate([np.broadcast_to(x, (*batch, n)), np.broadcast_to(u, (*batch, m))],
                       axis=-1)
    p = n + m
    h = eps * np.maximum(1.0, np.abs(z))
    offsets = np.eye(p) * h[..., None, :]
    z_plus = z[..., None, :] + offsets
    z_minus = z[..., None, :] - offsets
    step = (np.diagonal(z_plus, axis1=-2, axis2=-1) - np.diagonal(z_minus, axis1=-2, axis2=-1))
    perturbed = np.concatenate([z_plus, z_minus], axis=-2)
    f = np.asarray(step_fn(perturbed[..., :n], perturbed[..., n:]), dtype=float)
    if f.shape != (*batch, 2 * p, n):
        raise ValueError(f"step_fn returned shape {f.shape} for states of shape "
                         f"{perturbed[..., :n].shape}: expected {(*batch, 2 * p, n)}")
    jacobian = np.swapaxes((f[..., :p, :] - f[..., p:, :]) / step[..., :, None], -1, -2)
    return jacobian[..., :n], jacobian[..., n:]


class FiniteDifferenceDynamics:
    """Wraps any :class:`gps.Dynamics`, replacing its ``linearize`` by central differences.

    Args:
        dynamics: the model whose ``step`` is differentiated.
        eps: relative perturbation size for :func:`finite_difference_linearize`.
    """

    def __init__(self, dynamics: Dynamics, eps: float = 1e-6) -> None:
        if not isinstance(dynamics, Dynamics):
            raise TypeError("dynamics must implement the gps.Dynamics protocol (state_dim, "
                            "action_dim, dt, step, linearize)")
        if not (np.isfinite(eps) and eps > 0):
            raise ValueError(f"eps must be a positive finite number, got {eps}")
        self.dynamics = dynamics
        self.eps = float(eps)

    @property
    def state_dim(self) -> int:
        """``n`` of the wrapped model."""
        return self.dynamics.state_dim

    @property
    def action_dim(self) -> int:
        """``m`` of the wrapped model."""
        return self.dynamics.action_dim

    @property
    def dt(self) -> float:
        """Time step of the wrapped model."""
        return self.dynamics.dt

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The wrapped model's ``step``."""
        return self.dynamics.step(x, u)

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Finite-difference ``(A (..., n, n), B (..., n, m))`` of the wrapped ``step``."""
        return finite_difference_linearize(self.dynamics.step, x, u, self.eps)

    def __repr__(self) -> str:
        return f"FiniteDifferenceDynamics({self.dynamics!r}, eps={self.eps})"
