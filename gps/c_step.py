"""MDGPS's C-step: the best local controller within a KL bound of the linearized global policy.

Montgomery & Levine (2016), "Guided Policy Search via Approximate Mirror Descent", Eq. 3: in a
local linear-Gaussian model with a quadratic cost model,

    min_p E_p[l(tau)]   s.t.   KL(p(tau) || pi_lin(tau)) <= epsilon.

Its Lagrangian divided by the multiplier ``eta`` is ``E_p[l]/eta - E_p[log pi_lin] - H(p)``
(plus a constant): an LQR problem with the cost ``l/eta - log pi_lin(u | x)``, still quadratic,
whose maximum-entropy solution is ``p(u | x) = N(K x + k, inv(Quu))``
(:func:`kl_regularized_lqr`). The KL of that solution falls monotonically as ``eta`` grows (the
dual is concave), from infinity at ``eta -> 0`` (the deterministic LQR solution) to zero at
``eta -> inf`` (``p = pi_lin``), so :func:`c_step` finds ``eta`` by bracketing and bisection in
``log eta``, as the Berkeley GPS code's dual search does, and keeps the constraint satisfied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gps.controller import LinearGaussianController
from gps.kl import trajectory_kl
from gps.protocols import CostDerivatives
from gps.trajectory_distribution import LinearGaussianDynamics, forward_pass


@dataclass(frozen=True, eq=False)
class CStepResult:
    """What :func:`c_step` found.

    Attributes:
        controller: the new local controller; its nominal trajectory is its mean under the
            model.
        eta: the Lagrange multiplier of the KL constraint, in cost units per nat.
        kl: ``KL(p_new || pi_lin)`` of the new controller, nats over the trajectory.
        kl_bound: the bound ``epsilon`` it had to meet, nats over the trajectory.
        evaluations: LQR solves the dual search took.
    """

    controller: LinearGaussianController
    eta: float
    kl: float
    kl_bound: float
    evaluations: int


class CStepError(ValueError):
    """The dual search of :func:`c_step` found no ``eta`` that meets the KL bound."""


def _check_cost(cost: CostDerivatives, dynamics: LinearGaussianDynamics) -> None:
    if not isinstance(cost, CostDerivatives):
        raise TypeError(f"cost must be gps.CostDerivatives (a local quadratic model, "
                        f"gps.local_models.local_cost), got {type(cost).__name__}")
    have = (cost.horizon, cost.lx.shape[1], cost.lu.shape[1])
    want = (dynamics.horizon, dynamics.state_dim, dynamics.action_dim)
    if have != want:
        raise ValueError(f"cost has (T, n, m) = {have}, the dynamics {want}")
    for name in ("l", "lx", "lu", "lxx", "luu", "lux"):
        if not np.all(np.isfinite(getattr(cost, name))):
            raise ValueError(f"cost.{name} contains NaN or infinite values")


def kl_regularized_lqr(dynamics: LinearGaussianDynamics, cost: CostDerivatives,
                       reference: LinearGaussianController, eta: float
                       ) -> LinearGaussianController | None:
    """The controller minimizing ``E[l]/eta + KL(p || reference)`` under ``dynamics``.

    A backward pass over the whole trajectory in ``z = (x, u)``, with the stage cost
    ``0.5 z'H_t z + g_t'z``: the cost model divided by ``eta`` plus
    ``-log reference(u | x) = 0.5 (u - K_r x - k_r)' P_r (u - K_r x - k_r) + const``.

    Args:
        dynamics: the local model.
        cost: the local quadratic cost model, as derivatives at the origin
            (:func:`gps.local_models.local_cost`).
        reference: the distribution to stay close to (the linearized global policy).
        eta: the multiplier, ``> 0``.

    Returns:
        ``u_t ~ N(K_t x + k_t, inv(Quu_t))``, or ``None`` if some ``Quu_t`` is not positive
        definite (``eta`` too small for a non-convex cost model).
    """
    n, m = dynamics.state_dim, dynamics.action_dim
    Kr, kr, P = reference.K, reference.k, reference.precision
    KrP = np.swapaxes(Kr, 1, 2) @ P
    H = np.empty((dynamics.horizon, n + m, n + m))
    H[:, :n, :n] = cost.lxx[:-1] / eta + KrP @ Kr
    H[:, n:, :n] = cost.lux / eta - P @ Kr
    H[:, :n, n:] = np.swapaxes(H[:, n:, :n], 1, 2)
    H[:, n:, n:] = cost.luu / eta + P
    g = np.concatenate([cost.lx[:-1] / eta + np.einsum("tij,tj->ti", KrP, kr),
                        cost.lu / eta - np.einsum("tij,tj->ti", P, kr)], axis=1)
    Vxx, Vx = cost.lxx[-1] / eta, cost.lx[-1] / eta
    K = np.empty((dynamics.horizon, m, n))
    k = np.empty((dynamics.horizon, m))
    covariance = np.empty((dynamics.horizon, m, m))
    F = np.concatenate([dynamics.A, dynamics.B], axis=2)
    for t in range(dynamics.horizon - 1, -1, -1):
        Q = H[t] + F[t].T @ Vxx @ F[t]
        q = g[t] + F[t].T @ (Vx + Vxx @ dynamics.c[t])
        try:  # Quu's Cholesky factor L: inv(Quu) = inv(L)' inv(L), m x m (small)
            inverse = np.linalg.inv(np.linalg.cholesky(Q[n:, n:]))
        except np.linalg.LinAlgError:
            return None
        covariance[t] = inverse.T @ inverse
        K[t] = -covariance[t] @ Q[n:, :n]
        k[t] = -covariance[t] @ q[n:]
        Vxx = Q[:n, :n] + Q[:n, n:] @ K[t]
        Vxx = 0.5 * (Vxx + Vxx.T)
        Vx = q[:n] + Q[:n, n:] @ k[t]
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(k))
            and np.all(np.isfinite(covariance))):
        return None
    return LinearGaussianController(K, k, 0.5 * (covariance + np.swapaxes(covariance, 1, 2)))


def c_step(dynamics: LinearGaussianDynamics, cost: CostDerivatives,
           reference: LinearGaussianController, kl_bound: float, eta: float = 1.0, *,
           tolerance: float = 0.1, eta_range: tuple[float, float] = (1e-8, 1e16),
           bracket_factor: float = 10.0, max_evaluations: int = 100) -> CStepResult:
    """Solve the KL-constrained LQR problem, finding ``eta`` by dual search.

    From ``eta``, the search multiplies (KL too large) or divides (KL too small) by
    ``bracket_factor`` until the KL crosses ``kl_bound``, then bisects ``log eta``. It stops at
    the first feasible solution with ``(1 - tolerance) kl_bound <= KL <= kl_bound``, or
    feasible at the smallest ``eta`` (the constraint is inactive there), or when the bracket
    has collapsed (its feasible end is taken). The returned KL never exceeds ``kl_bound``.

    Args:
        dynamics: the local model (fitted or linearized around the current samples).
        cost: the local quadratic cost model, as derivatives at the origin.
        reference: the linearized global policy ``pi_lin``.
        kl_bound: ``epsilon``, nats over the whole trajectory, ``> 0``.
        eta: the starting multiplier (e.g. the previous iteration's), ``> 0``.
        tolerance: the relative slack below ``kl_bound`` accepted, in ``(0, 1)``.
        eta_range: ``(eta_min, eta_max)``, ``0 < eta_min < eta_max``.
        bracket_factor: the bracketing step, ``> 1``.
        max_evaluations: the most LQR solves.

    Returns:
        A :class:`CStepResult`.

    Raises:
        ValueError: bad arguments or shapes.
        CStepError: no ``eta`` up to ``eta_max`` (nor within ``max_evaluations``) meets the
            bound, e.g. for a reference whose trajectory distribution is degenerate.
    """
    if not isinstance(dynamics, LinearGaussianDynamics):
        raise TypeError(f"dynamics must be a gps.LinearGaussianDynamics, got "
                        f"{type(dynamics).__name__}")
    _check_cost(cost, dynamics)
    dynamics.check_controller(reference, "reference")
    eta_min, eta_max = _check_search_settings(kl_bound, eta, tolerance, eta_range,
                                              bracket_factor, max_evaluations)

    eta = min(max(float(eta), eta_min), eta_max)
    too_small: float | None = None  # the largest eta known to give KL > kl_bound
    feasible: tuple[float, LinearGaussianController, float] | None = None  # smallest known
    evaluations = 0
    while evaluations < max_evaluations:
        evaluations += 1
        controller = kl_regularized_lqr(dynamics, cost, reference, eta)
        kl = np.inf if controller is None else trajectory_kl(dynamics, controller, reference)
        if controller is not None and kl <= kl_bound:
            feasible = (eta, controller, kl)
            if kl >= (1.0 - tolerance) * kl_bound or eta <= eta_min:
                break
        else:
            too_small = eta
            if eta >= eta_max:
                raise CStepError(f"c_step: KL {kl:.3g} > kl_bound={kl_bound:g} even at "
                                 f"eta_max={eta_max:g}: is the reference degenerate?")
        if too_small is None:
            eta = max(eta / bracket_factor, eta_min)
        elif feasible is None:
            eta = min(eta * bracket_factor, eta_max)
        elif feasible[0] <= too_small * (1.0 + 1e-12):
            break
        else:
            eta = float(np.sqrt(too_small * feasible[0]))
    if feasible is None:
        raise CStepError(f"c_step: no eta met kl_bound={kl_bound:g} within "
                         f"max_evaluations={max_evaluations}")
    eta, controller, kl = feasible
    means, _ = forward_pass(dynamics, controller)
    controller = LinearGaussianController(
        controller.K, controller.k, controller.covariance, x_nominal=means,
        u_nominal=np.einsum("tmn,tn->tm", controller.K, means[:-1]) + controller.k)
    return CStepResult(controller=controller, eta=eta, kl=kl, kl_bound=float(kl_bound),
                       evaluations=evaluations)


def _check_search_settings(kl_bound: float, eta: float, tolerance: float,
                           eta_range: tuple[float, float], bracket_factor: float,
                           max_evaluations: int) -> tuple[float, float]:
    """Check :func:`c_step`'s dual-search settings; return ``(eta_min, eta_max)`` as floats.

    Raises:
        ValueError: a setting out of its range, named with its requirement.
    """
    eta_min, eta_max = (float(value) for value in eta_range)
    checks = (("kl_bound", kl_bound, np.isfinite(kl_bound) and kl_bound > 0, "> 0, finite"),
              ("eta", eta, np.isfinite(eta) and eta > 0, "> 0, finite"),
              ("tolerance", tolerance, 0 < tolerance < 1, "in (0, 1)"),
              ("eta_range", eta_range, np.isfinite(eta_max) and 0 < eta_min < eta_max,
               "0 < eta_min < eta_max < inf"),
              ("bracket_factor", bracket_factor, np.isfinite(bracket_factor)
               and bracket_factor > 1, "> 1, finite"),
              ("max_evaluations", max_evaluations, isinstance(max_evaluations, int)
               and max_evaluations >= 1, "an integer >= 1"))
    for name, value, ok, requirement in checks:
        if not ok:
            raise ValueError(f"c_step: {name} must be {requirement}, got {value!r}")
    return eta_min, eta_max
