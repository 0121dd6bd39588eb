"""The EM trainers' collapse check: a fixed batch of training points, held across an epoch.

After every epoch the trainer checks that the fit did not collapse (:func:`collapsed`): the
mean log-likelihood of a fixed batch of training points (:func:`spread_indices` picks them),
measured before and after the epoch with the same draws (:class:`HeldFit`), must not fall by
far more than an EM step can lower it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

#: An epoch collapses the fit when the mean log-likelihood of a fixed batch of training points
#: (`COLLAPSE_POINTS` of them, spread over the data; SMC-EM: `COLLAPSE_SEQUENCES`) falls
#: by more than this many nats per point, a density e^10 times lower at every point, and by
#: more than `COLLAPSE_FACTOR` times its size before the epoch. The factor keeps fits of very
#: precise data, whose log-likelihood is large in size, from tripping on the noise of early
#: epochs: an MLP's first epoch on the Avoiding task's demonstrations (precisions 1000)
#: lowered it on its first 100 points from -40 to -115 nats, and then trained well, where a
#: learning rate of 1e8 takes an SNN from -1.3 to -3e7.
COLLAPSE_NATS = 10.0
COLLAPSE_FACTOR = 10.0
COLLAPSE_POINTS = 256
COLLAPSE_SEQUENCES = 4  # SMC-EM's check: a few whole sequences (hundreds of steps)


@dataclass
class HeldFit:
    """The collapse check's record of the fit before an epoch (see `collapsed`).

    Attributes:
        data: the data the epoch trains on (its likelihood), or None before the first.
        batch: its check points (or sequences).
        before: their mean log-likelihood before the epoch (nats per point).
        after: the same after the epoch, once checked; None until then.
        state: the model's state (weights and buffers) ``after`` was measured with.
    """

    data: Any = None
    batch: Any = None
    before: float = math.nan
    after: float | None = None
    state: dict[str, torch.Tensor] | None = None


def equal_states(state: dict[str, torch.Tensor], other: dict[str, torch.Tensor]) -> bool:
    """Whether two state dicts hold the same tensors, bit for bit."""
    return state.keys() == other.keys() and all(torch.equal(state[k], other[k]) for k in state)


def spread_indices(total: int, n: int, device: torch.device | str) -> torch.Tensor:
    """``min(n, total)`` distinct indices of ``range(total)`` spread evenly, in order."""
    if n >= total:
        return torch.arange(total, device=device)
    return torch.div(torch.arange(n, device=device) * total, n, rounding_mode="floor")


def collapsed(before: float, after: float) -> bool:
    """Whether a mean log-likelihood that went from ``before`` to ``after`` (nats) collapsed."""
    return before - after > max(COLLAPSE_NATS, COLLAPSE_FACTOR * abs(before))
