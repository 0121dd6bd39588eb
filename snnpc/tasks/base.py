"""What `snnpc benchmark` knows of a task: one interface, `Task`.

A task joins an env, its demonstrations, its test protocol and its metrics. The grid
(`snnpc.benchmark`) runs any task through this interface alone: it asks a task for its settings,
runs one base seed into a folder of its own and reads back, per method, a `SeedRecord`: every
test rollout's success and mode. Everything else (how the demonstrations are made, how the
methods are trained, what the task's own report shows) stays in the task's folder,
``snnpc/tasks/<task>/``, and one line of `snnpc.tasks.registry` makes it known.

Two kinds exist: the quadrotor (`snnpc.tasks.quadrotor.task`), whose base seed is a run of
the paper's pipeline (`snnpc.pipeline.reproduce`), and the imitation tasks
(`snnpc.imitation.ImitationTask`: D3IL's Avoiding, PointMaze), whose base seed is a run of the
imitation benchmark over a scripted demonstrator.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np


class TaskSettings(Protocol):
    """What the grid reads of a task's settings."""

    @property
    def test_rollouts(self) -> int:
        """Test rollouts per method and seed."""

    def to_dict(self) -> dict[str, Any]:
        """The settings, JSON-ready."""


def normalized_entropy(labels: Sequence[int] | np.ndarray, n_modes: int) -> float:
    """``-sum_m p(m) log p(m) / log n_modes`` of the labels' frequencies, in [0, 1].

    D3IL's behaviour entropy (the quadrotor's side entropy is its two-mode case).

    Args:
        labels: one mode per successful rollout, integers in [0, n_modes).
        n_modes: the number of modes, >= 2.

    Returns:
        The entropy; 0 for no labels (D3IL's empty sum).

    Raises:
        ValueError: on a label out of range or ``n_modes < 2``.
    """
    if n_modes < 2:
        raise ValueError(f"n_modes must be >= 2, got {n_modes}")
    values = np.asarray(labels, dtype=np.int64).reshape(-1)
    if values.size == 0:
        return 0.0
    if values.min() < 0 or values.max() >= n_modes:
        raise ValueError(f"modes must lie in [0, {n_modes}), got {sorted(set(values.tolist()))}")
    p = np.bincount(values, minlength=n_modes) / values.size
    p = p[p > 0]
    return float(max(0.0, -(p * np.log(p)).sum() / math.log(n_modes)))


@dataclass(frozen=True)
class SeedRecord:
    """One method's outcome on one task and base seed, as the grid aggregates it.

    Attributes:
        row: the method's name in its task's own run (the quadrotor's SNN: ``SNN(e)``).
        n_rollouts: its test rollouts.
        success_rate: the run's own success rate.
        entropy: the run's own entropy of the successful rollouts' modes (NaN on the
            quadrotor when none succeeded; 0 on the imitation tasks, D3IL's convention).
        successes: ``(n_rollouts,)`` bool, each rollout's success.
        labels: ``(n_rollouts,)`` int, each successful rollout's mode (0 ..
            ``task.n_modes - 1``), -1 for the others (and for a success the task could not
            label).
        crash_rate: the quadrotor's crash rate (None where a task has no crashes to count).
        inference_seconds: one batch-1 action's median wall time, s (None where not recorded).

    Raises:
        ValueError: the rollouts disagree with the run's success rate.
    """

    row: str
    n_rollouts: int
    success_rate: float
    entropy: float
    successes: np.ndarray = field(repr=False)
    labels: np.ndarray = field(repr=False)
    crash_rate: float | None = None
    inference_seconds: float | None = None

    def __post_init__(self) -> None:
        successes = np.asarray(self.successes, dtype=bool)
        object.__setattr__(self, "successes", successes)
        object.__setattr__(self, "labels", np.asarray(self.labels, dtype=int))
        if (len(successes) != self.n_rollouts or len(self.labels) != self.n_rollouts
                or not math.isclose(successes.mean(), self.success_rate)):
            raise ValueError(f"{self.row}: {len(successes)} saved rollouts, success rate "
                             f"{successes.mean():.4f}, disagree with the run's "
                             f"{self.n_rollouts} rollouts at {self.success_rate:.4f}")

    def to_dict(self) -> dict[str, Any]:
        """The record, JSON-ready (the grid's ``results.json``)."""
        return {"row": self.row, "n_rollouts": int(self.n_rollouts),
                "success_rate": float(self.success_rate),
                "successes": int(self.successes.sum()), "entropy": float(self.entropy),
                "crash_rate": None if self.crash_rate is None else float(self.crash_rate),
                "inference_seconds": (None if self.inference_seconds is None
                                      else float(self.inference_seconds)),
                "outcomes": {"successes": self.successes.tolist(),
                             "labels": self.labels.tolist()}}


class Task(ABC):
    """A task of the grid: its env, methods, metrics and the run of one base seed.

    Attributes:
        name: the task's name on the command line (``snnpc benchmark --tasks NAME``).
        env_id: the Gymnasium id of its env.
        methods: the methods it can run, in its tables' order.
        mode_names: the names of its modes (the quadrotor: left, right; Avoiding: 24
            gap sequences; PointMaze: 6 routes).
        entropy_name: what its entropy over modes is called in its tables.
        counts_crashes: whether its records carry a crash rate.
        settings_before_they_existed: what its runs did before each of these settings
            existed (`snnpc.runfolder.open_run_folder`'s ``missing_as``).
    """

    name: str
    env_id: str
    methods: tuple[str, ...]
    mode_names: tuple[str, ...]
    entropy_name: str = "mode entropy"
    counts_crashes: bool = False
    settings_before_they_existed: ClassVar[Mapping[str, Any]] = {}

    @property
    def n_modes(self) -> int:
        """The number of modes."""
        return len(self.mode_names)

    def entropy(self, labels: Sequence[int] | np.ndarray) -> float:
        """The normalized entropy of successful rollouts' modes (`normalized_entropy`).

        Labels of -1 (a success the task could not label) are left out.
        """
        values = np.asarray(labels, dtype=np.int64).reshape(-1)
        return normalized_entropy(values[values >= 0], self.n_modes)

    @abstractmethod
    def settings(self, seed: int, quick: bool, overrides: Mapping[str, Any]) -> TaskSettings:
        """The settings of base seed ``seed``'s run.

        Args:
            seed: the base seed.
            quick: the task's quick settings (a smoke run).
            overrides: settings by name, as the task's settings dataclass names them
                (``methods``, ``test_rollouts``, ``snn_draws``, and any the task adds).

        Raises:
            ValueError: a setting the task refuses (its settings' own message).
        """

    @abstractmethod
    def run_seed(self, settings: TaskSettings, seed: int, folder: Path, workers: int,
                 progress: bool) -> dict[str, SeedRecord]:
        """Run (or resume) base seed ``seed`` in the run folder ``folder``.

        Returns:
            Per method of ``settings`` its record.

        Raises:
            snnpc.runfolder.RunFolderError: the folder cannot be used.
        """


__all__ = ["SeedRecord", "Task", "TaskSettings", "normalized_entropy"]
