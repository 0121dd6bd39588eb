"""The small interfaces through which ``gps`` talks to a system and to a global policy.

:func:`gps.ilqg` sees a system through :class:`Dynamics` and :class:`Cost`; MDGPS
(:class:`gps.MDGPSPhase`) sees the global policy only through :class:`GaussianPolicy`, and trains
it through the supervised phase of :class:`gps.GuidedPolicySearch` (``DemoDataset -> policy``).
Any object with the right attributes and methods satisfies them (structural typing); nothing needs
to inherit from these classes. ``quadrotor_gym.QuadrotorDynamics``, :class:`gps.LinearDynamics` and
:class:`gps.FiniteDifferenceDynamics` implement :class:`Dynamics`; :class:`gps.QuadraticCost`
implements :class:`Cost`.

Conventions: ``n`` is the state dimension, ``m`` the action dimension, ``T`` the horizon (number of
actions). A trajectory is ``X`` of shape ``(T + 1, n)`` (``X[0]`` is the initial state, ``X[T]``
the terminal state) and ``U`` of shape ``(T, m)``, with ``X[t + 1] = f(X[t], U[t])``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Dynamics(Protocol):
    """Time-invariant discrete-time dynamics ``x_{t+1} = f(x_t, u_t)``, batched.

    Attributes:
        state_dim: ``n``, the length of a state vector.
        action_dim: ``m``, the length of an action vector.
        dt: the time step in seconds that one call of :meth:`step` advances (informational: the
            solver only uses the discrete map).
    """

    @property
    def state_dim(self) -> int:
        """``n``, the length of a state vector."""

    @property
    def action_dim(self) -> int:
        """``m``, the length of an action vector."""

    @property
    def dt(self) -> float:
        """The time step in seconds that one call of :meth:`step` advances."""

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Next state ``f(x, u)``.

        Args:
            x: states, shape ``(..., n)``.
            u: actions, shape ``(..., m)`` with the same leading dimensions as ``x``.

        Returns:
            Next states, shape ``(..., n)``. The solver's rollouts call this with single
            states ``(n,)`` and actions ``(m,)``, so a fast unbatched path pays off; a rollout
            stops at the first non-finite state, which is never passed in again.
        """
        ...

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of the discrete map at ``(x, u)``.

        Args:
            x: states, shape ``(..., n)``.
            u: actions, shape ``(..., m)``.

        Returns:
            ``(A, B)`` with ``A = df/dx`` of shape ``(..., n, n)`` and ``B = df/du`` of shape
            ``(..., n, m)``. The solver calls this once per iteration for the whole trajectory,
            with ``x = X[:-1]`` of shape ``(T, n)`` and ``u = U`` of shape ``(T, m)``.
        """
        ...


@dataclass(frozen=True)
class CostDerivatives:
    """Per-step cost values and their first and second derivatives along one trajectory.

    Index ``T`` is the terminal step, which has no action: it only appears in ``l``, ``lx`` and
    ``lxx``. For iLQG the second derivatives are usually a Gauss-Newton (positive semidefinite)
    approximation; ``luu`` should be positive definite.

    Attributes:
        l: per-step costs, shape ``(T + 1,)``; their sum is the total cost.
        lx: ``dl_t/dx_t``, shape ``(T + 1, n)``.
        lu: ``dl_t/du_t``, shape ``(T, m)``.
        lxx: ``d2l_t/dx_t2``, shape ``(T + 1, n, n)``, symmetric.
        luu: ``d2l_t/du_t2``, shape ``(T, m, m)``, symmetric.
        lux: ``d2l_t/(du_t dx_t)``, shape ``(T, m, n)``.
    """

    l: np.ndarray  # noqa: E741 (the name used in the DDP literature)
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray
    lux: np.ndarray

    def __post_init__(self) -> None:
        for name in ("l", "lx", "lu", "lxx", "luu", "lux"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        if self.l.ndim != 1 or self.l.shape[0] < 2:
            raise ValueError(f"CostDerivatives.l must have shape (T + 1,) with T >= 1, got "
                             f"{self.l.shape}")
        horizon = self.l.shape[0] - 1
        if self.lx.ndim != 2 or self.lx.shape[0] != horizon + 1:
            raise ValueError(f"CostDerivatives.lx must have shape (T + 1, n) = ({horizon + 1}, n), "
                             f"got {self.lx.shape}")
        n = self.lx.shape[1]
        if self.lu.ndim != 2 or self.lu.shape[0] != horizon:
            raise ValueError(f"CostDerivatives.lu must have shape (T, m) = ({horizon}, m), got "
                             f"{self.lu.shape}")
        m = self.lu.shape[1]
        expected = {"lxx": (horizon + 1, n, n), "luu": (horizon, m, m), "lux": (horizon, m, n)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"CostDerivatives.{name} must have shape {shape}, got "
                                 f"{getattr(self, name).shape}")

    @property
    def horizon(self) -> int:
        """``T``, the number of actions."""
        return self.l.shape[0] - 1


@runtime_checkable
class Cost(Protocol):
    """Total cost of a whole trajectory, ``sum_{t<T} l_t(x_t, u_t) + l_T(x_T)``.

    A cost may depend on the time index (tracking a reference, a terminal term), which is why it
    sees whole trajectories rather than single steps.
    """

    def evaluate(self, X: np.ndarray, U: np.ndarray) -> np.ndarray | float:
        """Total cost of one or many trajectories.

        Args:
            X: states, shape ``(..., T + 1, n)``.
            U: actions, shape ``(..., T, m)`` with the same leading dimensions.

        Returns:
            Total costs, shape ``(...)`` (a float for a single trajectory). The solver's line
            search evaluates each candidate as a batch of one, ``X (1, T + 1, n)``, and expects
            shape ``(1,)`` back.
        """
        ...

    def derivatives(self, X: np.ndarray, U: np.ndarray) -> CostDerivatives:
        """Per-step costs and derivatives along one trajectory ``X (T + 1, n)``, ``U (T, m)``."""
        ...


@runtime_checkable
class GaussianPolicy(Protocol):
    """A global policy as MDGPS sees it: a Gaussian action distribution per observation.

    The supervised phase returns it; :class:`gps.MDGPSPhase` queries it at the local
    controllers' samples and fits a time-varying linear-Gaussian approximation around each
    (:func:`gps.policy_linearization.fit_policy_linearization`), so no Jacobians are needed. A
    deterministic policy reports a small covariance (the C-step's KL needs one).
    """

    def prob(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of the action distribution at each observation.

        Args:
            observations: what the policy sees, shape ``(N, T, obs_dim)``: ``N`` sample
                trajectories of ``T`` steps.

        Returns:
            Means ``(N, T, m)`` and covariances ``(N, T, m, m)``, symmetric positive definite.
        """
        ...
