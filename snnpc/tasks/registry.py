"""The tasks `snnpc benchmark` knows, by name: one line per task."""

from __future__ import annotations

from snnpc.tasks.avoiding.task import AVOIDING
from snnpc.tasks.base import Task
from snnpc.tasks.pointmaze.task import POINTMAZE
from snnpc.tasks.quadrotor.task import QUADROTOR

TASKS: dict[str, Task] = {task.name: task for task in (QUADROTOR, AVOIDING, POINTMAZE)}

__all__ = ["TASKS"]
