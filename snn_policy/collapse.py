"""The EM trainers' collapse check: a fixed batch of training points, held across epochs.

After every epoch the trainer checks that the fit did not collapse (:func:`collapsed`): the
mean log-likelihood of a fixed batch of training points (:func:`spread_indices` picks them),
measured before and after the epoch with the same draws (:class:`HeldFit`), must not fall by
far more than an EM step can lower it. A fall is a collapse only if it lasts: the fit of
precise data dips for an epoch or two and climbs back (an MDN's on the Avoiding task fell
from 1.9 to -58 nats per point in one epoch and was back at -23 the next), where a step
that throws the weights far away leaves the fit where it fell, its units saturated (a rate
of 1e8 for one epoch, then the trainer's own: -20.7 nats per point, epoch after epoch). So
after a fall training goes on, and after each epoch the check batch of the epoch that fell
is evaluated again, with that epoch's likelihood: the fall is over once the fit has climbed
back halfway, on a log scale, to where it was before (`climbed_back`), and a collapse, the
weights from before it restored, if it has not within `COLLAPSE_EPOCHS` epochs of the fall
(or when the epochs run out first).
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
#: A fall (`collapsed`) is a collapse when the fit has not climbed back (`climbed_back`) within this
#: many epochs (the falling one included): twice the longest dip of the Avoiding task's MDN
#: fits (base seeds 0-4, and the tuned MDN's grid at a rate of 0.01 on seeds 0-2: 4 epochs).
COLLAPSE_EPOCHS = 8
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
        falls: how many epochs the current fall has lasted (0: healthy). During a fall,
            ``data``, ``batch`` and ``before`` stay those of the epoch that fell.
        fell_to: the value that epoch left on them.
    """

    data: Any = None
    batch: Any = None
    before: float = math.nan
    after: float | None = None
    state: dict[str, torch.Tensor] | None = None
    falls: int = 0
    fell_to: float = math.nan


def state_copy(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A detached copy of ``module``'s state (weights and buffers)."""
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def equal_states(state: dict[str, torch.Tensor], other: dict[str, torch.Tensor]) -> bool:
    """Whether two state dicts hold the same tensors, bit for bit."""
    return state.keys() == other.keys() and all(torch.equal(state[k], other[k]) for k in state)


def spread_indices(total: int, n: int, device: torch.device | str) -> torch.Tensor:
    """``min(n, total)`` distinct indices of ``range(total)`` spread evenly, in order."""
    if n >= total:
        return torch.arange(total, device=device)
    return torch.div(torch.arange(n, device=device) * total, n, rounding_mode="floor")


def allowed_fall(before: float) -> float:
    """How far (nats) one epoch may lower a mean log-likelihood of ``before`` (see `collapsed`)."""
    return max(COLLAPSE_NATS, COLLAPSE_FACTOR * abs(before))


def collapsed(before: float, after: float) -> bool:
    """Whether a mean log-likelihood that went from ``before`` to ``after`` (nats) collapsed."""
    return before - after > allowed_fall(before)


def climbed_back(before: float, fell_to: float, after: float) -> bool:
    """Whether a fit that fell from ``before`` to ``fell_to`` is back, at ``after`` (nats).

    Back means halfway on a log scale from the fall to what `allowed_fall` allows: a gap to
    ``before`` of at most the geometric mean of the two. A fall of 60 nats from 1.9 (19
    allowed) is over at -31; one of 6e18 nats from -1.1 is not over at -6e16.
    """
    return before - after <= math.sqrt(max(before - fell_to, 0.0) * allowed_fall(before))
