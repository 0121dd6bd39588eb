"""The imitation benchmark: every method trained on one task's demonstrations, scored by its modes.

A task (`ImitationTask`: D3IL's Avoiding, PointMaze) gives its env, a scripted demonstrator
and its test rollouts; `run_benchmark` trains every method (`METHODS`) on the same
demonstrations per benchmark seed and writes the report into a run folder.
"""

from snnpc.imitation.evaluation import (
    EpisodeOutcome,
    ModeEvaluation,
    Predictor,
    entropy_interval,
    evaluate_in_lockstep,
)
from snnpc.imitation.runner import run_benchmark
from snnpc.imitation.settings import METHODS, BenchmarkSettings, SeedValues
from snnpc.imitation.task import ImitationTask

__all__ = [
    "METHODS",
    "BenchmarkSettings",
    "EpisodeOutcome",
    "ImitationTask",
    "ModeEvaluation",
    "Predictor",
    "SeedValues",
    "entropy_interval",
    "evaluate_in_lockstep",
    "run_benchmark",
]
