"""The EM trainers' epoch loop and its record: :func:`run_epochs`, :class:`TrainingHistory`."""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from torch import nn
from tqdm.auto import tqdm


@dataclass
class TrainingHistory:
    """Per-epoch record of a trainer's ``fit`` (all values in nats per data point).

    A data point is one (input, target) pair for :class:`~snn_policy.EMTrainer` and one time
    step of a sequence for :class:`~snn_policy.SMCEMTrainer`.

    Attributes:
        objective: mean EM surrogate over the epoch's batches.
        train_log_likelihood: mean log p(y|x) over the epoch's batches, each evaluated just
            before its update (estimated unless the configurations are enumerated).
        validation_log_likelihood: mean held-out log p(y|x) after each epoch (empty without
            validation data).
        epoch_seconds: wall-clock time of each epoch's updates.
        seed: the seed of the run's random draws (shuffles, hidden-unit samples).
        best_epoch: with early stopping: the 1-based epoch whose weights the model ends with.
        stopped_early: whether early stopping ended the run.
        precision_scale: the factor on the targets' precisions fitted when the annealing ended
            (maximum likelihood; 1 without precisions or annealing), used from then on.
        learning_rate: the learning rate of each epoch's updates (see ``lr_schedule``).
        annealed_epochs: how many of the first epochs trained on the annealed likelihood
            (0 without annealing). Their ``train_log_likelihood`` is of that broader
            likelihood, so it jumps when the annealing ends.
    """

    objective: list[float] = field(default_factory=list)
    train_log_likelihood: list[float] = field(default_factory=list)
    validation_log_likelihood: list[float] = field(default_factory=list)
    epoch_seconds: list[float] = field(default_factory=list)
    seed: int = 0
    best_epoch: int | None = None
    stopped_early: bool = False
    precision_scale: float = 1.0
    learning_rate: list[float] = field(default_factory=list)
    annealed_epochs: int = 0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable dict of the history."""
        return asdict(self)


@dataclass(frozen=True)
class Fault:
    """What ``diagnose`` found wrong with the model after an epoch (see :func:`run_epochs`).

    Attributes:
        message: what is wrong, for the error.
        recoverable: a fall the next epochs may still undo (a transient dip of the fit):
            training goes on, and the fault is raised only if the fit has not recovered when
            ``diagnose`` says so or when the epochs run out.
    """

    message: str
    recoverable: bool = False


def run_epochs(
    model: nn.Module,
    epochs: int,
    train_epoch: Callable[[int], tuple[float, float]],
    validate: Callable[[], float] | None,
    history: TrainingHistory,
    progress: bool,
    desc: str,
    early_stopping: int | None = None,
    callback: Callable[[int, TrainingHistory], None] | None = None,
    diagnose: Callable[[], Fault | None] | None = None,
) -> TrainingHistory:
    """The epoch loop of ``fit``: train, time, validate, report, stop early, call back.

    Every healthy epoch starts from a copy of the model's weights. If an
    epoch fails (a non-finite objective, or ``diagnose`` finding a fault after it), the model
    gets those weights back and ``FloatingPointError`` is raised, so a diverged run never
    leaves a broken model. A recoverable fault (a fall of the fit) lets training go on from
    where it is: the fault is raised, with the weights from before the fall, once ``diagnose``
    says the fit has not recovered, or if the epochs run out before it does.

    Args:
        model: the module being trained (train/eval mode, best-weights snapshot).
        epochs: number of epochs.
        train_epoch: runs epoch ``e`` (1-based) of updates; returns (mean surrogate, mean
            train LL).
        validate: returns the held-out mean log-likelihood, or None without validation.
        history: filled in place and returned.
        progress: show a tqdm progress bar over epochs.
        desc: the bar's label.
        early_stopping: patience in epochs (needs ``validate``); the model ends with its
            best-validation weights.
        callback: called as ``callback(epoch, history)`` after each epoch (1-based).
        diagnose: called after each epoch; returns what is wrong with the model (e.g.
            non-finite weights), or None if nothing is.

    Raises:
        FloatingPointError: an epoch diverged, or a fall did not recover (the model keeps its
            weights from before that epoch).
    """
    best_value, best_state = -float("inf"), None
    healthy_state, fall = None, None  # fall: (epoch, Fault)
    bar = tqdm(range(1, epochs + 1), desc=desc, disable=not progress)

    def fail(epoch: int, fault: Fault, note: str = "") -> FloatingPointError:
        assert healthy_state is not None
        model.load_state_dict(healthy_state)
        bar.close()
        return FloatingPointError(
            f"EM diverged in epoch {epoch} ({fault.message}{note}); the model keeps its "
            "weights from before that epoch; lower the learning rate or check the data")

    for epoch in bar:
        model.train()
        start = time.perf_counter()
        if fall is None:
            healthy_state = copy.deepcopy(model.state_dict())
        try:
            objective, log_likelihood = train_epoch(epoch)
            fault = None if diagnose is None else diagnose()
        except FloatingPointError as error:
            fault = Fault(str(error))
        if fault is None and not (math.isfinite(objective) and math.isfinite(log_likelihood)):
            fault = Fault(f"non-finite epoch objective {objective} / log-likelihood "
                          f"{log_likelihood}")
        if fault is not None and not fault.recoverable:
            raise fail(epoch, fault) if fall is None else fail(
                fall[0], fall[1], f", and {epoch - fall[0]} epochs later {fault.message}")
        if fault is None:
            fall = None
        elif fall is None:
            fall = (epoch, fault)
        history.epoch_seconds.append(time.perf_counter() - start)
        history.objective.append(objective)
        history.train_log_likelihood.append(log_likelihood)
        postfix = {"train_ll": f"{log_likelihood:.3f}"}
        if validate is not None:
            value = validate()
            history.validation_log_likelihood.append(value)
            postfix["val_ll"] = f"{value:.3f}"
            if early_stopping is not None and value > best_value and fall is None:
                best_value, best_state = value, copy.deepcopy(model.state_dict())
                history.best_epoch = epoch
        bar.set_postfix(postfix)
        if callback is not None:
            callback(epoch, history)
        if early_stopping is not None and epoch - (history.best_epoch or 0) >= early_stopping:
            history.stopped_early = True
            break
    if fall is not None and best_state is None:
        raise fail(fall[0], fall[1], "; the fit had not recovered by the last epoch")
    bar.close()
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return history
