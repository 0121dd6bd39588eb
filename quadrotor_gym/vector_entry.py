"""The ``vector_entry_point`` of ``QuadrotorObstacle-v0``: a vector env of either backend.

``gym.make_vec("QuadrotorObstacle-v0", num_envs=N, vectorization_mode="vector_entry_point",
backend=...)`` lands here: ``"pybullet"`` gives `quadrotor_gym.vector_env.PyBulletVectorEnv`,
``"analytic"`` the twin, `quadrotor_gym.analytic_twin.AnalyticVectorEnv`. Both share
`quadrotor_gym.vector_env.QuadrotorVectorEnvBase`; this module, which knows both, keeps the
two backend modules from importing each other.
"""

from __future__ import annotations

from typing import Any

from quadrotor_gym.analytic_twin import AnalyticVectorEnv
from quadrotor_gym.vector_env import PyBulletVectorEnv, QuadrotorVectorEnvBase

BACKENDS = ("pybullet", "analytic")


def make_vector_env(num_envs: int, backend: str = "pybullet",
                    **kwargs: Any) -> QuadrotorVectorEnvBase:
    """The ``vector_entry_point`` of ``QuadrotorObstacle-v0``: N vehicles as one `VectorEnv`.

    ``gym.make_vec("QuadrotorObstacle-v0", num_envs=N, vectorization_mode="vector_entry_point",
    **kwargs)`` calls it with the registered ``max_episode_steps`` (300) unless ``kwargs`` names
    one.

    Args:
        num_envs: the number of vehicles, an integer >= 1.
        backend: ``"pybullet"`` (`PyBulletVectorEnv`) or ``"analytic"``
            (`AnalyticVectorEnv`).
        **kwargs: ``max_episode_steps`` and the arguments of `QuadrotorObstacleEnv`.

    Returns:
        The vector env.

    Raises:
        ValueError: for an unknown backend, and whatever the backend's constructor raises.
    """
    if backend == "pybullet":
        return PyBulletVectorEnv(num_envs, **kwargs)
    if backend == "analytic":
        return AnalyticVectorEnv(num_envs, **kwargs)
    raise ValueError(f"unknown backend {backend!r}: expected one of {BACKENDS}")
