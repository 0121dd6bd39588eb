"""Scripted demonstrations recorded into a `gps.DemoDataset`: one episode per demonstrator."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from gps import DemoDataset
from snnpc.imitation.evaluation import EpisodeOutcome

#: A demonstrator's action rule: ``(observation, info) -> (executed, mean)``, both
#: ``(action_dim,)``.
ActionRule = Callable[[np.ndarray, dict[str, Any]], tuple[np.ndarray, np.ndarray]]
#: What starts an episode's demonstrator: ``(first observation, info) -> (its action rule, the
#: covariance of its executed action around its mean (action_dim, action_dim))``.
Start = Callable[[np.ndarray, dict[str, Any]], tuple[ActionRule, np.ndarray]]


def record_demonstrations(env: gym.Env[Any, Any], episodes: Iterable[tuple[int, Start]],
                          state: Callable[[np.ndarray, dict[str, Any]], np.ndarray],
                          outcome: Callable[[dict[str, Any], np.ndarray], EpisodeOutcome],
                          mode_names: Sequence[str], metadata: Mapping[str, Any]
                          ) -> DemoDataset:
    """Roll out one demonstrator per episode in ``env`` and record every step.

    Args:
        env: the task's env (reset once per episode; not closed here).
        episodes: per episode, the seed of its reset and what starts its demonstrator.
        state: the full state ``(n,)`` from an observation and its info (float64).
        outcome: the episode's outcome from its last info and its states ``(T + 1, n)``.
        mode_names: the task's modes' names.
        metadata: the dataset's metadata.

    Returns:
        The dataset: per step the observations, executed and mean actions, the covariance,
        the states (with the final one) and the rewards; per trajectory its index as its
        condition, success, crash reason, mode and the env's outcomes (final observation,
        terminated, truncated).
    """
    record: dict[str, list[Any]] = {name: [] for name in (
        "observations", "actions", "action_means", "action_covariances", "states", "rewards",
        "final_observations", "terminated", "truncated", "success", "crash_reasons", "modes")}
    for reset_seed, start in episodes:
        obs, info = env.reset(seed=reset_seed)
        act, covariance = start(obs, info)
        steps: dict[str, list[np.ndarray]] = {
            "observations": [], "actions": [], "action_means": [], "rewards": [],
            "states": [state(obs, info)]}
        terminated = truncated = False
        while not (terminated or truncated):
            action, mean = act(obs, info)
            steps["observations"].append(obs)
            steps["actions"].append(action)
            steps["action_means"].append(mean)
            obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
            steps["rewards"].append(np.float64(reward))
            steps["states"].append(state(obs, info))
        for name, values in steps.items():
            record[name].append(np.array(values, dtype=float))
        record["action_covariances"].append(
            np.broadcast_to(covariance, (len(steps["actions"]), *covariance.shape)))
        record["final_observations"].append(np.asarray(obs, dtype=float))
        record["terminated"].append(terminated)
        record["truncated"].append(truncated)
        ending = outcome(info, record["states"][-1])
        record["success"].append(ending.success)
        record["crash_reasons"].append(ending.crash_reason)
        record["modes"].append(ending.mode)
    count = len(record["success"])
    return DemoDataset(**{name: record[name] for name in (
        "observations", "actions", "action_means", "action_covariances", "states", "rewards",
        "final_observations", "modes", "crash_reasons")}, mode_names=tuple(mode_names),
        condition_ids=np.arange(count), success=np.array(record["success"], dtype=bool),
        terminated=np.array(record["terminated"], dtype=bool),
        truncated=np.array(record["truncated"], dtype=bool), metadata=dict(metadata))


__all__ = ["ActionRule", "Start", "record_demonstrations"]
