"""The maze of the PointMaze task: six equally short routes, and which one a path took.

Farama's Gymnasium-Robotics ``PointMaze`` (MuJoCo: a 2-DoF ball pushed by a force in a maze
of 1 m cells) in the maze `ROUTES_MAZE`: a 5 x 5 open area with four 1 m pillars, so that its
corridors form a 3 x 3 lattice. The ball starts in the top-left cell and its goal is the
bottom-right one; every shortest route moves right twice and down twice along the lattice,
which gives C(4, 2) = 6 routes of the same length (8 cells). `shortest_routes` finds them from
the map alone (breadth-first distances), so another map gives its own routes.

The env is registered as ``PointMazeRoutes-v0`` (`make_env`): the episodic task
(``continuing_task=False``: the episode ends when the ball is within 0.45 m of the goal,
Gymnasium-Robotics' success radius), sparse reward, and the observation flattened with
Gymnasium's own wrappers (`FilterObservation`, `FlattenObservation`):

| index | observation | unit |
|---|---|---|
| 0, 1 | the goal's x, y (its cell's centre plus a uniform draw of +-0.25 m) | m |
| 2, 3 | the ball's x, y | m |
| 4, 5 | the ball's velocity x, y | m/s |

Actions are Gymnasium-Robotics' own: the force on the ball, ``(2,)`` in [-1, 1]. The start is
the start cell's centre plus a uniform draw of +-0.25 m per axis; an episode is truncated after
`MAX_EPISODE_STEPS` steps of 0.01 s. Map rows grow downward (-y) and columns rightward (+x).
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

ENV_ID = "PointMazeRoutes-v0"
MAX_EPISODE_STEPS = 300  # 3 s (D4RL's umaze limit): the demonstrations take 1.6-1.9 s
# 1: wall, 0: open, "r": the start cell, "g": the goal cell (Gymnasium-Robotics' map legend).
ROUTES_MAZE: list[list[int | str]] = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, "r", 0, 0, 0, 0, 1],
    [1, 0, 1, 0, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 0, 1, 0, 1, 0, 1],
    [1, 0, 0, 0, 0, "g", 1],
    [1, 1, 1, 1, 1, 1, 1],
]
CELL_SIZE = 1.0  # m: PointMaze's maze_size_scaling
SUCCESS_RADIUS = 0.45  # m: Gymnasium-Robotics' goal radius

Cell = tuple[int, int]  # (row, column) of the map


def make_env(maze_map: Sequence[Sequence[int | str]] | None = None,
             **kwargs: Any) -> gym.Env[np.ndarray, np.ndarray]:
    """The episodic PointMaze in ``maze_map`` (default `ROUTES_MAZE`), observations flattened.

    Args:
        maze_map: a Gymnasium-Robotics maze map with one ``"r"`` and one ``"g"`` cell.
        **kwargs: passed to ``PointMazeEnv`` (e.g. ``render_mode``).

    Returns:
        The env, observation ``(6,)`` (see the module docstring).

    Raises:
        gymnasium.error.DependencyNotInstalled: without Gymnasium-Robotics.
    """
    try:
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv
    except ImportError as error:
        raise gym.error.DependencyNotInstalled(
            f"{ENV_ID} runs on Gymnasium-Robotics' PointMaze ({error}): pip install "
            "'snnpc[pointmaze]'") from error

    env = PointMazeEnv(maze_map=[list(row) for row in (maze_map or ROUTES_MAZE)],
                       continuing_task=False, reset_target=False, **kwargs)
    filtered = gym.wrappers.FilterObservation(env, ["desired_goal", "observation"])
    return gym.wrappers.FlattenObservation(filtered)


def marked_cell(maze_map: Sequence[Sequence[int | str]], mark: str) -> Cell:
    """The one cell of ``maze_map`` marked ``mark`` (``"r"`` or ``"g"``).

    Raises:
        ValueError: if there is not exactly one.
    """
    cells = [(r, c) for r, row in enumerate(maze_map) for c, v in enumerate(row) if v == mark]
    if len(cells) != 1:
        raise ValueError(f"the maze must mark exactly one cell {mark!r}, got {len(cells)}")
    return cells[0]


def cell_centre(cell: Cell, maze_map: Sequence[Sequence[int | str]] = ROUTES_MAZE
                ) -> np.ndarray:
    """The centre (x, y) of ``cell``, m, in PointMaze's frame (the map's centre at 0, 0)."""
    rows, cols = len(maze_map), len(maze_map[0])
    return np.array([(cell[1] + 0.5) * CELL_SIZE - cols * CELL_SIZE / 2,
                     rows * CELL_SIZE / 2 - (cell[0] + 0.5) * CELL_SIZE])


def cell_of(position: np.ndarray, maze_map: Sequence[Sequence[int | str]] = ROUTES_MAZE
            ) -> Cell:
    """The cell holding ``position`` (x, y), m."""
    rows, cols = len(maze_map), len(maze_map[0])
    col = int(np.floor((position[0] + cols * CELL_SIZE / 2) / CELL_SIZE))
    row = int(np.floor((rows * CELL_SIZE / 2 - position[1]) / CELL_SIZE))
    return (min(max(row, 0), rows - 1), min(max(col, 0), cols - 1))


def shortest_routes(maze_map: Sequence[Sequence[int | str]] = ROUTES_MAZE
                    ) -> tuple[tuple[Cell, ...], ...]:
    """Every shortest route of 4-connected open cells from the ``"r"`` cell to the ``"g"`` one.

    Breadth-first distances to the goal, then every path that lowers the distance by one per
    cell, in the order (down, right, up, left) at each branch.

    Returns:
        The routes, each the cells from start to goal inclusive.

    Raises:
        ValueError: if the goal cannot be reached.
    """
    start, goal = marked_cell(maze_map, "r"), marked_cell(maze_map, "g")
    moves = ((1, 0), (0, 1), (-1, 0), (0, -1))

    def neighbours(cell: Cell) -> list[Cell]:
        return [(cell[0] + dr, cell[1] + dc) for dr, dc in moves
                if 0 <= cell[0] + dr < len(maze_map) and 0 <= cell[1] + dc < len(maze_map[0])
                and maze_map[cell[0] + dr][cell[1] + dc] != 1]

    distance = {goal: 0}
    queue = deque([goal])
    while queue:
        cell = queue.popleft()
        for other in neighbours(cell):
            if other not in distance:
                distance[other] = distance[cell] + 1
                queue.append(other)
    if start not in distance:
        raise ValueError("the maze's goal cannot be reached from its start")
    routes: list[tuple[Cell, ...]] = []
    stack: list[tuple[Cell, ...]] = [(start,)]
    while stack:
        route = stack.pop()
        if route[-1] == goal:
            routes.append(route)
            continue
        steps = [n for n in neighbours(route[-1]) if distance.get(n) == distance[route[-1]] - 1]
        stack.extend((*route, n) for n in reversed(steps))
    return tuple(routes)


def route_name(route: Sequence[Cell]) -> str:
    """A route as the map directions of its steps, e.g. ``"RRDDRRDD"`` (R: +x, D: -y)."""
    letters = {(1, 0): "D", (0, 1): "R", (-1, 0): "U", (0, -1): "L"}
    return "".join(letters[(b[0] - a[0], b[1] - a[1])] for a, b in itertools.pairwise(route))


def route_of_path(points: np.ndarray, routes: Sequence[Sequence[Cell]],
                  maze_map: Sequence[Sequence[int | str]] = ROUTES_MAZE) -> int:
    """The route a path took: the one sharing the most cells with the cells it visited.

    Args:
        points: ``(T, 2)`` the ball's positions, m.
        routes: the candidate routes (`shortest_routes`).
        maze_map: the maze.

    Returns:
        The index of the route in ``routes``; -1 when two routes share as many cells with
        the path (it never committed to one of them).
    """
    visited = {cell_of(p, maze_map) for p in np.asarray(points)}
    shared = np.array([len(visited.intersection(route)) for route in routes])
    best = np.flatnonzero(shared == shared.max())
    return int(best[0]) if len(best) == 1 else -1


ROUTES = shortest_routes(ROUTES_MAZE)
ROUTE_NAMES = tuple(route_name(route) for route in ROUTES)
N_ROUTES = len(ROUTES)

__all__ = [
    "ENV_ID",
    "MAX_EPISODE_STEPS",
    "N_ROUTES",
    "ROUTES",
    "ROUTES_MAZE",
    "ROUTE_NAMES",
    "SUCCESS_RADIUS",
    "cell_centre",
    "cell_of",
    "make_env",
    "marked_cell",
    "route_name",
    "route_of_path",
    "shortest_routes",
]
