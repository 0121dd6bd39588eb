"""Input checks shared by the gps modules; each raises a ValueError that names the argument."""

from __future__ import annotations

import numpy as np

from gps.protocols import Cost, CostDerivatives


def finite_array(value: object, name: str, shape: tuple[int | None, ...] | None = None
                 ) -> np.ndarray:
    """``value`` as a float64 array, checked for finiteness and (optionally) shape.

    ``shape`` entries that are ``None`` accept any size along that axis.
    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a numeric array: {error}") from None
    if shape is not None and (array.ndim != len(shape) or any(
            want is not None and have != want
            for have, want in zip(array.shape, shape, strict=True))):
        wanted = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {wanted}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


def symmetric_matrix(value: object, name: str, size: int, definite: bool) -> np.ndarray:
    """A finite symmetric ``(size, size)`` matrix that is positive semidefinite.

    The matrix must be positive definite instead when ``definite``; it is returned exactly
    symmetrized.
    """
    matrix = finite_array(value, name, (size, size))
    scale = max(float(np.abs(matrix).max()), 1e-300)
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-10 * scale):
        raise ValueError(f"{name} must be symmetric")
    matrix = 0.5 * (matrix + matrix.T)
    if definite:
        try:
            np.linalg.cholesky(matrix)
        except np.linalg.LinAlgError:
            raise ValueError(f"{name} must be positive definite") from None
    elif np.linalg.eigvalsh(matrix).min() < -1e-10 * scale:
        raise ValueError(f"{name} must be positive semidefinite")
    return matrix


def checked_derivatives(cost: Cost, X: np.ndarray, U: np.ndarray, along: str) -> CostDerivatives:
    """``cost.derivatives(X, U)``, checked against the trajectory it was asked for.

    Args:
        cost: a :class:`gps.Cost`.
        X: states, ``(T + 1, n)``.
        U: actions, ``(T, m)``.
        along: what the trajectory is, for the message ("a finite trajectory", "a sample").

    Raises:
        TypeError: the result is not a :class:`gps.CostDerivatives`.
        ValueError: its ``(T, n, m)`` are not the trajectory's, or it is not finite.
    """
    d = cost.derivatives(X, U)
    if not isinstance(d, CostDerivatives):
        raise TypeError(f"cost.derivatives must return gps.CostDerivatives, got "
                        f"{type(d).__name__}")
    returned, expected = (d.horizon, d.lx.shape[1], d.lu.shape[1]), (U.shape[0], X.shape[1],
                                                                      U.shape[1])
    if returned != expected:
        raise ValueError(f"cost.derivatives returned (T, n, m) = {returned} for a trajectory "
                         f"of (T, n, m) = {expected}")
    for name in ("l", "lx", "lu", "lxx", "luu", "lux"):
        if not np.all(np.isfinite(getattr(d, name))):
            raise ValueError(f"cost.derivatives returned non-finite {name} along {along}")
    return d
