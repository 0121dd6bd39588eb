"""Where a stage's tasks run: here, on a process pool of its own, or on a given executor."""

from __future__ import annotations

from concurrent.futures import Executor


def check_parallelism(workers: int, executor: Executor | None) -> None:
    """Refuse a worker count below 1, or one above 1 beside an executor.

    Args:
        workers: processes of a pool of the caller's; 1: no pool.
        executor: the caller's executor, if any.

    Raises:
        ValueError: ``workers`` < 1, or ``workers`` > 1 with an executor.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if executor is not None and workers != 1:
        raise ValueError(f"pass either workers > 1 or an executor, not both (workers = "
                         f"{workers}, executor {type(executor).__name__})")
