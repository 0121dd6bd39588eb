"""The demonstrations as a Minari dataset, for offline RL (``snnpc export minari``).

:func:`export_minari` writes a :class:`gps.DemoDataset` with outcomes (collected by this
version of ``snnpc``) through Minari's own ``minari.create_dataset_from_buffers``, one
``EpisodeBuffer`` per trajectory, without replaying anything. Episode ``i`` of ``T_i`` steps
holds:

- ``observations`` ``(T_i + 1, obs_dim)``: the recorded observations, then the final one, in the
  observation space's dtype (float32 for ``QuadrotorObstacle-v0``, which the env produced them
  in, so exactly);
- ``actions`` ``(T_i, m)`` float64: the executed actions exactly (the dataset's action space is
  the env's box in float64, so that a replay flies the very same actions);
- ``rewards`` ``(T_i,)``, ``terminations`` and ``truncations`` ``(T_i,)``: the env's, False
  before the last step;
- ``infos``, each ``T_i + 1`` rows like the observations: ``state`` ``(T_i + 1, n)`` (the full
  simulator state, ``info["state"]``), and the demonstrating controller's ``action_mean``
  ``(T_i + 1, m)`` and ``action_covariance`` ``(T_i + 1, m, m)``, whose last row is NaN (no
  action follows the final observation);
- reset ``options`` ``{"initial_state": states[i][0]}``: the start state, which
  ``QuadrotorObstacleEnv.reset(options=...)`` restores exactly, as the collection did.

The env spec (and eval env spec) is the dataset's env id made with its env kwargs (``env_id``
and ``env_kwargs`` in its metadata), so ``recover_environment()`` rebuilds that env; the
dataset's own metadata is kept in Minari's metadata under ``snnpc_demonstrations``.

Minari keeps its datasets under ``$MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``), one
folder per id.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import minari  # type: ignore[import-untyped]
import numpy as np
from gymnasium import spaces
from minari.data_collector import EpisodeBuffer  # type: ignore[import-untyped]
from minari.dataset.minari_dataset import parse_dataset_id  # type: ignore[import-untyped]
from minari.storage import get_dataset_path  # type: ignore[import-untyped]

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from gps import DemoDataset


class MinariExportError(ValueError):
    """A dataset cannot be exported: no outcomes, or no env that matches its data."""


def minari_dataset_path(dataset_id: str) -> Path:
    """The folder Minari keeps the dataset ``dataset_id`` in (under its datasets root).

    Raises:
        ValueError: ``dataset_id`` is not of Minari's form ``(namespace/)name-vN``.
    """
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # TypeError: no "-vN" (minari 0.5.4 calls int(None))
        raise ValueError(f"dataset id {dataset_id!r} is not of Minari's form "
                         f"(namespace/)name-vN, e.g. 'quadrotor/ilqg-v0'") from None
    return Path(get_dataset_path(dataset_id))


def _env(demos: DemoDataset, final_observations: np.ndarray
         ) -> tuple[gym.Env, spaces.Box, spaces.Box]:
    """The dataset's env, made from the env id and kwargs of its metadata and checked against it.

    Args:
        demos: the dataset.
        final_observations: its final observations, ``(N, obs_dim)``.

    Returns:
        The env, its observation space and its action space.

    Raises:
        MinariExportError: no env id, an env that cannot be made with those kwargs, or one
            whose spaces do not hold the dataset's observations and actions.
    """
    metadata = demos.metadata
    env_id, env_kwargs = metadata.get("env_id"), metadata.get("env_kwargs", {})
    if not isinstance(env_id, str) or not isinstance(env_kwargs, dict):
        raise MinariExportError("the dataset's metadata must name its env: 'env_id' (a str) and "
                                "'env_kwargs' (a dict), as collect_demonstrations records them")
    try:
        env = gym.make(env_id, **env_kwargs)
    except Exception as error:  # gym.make raises whatever the env's constructor raises
        raise MinariExportError(f"cannot make the dataset's env {env_id} with its env kwargs "
                                f"{env_kwargs}: {type(error).__name__}: {error}") from error
    observation_space, action_space = env.observation_space, env.action_space
    problem = None
    if not (isinstance(observation_space, spaces.Box)
            and observation_space.shape == (demos.obs_dim,)):
        problem = (f"observation space {type(observation_space).__name__}"
                   f"{observation_space.shape}, but the dataset's observations have "
                   f"{demos.obs_dim} entries")
    elif not (isinstance(action_space, spaces.Box) and action_space.shape == (demos.action_dim,)):
        problem = (f"action space {type(action_space).__name__}{action_space.shape}, but the "
                   f"dataset's actions have {demos.action_dim} entries")
    else:
        observations = np.concatenate([*demos.observations, final_observations])
        actions = np.concatenate(demos.actions)
        if not np.array_equal(observations.astype(observation_space.dtype), observations):
            problem = f"{observation_space.dtype} observations, which cannot hold the recorded ones"
        elif np.any(observations < observation_space.low) or np.any(
                observations > observation_space.high):
            problem = "an observation space that some recorded observations lie outside"
        elif np.any(actions < action_space.low) or np.any(actions > action_space.high):
            problem = "an action space that some recorded actions lie outside"
    if problem is not None:
        env.close()
        raise MinariExportError(f"{env_id} with env kwargs {env_kwargs} has {problem}: it is not "
                                f"the env the dataset was collected in")
    assert isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)
    return env, observation_space, action_space


def _episode(demos: DemoDataset, i: int, dtype: np.dtype[Any]) -> EpisodeBuffer:
    """Trajectory ``i`` of ``demos`` (which has outcomes) as a Minari episode buffer."""
    assert demos.rewards is not None and demos.final_observations is not None
    assert demos.terminated is not None and demos.truncated is not None
    steps = int(demos.lengths[i])
    last = np.zeros(steps, dtype=bool)
    last[-1] = True
    m = demos.action_dim
    return EpisodeBuffer(
        id=i,
        options={"initial_state": demos.states[i][0].copy()},
        observations=np.concatenate([demos.observations[i],
                                     demos.final_observations[i][None]]).astype(dtype),
        actions=demos.actions[i].copy(),
        rewards=demos.rewards[i].copy(),
        terminations=last & demos.terminated[i],
        truncations=last & demos.truncated[i],
        infos={"state": demos.states[i].copy(),
               "action_mean": np.concatenate([demos.action_means[i], np.full((1, m), np.nan)]),
               "action_covariance": np.concatenate([demos.action_covariances[i],
                                                    np.full((1, m, m), np.nan)])},
    )


def export_minari(demos: DemoDataset, dataset_id: str, *, force: bool = False,
                  author: str | None = None, author_email: str | None = None,
                  code_permalink: str | None = None, description: str | None = None
                  ) -> minari.MinariDataset:
    """Write ``demos`` as the Minari dataset ``dataset_id`` (see the module docstring).

    Args:
        demos: a dataset with outcomes (``has_outcomes``), whose metadata names its env
            (``env_id``, ``env_kwargs``), as from ``collect_demonstrations``.
        dataset_id: Minari's id, ``(namespace/)name-vN``, e.g. ``"quadrotor/ilqg-v0"``.
        force: replace an existing dataset of that id. It is deleted only once ``demos`` has
            passed every check, just before the new one is written.
        author: the dataset's author(s), for Minari's metadata.
        author_email: the author's contact, for Minari's metadata.
        code_permalink: a link to the versioned code that made it, for Minari's metadata.
        description: a description; by default one that names the env, the counts and infos.

    Returns:
        The new ``minari.MinariDataset``, as ``minari.load_dataset(dataset_id)`` loads it.

    Raises:
        ValueError: a malformed ``dataset_id``.
        FileExistsError: a dataset of that id exists and ``force`` is False.
        MinariExportError: ``demos`` has no outcomes (a file of format version 1: recollect
            it), names no env, or its env cannot be made or does not hold its data.
    """
    path = minari_dataset_path(dataset_id)
    if path.exists() and not force:
        raise FileExistsError(f"a Minari dataset {dataset_id!r} exists at {path}; pass "
                              f"force=True (--force) to replace it, or choose another id")
    if demos.final_observations is None:
        raise MinariExportError(
            "the dataset has no rewards, terminations, truncations or final observations (a "
            "DemoDataset file of format version 1, from before they were recorded, or a "
            "dataset built without them): recollect the demonstrations with this version "
            "(`snnpc demos`, or a new run folder) to export them")
    env, observation_space, action_space = _env(demos, demos.final_observations)
    try:
        buffers = [_episode(demos, i, observation_space.dtype) for i in range(len(demos))]
        metadata = demos.metadata
        if description is None:
            description = (
                f"{len(demos)} iLQG demonstrations ({demos.num_transitions} steps) in "
                f"{metadata['env_id']} with env kwargs {metadata.get('env_kwargs', {})}, "
                f"exported by snnpc from a gps.DemoDataset. "
                f"infos: state (the simulator state), action_mean and action_covariance (the "
                f"linear-Gaussian controller's; NaN at the final observation). Reset options: "
                f"initial_state.")
        if path.exists():
            shutil.rmtree(path)
        try:
            dataset = minari.create_dataset_from_buffers(
                dataset_id, buffers, env=env, eval_env=env.spec, algorithm_name="iLQG",
                author=author, author_email=author_email, code_permalink=code_permalink,
                description=description, observation_space=observation_space,
                action_space=spaces.Box(action_space.low.astype(np.float64),
                                        action_space.high.astype(np.float64),
                                        dtype=np.float64))
            dataset.storage.update_metadata({"snnpc_demonstrations": metadata})
        except BaseException:
            shutil.rmtree(path, ignore_errors=True)  # no half-written dataset under the id
            raise
    finally:
        env.close()
    return dataset
