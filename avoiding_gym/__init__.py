"""D3IL's Avoiding task as a Gymnasium environment (numpy only).

Importing this package registers ``Avoiding-v0``; ``gym.make("avoiding_gym:Avoiding-v0")``
imports it on demand.
"""

from gymnasium.envs.registration import register, registry

from avoiding_gym.avoiding_env import (
    GOAL_Y,
    N_MODES,
    OBSTACLES,
    ROD_RADIUS,
    ROW_OBSTACLE_RADIUS,
    ROW_OBSTACLE_X,
    ROW_Y,
    START_POSITION,
    AvoidingEnv,
    mode_gaps,
    mode_index,
)

__all__ = ["ENV_ID", "GOAL_Y", "MAX_EPISODE_STEPS", "N_MODES", "OBSTACLES", "ROD_RADIUS",
           "ROW_OBSTACLE_RADIUS", "ROW_OBSTACLE_X", "ROW_Y", "START_POSITION", "AvoidingEnv",
           "mode_gaps", "mode_index"]

ENV_ID = "Avoiding-v0"
MAX_EPISODE_STEPS = 150  # D3IL's registration of avoiding-v0

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="avoiding_gym.avoiding_env:AvoidingEnv",
             max_episode_steps=MAX_EPISODE_STEPS)
