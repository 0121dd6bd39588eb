"""PointMaze's maze: its routes against counting, its cells against Gymnasium-Robotics' own."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import snnpc.tasks.pointmaze  # noqa: F401  (registers the env)
from snnpc.tasks.pointmaze.maze import (
    ENV_ID,
    ROUTE_NAMES,
    ROUTES,
    ROUTES_MAZE,
    cell_centre,
    cell_of,
    make_env,
    route_of_path,
    shortest_routes,
)


def test_the_maze_has_the_six_lattice_routes():
    """Two rights and two downs along a 3 x 3 lattice of corridors: C(4, 2) = 6 routes."""
    assert len(ROUTES) == math.comb(4, 2) == len(set(ROUTES))
    for route, name in zip(ROUTES, ROUTE_NAMES, strict=True):
        assert len(route) == 9 and route[0] == (1, 1) and route[-1] == (5, 5)
        assert all(ROUTES_MAZE[r][c] != 1 for r, c in route)
        assert sorted(name) == sorted("DDDDRRRR")
        # along the lattice: each turn at a corridor crossing (odd row and column)
        assert all(len(set(name[i:i + 2])) == 1 for i in range(0, 8, 2))


def test_a_maze_with_one_way_has_one_route():
    u_maze = [[1, 1, 1, 1, 1], [1, "r", 0, 0, 1], [1, 1, 1, 0, 1], [1, "g", 0, 0, 1],
              [1, 1, 1, 1, 1]]
    (route,) = shortest_routes(u_maze)
    assert route == ((1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1))
    walled = [[1, 1, 1], [1, "r", 1], [1, 1, 1], [1, "g", 1], [1, 1, 1]]
    with pytest.raises(ValueError, match="cannot be reached"):
        shortest_routes(walled)


def test_cells_are_gymnasium_robotics_own():
    env = gym.make(ENV_ID)
    maze = env.unwrapped.maze
    for r in range(len(ROUTES_MAZE)):
        for c in range(len(ROUTES_MAZE[0])):
            centre = cell_centre((r, c))
            np.testing.assert_allclose(centre, maze.cell_rowcol_to_xy(np.array([r, c])))
            for corner in ([0.49, 0.49], [-0.49, -0.49], [0.49, -0.49], [-0.49, 0.49]):
                assert cell_of(centre + np.array(corner)) == (r, c)
    env.close()


def test_a_path_through_a_route_is_that_route():
    for index, route in enumerate(ROUTES):
        points = np.array([cell_centre(cell) for cell in route])
        assert route_of_path(points, ROUTES) == index
    # the shared first and last cells alone commit to no route
    start_and_goal = np.array([cell_centre(ROUTES[0][0]), cell_centre(ROUTES[0][-1])])
    assert route_of_path(start_and_goal, ROUTES) == -1


@pytest.mark.filterwarnings("ignore:.*infinity:UserWarning")  # PointMaze's unbounded Box
@pytest.mark.filterwarnings("ignore:.*different from the unwrapped:UserWarning")
def test_the_env_passes_gymnasiums_checker_and_flattens_the_goal_and_the_ball():
    check_env(make_env(), skip_render_check=True)  # the flattened env, as gym.make wraps it
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6,) and env.action_space.shape == (2,)
    # goal near the goal cell's centre, ball near the start cell's (+-0.25 m draws)
    assert np.abs(obs[0:2] - cell_centre((5, 5))).max() <= 0.25
    assert np.abs(obs[2:4] - cell_centre((1, 1))).max() <= 0.25
    np.testing.assert_array_equal(obs[4:6], 0.0)
    assert env.spec.max_episode_steps == 300
    env.close()
