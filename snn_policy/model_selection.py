"""The MDN, tuned: its number of components and learning rate chosen by held-out likelihood.

:func:`tune_mdn` splits the *training* data into a fitting part and a validation part (by
groups, e.g. whole demonstration trajectories, where rows of a group are alike), trains one
:class:`~snn_policy.MDN` per grid point on the fitting part with :class:`~snn_policy.EMTrainer`,
scores each by its mean log-likelihood of the validation part, then trains the best grid point
again on all the training data. Test data is never seen: the caller holds it out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from snn_policy.checks import ArrayLike, check_positive_int
from snn_policy.em import EMTrainer
from snn_policy.epochs import TrainingHistory
from snn_policy.mdn import MDN


@dataclass(frozen=True)
class GridScore:
    """One grid point's held-out score.

    Attributes:
        n_components: K.
        lr: the learning rate.
        validation_log_likelihood: mean log p(y|x) of the validation rows (nats per row;
            with precisions, under the precisions scaled by the fitted scale); -inf if
            training diverged.
        error: why training failed, or None.
    """

    n_components: int
    lr: float
    validation_log_likelihood: float
    error: str | None = None


@dataclass
class MDNSelection:
    """What :func:`tune_mdn` returns.

    Attributes:
        model: the chosen MDN, trained on all the training data.
        n_components: its K.
        lr: its learning rate.
        history: the history of that final training.
        scores: every grid point's validation score, in grid order.
        validation_rows: how many training rows were held out for the scores.
        seed: the seed of the split, the initial weights and the trainers.
    """

    model: MDN
    n_components: int
    lr: float
    history: TrainingHistory
    scores: list[GridScore] = field(default_factory=list)
    validation_rows: int = 0
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable record of the selection (without the model)."""
        return {"n_components": self.n_components, "lr": self.lr,
                "history": self.history.to_dict(),
                "scores": [asdict(score) for score in self.scores],
                "validation_rows": self.validation_rows, "seed": self.seed}


def validation_split(
    n_rows: int, fraction: float, seed: int, groups: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of a random split into fitting and validation rows.

    Args:
        n_rows: N.
        fraction: the share of the rows (or of the groups) held out, in (0, 1).
        seed: seed of the split.
        groups: a label per row ``(N,)``; whole groups go to one side (at least one group to
            each). None: rows are split one by one.

    Returns:
        ``(fit_rows, validation_rows)``, sorted.

    Raises:
        ValueError: a fraction outside (0, 1), groups of the wrong length, or fewer than two
            rows or groups.
    """
    if not 0 < fraction < 1:
        raise ValueError(f"validation fraction must be in (0, 1), got {fraction}")
    labels = np.arange(n_rows) if groups is None else np.asarray(groups).reshape(-1)
    if labels.shape != (n_rows,):
        raise ValueError(f"groups must have one label per row ({n_rows}), got {labels.shape}")
    unique = np.unique(labels)
    if len(unique) < 2:
        raise ValueError("a validation split needs at least two rows (or groups)")
    held = min(max(1, round(fraction * len(unique))), len(unique) - 1)
    chosen = np.random.default_rng(seed).permutation(unique)[:held]
    validation = np.isin(labels, chosen)
    return np.flatnonzero(~validation), np.flatnonzero(validation)


def tune_mdn(
    inputs: ArrayLike,
    targets: ArrayLike,
    target_precisions: ArrayLike | None = None,
    *,
    hidden_sizes: Sequence[int] = (20, 15),
    components: Sequence[int] = (2, 4, 8, 16),
    learning_rates: Sequence[float] = (1e-3, 3e-3, 1e-2),
    groups: ArrayLike | None = None,
    validation_fraction: float = 0.2,
    epochs: int = 15,
    seed: int = 0,
    normalize_inputs: bool = True,
    mdn_kwargs: dict[str, Any] | None = None,
    trainer_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
) -> MDNSelection:
    """Choose the MDN's K and learning rate by held-out likelihood, then train it on all data.

    Every grid point starts from the same seed (initial weights, shuffles). A grid point
    whose training diverges scores -inf (with the error recorded); ties go to the earlier
    grid point (fewer components, then the smaller learning rate, in the orders given).

    Args:
        inputs: training inputs ``(N, input_dim)``.
        targets: training targets ``(N, d)``.
        target_precisions: their precisions ``(N, d, d)`` or ``(N, d)``, or None (see
            :meth:`EMTrainer.fit <snn_policy.training.Trainer.fit>`).
        hidden_sizes: the MDN's hidden layers.
        components: the grid of K.
        learning_rates: the grid of learning rates.
        groups: a label per row; whole groups are held out (e.g. the demonstration's
            trajectory or condition of each transition). None: single rows.
        validation_fraction: the share of rows (or groups) held out.
        epochs: EM epochs of every training.
        seed: seed of the split, the initial weights and the trainers.
        normalize_inputs: normalize the inputs by the statistics of the rows trained on.
        mdn_kwargs: other keyword arguments of :class:`~snn_policy.MDN` (``activation``, ...).
        trainer_kwargs: other keyword arguments of :class:`~snn_policy.EMTrainer`
            (``batch_size``, ``weight_decay``, ...).
        progress: show the trainers' progress bars.

    Returns:
        The :class:`MDNSelection`.

    Raises:
        ValueError: bad data, an empty grid, or a grid on which every training diverged.
    """
    x, y, p = _grid_data(inputs, targets, target_precisions)
    grid = _grid(components, learning_rates)
    fit_rows, val_rows = validation_split(x.shape[0], validation_fraction, seed, groups)

    def train(k: int, lr: float, rows: np.ndarray | None) -> tuple[MDN, TrainingHistory]:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            mdn = MDN(x.shape[1], y.shape[1], hidden_sizes, k, **(mdn_kwargs or {}))
        trainer = EMTrainer(lr=lr, seed=seed, **(trainer_kwargs or {}))
        index = slice(None) if rows is None else torch.as_tensor(rows)
        history = trainer.fit(mdn, x[index], y[index], None if p is None else p[index],
                              epochs=epochs, normalize_inputs=normalize_inputs,
                              progress=progress)
        return mdn, history

    scores = []
    for k, lr in grid:
        try:
            mdn, history = train(k, lr, fit_rows)
        except FloatingPointError as error:
            scores.append(GridScore(k, lr, -math.inf, str(error)))
            continue
        val = torch.as_tensor(val_rows)
        precisions = None if p is None else p[val] * history.precision_scale
        value = EMTrainer(seed=seed).evaluate(mdn, x[val], y[val], precisions)
        scores.append(GridScore(k, lr, value if math.isfinite(value) else -math.inf))
    best = max(scores, key=lambda score: score.validation_log_likelihood)
    if best.validation_log_likelihood == -math.inf:
        raise ValueError(f"training diverged at every grid point: {scores}")
    model, history = train(best.n_components, best.lr, None)
    return MDNSelection(model, best.n_components, best.lr, history, scores, len(val_rows), seed)


def _grid_data(inputs: ArrayLike, targets: ArrayLike, target_precisions: ArrayLike | None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """:func:`tune_mdn`'s data as tensors.

    Returns:
        The inputs ``(N, input_dim)`` and targets ``(N, d)`` (float32), and the precisions as
        given, or None.

    Raises:
        ValueError: the inputs or targets are not two-dimensional.
    """
    x = torch.as_tensor(np.asarray(inputs), dtype=torch.float32)
    y = torch.as_tensor(np.asarray(targets), dtype=torch.float32)
    if x.ndim != 2 or y.ndim != 2:
        raise ValueError(f"inputs and targets must be (N, input_dim) and (N, d), got "
                         f"{tuple(x.shape)} and {tuple(y.shape)}")
    p = None if target_precisions is None else torch.as_tensor(np.asarray(target_precisions))
    return x, y, p


def _grid(components: Sequence[int], learning_rates: Sequence[float]
          ) -> list[tuple[int, float]]:
    """Every ``(K, lr)`` of the grid, K-major.

    Raises:
        ValueError: a K that is not a positive int, or an empty grid.
    """
    grid = [(check_positive_int(k, "n_components"), float(lr))
            for k in components for lr in learning_rates]
    if not grid:
        raise ValueError("the grid is empty: give at least one component count and lr")
    return grid
