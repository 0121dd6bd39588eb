"""The paper's quadrotor task as the grid runs it: `QUADROTOR`."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from snnpc.evaluation import PolicyRollout, side_entropy
from snnpc.pipeline import reproduce
from snnpc.runfolder import ArtifactError, has_artifact
from snnpc.settings import ENV_ID, METHOD_KINDS, SETTINGS_BEFORE_THEY_EXISTED, Settings
from snnpc.tasks.base import SeedRecord, Task

SIDES = ("left", "right")  # the quadrotor's modes 0 and 1


class QuadrotorTask(Task):
    """``QuadrotorObstacle-v0``: a base seed is one `reproduce` run of `Settings`.

    The run has ``seed=S`` and ``n_seeds=1``: its own iLQG demonstrations, one training and
    evaluation seed. Its SNN row is the SNN after its last epoch (``checkpoints = (epochs,)``).
    Success is Table 1's (the goal reached without a crash), the modes the two sides.
    """

    name = "quadrotor"
    env_id = ENV_ID
    methods = METHOD_KINDS
    mode_names = SIDES
    entropy_name = "side entropy"
    counts_crashes = True
    settings_before_they_existed: ClassVar[Mapping[str, Any]] = SETTINGS_BEFORE_THEY_EXISTED

    def settings(self, seed: int, quick: bool, overrides: Mapping[str, Any]) -> Settings:
        """The `reproduce` settings of base seed ``seed``: one seed, SNN at its last epoch."""
        values = {**overrides, "seed": seed, "n_seeds": 1}
        settings = Settings.quick(**values) if quick else Settings(**values)
        return dataclasses.replace(settings, checkpoints=(settings.epochs,))

    def entropy(self, labels: Sequence[int] | np.ndarray) -> float:
        """The side entropy of successful rollouts' sides (NaN for none, as Table 1 has it).

        Labels of -1 (no side recorded) are left out.
        """
        return side_entropy([SIDES[int(label)] for label in labels if label >= 0])

    @staticmethod
    def row(settings: Settings, method: str) -> str:
        """The Table-1 row of ``method``: ``SNN(e)`` for the SNN, else its name."""
        return f"SNN({settings.epochs})" if method == "SNN" else method

    def run_seed(self, settings: Any, seed: int, folder: Path, workers: int,
                 progress: bool) -> dict[str, SeedRecord]:
        """Run (or resume) the `reproduce` run of base seed ``seed`` in ``folder``.

        Returns:
            Per method its record: counts from the run's summaries, the outcome of every test
            rollout from its saved rollouts.

        Raises:
            snnpc.runfolder.RunFolderError: as `reproduce`; `ArtifactError` if a rollouts
                file is missing or corrupt.
        """
        results = reproduce(settings, folder, workers=workers, progress=progress)
        records = {}
        for method in settings.methods:
            row = self.row(settings, method)
            summary = results["methods"][row]["per_seed"][0]
            path = folder / "evaluation" / "seed0" / f"{row}.json"
            if not has_artifact(folder, path):
                raise ArtifactError(f"{path} is missing; rerun with --force to start the grid "
                                    "afresh")
            rollouts = [PolicyRollout.from_dict(r)
                        for r in json.loads(path.read_text())["rollouts"]]
            successes = np.array([r.success for r in rollouts])
            labels = np.array([SIDES.index(r.side) if r.success and r.side in SIDES else -1
                               for r in rollouts])
            records[method] = SeedRecord(
                row=row, n_rollouts=summary["n_rollouts"],
                success_rate=summary["success_rate"], entropy=summary["side_entropy"],
                successes=successes, labels=labels, crash_rate=summary["crash_rate"])
        return records


QUADROTOR = QuadrotorTask()

__all__ = ["QUADROTOR", "QuadrotorTask"]
