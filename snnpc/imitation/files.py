"""Where the imitation benchmark keeps each (method, seed)'s files, and its rollouts' bytes."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from snnpc.imitation.evaluation import ModeEvaluation


def result_path(out: Path, method: str, seed: int) -> Path:
    """The result file of one (method, seed); written last, it marks the pair as done."""
    return Path(out) / "runs" / method / f"seed{seed}.json"


def model_path(out: Path, method: str, seed: int) -> Path:
    """Where one (method, seed)'s trained model is saved."""
    return Path(out) / "models" / method / f"seed{seed}.zip"


def evaluation_bytes(evaluation: ModeEvaluation) -> bytes:
    """The rollouts' outcomes and paths as the bytes of a compressed ``.npz``."""
    lengths = np.array([len(p) for p in evaluation.paths])
    buffer = io.BytesIO()
    np.savez_compressed(buffer, successes=evaluation.successes, modes=evaluation.modes,
                        crashed=np.array([r is not None for r in evaluation.crash_reasons]),
                        lengths=lengths, points=np.concatenate(evaluation.paths))
    return buffer.getvalue()


def load_evaluation(path: Path, summary: dict[str, Any], crash_reason: str) -> ModeEvaluation:
    """The evaluation that `run_method` saved at ``path``, with its summary's metrics.

    Its crashed rollouts get the reason ``crash_reason`` (the task's).
    """
    with np.load(path) as data:
        successes, modes, crashed = data["successes"], data["modes"], data["crashed"]
        paths = np.split(data["points"], np.cumsum(data["lengths"])[:-1])
    return ModeEvaluation(
        success_rate=summary["success_rate"],
        success_interval=tuple(summary["success_interval"]),
        entropy=summary["entropy"],
        entropy_interval=tuple(summary["entropy_interval"]),
        mode_counts=np.array(summary["mode_counts"]), successes=successes, modes=modes,
        crash_reasons=[crash_reason if c else None for c in crashed], paths=list(paths))


__all__ = ["evaluation_bytes", "load_evaluation", "model_path", "result_path"]
