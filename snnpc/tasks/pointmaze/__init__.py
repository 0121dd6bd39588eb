"""Farama's PointMaze (Gymnasium-Robotics, MuJoCo) in a maze of six equally short routes.

:mod:`.maze` holds the maze, its routes and the env (registered here as ``PointMazeRoutes-v0``);
:mod:`.demonstrations` makes D4RL-style demonstrations (a planned route, a waypoint
controller, action noise), the route as each trajectory's mode; :mod:`.metrics` scores test
rollouts by success and route entropy. Importing this package registers the env.
"""

import gymnasium as gym

from snnpc.tasks.pointmaze.maze import ENV_ID, MAX_EPISODE_STEPS

if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point="snnpc.tasks.pointmaze.maze:make_env",
                 max_episode_steps=MAX_EPISODE_STEPS)
