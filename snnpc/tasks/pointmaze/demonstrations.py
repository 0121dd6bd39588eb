"""Demonstrations of ``PointMazeRoutes-v0`` as D4RL made its maze2d sets, one route per mode.

D4RL's maze2d data (Fu et al. 2020, ``scripts/generation/generate_maze2d_datasets.py``) come
from a planner over the maze's grid and a waypoint controller: at each step the next waypoint is
the centre of the next cell of the plan from the ball's current cell, and a PD law pushes the
ball to it, ``a = clip(kp (w - p) - kd v, -1, 1)`` with D4RL's gains ``kp = 10``, ``kd = 1``;
its noisy sets add Gaussian noise to the executed action. Here the plan is one of the maze's
shortest routes (`snnpc.tasks.pointmaze.maze.shortest_routes`), drawn per demonstration, so the
demonstrations cover every route equally and the route is the trajectory's mode; the last
waypoint is the goal itself. The executed action is ``clip(a + e, -1, 1)``, ``e ~ N(0,
action_std^2 I)``, and ``action_std^2 I`` is the recorded covariance.

A ball pushed off its plan's cells (by the noise) steers to the nearest cell of its plan.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from gps import DemoDataset
from snnpc.imitation.evaluation import EpisodeOutcome
from snnpc.imitation.recording import ActionRule, Start, record_demonstrations
from snnpc.tasks.pointmaze.maze import (
    ENV_ID,
    N_ROUTES,
    ROUTE_NAMES,
    ROUTES,
    Cell,
    cell_centre,
    cell_of,
    route_of_path,
)


@dataclass(frozen=True)
class DemoSettings:
    """The waypoint controller's settings.

    Args:
        p_gain: proportional gain, force per m (D4RL's 10).
        d_gain: damping gain, force per (m/s) (D4RL's 1).
        action_std: std of the executed action's Gaussian noise, in force units (D4RL's
            noisy sets' 0.5).
    """

    p_gain: float = 10.0
    d_gain: float = 1.0
    action_std: float = 0.5

    def __post_init__(self) -> None:
        for name in ("p_gain", "d_gain", "action_std"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


class WaypointController:
    """D4RL's waypoint controller following one planned route.

    Args:
        route: the plan, cells from start to goal.
        goal: the goal position (x, y), m (the last waypoint).
        rng: draws the action noise.
        settings: see `DemoSettings`.
    """

    def __init__(self, route: Sequence[Cell], goal: np.ndarray, rng: np.random.Generator,
                 settings: DemoSettings) -> None:
        self.route = tuple(route)
        self._index = {cell: i for i, cell in enumerate(self.route)}
        self._centres = np.array([cell_centre(cell) for cell in self.route])
        self._goal = np.asarray(goal, dtype=float)
        self._rng = rng
        self.settings = settings

    @property
    def covariance(self) -> np.ndarray:
        """The action noise covariance ``action_std^2 I`` (2, 2)."""
        return self.settings.action_std**2 * np.eye(2)

    def waypoint(self, position: np.ndarray) -> np.ndarray:
        """The next waypoint (2,), m, from the ball's ``position`` (2,)."""
        index = self._index.get(cell_of(position))
        if index is None:  # off the plan: back to its nearest cell
            return self._centres[int(np.argmin(((self._centres - position) ** 2).sum(1)))]
        return self._goal if index + 1 >= len(self.route) - 1 else self._centres[index + 1]

    def act(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The executed and the mean action (both (2,)) for an observation (6,)."""
        position, velocity = observation[2:4], observation[4:6]
        settings = self.settings
        mean = np.clip(settings.p_gain * (self.waypoint(position) - position)
                       - settings.d_gain * velocity, -1.0, 1.0)
        executed = np.clip(mean + self._rng.normal(0.0, settings.action_std, 2), -1.0, 1.0)
        return executed, mean


def collect_demonstrations(n_per_mode: int = 16, seed: int | None = 0,
                           settings: DemoSettings | None = None) -> DemoDataset:
    """Roll out the waypoint controller ``n_per_mode`` times along each of the six routes.

    Args:
        n_per_mode: demonstrations per route, >= 1.
        seed: base seed. ``np.random.SeedSequence(seed).spawn(1 + 6 n_per_mode)``: child 0
            shuffles the planned routes; child ``1 + i`` is demonstration ``i``'s, and its two
            children seed the env's reset (start and goal draws) and the action noise.
        settings: see `DemoSettings`.

    Returns:
        A `gps.DemoDataset` of ``6 n_per_mode`` trajectories in shuffled route order. Per
        step: ``observations`` (6,) as the env gives them, the executed ``actions`` and the
        controller's ``action_means`` (2,), ``action_covariances`` ``action_std^2 I``,
        ``states`` = the observation (with the final one). Per trajectory: ``condition_ids``
        = its index (each has its own start draw), ``success``, no crash reasons, the route
        the ball took as its mode (`route_of_path`, named as `ROUTE_NAMES`; the planned one in
        ``metadata["planned_routes"]``), and the outcomes.

    Raises:
        ValueError: if ``n_per_mode`` is not a positive integer.
    """
    if isinstance(n_per_mode, bool) or not isinstance(n_per_mode, int) or n_per_mode < 1:
        raise ValueError(f"n_per_mode must be a positive integer, got {n_per_mode!r}")
    settings = settings or DemoSettings()
    sequence = np.random.SeedSequence(seed)
    order_seed, *episode_seeds = sequence.spawn(1 + N_ROUTES * n_per_mode)
    planned = np.random.default_rng(order_seed).permutation(
        np.repeat(np.arange(N_ROUTES), n_per_mode)).tolist()
    metadata = {
        "env_id": ENV_ID, "env_kwargs": {}, "settings": asdict(settings),
        "seed": sequence.entropy, "n_per_mode": n_per_mode, "planned_routes": planned,
        "seeding": "np.random.SeedSequence(seed).spawn(1 + 6 n_per_mode): child 0 shuffles "
                   "the planned routes; child 1 + i is demonstration i's: its children seed "
                   "env.reset and the action noise",
        "observation": "goal x, goal y, ball x, ball y (m), ball vx, vy (m/s)",
        "state": "the observation in float64",
        "condition_ids": "the trajectory's index: each has its own start draw",
        "mode": "the shortest route the ball took (route_of_path), named by its steps",
    }

    def starter(route: int, noise_seed: np.random.SeedSequence) -> Start:
        def start(obs: np.ndarray, info: dict[str, Any]) -> tuple[ActionRule, np.ndarray]:
            controller = WaypointController(ROUTES[route], obs[0:2],
                                            np.random.default_rng(noise_seed), settings)
            return (lambda obs, info: controller.act(obs)), controller.covariance
        return start

    episodes = []
    for route, episode_seed in zip(planned, episode_seeds, strict=True):
        reset_seed, noise_seed = episode_seed.spawn(2)
        episodes.append((int(reset_seed.generate_state(1)[0]), starter(route, noise_seed)))
    env = gym.make(ENV_ID)
    try:
        return record_demonstrations(
            env, episodes, state=lambda obs, info: np.asarray(obs, dtype=float),
            outcome=lambda info, states: EpisodeOutcome(
                bool(info["success"]), route_of_path(states[:, 2:4], ROUTES), None),
            mode_names=ROUTE_NAMES, metadata=metadata)
    finally:
        env.close()


__all__ = ["DemoSettings", "WaypointController", "collect_demonstrations"]
