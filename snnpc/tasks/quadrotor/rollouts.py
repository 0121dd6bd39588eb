"""Linear-Gaussian controllers flown in ``QuadrotorObstacle-v0``, one env or many in lockstep.

**Rollouts.** Rollout noise is the controller's own: ``u_t = K_t x_t + k_t + e_t``, ``e_t ~
N(0, Sigma_t)``, ``Sigma_t = temperature * inv(Quu_t)``
(:class:`~snnpc.tasks.quadrotor.DemoSettings`), clipped to the action space ``[-1, 1]``; ``x_t``
is the simulator's state. The controller covers ``horizon`` steps, chosen so that the goal line
is crossed well before (about 130 of 150 steps at the default cruise speed); an episode that
outlives it keeps the last step's gains, offsets and covariance. Episodes end as the env ends
them (goal, crash, or the registered time limit). Each rollout keeps the env's rewards, its
last ``terminated`` / ``truncated`` and the final observation (:class:`DemoRollout`).

:func:`rollout_controller` flies one controller in a single env; :func:`rollout_controllers`
flies the controllers of N vehicles in lockstep in one PyBullet vector env, each rollout the one
:func:`rollout_controller` gives, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from gps import LinearGaussianController
from quadrotor_gym.dynamics import STATE_DIM
from quadrotor_gym.vector_env import QuadrotorVectorEnvBase


@dataclass(frozen=True, eq=False)
class DemoRollout:
    """One episode of a controller in the env; ``T_i`` steps.

    Attributes:
        observations: ``(T_i, obs_dim)`` the env's observation at each step.
        actions: ``(T_i, 4)`` executed (noisy, clipped) actions.
        action_means: ``(T_i, 4)`` the controller's mean ``K_t x_t + k_t`` (not clipped).
        action_covariances: ``(T_i, 4, 4)`` the controller's ``Sigma_t``.
        states: ``(T_i + 1, 12)`` simulator states, including the one after the last step.
        rewards: ``(T_i,)`` the env's reward of each step.
        final_observation: ``(obs_dim,)`` the env's observation after the last step.
        terminated: the env's ``terminated`` of the last step (goal or crash).
        truncated: the env's ``truncated`` of the last step (its time limit).
        success: whether the goal line was crossed.
        side: the env's ``info["side"]`` at the end.
        crash_reason: the env's ``info["crash_reason"]`` (``None``: no crash).
    """

    observations: np.ndarray
    actions: np.ndarray
    action_means: np.ndarray
    action_covariances: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    final_observation: np.ndarray
    terminated: bool
    truncated: bool
    success: bool
    side: str | None
    crash_reason: str | None


class _Episode:
    """A controller's episode as it is flown: each action drawn, each step recorded."""

    def __init__(self, controller: LinearGaussianController, observation: np.ndarray,
                 state: np.ndarray) -> None:
        self.controller = controller
        self.observation = np.asarray(observation, dtype=float)  # the one to act on
        self.observations: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.means: list[np.ndarray] = []
        self.covariances: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.states = [state]

    def act(self, rng: np.random.Generator, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """The next action, ``clip(K_s x_t + k_s + e_t, low, high)``, ``e_t`` from ``rng``."""
        controller = self.controller
        step = min(len(self.actions), controller.horizon - 1)
        mean = controller.mean(step, self.states[-1])
        action = np.clip(mean + controller.chol[step] @ rng.standard_normal(mean.shape[0]),
                         low, high)
        self.observations.append(self.observation)
        self.actions.append(action)
        self.means.append(mean)
        self.covariances.append(controller.covariance[step])
        return action

    def record(self, observation: np.ndarray, reward: float, state: np.ndarray) -> None:
        """What the env returned for the last action."""
        self.observation = np.asarray(observation, dtype=float)
        self.rewards.append(float(reward))
        self.states.append(state)

    def finish(self, terminated: bool, truncated: bool, success: bool, side: str | None,
               crash_reason: str | None) -> DemoRollout:
        """The episode, ended with the env's last ``terminated`` / ``truncated`` and outcome."""
        return DemoRollout(observations=np.array(self.observations),
                           actions=np.array(self.actions), action_means=np.array(self.means),
                           action_covariances=np.array(self.covariances),
                           states=np.array(self.states), rewards=np.array(self.rewards),
                           final_observation=self.observation, terminated=bool(terminated),
                           truncated=bool(truncated), success=bool(success), side=side,
                           crash_reason=crash_reason)


def _action_bounds(action_space: spaces.Space) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"need a Box action space, got {action_space}")
    return action_space.low.astype(float), action_space.high.astype(float)


def rollout_controller(env: gym.Env, controller: LinearGaussianController, x0: np.ndarray,
                       rng: np.random.Generator) -> DemoRollout:
    """Run ``controller`` in ``env`` from state ``x0`` until the episode ends.

    The action at step ``t`` is ``clip(K_s x_t + k_s + e_t, -1, 1)`` with ``s = min(t, T - 1)``
    and ``e_t ~ N(0, Sigma_s)`` drawn from ``rng``; ``x_t`` is ``info["state"]``. The env's
    rewards, its last ``terminated`` / ``truncated`` and the final observation are recorded
    too, so the episode is complete without a replay. `rollout_controllers` flies many in
    lockstep, with the same results.
    """
    low, high = _action_bounds(env.action_space)
    observation, info = env.reset(options={"initial_state": np.asarray(x0, dtype=float)})
    episode = _Episode(controller, observation, info["state"])
    while True:
        observation, reward, terminated, truncated, info = env.step(episode.act(rng, low, high))
        episode.record(observation, float(reward), info["state"])
        if terminated or truncated:
            return episode.finish(terminated, truncated, info["success"], info["side"],
                                  info["crash_reason"])


def rollout_controllers(env: QuadrotorVectorEnvBase, initial_states: np.ndarray,
                        controllers: Sequence[Sequence[LinearGaussianController]],
                        rngs: Sequence[np.random.Generator]) -> list[list[DemoRollout]]:
    """Fly the controllers of N vehicles in lockstep, in one vector env.

    Vehicle ``i`` flies ``controllers[i]`` one after the other, each from
    ``initial_states[i]``, with noise drawn from ``rngs[i]``. In `PyBulletVectorEnv`, which
    flies each vehicle as the single env does, its rollouts are those that `rollout_controller`
    gives for the same controllers, start and generator in the single env, one after the other,
    bit for bit. A vehicle whose rollouts are done waits for the others.

    Args:
        env: a vector env of ``QuadrotorObstacle-v0`` (`quadrotor_gym.vector_env`) with N
            vehicles and ``autoreset_mode="Disabled"``.
        initial_states: ``(N, 12)`` each vehicle's start.
        controllers: N sequences of controllers (a sequence may be empty).
        rngs: N generators, vehicle ``i``'s noise.

    Returns:
        N lists: vehicle ``i``'s rollouts, in the order of ``controllers[i]``.

    Raises:
        ValueError: if ``env`` does not have N vehicles or does not leave finished vehicles
            waiting, or the lengths disagree.
    """
    n = env.num_envs
    initial_states = np.asarray(initial_states, dtype=float)
    if initial_states.shape != (n, STATE_DIM) or len(controllers) != n or len(rngs) != n:
        raise ValueError(f"need ({n}, {STATE_DIM}) initial states and {n} controller sequences "
                         f"and generators for {n} vehicles, got {initial_states.shape}, "
                         f"{len(controllers)} and {len(rngs)}")
    if env.autoreset_mode != AutoresetMode.DISABLED:
        raise ValueError(f"need a vector env with autoreset_mode='Disabled', got "
                         f"{env.autoreset_mode}")
    low, high = _action_bounds(env.single_action_space)
    queues = [list(sequence) for sequence in controllers]
    rollouts: list[list[DemoRollout]] = [[] for _ in range(n)]
    episodes: list[_Episode | None] = [None] * n
    actions = np.zeros((n, low.shape[0]))
    observations, info = env.reset(options={"initial_state": initial_states})  # all of them
    starting = [i for i in range(n) if queues[i]]
    while starting or any(episode is not None for episode in episodes):
        for i in starting:
            episodes[i] = _Episode(queues[i].pop(0), observations[i], info["state"][i])
        flying = [i for i in range(n) if episodes[i] is not None]
        for i in flying:
            actions[i] = cast(_Episode, episodes[i]).act(rngs[i], low, high)
        observations, rewards, terminated, truncated, info = env.step(actions)
        for i in flying:
            episode = cast(_Episode, episodes[i])
            episode.record(observations[i], rewards[i], info["state"][i])
            if terminated[i] or truncated[i]:
                rollouts[i].append(episode.finish(terminated[i], truncated[i], info["success"][i],
                                                  info["side"][i], info["crash_reason"][i]))
                episodes[i] = None
        starting = [i for i in flying if episodes[i] is None and queues[i]]
        if starting:  # their next rollouts start where their first did
            mask = np.zeros(n, dtype=bool)
            mask[starting] = True
            observations, info = env.reset(options={"initial_state": initial_states,
                                                    "reset_mask": mask})
    return rollouts
