"""Gymnasium environments for quadrotor obstacle avoidance on PyBullet.

Importing this package registers ``QuadrotorObstacle-v0``; ``gym.make(
"quadrotor_gym:QuadrotorObstacle-v0")`` imports it on demand. ``gym.make_vec(
"QuadrotorObstacle-v0", num_envs=N)`` makes N vehicles in one PyBullet world
(`quadrotor_gym.vector_env`), or with ``backend="analytic"`` the analytic twin; the registered
``vector_entry_point`` is `quadrotor_gym.vector_entry`.
"""

from gymnasium.envs.registration import register, registry

from quadrotor_gym.dynamics import QuadrotorDynamics
from quadrotor_gym.obstacle_env import QuadrotorObstacleEnv
from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.params import IRIS, QuadrotorParams

__all__ = ["IRIS", "AttitudeController", "QuadrotorDynamics", "QuadrotorObstacleEnv",
           "QuadrotorParams", "VelocityController"]

MAX_EPISODE_STEPS = 300

if "QuadrotorObstacle-v0" not in registry:
    register(
        id="QuadrotorObstacle-v0",
        entry_point="quadrotor_gym.obstacle_env:QuadrotorObstacleEnv",
        vector_entry_point="quadrotor_gym.vector_entry:make_vector_env",
        max_episode_steps=MAX_EPISODE_STEPS,
    )
