"""What the imitation benchmark needs of a task: its env, its demonstrator, its test protocol.

As diffusion_policy composes a task from a dataset and an env runner: the benchmark's runner
(`snnpc.imitation.runner`) trains every method on what `TaskParts.collect_demonstrations`
returns and scores it by `TaskParts.evaluate`. `snnpc.imitation.ImitationTask` is the base class
that gives these parts the grid's `snnpc.tasks.base.Task` interface.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Protocol

import numpy as np
from gymnasium import spaces

import gps
from snnpc.imitation.evaluation import ModeEvaluation, Predictor


class TaskParts(Protocol):
    """A task's env, demonstrator, test rollouts and figure."""

    @property
    def name(self) -> str:
        """The task's name."""

    @property
    def env_id(self) -> str:
        """Its env's Gymnasium id (made with no kwargs)."""

    @property
    def mode_names(self) -> tuple[str, ...]:
        """Its modes' names."""

    @property
    def entropy_name(self) -> str:
        """What its entropy over modes is called in its tables."""

    @property
    def crash_reason(self) -> str:
        """The crash reason its rollouts record (its saved rollouts keep a flag)."""

    def entropy(self, labels: np.ndarray) -> float:
        """The normalized entropy of successful rollouts' modes (-1: unlabelled, left out)."""

    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        """The env's observation and action spaces."""

    def collect_demonstrations(self, n_per_mode: int, seed: int) -> gps.DemoDataset:
        """``n_per_mode`` demonstrations of each mode, drawn from ``seed``."""

    def evaluate(self, policy: Predictor, n_rollouts: int, seed: int,
                 bootstrap: int) -> ModeEvaluation:
        """``n_rollouts`` test rollouts of ``policy`` (seeded by ``seed``) and their metrics."""

    def plot_paths(self, evaluations: Mapping[str, ModeEvaluation], path: Path,
                   max_paths: int | None) -> None:
        """A PNG at ``path`` of each method's rollouts (at most ``max_paths`` each)."""


__all__ = ["TaskParts"]
