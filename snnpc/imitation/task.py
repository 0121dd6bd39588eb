"""`ImitationTask`: a task of scripted demonstrations and modes, as the grid runs it."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import gps
from snnpc.imitation.evaluation import ModeEvaluation, Predictor
from snnpc.imitation.files import result_path
from snnpc.imitation.runner import run_benchmark
from snnpc.imitation.settings import (
    METHODS,
    QUICK_SIZES,
    SETTINGS_BEFORE_THEY_EXISTED,
    BenchmarkSettings,
)
from snnpc.tasks.base import SeedRecord, Task


@dataclass(frozen=True)
class ImitationTask(Task):
    """A task whose base seed is one run of the imitation benchmark (`run_benchmark`).

    It names its env and modes and gives the three parts the benchmark needs
    (`snnpc.imitation.parts.TaskParts`), as functions of its own package. Its settings start
    from `BenchmarkSettings`' defaults, changed by ``defaults`` (and by ``quick_defaults`` in
    quick runs).

    Args:
        name: the task's name (``snnpc benchmark --tasks NAME``).
        env_id: its env's Gymnasium id (registered on importing the task's package).
        mode_names: its modes' names.
        demonstrator: ``(n_per_mode, seed=...) -> gps.DemoDataset``, the demonstrations of
            every mode, their modes as labels.
        evaluator: ``(policy, n_rollouts=..., seed=..., bootstrap=...) -> ModeEvaluation``,
            the task's test rollouts of an SB3-style predictor.
        painter: ``(evaluations, path, max_paths) -> None``, a PNG of each method's rollouts.
        entropy_name: what its entropy is called in the tables.
        crash_reason: the crash reason its rollouts record.
        defaults: the task's own defaults over `BenchmarkSettings`'.
        quick_defaults: the same, over `QUICK_SIZES`, for quick runs.
    """

    name: str
    env_id: str
    mode_names: tuple[str, ...]
    demonstrator: Callable[..., gps.DemoDataset] = field(repr=False)
    evaluator: Callable[..., ModeEvaluation] = field(repr=False)
    painter: Callable[[Mapping[str, ModeEvaluation], Path, int | None], None] = field(
        repr=False)
    entropy_name: str = "behaviour entropy"
    crash_reason: str = "obstacle"
    defaults: Mapping[str, Any] = field(default_factory=dict)
    quick_defaults: Mapping[str, Any] = field(default_factory=dict)
    methods: tuple[str, ...] = METHODS

    settings_before_they_existed = SETTINGS_BEFORE_THEY_EXISTED

    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        """The env's observation and action spaces."""
        env = gym.make(self.env_id)
        observation_space, action_space = env.observation_space, env.action_space
        env.close()
        assert isinstance(observation_space, spaces.Box)
        assert isinstance(action_space, spaces.Box)
        return observation_space, action_space

    def collect_demonstrations(self, n_per_mode: int, seed: int) -> gps.DemoDataset:
        """``n_per_mode`` demonstrations of each mode, drawn from ``seed``."""
        return self.demonstrator(n_per_mode, seed=seed)

    def evaluate(self, policy: Predictor, n_rollouts: int, seed: int,
                 bootstrap: int) -> ModeEvaluation:
        """``n_rollouts`` test rollouts of ``policy`` (seeded by ``seed``) and their metrics."""
        return self.evaluator(policy, n_rollouts=n_rollouts, seed=seed, bootstrap=bootstrap)

    def plot_paths(self, evaluations: Mapping[str, ModeEvaluation], path: Path,
                   max_paths: int | None) -> None:
        """A PNG at ``path`` of each method's rollouts (at most ``max_paths`` each)."""
        self.painter(evaluations, path, max_paths)

    def settings(self, seed: int, quick: bool, overrides: Mapping[str, Any]
                 ) -> BenchmarkSettings:
        """The benchmark's settings (the same for every base seed ``seed``)."""
        base = ({**QUICK_SIZES, **self.defaults, **self.quick_defaults} if quick
                else dict(self.defaults))
        return BenchmarkSettings(**{**base, **overrides})
    def run_seed(self, settings: Any, seed: int, folder: Path, workers: int,
                 progress: bool) -> dict[str, SeedRecord]:
        """Run (or resume) the benchmark of base seed ``seed`` in ``folder``.

        Returns:
            Per method its record, from the run's results and its saved rollouts.

        Raises:
            snnpc.runfolder.RunFolderError: as `run_benchmark`.
        """
        report = run_benchmark(self, settings, [seed], folder, workers=workers,
                               progress=progress)
        by_method = {r["method"]: r for r in report["results"]}
        records = {}
        for method in settings.methods:
            result = by_method[method]
            summary = result["summary"]
            with np.load(result_path(folder, method, seed).with_suffix(".npz")) as data:
                successes, modes = data["successes"].astype(bool), data["modes"]
            records[method] = SeedRecord(
                row=method, n_rollouts=summary["n_rollouts"],
                success_rate=summary["success_rate"], entropy=summary["entropy"],
                successes=successes, labels=np.where(successes, modes, -1),
                inference_seconds=result["timings"]["inference_seconds"])
        return records


__all__ = ["ImitationTask"]
