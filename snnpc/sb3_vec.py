"""A Gymnasium vector env as a Stable-Baselines3 `VecEnv`.

SB3 2.x trains on its own `VecEnv` API and takes no ``gymnasium.vector.VectorEnv`` (its issue
#1745: "write the wrapper yourself"). The two APIs differ in three ways, which `SB3VecEnv`
bridges:

- Autoreset. Gymnasium's default (``AutoresetMode.NEXT_STEP``) ends an episode on one step
  and resets on the next call to ``step`` (which then ignores the action). SB3 resets in the
  same step: the step that ends an episode returns the next episode's first observation, the
  last one in ``info["terminal_observation"]``. The adapter resets the finished sub-envs at
  once with ``reset(options={"reset_mask": done})``, which Gymnasium's vector envs accept.
- Results. ``done = terminated | truncated``, rewards as float32, and
  ``info["TimeLimit.truncated"] = truncated and not terminated``, as SB3's `DummyVecEnv`.
- Infos. Gymnasium returns one dict of arrays with ``_key`` masks; SB3 a list of per-env
  dicts, which the adapter builds from the masks.

Seeds set with ``seed(s)`` reach the next ``reset`` as ``[s, s + 1, ...]`` (SB3's rule), as a
list of per-env seeds (Gymnasium's); options set with ``set_options`` must be the same for all
sub-envs (a vector env's reset takes one options dict).

A vector env that is one object (the quadrotor's `QuadrotorVectorEnvBase`, any custom
``VectorEnv``) has no per-sub-env attributes: ``get_attr`` gives the vector env's attribute
for every index, and ``set_attr`` and ``env_method`` act on the vector env once and need all
indices. A vector env with per-sub-env access (Gymnasium's ``SyncVectorEnv`` and
``AsyncVectorEnv``: ``get_attr``, ``set_attr`` and ``call``) is queried per sub-env.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)


def split_infos(infos: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """A Gymnasium vector env's infos (a dict of arrays and ``_key`` masks) as per-env dicts.

    Args:
        infos: the vector infos: ``infos[key][i]`` is env ``i``'s value where
            ``infos["_" + key][i]``; nested dicts nest the same way.
        num_envs: number of sub-envs.

    Returns:
        ``num_envs`` dicts, env ``i``'s with the keys its mask marks.
    """
    split: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, values in infos.items():
        if key.startswith("_") and key[1:] in infos:
            continue
        mask = infos.get("_" + key, np.ones(num_envs, dtype=bool))
        if isinstance(values, dict):
            for i, nested in enumerate(split_infos(values, num_envs)):
                if mask[i]:
                    split[i][key] = nested
            continue
        for index in np.flatnonzero(mask).tolist():
            split[index][key] = values[index]
    return split


class SB3VecEnv(VecEnv):
    """Stable-Baselines3 `VecEnv` over a Gymnasium ``VectorEnv`` (see the module docstring).

    Use it as any SB3 VecEnv; SB3's wrappers (``VecMonitor``, ``VecNormalize``, ...) go on top::

        venv = VecMonitor(SB3VecEnv(gym.make_vec("QuadrotorObstacle-v0", num_envs=1024,
                                                 vectorization_mode="vector_entry_point",
                                                 backend="analytic")))
        PPO(SNNPolicy, venv)

    Args:
        env: the vector env, with autoreset mode ``NEXT_STEP`` (Gymnasium's default) or
            ``DISABLED`` (the adapter resets finished sub-envs itself), and observations that
            batch into one array (not ``Dict`` or ``Tuple`` spaces).

    Raises:
        ValueError: for a vector env whose autoreset mode is ``SAME_STEP``, or whose
            observation space is a ``Dict`` or a ``Tuple``.
    """

    def __init__(self, env: VectorEnv) -> None:
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"the vector env's autoreset mode must be NEXT_STEP or DISABLED "
                             f"(SB3VecEnv resets finished sub-envs itself), got {mode}")
        if isinstance(env.single_observation_space, spaces.Dict | spaces.Tuple):
            raise ValueError("SB3VecEnv needs observations that batch into one array, got "
                             f"{env.single_observation_space}")
        self.venv = env
        # Gymnasium's SyncVectorEnv and AsyncVectorEnv reach their sub-envs; VectorEnv does not
        # declare these methods, hence Any.
        self._sub_envs: Any = (env if all(hasattr(env, name) for name in
                                          ("get_attr", "set_attr", "call")) else None)
        self._actions: np.ndarray | None = None
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)

    def reset(self) -> VecEnvObs:
        """Reset every sub-env, with the seeds and options set since the last reset.

        Returns:
            The first observations, batched.

        Raises:
            ValueError: if the options set differ between sub-envs.
        """
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        if any(options != self._options[0] for options in self._options):
            raise ValueError("a vector env's reset takes one options dict for all sub-envs; got "
                             f"{self._options}")
        # A list of per-env seeds, which Gymnasium's vector envs take (VectorEnv's annotation
        # says int only).
        obs, infos = self.venv.reset(seed=cast(Any, seeds), options=self._options[0] or None)
        self.reset_infos = split_infos(infos, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Hold the actions (num_envs, ...) for `step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Step every sub-env and reset those whose episode ended, SB3's way.

        Returns:
            ``(observations, rewards (float32), dones, infos)``: where ``dones[i]``, the
            observation is the next episode's first and ``infos[i]["terminal_observation"]``
            the last one; ``infos[i]["TimeLimit.truncated"]`` for every env.

        Raises:
            RuntimeError: without a preceding `step_async`.
        """
        if self._actions is None:
            raise RuntimeError("call step_async() before step_wait()")
        obs, rewards, terminated, truncated, vector_infos = self.venv.step(self._actions)
        self._actions = None
        dones = np.logical_or(terminated, truncated)
        infos = split_infos(vector_infos, self.num_envs)
        for i, info in enumerate(infos):
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        if dones.any():
            obs = np.array(obs, copy=True)
            for index in np.flatnonzero(dones).tolist():
                infos[index]["terminal_observation"] = obs[index].copy()
            reset_obs, reset_infos = self.venv.reset(options={"reset_mask": dones})
            obs[dones] = reset_obs[dones]
            for i, info in enumerate(split_infos(reset_infos, self.num_envs)):
                if dones[i]:
                    self.reset_infos[i] = info
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        """Close the vector env."""
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of each sub-env ``indices`` (the vector env's own, if it is one object).

        Raises:
            AttributeError: if there is no such attribute.
        """
        targets = list(self._get_indices(indices))
        if self._sub_envs is not None:
            values = self._sub_envs.get_attr(attr_name)
            return [values[i] for i in targets]
        return [getattr(self.venv, attr_name)] * len(targets)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute in sub-envs ``indices`` (all of them, if the vector env is one).

        Raises:
            ValueError: for a subset of the sub-envs of a vector env that is one object.
        """
        targets = list(self._get_indices(indices))
        if self._sub_envs is not None:
            values = list(self._sub_envs.get_attr(attr_name))
            for i in targets:
                values[i] = value
            self._sub_envs.set_attr(attr_name, values)
            return
        self._require_all(targets, "set_attr")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of sub-envs ``indices`` (of the vector env once, if it is one object).

        Returns:
            The results, one per index (the one result repeated for a vector env that is one
            object).

        Raises:
            ValueError: for a subset of the sub-envs of a vector env that is one object, or a
                subset of the sub-envs of a ``SyncVectorEnv`` (its ``call`` calls them all).
        """
        targets = list(self._get_indices(indices))
        self._require_all(targets, "env_method")
        if self._sub_envs is not None:
            return list(self._sub_envs.call(method_name, *method_args, **method_kwargs))
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result] * len(targets)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        """Whether sub-envs ``indices`` are wrapped in ``wrapper_class``.

        Gymnasium's ``SyncVectorEnv`` keeps its sub-envs in ``envs``; for a vector env without
        reachable sub-envs (one object, or ``AsyncVectorEnv``'s processes): False.
        """
        targets = list(self._get_indices(indices))
        envs: Sequence[gym.Env] | None = getattr(self.venv, "envs", None)
        if envs is None:
            return [False] * len(targets)
        return [is_wrapped(envs[i], wrapper_class) for i in targets]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """The sub-envs' frames, as the vector env's ``render`` returns them."""
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else [cast(np.ndarray, frame)
                                                              for frame in frames]

    def _require_all(self, targets: list[int], method: str) -> None:
        if sorted(targets) != list(range(self.num_envs)):
            raise ValueError(f"{method} acts on the whole vector env: pass indices=None, got "
                             f"{targets}")
