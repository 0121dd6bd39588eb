"""Gaussian output likelihoods: a model's own covariance, or per-sample precisions from data.

A model's own covariance is diagonal (a log std per dimension) or full, given by its lower
Cholesky factor ``L`` (:func:`covariance_scale_tril`), with ``Sigma = L L^T``.

The demonstrations of guided policy search come with the inverse control covariance of the
trajectory optimizer at every step (iLQG's ``Quu``). The likelihood of a target ``y`` under a
component mean ``mu`` is then ``N(y; mu, P^-1)`` with that per-sample precision ``P``. It is
evaluated through a factor ``L`` with ``P = L L^T`` (a Cholesky factor, or the square root of a
diagonal precision), computed once per dataset by :func:`precision_factor`.
"""

from __future__ import annotations

import math

import torch

from snn_policy.checks import ArrayLike, check_finite

_LOG_2PI = math.log(2.0 * math.pi)


def precision_factor(
    precisions: ArrayLike,
    n_rows: int,
    dim: int,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Validate per-sample precisions and return their factor ``L`` with ``P = L L^T``.

    Args:
        precisions: either full precision matrices, shape ``(N, dim, dim)``, symmetric positive
            definite (the inverse control covariances), or diagonal precisions, shape ``(N, dim)``,
            all entries > 0. Units: 1 / (target units)^2.
        n_rows: required N (the number of targets).
        dim: target dimension.
        dtype: dtype of the returned factor.
        device: device of the returned factor.

    Returns:
        Lower Cholesky factors, shape ``(N, dim, dim)``, or square roots of the diagonal
        precisions, shape ``(N, dim)``.

    Raises:
        ValueError: wrong shape, non-finite, non-symmetric or not positive definite.
    """
    p = torch.as_tensor(precisions, dtype=torch.float64, device=device)
    if p.ndim not in (2, 3) or p.shape[0] != n_rows or tuple(p.shape[1:]) not in (
        (dim,),
        (dim, dim),
    ):
        raise ValueError(
            f"target_precisions must have shape ({n_rows}, {dim}, {dim}) (full precision "
            f"matrices) or ({n_rows}, {dim}) (diagonal precisions), got {tuple(p.shape)}"
        )
    check_finite(p, "target_precisions")
    if p.ndim == 2:
        bad = (p <= 0).any(dim=1)
        if bool(bad.any()):
            row = int(bad.nonzero()[0, 0])
            raise ValueError(
                f"target_precisions (diagonal) must be > 0, row {row} has {p[row].tolist()}"
            )
        return p.sqrt().to(dtype)
    asymmetry = (p - p.transpose(1, 2)).abs().amax(dim=(1, 2))
    scale = p.abs().amax(dim=(1, 2)).clamp_min(1e-300)
    bad = asymmetry > 1e-6 * scale
    if bool(bad.any()):
        row = int(bad.nonzero()[0, 0])
        raise ValueError(f"target_precisions[{row}] is not symmetric")
    factor, info = torch.linalg.cholesky_ex(0.5 * (p + p.transpose(1, 2)))
    if bool((info > 0).any()):
        row = int((info > 0).nonzero()[0, 0])
        raise ValueError(f"target_precisions[{row}] is not positive definite")
    return factor.to(dtype)


def covariance_scale_tril(log_std: torch.Tensor, entries: torch.Tensor) -> torch.Tensor:
    """The lower Cholesky factor ``L = diag(exp(log_std)) (I + U)`` of a full covariance.

    ``U`` is strictly lower triangular, its entries unitless (row i of ``L`` is
    ``std_i (e_i + U_i)``), so ``L``'s diagonal is the std and ``log det Sigma =
    2 sum(log_std)``. With ``U = 0`` the covariance is the diagonal one of ``log_std``.

    Args:
        log_std: ``(..., d)``.
        entries: the d(d-1)/2 entries of ``U`` below the diagonal, row by row (the order of
            ``torch.tril_indices(d, d, -1)``), ``(..., d(d-1)/2)``; leading dimensions
            broadcast with ``log_std``'s.

    Returns:
        ``(..., d, d)``.
    """
    dim = log_std.shape[-1]
    if entries.shape[-1] != dim * (dim - 1) // 2:
        raise ValueError(f"a {dim}-dimensional factor has {dim * (dim - 1) // 2} entries below "
                         f"the diagonal, got {entries.shape[-1]}")
    batch = torch.broadcast_shapes(log_std.shape[:-1], entries.shape[:-1])
    rows, cols = torch.tril_indices(dim, dim, -1, device=log_std.device)
    lower = log_std.new_zeros((*batch, dim, dim))
    lower[..., rows, cols] = torch.broadcast_to(entries, (*batch, len(rows)))
    unit = lower + torch.eye(dim, dtype=log_std.dtype, device=log_std.device)
    return torch.exp(log_std)[..., :, None] * unit


def diagonal_log_std(covariance: torch.Tensor) -> torch.Tensor:
    """The log std per dimension ``(d,)`` of a covariance ``(d, d)``: half the log variances."""
    return 0.5 * torch.log(torch.diagonal(covariance))


def covariance_factors(covariance: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``log_std`` and entries of U with ``covariance_scale_tril(log_std, entries)`` = chol.

    The inverse of :func:`covariance_scale_tril`: the lower Cholesky factor ``L`` of
    ``covariance`` is ``diag(exp(log_std)) (I + U)``.

    Args:
        covariance: a symmetric positive definite matrix ``(d, d)``.

    Returns:
        ``log_std`` ``(d,)`` and U's d(d-1)/2 entries below the diagonal, row by row.
    """
    factor = torch.linalg.cholesky(covariance)
    diagonal = torch.diagonal(factor)
    rows, cols = torch.tril_indices(len(diagonal), len(diagonal), -1, device=factor.device)
    return torch.log(diagonal), (factor / diagonal[:, None])[rows, cols]


def gaussian_log_prob(
    targets: torch.Tensor,
    means: torch.Tensor,
    log_std: torch.Tensor | None = None,
    factor: torch.Tensor | None = None,
    scale_tril: torch.Tensor | None = None,
) -> torch.Tensor:
    """Log density of ``targets`` under Gaussians centred at ``means``, in nats.

    One covariance is used: ``factor`` (per-sample precisions from the data) when given, else
    the model's full ``scale_tril`` when given, else its diagonal ``log_std``.

    Args:
        targets: shape ``(B, d)``.
        means: shape ``(S, B, d)``: S candidate means per target (mixture components or
            samples of the hidden units).
        log_std: log standard deviations broadcastable to ``(S, B, d)``.
        factor: output of :func:`precision_factor` for these B targets: ``(B, d, d)`` lower
            Cholesky factors or ``(B, d)`` square-root diagonal precisions.
        scale_tril: lower Cholesky factors of the model's covariances
            (:func:`covariance_scale_tril`), broadcastable to ``(S, B, d, d)``; their
            diagonal is taken to be ``exp(log_std)`` when ``log_std`` is given.

    Returns:
        Log densities, shape ``(S, B)``.
    """
    residual = targets - means
    dim = targets.shape[-1]
    if factor is None and scale_tril is not None:
        z = torch.linalg.solve_triangular(scale_tril, residual.unsqueeze(-1),
                                          upper=False).squeeze(-1)
        log_diagonal = (torch.log(torch.diagonal(scale_tril, dim1=-2, dim2=-1))
                        if log_std is None else log_std)  # L's diagonal is exp(log_std)
        log_det = torch.broadcast_to(log_diagonal, residual.shape).sum(-1)
        return -0.5 * z.square().sum(-1) - log_det - 0.5 * dim * _LOG_2PI
    if factor is None:
        if log_std is None:
            raise ValueError("gaussian_log_prob needs log_std or a precision factor")
        log_std = torch.broadcast_to(log_std, residual.shape)
        z = residual * torch.exp(-log_std)
        return -0.5 * z.square().sum(-1) - log_std.sum(-1) - 0.5 * dim * _LOG_2PI
    full = factor.ndim == 3
    z = whiten(residual, factor, full)
    return -0.5 * z.square().sum(-1) + log_normalizer(factor, full)


def whiten(values: torch.Tensor, factor: torch.Tensor, full: bool) -> torch.Tensor:
    """Whiten: z = L^T v (full factors) or v * f (diagonal), so that |z|^2 = v^T P v.

    Leading dimensions broadcast, e.g. values ``(S, B, d)`` with factors ``(B, d, d)``.

    Args:
        values: ``(..., d)``, e.g. residuals y - mu (whitening is linear, so targets and
            means may also be whitened separately).
        factor: lower Cholesky factors ``(..., d, d)`` or square-root diagonal precisions
            ``(..., d)`` (see :func:`precision_factor`).
        full: whether ``factor`` holds full factors.

    Returns:
        ``(..., d)``.
    """
    if full:
        return (values.unsqueeze(-2) @ factor).squeeze(-2)
    return values * factor


def log_normalizer(factor: torch.Tensor, full: bool) -> torch.Tensor:
    """Log of the Gaussian's normalizing constant, 1/2 log det P - d/2 log(2 pi), ``(...)``.

    Args:
        factor: as in :func:`whiten`, ``(..., d, d)`` or ``(..., d)``.
        full: whether ``factor`` holds full factors.
    """
    diagonal = torch.diagonal(factor, dim1=-2, dim2=-1) if full else factor
    return torch.log(diagonal).sum(-1) - 0.5 * diagonal.shape[-1] * _LOG_2PI
