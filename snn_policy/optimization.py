"""The EM trainers' optimizer and its settings: decoupled AdamW, the M-step, the LR schedule."""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import nn


def check_optimizer_settings(
    lr: float, weight_decay: float, max_grad_norm: float | None
) -> None:
    """Raise ``ValueError`` unless lr > 0, weight_decay >= 0, max_grad_norm None or > 0, finite."""
    if not (lr > 0 and math.isfinite(lr)):
        raise ValueError(f"lr must be a finite number > 0, got {lr!r}")
    if not (weight_decay >= 0 and math.isfinite(weight_decay)):
        raise ValueError(f"weight_decay must be a finite number >= 0, got {weight_decay!r}")
    if max_grad_norm is not None and not (max_grad_norm > 0 and math.isfinite(max_grad_norm)):
        raise ValueError(f"max_grad_norm must be a finite number > 0 or None, got "
                         f"{max_grad_norm!r}")


#: the learning-rate schedules of ``lr_schedule``
LR_SCHEDULES = ("constant", "cosine")

def check_fan_out_std(std: float | None) -> float | None:
    """Return ``std`` as a float (or None), else ``ValueError`` naming it."""
    if std is None:
        return None
    if isinstance(std, bool) or not isinstance(std, (int, float)) or not (
            math.isfinite(std) and std > 0):
        raise ValueError(f"fan_out_std must be a finite number > 0 or None, got {std!r}")
    return float(std)


def check_lr_schedule(schedule: str) -> str:
    """``schedule`` if it names one of `LR_SCHEDULES`; ``ValueError`` naming them if not."""
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {schedule!r}")
    return schedule


def learning_rate_scheduler(optimizer: torch.optim.Optimizer, schedule: str, epochs: int,
                            annealed: int) -> torch.optim.lr_scheduler.LambdaLR:
    """The learning rate of each epoch, stepped once after every epoch.

    ``"constant"``: ``lr`` throughout. ``"cosine"``: ``lr`` through the ``annealed`` epochs and
    the first epoch after them, then a cosine decay towards 0 (Loshchilov & Hutter 2017, one
    cycle): epoch ``e`` (1-based) after the annealing runs at
    ``lr * (1 + cos(pi * (e - 1 - annealed) / (epochs - annealed))) / 2``, so the last epoch
    still takes a small step. The annealing's epochs find the modes at a constant rate; the
    decay then settles the configurations' means and stds into the optimum they found.
    """
    if schedule == "constant":
        return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda done: 1.0)

    def cosine(done: int) -> float:  # done: epochs finished, so epoch done + 1 runs next
        if done <= annealed:
            return 1.0
        return 0.5 * (1.0 + math.cos(math.pi * (done - annealed) / (epochs - annealed)))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, cosine)


def decoupled_adamw(
    params: Iterable[nn.Parameter], lr: float, weight_decay: float
) -> torch.optim.AdamW:
    """AdamW whose decoupled weight decay applies to weight matrices only.

    Every step multiplies each parameter with two or more dimensions by (1 - lr * weight_decay);
    biases and log standard deviations are not decayed.
    """
    params = list(params)
    decay = [p for p in params if p.ndim >= 2]
    no_decay = [p for p in params if p.ndim < 2]
    groups = [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=lr)


def gradient_step(
    optimizer: torch.optim.Optimizer, loss: torch.Tensor, max_grad_norm: float | None
) -> None:
    """One M-step: backpropagate ``loss``, clip the gradient norm, update.

    Raises:
        FloatingPointError: if the loss is not finite (nothing is updated).
    """
    if not torch.isfinite(loss):
        raise FloatingPointError(f"non-finite M-step loss {float(loss.detach())}")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if max_grad_norm is not None:
        params = [p for group in optimizer.param_groups for p in group["params"]]
        nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()
