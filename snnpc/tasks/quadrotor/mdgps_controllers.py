"""MDGPS's local controllers on ``QuadrotorObstacle-v0``: one per (condition, side).

:class:`LocalControllers` holds them, so both modes of every condition are kept and never
merged: as the collection kept them
(`~snnpc.tasks.quadrotor.collect_demonstrations_and_controllers`), or re-solved with
:func:`~snnpc.tasks.quadrotor.solve_condition` from what a demonstrations file records
(:meth:`LocalControllers.solve`). They are saved and loaded as plain arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from gps import DemoDataset, LinearGaussianController
from snnpc.tasks.quadrotor.cost import ObstacleCostWeights
from snnpc.tasks.quadrotor.solver import SIDES, DemoSettings, solve_condition

_CONTROLLER_MEMBERS = ("K", "k", "covariance", "condition_ids", "sides", "initial_states")


def demo_settings(dataset: DemoDataset) -> DemoSettings:
    """The :class:`DemoSettings` a demonstrations file was collected with (its metadata).

    Raises:
        ValueError: the metadata holds no settings (not from ``collect_demonstrations``).
    """
    saved = dataset.metadata.get("settings")
    if not isinstance(saved, dict) or not isinstance(saved.get("weights"), dict):
        raise ValueError("the dataset's metadata has no 'settings' of collect_demonstrations: "
                         "cannot re-solve its controllers")
    return DemoSettings(**{**saved, "weights": ObstacleCostWeights(**saved["weights"])})


def _solve_sides(task: tuple[str, dict[str, Any], np.ndarray, tuple[str, ...], DemoSettings]
                 ) -> list[LinearGaussianController]:
    """One condition's controllers, one per side: ``(env id, env kwargs, x0, sides, settings)``."""
    env_id, env_kwargs, x0, sides, settings = task
    env = gym.make(env_id, **env_kwargs)
    try:
        return [solve_condition(env, x0, side, settings).controller() for side in sides]
    finally:
        env.close()


@dataclass(frozen=True, eq=False)
class LocalControllers:
    """MDGPS's local controllers, one per (condition, side), in that order.

    Attributes:
        controllers: ``C`` controllers of a common horizon ``T`` (for the quadrotor,
            ``n = 12`` states and ``m = 4`` actions).
        condition_ids: the condition of each, ``(C,)`` integers.
        sides: the side each was solved for, ``"left"`` (+y) or ``"right"``.
        initial_states: the initial state of each one's condition, ``(C, n)``.
    """

    controllers: tuple[LinearGaussianController, ...]
    condition_ids: np.ndarray
    sides: tuple[str, ...]
    initial_states: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "controllers", tuple(self.controllers))
        count = len(self.controllers)
        if count == 0 or not all(isinstance(c, LinearGaussianController)
                                 for c in self.controllers):
            raise ValueError("controllers must be a non-empty sequence of "
                             "gps.LinearGaussianController")
        shapes = {(c.horizon, c.action_dim, c.state_dim) for c in self.controllers}
        if len(shapes) != 1:
            raise ValueError(f"the controllers must share (T, m, n), got {sorted(shapes)}")
        object.__setattr__(self, "condition_ids", np.asarray(self.condition_ids, dtype=np.int64))
        object.__setattr__(self, "initial_states",
                           np.asarray(self.initial_states, dtype=float))
        object.__setattr__(self, "sides", tuple(self.sides))
        n = self.controllers[0].state_dim
        if (self.condition_ids.shape != (count,) or len(self.sides) != count
                or self.initial_states.shape != (count, n)):
            raise ValueError(f"need one condition id, side and initial state ({n},) per "
                             f"controller ({count})")
        if any(side not in SIDES for side in self.sides):
            raise ValueError(f"sides must be 'left' or 'right', got {self.sides!r}")

    def __len__(self) -> int:
        return len(self.controllers)

    @property
    def horizon(self) -> int:
        """``T``, the controllers' common number of steps."""
        return self.controllers[0].horizon

    def replace(self, controllers: Sequence[LinearGaussianController]) -> LocalControllers:
        """The same conditions and sides with other controllers (e.g. after a C-step)."""
        return LocalControllers(tuple(controllers), self.condition_ids, self.sides,
                                self.initial_states)

    @classmethod
    def solve(cls, dataset: DemoDataset, executor: Executor | None = None,
              progress: bool = False) -> LocalControllers:
        """Re-solve the iLQG controllers of a demonstrations file, every side it planned.

        Everything comes from the file's metadata (env id and kwargs, initial states, solver
        settings, each condition's plan): a condition planned ``"both"`` gives two
        controllers, left then right; one planned for one side, or ``"natural"``, gives the
        controller of the side its rollouts were planned on. iLQG is deterministic, so these
        are the controllers that produced the demonstrations.

        Args:
            dataset: from `~snnpc.tasks.quadrotor.collect_demonstrations`.
            executor: any `concurrent.futures.Executor` to solve the conditions on (one task
                each); None solves them here.
            progress: show a progress bar over conditions.
        """
        metadata = dataset.metadata
        missing = [key for key in ("env_id", "env_kwargs", "initial_states", "sides",
                                   "planned_sides") if key not in metadata]
        if missing:
            raise ValueError(f"the dataset's metadata lacks {missing}: not from "
                             f"collect_demonstrations")
        settings = demo_settings(dataset)
        states = np.asarray(metadata["initial_states"], dtype=float)
        planned = list(metadata["planned_sides"])
        tasks = []
        for condition, plan in enumerate(metadata["sides"]):
            if plan == "both":
                sides: tuple[str, ...] = SIDES
            else:
                sides = tuple(side for side in SIDES if any(
                    p == side and c == condition
                    for p, c in zip(planned, dataset.condition_ids.tolist(), strict=True)))
            tasks.append((metadata["env_id"], dict(metadata["env_kwargs"]), states[condition],
                          sides, settings))
        bar = tqdm(total=len(tasks), desc="local controllers", unit="condition",
                   disable=not progress)
        futures = (None if executor is None
                   else [executor.submit(_solve_sides, task) for task in tasks])
        solved = []
        try:
            for i, task in enumerate(tasks):
                solved.append(_solve_sides(task) if futures is None else futures[i].result())
                bar.update()
        finally:
            bar.close()
        return cls(controllers=tuple(c for per_condition in solved for c in per_condition),
                   condition_ids=np.array([i for i, task in enumerate(tasks) for _ in task[3]]),
                   sides=tuple(side for task in tasks for side in task[3]),
                   initial_states=np.array([task[2] for task in tasks for _ in task[3]]))

    def save(self, path: str | Path) -> None:
        """Write the controllers as arrays to ``path`` (``.npz``, written as named).

        Members: ``K (C, T, m, n)``, ``k (C, T, m)``, ``covariance (C, T, m, m)``,
        ``condition_ids (C,)``, ``sides (C,)`` strings and ``initial_states (C, n)``.
        """
        with open(path, "wb") as file:
            np.savez(file, K=np.stack([c.K for c in self.controllers]),
                     k=np.stack([c.k for c in self.controllers]),
                     covariance=np.stack([c.covariance for c in self.controllers]),
                     condition_ids=self.condition_ids, sides=np.array(self.sides),
                     initial_states=self.initial_states)

    @classmethod
    def load(cls, path: str | Path) -> LocalControllers:
        """The controllers :meth:`save` wrote.

        Raises:
            ValueError: the file lacks a member or holds inconsistent arrays.
        """
        with np.load(path, allow_pickle=False) as archive:
            missing = [name for name in _CONTROLLER_MEMBERS if name not in archive.files]
            if missing:
                raise ValueError(f"{path} is not a LocalControllers file: it lacks {missing}")
            arrays = {name: archive[name] for name in _CONTROLLER_MEMBERS}
        return cls(controllers=tuple(LinearGaussianController(K, k, cov) for K, k, cov in zip(
                       arrays["K"], arrays["k"], arrays["covariance"], strict=True)),
                   condition_ids=arrays["condition_ids"],
                   sides=tuple(str(side) for side in arrays["sides"]),
                   initial_states=arrays["initial_states"])

    def matches(self, other: LocalControllers, rtol: float = 1e-6, atol: float = 1e-9) -> bool:
        """Whether ``other`` has the same conditions, sides and (to tolerance) controllers.

        The controllers are compared by their gains, offsets and covariances.
        """
        if (len(self) != len(other) or self.sides != other.sides
                or not np.array_equal(self.condition_ids, other.condition_ids)):
            return False
        return all(a.K.shape == b.K.shape and all(
            np.allclose(getattr(a, name), getattr(b, name), rtol=rtol, atol=atol)
            for name in ("K", "k", "covariance"))
            for a, b in zip(self.controllers, other.controllers, strict=True))
