"""Input validation shared by the networks and the trainer: clear errors for bad data."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

ArrayLike = torch.Tensor | np.ndarray | Sequence[float] | Sequence[Sequence[float]]


def as_tensor(
    value: ArrayLike,
    name: str,
    trailing_shape: tuple[int, ...],
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    n_rows: int | None = None,
) -> torch.Tensor:
    """Convert ``value`` to a finite floating tensor of shape ``(N, *trailing_shape)``.

    Args:
        value: array-like data, one row per data point.
        name: what the data is, used in error messages (e.g. ``"inputs"``).
        trailing_shape: required shape of one row.
        dtype: floating dtype of the result.
        device: device of the result (default: keep the tensor's device, CPU for arrays).
        n_rows: required number of rows N, if it must match other data.

    Returns:
        The tensor, shape ``(N, *trailing_shape)``.

    Raises:
        ValueError: wrong shape, row count, or non-finite values.
    """
    if isinstance(value, np.ndarray) and not value.flags.writeable:
        value = value.copy()  # torch cannot share memory with a read-only array
    tensor = torch.as_tensor(value, dtype=dtype, device=device)
    expected: tuple[int | str, ...] = ("N", *trailing_shape)
    if tensor.ndim != len(expected) or tuple(tensor.shape[1:]) != trailing_shape:
        raise ValueError(
            f"{name} must have shape {_shape_text(expected)}, got {tuple(tensor.shape)}"
        )
    if n_rows is not None and tensor.shape[0] != n_rows:
        raise ValueError(
            f"{name} has {tensor.shape[0]} rows but {n_rows} were expected "
            "(one per data point, matching the inputs)"
        )
    if tensor.shape[0] == 0:
        raise ValueError(f"{name} is empty (0 rows)")
    check_finite(tensor, name)
    return tensor


def check_finite(tensor: torch.Tensor, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` and the first bad row if ``tensor`` has NaN or inf."""
    finite = torch.isfinite(tensor)
    if not bool(finite.all()):
        bad_row = int((~finite).reshape(tensor.shape[0], -1).any(dim=1).nonzero()[0, 0])
        raise ValueError(f"{name} contains NaN or infinite values (first at row {bad_row})")


def check_positive_int(value: int, name: str, minimum: int = 1) -> int:
    """Return ``value`` if it is an integer >= ``minimum``, else raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _shape_text(shape: tuple[int | str, ...]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def check_layer_sizes(
    hidden_sizes: Sequence[int], stochastic_sizes: Sequence[int]
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Units and Bernoulli units per hidden layer, checked.

    Checked: non-empty, equal lengths, units positive and stochastic counts non-negative.
    """
    hidden = tuple(check_positive_int(n, "hidden size") for n in hidden_sizes)
    stochastic = tuple(check_positive_int(s, "stochastic size", minimum=0)
                       for s in stochastic_sizes)
    if len(hidden) == 0 or len(hidden) != len(stochastic):
        raise ValueError(
            "hidden_sizes and stochastic_sizes must be non-empty and of equal length, got "
            f"{hidden} and {stochastic}"
        )
    return hidden, stochastic


def space_shape(space: spaces.Space) -> tuple[int, ...]:
    """The shape of an array space (a ``Box``'s), for code that checked it is one.

    Raises:
        TypeError: the space has no shape (e.g. a ``Dict`` space).
    """
    if space.shape is None:
        raise TypeError(f"expected an array space with a shape, got {space}")
    return tuple(space.shape)


def refuse_rl_construction(args: tuple[Any, ...], kwargs: dict[str, Any], message: str) -> None:
    """Raise ``TypeError(message)`` for the call by which SB3's RL algorithms build a policy.

    PPO, A2C and sb3-contrib's RecurrentPPO call ``policy_class(observation_space,
    action_space, lr_schedule, use_sde=..., **policy_kwargs)``; a policy that is not trained by
    them calls this from ``__new__`` with its constructor's ``args`` and ``kwargs``.
    """
    if len(args) > 2 or {"lr_schedule", "use_sde"} & kwargs.keys():
        raise TypeError(message)

