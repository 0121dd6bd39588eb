"""Iterative LQG trajectory optimization (Tassa, Erez & Todorov, IROS 2012).

Each iteration linearizes the dynamics and expands the cost along the whole current trajectory in
one vectorized call each, runs a Riccati-like backward pass with Levenberg-Marquardt
regularization of the value Hessian (``Quu = luu + fu' (Vxx + mu I) fu``, ``Qux`` alike), and a
backtracking line search that rolls the closed-loop candidates out one at a time, from the full
step down, through single-state ``dynamics.step`` calls (the full step is accepted in most
iterations, so an iteration usually costs one rollout). Second derivatives of the dynamics are
dropped (the iLQG / Gauss-Newton variant of DDP).

The result is a locally optimal nominal trajectory and the linear-Gaussian controller around it,
in the convention of the Berkeley GPS code: ``u_t = K_t x_t + k_t + e_t``,
``e_t ~ N(0, temperature * inv(Quu_t))``. That covariance is the maximum-entropy solution of the
local problem with the cost divided by ``temperature``: directions in which deviating from the
nominal action is cheap get more noise.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from gps.checks import checked_derivatives, finite_array
from gps.controller import LinearGaussianController
from gps.protocols import Cost, Dynamics

#: The gradient-norm and predicted-reduction convergence tests are only trusted below this
#: regularization: a heavily regularized step is short whatever the gradient (Tassa et al.).
MU_CONVERGED = 1e-5


@dataclass(frozen=True)
class ILQGIteration:
    """What one iteration did (passed to ``callback`` and kept in ``ILQGResult.history``).

    Attributes:
        iteration: 1-based iteration number.
        cost: total cost after the iteration.
        reduction: actual cost reduction of the accepted step (0 when none was accepted).
        expected_reduction: reduction predicted by the quadratic model for the accepted step
            (for the full step ``alpha = 1`` when none was accepted).
        alpha: accepted step size, or ``None``.
        mu: regularization of this iteration's backward pass.
        gradient_norm: ``mean_t max_i |k_ti| / (|u_ti| + 1)`` of the feedforward step.
        accepted: whether the trajectory changed.
    """

    iteration: int
    cost: float
    reduction: float
    expected_reduction: float
    alpha: float | None
    mu: float
    gradient_norm: float
    accepted: bool


@dataclass(frozen=True, eq=False)
class ILQGResult:
    """The outcome of :func:`ilqg`. Arrays are float64; ``n`` states, ``m`` actions, ``T`` steps.

    Attributes:
        X: nominal states, shape ``(T + 1, n)``, ``X[0] = x0``.
        U: nominal actions, shape ``(T, m)``; ``X`` is the rollout of ``U`` from ``x0``.
        K: feedback gains, shape ``(T, m, n)``.
        k: open-loop offsets, shape ``(T, m)``, so that ``K_t X_t + k_t = U_t``.
        control_cov: action noise covariances ``temperature * inv(Quu_t)``, shape ``(T, m, m)``.
        cost: total cost of ``(X, U)``; the lowest cost found.
        converged: whether a convergence test passed (``False``: iteration limit, regularization
            limit, or stopped by the callback; ``X``, ``U`` are then the best trajectory found).
        iterations: number of iterations run (each: backward pass, then convergence test or
            line search); a linear-quadratic problem takes 2 (one step, one check).
        reason: why the solver stopped, in words.
        cost_history: initial cost followed by the cost after every accepted step.
        history: one :class:`ILQGIteration` record per iteration whose backward pass
            succeeded (all of them, unless the solve stopped because none could).
        regularization: the ``mu`` of the final backward pass that produced ``K``, ``k`` and
            ``control_cov`` (0 when ``Quu`` is positive definite at the final trajectory).
        temperature: the covariance scale used.
        timings: wall-clock seconds spent in ``"derivatives"`` (``dynamics.linearize`` and
            ``cost.derivatives``), ``"backward_pass"``, ``"line_search"`` (candidate rollouts
            and their costs, plus the initial rollout) and ``"total"``.
    """

    X: np.ndarray
    U: np.ndarray
    K: np.ndarray
    k: np.ndarray
    control_cov: np.ndarray
    cost: float
    converged: bool
    iterations: int
    reason: str
    cost_history: np.ndarray
    history: tuple[ILQGIteration, ...]
    regularization: float
    temperature: float
    timings: dict[str, float]

    def controller(self) -> LinearGaussianController:
        """The linear-Gaussian controller ``u_t = K_t x_t + k_t + e_t`` around ``(X, U)``."""
        return LinearGaussianController(self.K, self.k, self.control_cov,
                                        x_nominal=self.X, u_nominal=self.U)


@dataclass(frozen=True)
class _Expansion:
    """The local linear-quadratic model along one trajectory, in homogeneous coordinates.

    With ``w_t = [dx_t; 1; du_t]`` (length ``n + 1 + m``), the dynamics are
    ``[dx_{t+1}; 1] = F_t w_t`` and the stage cost is ``0.5 w_t' L_t w_t`` up to a constant, so
    one backward-pass step is ``Q_t = L_t + F_t' P_{t+1} F_t`` with the value
    ``V_t(dx) = 0.5 [dx; 1]' P_t [dx; 1]``: ``P[:n, :n] = Vxx``, ``P[:n, n] = Vx``.
    """

    F: np.ndarray  # (T, n + 1, n + 1 + m): [[A, 0, B], [0, 1, 0]]
    L: np.ndarray  # (T, n + 1 + m, n + 1 + m): [[lxx, lx, lux'], [lx', 0, lu'], [lux, lu, luu]]
    P_final: np.ndarray  # (n + 1, n + 1): [[lxx_T, lx_T], [lx_T', 0]]
    regularizer: np.ndarray  # (T, m, n + 1 + m): [B'A, 0, B'B], the u rows of F'diag(I, 0)F


@dataclass(frozen=True)
class _BackwardPass:
    K: np.ndarray  # (T, m, n) feedback gains on the state deviation
    kd: np.ndarray  # (T, m) feedforward step on the nominal action
    Quu: np.ndarray  # (T, m, m) regularized Quu used for the gains
    dV: tuple[float, float]  # sum k'Qu and sum 0.5 k'Quu k: expected change -(a dV0 + a^2 dV1)


class _Regularization:
    """Tassa et al.'s Levenberg-Marquardt schedule for ``mu``."""

    def __init__(self, mu: float, mu_min: float, mu_max: float, factor: float) -> None:
        self.mu, self.mu_min, self.mu_max, self.factor = mu, mu_min, mu_max, factor
        self.dmu = 1.0

    def increase(self) -> bool:
        """Raise ``mu``; ``False`` once it exceeds ``mu_max``."""
        self.dmu = max(self.dmu * self.factor, self.factor)
        self.mu = max(self.mu * self.dmu, self.mu_min)
        return self.mu <= self.mu_max

    def decrease(self) -> None:
        """Lower ``mu``, to exactly 0 below ``mu_min``."""
        self.dmu = min(self.dmu / self.factor, 1.0 / self.factor)
        self.mu = self.mu * self.dmu if self.mu * self.dmu > self.mu_min else 0.0


def _expand(dynamics: Dynamics, cost: Cost, X: np.ndarray, U: np.ndarray) -> _Expansion:
    """Linearize the dynamics and expand the cost along ``(X, U)``, one call each."""
    horizon, n = X.shape[0] - 1, X.shape[1]
    m = U.shape[1]
    A, B = (np.asarray(J, dtype=float) for J in dynamics.linearize(X[:-1], U))
    for name, J, shape in (("A", A, (horizon, n, n)), ("B", B, (horizon, n, m))):
        if J.shape != shape:
            raise ValueError(f"dynamics.linearize returned {name} of shape {J.shape} for a "
                             f"trajectory of {horizon} steps: expected {shape}")
        if not np.all(np.isfinite(J)):
            raise ValueError(f"dynamics.linearize returned non-finite {name} along a finite "
                             f"trajectory")
    d = checked_derivatives(cost, X, U, "a finite trajectory")
    u = slice(n + 1, n + 1 + m)
    F = np.zeros((horizon, n + 1, n + 1 + m))
    F[:, :n, :n] = A
    F[:, :n, u] = B
    F[:, n, n] = 1.0
    L = np.zeros((horizon, n + 1 + m, n + 1 + m))
    L[:, :n, :n] = d.lxx[:-1]
    L[:, :n, n] = L[:, n, :n] = d.lx[:-1]
    L[:, u, :n] = d.lux
    L[:, :n, u] = np.swapaxes(d.lux, 1, 2)
    L[:, u, n] = L[:, n, u] = d.lu
    L[:, u, u] = d.luu
    L = 0.5 * (L + np.swapaxes(L, 1, 2))
    P_final = np.zeros((n + 1, n + 1))
    P_final[:n, :n] = 0.5 * (d.lxx[-1] + d.lxx[-1].T)
    P_final[:n, n] = P_final[n, :n] = d.lx[-1]
    Bt = np.swapaxes(B, 1, 2)
    regularizer = np.zeros((horizon, m, n + 1 + m))
    regularizer[:, :, :n] = Bt @ A
    regularizer[:, :, u] = Bt @ B
    return _Expansion(F=F, L=L, P_final=P_final, regularizer=regularizer)


def _backward_pass(expansion: _Expansion, mu: float) -> _BackwardPass | None:
    """Riccati recursion with ``Vxx + mu I`` in ``Quu`` and ``Qux``.

    The result is ``None`` if some ``Quu`` is not positive definite (Cholesky test) or the pass
    overflows.
    """
    F, L, regularizer = expansion.F, expansion.L, expansion.regularizer
    horizon, m = regularizer.shape[0], regularizer.shape[1]
    n = F.shape[1] - 1
    gains = np.empty((horizon, m, n + 1))  # [K_t, k_t]
    Q_u = np.empty((horizon, m, n + 1 + m))  # unregularized [Qux, Qu, Quu]
    Quu_used = np.empty((horizon, m, m))
    P = expansion.P_final
    for t in range(horizon - 1, -1, -1):
        F_t = F[t]
        Q = L[t] + F_t.T @ (P @ F_t)
        Q_u_t = Q[n + 1:]
        Q_u_reg = Q_u_t + mu * regularizer[t] if mu > 0.0 else Q_u_t
        Quu_reg = Q_u_reg[:, n + 1:]
        chol, info = lapack.dpotrf(Quu_reg, lower=1)
        if info != 0:
            return None
        solution, info = lapack.dpotrs(chol, Q_u_reg[:, :n + 1], lower=1)
        if info != 0:
            return None
        gain = -solution
        Qux = Q_u_t[:, :n + 1]
        P = Q[:n + 1, :n + 1] + gain.T @ (Q_u_t[:, n + 1:] @ gain + Qux) + Qux.T @ gain
        P = 0.5 * (P + P.T)
        gains[t], Q_u[t], Quu_used[t] = gain, Q_u_t, Quu_reg
    kd = gains[:, :, n]
    dV0 = float(np.einsum("ti,ti->", kd, Q_u[:, :, n]))
    dV1 = float(0.5 * np.einsum("ti,tij,tj->", kd, Q_u[:, :, n + 1:], kd))
    if not (np.isfinite(dV0) and np.isfinite(dV1) and np.all(np.isfinite(gains))):
        return None
    return _BackwardPass(K=gains[:, :, :n], kd=kd, Quu=Quu_used, dV=(dV0, dV1))


def _step_checked(dynamics: Dynamics, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    x_next = np.asarray(dynamics.step(x, u), dtype=float)
    if x_next.shape != x.shape:
        raise ValueError(f"dynamics.step returned shape {x_next.shape} for states of shape "
                         f"{x.shape}")
    return x_next


def _open_loop_rollout(dynamics: Dynamics, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """States ``(T + 1, n)`` under ``U``; NaN from the first non-finite state on."""
    X = np.full((U.shape[0] + 1, x0.shape[0]), np.nan)
    X[0] = x0
    with np.errstate(all="ignore"):
        for t in range(U.shape[0]):
            X[t + 1] = _step_checked(dynamics, X[t], U[t])
            if not np.all(np.isfinite(X[t + 1])):
                break
    return X


def _closed_loop_rollout(dynamics: Dynamics, X: np.ndarray, U: np.ndarray,
                         backward: _BackwardPass, alpha: float
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """The candidate ``u = U_t + alpha kd_t + K_t (x - X_t)`` rolled out from ``X[0]``.

    Single-state ``dynamics.step`` calls (``x (n,)``, ``u (m,)``). Returns states ``(T + 1, n)``
    and actions ``(T, m)``, or ``None`` as soon as a state is non-finite.
    """
    K = backward.K
    offsets = U - np.einsum("tmn,tn->tm", K, X[:-1]) + alpha * backward.kd
    Xc = np.empty_like(X)
    Uc = np.empty_like(U)
    Xc[0] = X[0]
    with np.errstate(all="ignore"):
        for t in range(U.shape[0]):
            Uc[t] = K[t] @ Xc[t] + offsets[t]
            Xc[t + 1] = _step_checked(dynamics, Xc[t], Uc[t])
            if not np.isfinite(Xc[t + 1]).all():
                return None
    return Xc, Uc


def _candidate_cost(cost: Cost, Xc: np.ndarray, Uc: np.ndarray) -> float:
    """Total cost of one candidate, evaluated as a batch of one (``inf`` if not finite)."""
    with np.errstate(all="ignore"):
        values = np.asarray(cost.evaluate(Xc[None], Uc[None]), dtype=float)
    if values.shape != (1,):
        raise ValueError(f"cost.evaluate returned shape {values.shape} for a batch of 1 "
                         f"trajectory: it must accept leading batch dimensions and return one "
                         f"total per trajectory")
    return float(values[0]) if np.isfinite(values[0]) else np.inf


def _line_search(dynamics: Dynamics, cost: Cost, X: np.ndarray, U: np.ndarray,
                 backward: _BackwardPass, alphas: np.ndarray, J: float, z_min: float
                 ) -> tuple[float, np.ndarray, np.ndarray, float, float] | None:
    """The largest accepted step: ``(alpha, X, U, cost, expected_reduction)`` or ``None``.

    Step sizes are tried one at a time from the largest (``alphas`` is sorted descending) and
    the first one accepted is taken, which is the largest accepted one. The full step is
    accepted in most iterations, so this usually costs a single rollout on the single-state
    path of ``dynamics.step``; on the quadrotor model that path is ~20x cheaper per state than
    a batched call, so even when all 11 default step sizes are needed, one at a time costs less
    than one batch of 11.
    """
    for alpha in alphas:
        candidate = _closed_loop_rollout(dynamics, X, U, backward, float(alpha))
        if candidate is None:
            continue
        value = _candidate_cost(cost, *candidate)
        if not np.isfinite(value):
            continue
        expected = -(alpha * backward.dV[0] + alpha**2 * backward.dV[1])
        actual = J - value
        if (actual / expected > z_min) if expected > 0 else (actual > 0):
            return float(alpha), candidate[0], candidate[1], value, float(expected)
    return None


def _final_backward_pass(expansion: _Expansion, mu_min: float, mu_max: float, factor: float
                         ) -> tuple[_BackwardPass, float] | None:
    """The least-regularized backward pass that succeeds, starting from ``mu = 0``."""
    schedule = _Regularization(0.0, mu_min, mu_max, factor)
    while True:
        backward = _backward_pass(expansion, schedule.mu)
        if backward is not None:
            return backward, schedule.mu
        if not schedule.increase():
            return None


def _check_options(max_iter: int, tol_fun: float, tol_grad: float, mu_init: float,
                   mu_min: float, mu_max: float, mu_factor: float, alphas: np.ndarray | None,
                   z_min: float, temperature: float, callback: object) -> np.ndarray:
    """Validate the solver options; return the step sizes sorted from largest to smallest."""
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    for name, value in (("tol_fun", tol_fun), ("tol_grad", tol_grad), ("mu_init", mu_init)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if not (np.isfinite(mu_min) and np.isfinite(mu_max) and 0 < mu_min < mu_max):
        raise ValueError(f"need 0 < mu_min < mu_max < inf, got mu_min={mu_min!r}, "
                         f"mu_max={mu_max!r}")
    if not (np.isfinite(mu_factor) and mu_factor > 1):
        raise ValueError(f"mu_factor must be a finite number > 1, got {mu_factor!r}")
    if not (np.isfinite(z_min) and 0 <= z_min < 1):
        raise ValueError(f"z_min must be in [0, 1), got {z_min!r}")
    if not (np.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature must be a positive finite number, got {temperature!r}")
    if callback is not None and not callable(callback):
        raise ValueError("callback must be callable or None")
    steps = 10.0 ** np.linspace(0.0, -3.0, 11) if alphas is None else finite_array(
        alphas, "alphas", (None,))
    if steps.shape[0] == 0 or np.any(steps <= 0):
        raise ValueError("alphas must be a non-empty 1-D array of positive step sizes")
    return np.sort(steps)[::-1]


@dataclass
class _Solve:
    """The state of one solve as it iterates.

    The current trajectory, its cost and expansion (``None`` once a step moved it), the last
    successful backward pass with its ``mu``, the timings and the per-iteration records.
    """

    X: np.ndarray
    U: np.ndarray
    J: float
    timings: dict[str, float]
    expansion: _Expansion | None = None
    last_backward: tuple[_BackwardPass, float] | None = None

    def __post_init__(self) -> None:
        self.cost_history = [self.J]
        self.history: list[ILQGIteration] = []

    def expand(self, dynamics: Dynamics, cost: Cost) -> _Expansion:
        """The expansion along the current trajectory (made once per trajectory), timed."""
        if self.expansion is None:
            tic = time.perf_counter()
            self.expansion = _expand(dynamics, cost, self.X, self.U)
            self.timings["derivatives"] += time.perf_counter() - tic
        return self.expansion


def _initial_trajectory(dynamics: Dynamics, cost: Cost, x0: np.ndarray, U_init: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, float]:
    """The checked problem's initial rollout ``X`` (T + 1, n), actions ``U`` (T, m), cost."""
    if not isinstance(dynamics, Dynamics):
        raise TypeError("dynamics must implement the gps.Dynamics protocol (state_dim, "
                        "action_dim, dt, step, linearize)")
    if not isinstance(cost, Cost):
        raise TypeError("cost must implement the gps.Cost protocol (evaluate, derivatives)")
    n, m = int(dynamics.state_dim), int(dynamics.action_dim)
    x0 = finite_array(x0, "x0", (n,))
    U = finite_array(U_init, "U_init", (None, m))
    if U.shape[0] == 0:
        raise ValueError("U_init must have at least one step (T >= 1)")
    X = _open_loop_rollout(dynamics, x0, U)
    if not np.all(np.isfinite(X)):
        raise ValueError("the rollout of U_init from x0 is not finite")
    with np.errstate(all="ignore"):
        J = cost.evaluate(X, U)
    if np.ndim(J) != 0 or not np.isfinite(J):
        raise ValueError(f"cost.evaluate of the initial trajectory must be a finite scalar, "
                         f"got {J!r}")
    return X, U, float(J)


def _regularized_backward_pass(expansion: _Expansion, schedule: _Regularization
                               ) -> tuple[_BackwardPass | None, float]:
    """The backward pass at the schedule's ``mu``, and the ``mu`` it ran at.

    ``mu`` is raised until the pass succeeds or ``mu`` passes ``mu_max`` (then ``None``).
    """
    mu_used = schedule.mu
    backward = _backward_pass(expansion, schedule.mu)
    while backward is None and schedule.increase():
        mu_used = schedule.mu
        backward = _backward_pass(expansion, schedule.mu)
    return backward, mu_used


VERBOSE_HEADER = (f"{'iter':>4} {'cost':>13} {'reduction':>10} {'expected':>10} "
                  f"{'gradient':>10} {'log10 mu':>8} {'alpha':>8}")


def _print_iteration(record: ILQGIteration) -> None:
    """One line of ``verbose`` output."""
    log_mu = f"{np.log10(record.mu):8.2f}" if record.mu > 0 else f"{'-inf':>8}"
    step = f"{record.alpha:8.4f}" if record.alpha is not None else f"{'-':>8}"
    print(f"{record.iteration:4d} {record.cost:13.6g} {record.reduction:10.3g} "
          f"{record.expected_reduction:10.3g} {record.gradient_norm:10.3g} {log_mu} {step}")


def _iteration(dynamics: Dynamics, cost: Cost, solve: _Solve, schedule: _Regularization,
               alphas: np.ndarray, iteration: int, tol_fun: float, tol_grad: float, z_min: float
               ) -> tuple[ILQGIteration | None, bool, str]:
    """One iteration: a backward pass, then a line search unless the gradient test converged.

    Moves ``solve`` to the accepted step and updates the regularization ``schedule``.

    Returns:
        The iteration's record (``None`` when no backward pass succeeds up to ``mu_max``),
        whether the solve converged, and the stopping reason if this iteration gives one
        (else "").
    """
    expansion = solve.expand(dynamics, cost)
    tic = time.perf_counter()
    backward, mu_used = _regularized_backward_pass(expansion, schedule)
    solve.timings["backward_pass"] += time.perf_counter() - tic
    if backward is None:
        return None, False, (f"Quu not positive definite for any regularization up to "
                             f"mu_max={schedule.mu_max:g}")
    solve.last_backward = backward, mu_used
    gradient = float(np.mean(np.max(np.abs(backward.kd) / (np.abs(solve.U) + 1.0), axis=1)))
    full_step_expected = -(backward.dV[0] + backward.dV[1])
    accepted, alpha, reduction, expected = False, None, 0.0, full_step_expected
    converged, reason = False, ""
    if gradient < tol_grad and mu_used < MU_CONVERGED:
        schedule.decrease()
        converged, reason = True, f"gradient norm {gradient:.3g} below tol_grad={tol_grad:g}"
    else:
        tic = time.perf_counter()
        found = _line_search(dynamics, cost, solve.X, solve.U, backward, alphas, solve.J, z_min)
        solve.timings["line_search"] += time.perf_counter() - tic
        if found is not None:
            alpha, solve.X, solve.U, J_new, expected = found
            accepted, reduction = True, solve.J - J_new
            solve.expansion = None
            schedule.decrease()
            if reduction < tol_fun * abs(solve.J):
                converged, reason = True, f"relative cost change below tol_fun={tol_fun:g}"
            solve.J = J_new
            solve.cost_history.append(J_new)
        elif mu_used < MU_CONVERGED and full_step_expected < tol_fun * abs(solve.J):
            converged = True
            reason = f"no improving step; predicted reduction below tol_fun={tol_fun:g}"
        elif not schedule.increase():
            reason = f"no improving step found up to mu_max={schedule.mu_max:g}"
    record = ILQGIteration(iteration=iteration, cost=solve.J, reduction=reduction,
                           expected_reduction=expected, alpha=alpha, mu=mu_used,
                           gradient_norm=gradient, accepted=accepted)
    return record, converged, reason


def _final_gains(dynamics: Dynamics, cost: Cost, solve: _Solve, mu_min: float, mu_max: float,
                 mu_factor: float) -> tuple[_BackwardPass, float, str]:
    """The backward pass for the controller, its ``mu``, and a note for the stopping reason.

    The least-regularized pass at the final trajectory, or else the last successful one (the
    note says so; otherwise it is "").
    """
    expansion = solve.expand(dynamics, cost)
    tic = time.perf_counter()
    final = _final_backward_pass(expansion, mu_min, mu_max, mu_factor)
    solve.timings["backward_pass"] += time.perf_counter() - tic
    if final is not None:
        return final[0], final[1], ""
    if solve.last_backward is not None:
        return (*solve.last_backward, "; gains from the last successful backward pass (Quu not "
                "positive definite at the final trajectory)")
    raise ValueError(f"Quu is not positive definite at the initial trajectory for any "
                     f"regularization up to mu_max={mu_max:g}: luu must be positive "
                     f"definite in the input directions the dynamics ignore")


def ilqg(dynamics: Dynamics, cost: Cost, x0: np.ndarray, U_init: np.ndarray, *,
         max_iter: int = 100, tol_fun: float = 1e-7, tol_grad: float = 1e-4,
         mu_init: float = 0.0, mu_min: float = 1e-6, mu_max: float = 1e10,
         mu_factor: float = 1.6, alphas: np.ndarray | None = None, z_min: float = 0.1,
         temperature: float = 1.0, verbose: bool = False,
         callback: Callable[[ILQGIteration], bool | None] | None = None) -> ILQGResult:
    """Locally optimal trajectory and linear-Gaussian controller by iLQG.

    Args:
        dynamics: a :class:`gps.Dynamics` (``step`` and ``linearize``, batched).
        cost: a :class:`gps.Cost` (``evaluate``, called with a batch of one candidate;
            ``derivatives``).
        x0: initial state, shape ``(n,)``.
        U_init: initial nominal actions, shape ``(T, m)``, ``T >= 1``; their rollout must be
            finite. The solution is local: the initial guess picks the basin (e.g. the side on
            which to pass an obstacle).
        max_iter: iteration limit.
        tol_fun: converged when an accepted step lowers the cost by less than
            ``tol_fun * |cost|``, or (at ``mu < MU_CONVERGED``) when no step is accepted and
            the quadratic model predicts less than that.
        tol_grad: converged when the gradient norm (see :class:`ILQGIteration`) is below this
            and ``mu < MU_CONVERGED``.
        mu_init: initial regularization; 0 tries the exact Gauss-Newton step first.
        mu_min: smallest non-zero regularization; a decrease below it sets ``mu`` to 0.
        mu_max: the solve stops (``converged=False``) when ``mu`` would exceed this.
        mu_factor: base of the regularization schedule (Tassa et al. use 1.6).
        alphas: line-search step sizes, tried from the largest; default
            ``10 ** linspace(0, -3, 11)``. They are rolled out one at a time, largest first,
            until one is accepted.
        z_min: a step is accepted when actual / expected reduction > ``z_min`` (and the
            rollout and its cost are finite); the largest accepted step is taken.
        temperature: ``control_cov = temperature * inv(Quu)``.
        verbose: print one line per iteration and the stopping reason.
        callback: called with an :class:`ILQGIteration` after each iteration; returning
            ``True`` stops the solve (``converged=False``).

    Returns:
        An :class:`ILQGResult`; its arrays are always finite.

    Raises:
        TypeError: ``dynamics`` or ``cost`` does not implement its protocol.
        ValueError: bad shapes or values, a non-finite initial rollout or cost, non-finite
            derivatives along a finite trajectory, or a problem whose ``Quu`` is not positive
            definite for any regularization up to ``mu_max`` (``luu`` must be positive definite
            in the input directions the dynamics ignore).
    """
    start = time.perf_counter()
    alphas = _check_options(max_iter, tol_fun, tol_grad, mu_init, mu_min, mu_max, mu_factor,
                            alphas, z_min, temperature, callback)
    X, U, J = _initial_trajectory(dynamics, cost, x0, U_init)
    solve = _Solve(X, U, J, {"derivatives": 0.0, "backward_pass": 0.0,
                             "line_search": time.perf_counter() - start})
    schedule = _Regularization(float(mu_init), mu_min, mu_max, mu_factor)
    iterations = 0
    converged, reason = False, f"iteration limit max_iter={max_iter} reached"
    if verbose:
        print(VERBOSE_HEADER)
    for iteration in range(1, max_iter + 1):
        iterations = iteration
        record, converged, why = _iteration(dynamics, cost, solve, schedule, alphas, iteration,
                                            tol_fun, tol_grad, z_min)
        reason = why or reason
        if record is None:
            break
        solve.history.append(record)
        if verbose:
            _print_iteration(record)
        stop_requested = callback is not None and bool(callback(record))
        if converged or schedule.mu > mu_max:
            break
        if stop_requested:
            reason = "stopped by callback"
            break

    backward, regularization, note = _final_gains(dynamics, cost, solve, mu_min, mu_max,
                                                  mu_factor)
    if verbose:
        print(f"ilqg: {reason + note}; cost {solve.J:.6g} after {iterations} iterations")
    return _result(solve, backward, regularization, float(temperature), converged, iterations,
                   reason + note, start)


def _result(solve: _Solve, backward: _BackwardPass, regularization: float, temperature: float,
            converged: bool, iterations: int, reason: str, start: float) -> ILQGResult:
    """The solve's result: its trajectory, the controller around it, and its record."""
    k = solve.U - np.einsum("tmn,tn->tm", backward.K, solve.X[:-1])
    covariance = temperature * np.linalg.inv(backward.Quu)
    covariance = 0.5 * (covariance + np.swapaxes(covariance, 1, 2))
    solve.timings["total"] = time.perf_counter() - start
    return ILQGResult(X=solve.X, U=solve.U, K=backward.K, k=k, control_cov=covariance,
                      cost=solve.J, converged=converged, iterations=iterations, reason=reason,
                      cost_history=np.array(solve.cost_history), history=tuple(solve.history),
                      regularization=regularization, temperature=temperature,
                      timings=solve.timings)
