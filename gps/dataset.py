"""Demonstration datasets: per-trajectory arrays of variable length, saved as one versioned file.

A trajectory ``i`` of ``T_i`` steps holds, per step ``t < T_i``: the observation the policy sees,
the executed (noisy) action, the demonstrating controller's mean action and covariance (the
supervised targets), and the full state ``x_t``; plus the state after the last action, so
``states[i]`` has ``T_i + 1`` rows. Per trajectory it holds a condition id, a mode, a success
flag and a crash reason.

A *mode* labels the way a trajectory solved its task, in the terms of the system that made it
(the side on which a vehicle passed an obstacle, the gaps a path took): the dataset's
``mode_names`` name modes ``0 .. K - 1``, and each trajectory's mode is one of these indices, or
``-1`` where no mode was recorded. The dataset knows no system: the names are the caller's.

It may also hold the env's *outcomes* of each rollout, all four or none: the reward of every
step, whether the last step terminated and whether it truncated the episode, and the final
observation (the one after the last action). With them the dataset is a complete record of
the episodes (e.g. for offline RL, `snnpc export minari`); nothing trained on it reads them.

The file format (version 3; versions 1 and 2 still load) is described in :mod:`gps.dataset_file`.
"""

from __future__ import annotations

import copy
import json
import numbers
import os
from collections.abc import Sequence, Sized
from typing import Any, Generic, TypeVar, overload

import numpy as np

from gps.checks import finite_array
from gps.dataset_file import (
    FORMAT_NAME,
    NO_MODE,
    OUTCOMES,
    STEP_ARRAYS,
    DatasetFormatError,
    dataset_arguments,
    read_archive,
    write_archive,
)
from gps.dataset_file import FORMAT_VERSION as FORMAT_VERSION
from gps.dataset_file import LEGACY_MODE_NAMES as LEGACY_MODE_NAMES

T = TypeVar("T")
_Arrays = tuple[np.ndarray, ...]  # one array per trajectory


class _Stored(Generic[T]):
    """A read-only attribute of a `DemoDataset`: the value it holds as ``_<name>``.

    Args:
        doc: the attribute's docstring.
    """

    def __init__(self, doc: str) -> None:
        self.__doc__ = doc
        self._name = self._private = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self._name, self._private = name, "_" + name

    @overload
    def __get__(self, instance: None, owner: type | None = None) -> _Stored[T]: ...

    @overload
    def __get__(self, instance: object, owner: type | None = None) -> T: ...

    def __get__(self, instance: object | None, owner: type | None = None) -> T | _Stored[T]:
        return self if instance is None else getattr(instance, self._private)

    def __set__(self, instance: object, value: object) -> None:
        raise AttributeError(f"{self._name} of a DemoDataset is read-only")


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _normalized_metadata(metadata: dict[str, Any] | None) -> dict[str, Any]:
    if metadata is None:
        return {}
    if not isinstance(metadata, dict):
        raise ValueError(f"metadata must be a dict, got {type(metadata).__name__}")
    try:
        return json.loads(json.dumps(metadata, default=_json_default, allow_nan=False))
    except (TypeError, ValueError) as error:
        raise ValueError(f"metadata must be JSON-serializable: {error}") from None


def _check_counts(count: int, per_trajectory: dict[str, Sized | None],
                  outcomes: dict[str, Sized | None]) -> None:
    """Raise ``ValueError`` unless the outcomes come all or none and every argument has N entries.

    The arguments given (not None) are checked in order, ``per_trajectory``'s first.
    """
    given = [name for name, values in outcomes.items() if values is not None]
    if given and len(given) != len(outcomes):
        raise ValueError(f"the outcomes {', '.join(OUTCOMES)} come together: give all or "
                         f"none, got only {', '.join(given)}")
    for name, values in {**per_trajectory, **outcomes}.items():
        if values is not None and len(values) != count:
            raise ValueError(f"{name} has {len(values)} entries but observations has "
                             f"{count} trajectories")


class DemoDataset:
    """Demonstration trajectories for supervised policy training (immutable).

    Args:
        observations: per trajectory, shape ``(T_i, obs_dim)``.
        actions: executed actions, per trajectory ``(T_i, m)``.
        action_means: the controller's mean actions, per trajectory ``(T_i, m)``.
        action_covariances: the controller's action covariances, per trajectory
            ``(T_i, m, m)``, symmetric positive definite.
        states: full states, per trajectory ``(T_i + 1, n)`` (including the final state).
        condition_ids: initial-condition index of each trajectory, ``N`` integers.
        success: whether each trajectory succeeded, ``N`` booleans.
        modes: each trajectory's mode, ``N`` integers: an index into ``mode_names``, or ``-1``
            (`NO_MODE`) where none was recorded; default all ``-1``.
        mode_names: the names of modes ``0 .. K - 1``, ``K`` distinct non-empty strings;
            default none (``K = 0``).
        crash_reasons: a string or ``None`` per trajectory; default all ``None``.
        metadata: JSON-serializable dict (env id and kwargs, seeds, cost weights, ...); numpy
            scalars and arrays are stored as JSON numbers and lists.
        rewards: the env's reward of each step, per trajectory ``(T_i,)``; an outcome.
        final_observations: the observation after the last action, per trajectory
            ``(obs_dim,)``; an outcome.
        terminated: whether the last step terminated the episode, ``N`` booleans; an outcome.
        truncated: whether the last step truncated the episode (e.g. a time limit), ``N``
            booleans; an outcome. Both flags may be True; both False is an episode cut short.

    The four outcomes come together: give all of them or none (then ``has_outcomes`` is False).

    Raises:
        ValueError: an argument of the wrong length, shape or type, a non-finite value, a
            covariance that is not symmetric positive definite, only some outcomes, a mode that
            is not an integer in ``[-1, K)``, or mode names that are empty or repeated.
    """

    def __init__(self, observations: Sequence[np.ndarray], actions: Sequence[np.ndarray],
                 action_means: Sequence[np.ndarray], action_covariances: Sequence[np.ndarray],
                 states: Sequence[np.ndarray], condition_ids: Sequence[int] | np.ndarray,
                 success: Sequence[bool] | np.ndarray,
                 modes: Sequence[int] | np.ndarray | None = None,
                 mode_names: Sequence[str] = (),
                 crash_reasons: Sequence[str | None] | None = None,
                 metadata: dict[str, Any] | None = None,
                 rewards: Sequence[np.ndarray] | None = None,
                 final_observations: Sequence[np.ndarray] | np.ndarray | None = None,
                 terminated: Sequence[bool] | np.ndarray | None = None,
                 truncated: Sequence[bool] | np.ndarray | None = None) -> None:
        count = len(observations)
        if count == 0:
            raise ValueError("a DemoDataset needs at least one trajectory")
        outcomes: dict[str, Sized | None] = {
            "rewards": rewards, "final_observations": final_observations,
            "terminated": terminated, "truncated": truncated}
        per_trajectory: dict[str, Sized | None] = {
            "actions": actions, "action_means": action_means,
            "action_covariances": action_covariances, "states": states,
            "condition_ids": condition_ids, "success": success, "modes": modes,
            "crash_reasons": crash_reasons}
        _check_counts(count, per_trajectory, outcomes)
        obs, acts, means, covs, xs, step_rewards, finals = self._checked_trajectories(
            observations, actions, action_means, action_covariances, states, rewards,
            final_observations)
        self._observations = self._frozen(obs)
        self._actions = self._frozen(acts)
        self._action_means = self._frozen(means)
        self._action_covariances = self._frozen(covs)
        self._states = self._frozen(xs)
        self._condition_ids = self._integers(condition_ids)
        self._success = self._booleans(success, "success")
        self._rewards: tuple[np.ndarray, ...] | None = None
        self._final_observations: np.ndarray | None = None
        self._terminated: np.ndarray | None = None
        self._truncated: np.ndarray | None = None
        if terminated is not None and truncated is not None:
            self._rewards = self._frozen(step_rewards)
            (self._final_observations,) = self._frozen([np.stack(finals)])
            self._terminated = self._booleans(terminated, "terminated")
            self._truncated = self._booleans(truncated, "truncated")
        self._mode_names = self._names(mode_names)
        self._modes = self._mode_indices(modes, count, self._mode_names)
        self._crash_reasons = tuple([None] * count if crash_reasons is None else crash_reasons)
        for i, crash in enumerate(self._crash_reasons):
            if crash is not None and not isinstance(crash, str):
                raise ValueError(f"crash_reasons[{i}] must be a string or None, got {crash!r}")
        self._metadata = _normalized_metadata(metadata)

    @classmethod
    def _checked_trajectories(
            cls, observations: Sequence[np.ndarray], actions: Sequence[np.ndarray],
            action_means: Sequence[np.ndarray], action_covariances: Sequence[np.ndarray],
            states: Sequence[np.ndarray], rewards: Sequence[np.ndarray] | None,
            final_observations: Sequence[np.ndarray] | np.ndarray | None,
    ) -> tuple[list[np.ndarray], ...]:
        """Every trajectory's arrays, checked one trajectory at a time.

        Returns:
            Lists of the float arrays of each trajectory: observations ``(T_i, obs_dim)``,
            actions and mean actions ``(T_i, m)``, symmetrized covariances ``(T_i, m, m)``,
            states ``(T_i + 1, n)``, and (empty without outcomes) rewards ``(T_i,)`` and
            final observations ``(obs_dim,)``.
        """
        obs: list[np.ndarray] = []
        acts: list[np.ndarray] = []
        means: list[np.ndarray] = []
        covs: list[np.ndarray] = []
        xs: list[np.ndarray] = []
        step_rewards: list[np.ndarray] = []
        finals: list[np.ndarray] = []
        for i in range(len(observations)):
            o = finite_array(observations[i], f"observations[{i}]", (None, None))
            steps = o.shape[0]
            if steps == 0 or o.shape[1] == 0:
                raise ValueError(f"observations[{i}] must have shape (T_i, obs_dim) with T_i, "
                                 f"obs_dim >= 1, got {o.shape}")
            dims = (o.shape[1], None, None) if i == 0 else (obs[0].shape[1], acts[0].shape[1],
                                                             xs[0].shape[1])
            if o.shape[1] != dims[0]:
                raise ValueError(f"observations[{i}] has obs_dim {o.shape[1]}, trajectory 0 has "
                                 f"{dims[0]}")
            a = finite_array(actions[i], f"actions[{i}]", (steps, dims[1]))
            acts.append(a)
            means.append(finite_array(action_means[i], f"action_means[{i}]",
                                      (steps, a.shape[1])))
            covs.append(cls._covariances(action_covariances[i], i, steps, a.shape[1]))
            xs.append(finite_array(states[i], f"states[{i}] (T_i + 1 rows)",
                                   (steps + 1, dims[2])))
            obs.append(o)
            if rewards is not None and final_observations is not None:
                step_rewards.append(finite_array(rewards[i], f"rewards[{i}]", (steps,)))
                finals.append(finite_array(final_observations[i], f"final_observations[{i}]",
                                           (o.shape[1],)))
        return obs, acts, means, covs, xs, step_rewards, finals

    @staticmethod
    def _covariances(value: np.ndarray, i: int, steps: int, m: int) -> np.ndarray:
        cov = finite_array(value, f"action_covariances[{i}]", (steps, m, m))
        if not np.allclose(cov, np.swapaxes(cov, 1, 2), rtol=1e-10,
                           atol=1e-12 * max(float(np.abs(cov).max()), 1e-300)):
            raise ValueError(f"action_covariances[{i}] must be symmetric")
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise ValueError(f"action_covariances[{i}] must be positive definite at every step"
                             ) from None
        return cov

    @staticmethod
    def _frozen(arrays: list[np.ndarray]) -> tuple[np.ndarray, ...]:
        for array in arrays:
            array.setflags(write=False)
        return tuple(arrays)

    @staticmethod
    def _integers(values: Sequence[int] | np.ndarray) -> np.ndarray:
        array = np.asarray(values)
        if array.ndim != 1 or not np.issubdtype(array.dtype, np.integer):
            raise ValueError(f"condition_ids must be a sequence of integers, got dtype "
                             f"{array.dtype} and shape {array.shape}")
        array = array.astype(np.int64)
        array.setflags(write=False)
        return array

    @staticmethod
    def _names(names: Sequence[str]) -> tuple[str, ...]:
        """``names`` as a tuple, checked: distinct non-empty strings."""
        if isinstance(names, str) or not isinstance(names, Sequence):
            raise ValueError(f"mode_names must be a sequence of strings, got {names!r}")
        for i, name in enumerate(names):
            if not isinstance(name, str) or not name:
                raise ValueError(f"mode_names[{i}] must be a non-empty string, got {name!r}")
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise ValueError(f"mode_names must be distinct, got {repeated} more than once in "
                             f"{tuple(names)!r}")
        return tuple(names)

    @staticmethod
    def _mode_indices(values: Sequence[int] | np.ndarray | None, count: int,
                      names: tuple[str, ...]) -> np.ndarray:
        """``values`` (default all `NO_MODE`) as a read-only ``(N,)`` int64 array, checked."""
        if values is None:
            array = np.full(count, NO_MODE, dtype=np.int64)
        else:
            for i, mode in enumerate(values):
                # bool is an int: True must not pass for mode 1.
                integral = isinstance(mode, numbers.Integral) and not isinstance(mode, bool)
                if not integral or not NO_MODE <= int(mode) < len(names):
                    raise ValueError(f"modes[{i}] must be an integer from {NO_MODE} (no mode) to "
                                     f"{len(names) - 1} (len(mode_names) - 1), got {mode!r}")
            array = np.array([int(mode) for mode in values], dtype=np.int64)
        array.setflags(write=False)
        return array

    @staticmethod
    def _booleans(values: Sequence[bool] | np.ndarray, name: str) -> np.ndarray:
        array = np.asarray(values)
        if array.ndim != 1 or array.dtype != np.bool_:
            raise ValueError(f"{name} must be a sequence of booleans, got dtype {array.dtype} "
                             f"and shape {array.shape}")
        array = array.copy()
        array.setflags(write=False)
        return array

    # ----------------------------------------------------------------- contents
    observations: _Stored[_Arrays] = _Stored("Per trajectory ``(T_i, obs_dim)``.")
    actions: _Stored[_Arrays] = _Stored("Executed actions, per trajectory ``(T_i, m)``.")
    action_means: _Stored[_Arrays] = _Stored("Controller mean actions, per trajectory "
                                             "``(T_i, m)``.")
    action_covariances: _Stored[_Arrays] = _Stored("Controller action covariances, per "
                                                   "trajectory ``(T_i, m, m)``.")
    states: _Stored[_Arrays] = _Stored("Full states, per trajectory ``(T_i + 1, n)``.")
    condition_ids: _Stored[np.ndarray] = _Stored("``(N,)`` int64.")
    success: _Stored[np.ndarray] = _Stored("``(N,)`` bool.")
    modes: _Stored[np.ndarray] = _Stored("Each trajectory's mode, ``(N,)`` int64 (read-only): "
                                         "an index into `mode_names`, or -1.")
    mode_names: _Stored[tuple[str, ...]] = _Stored("The names of modes ``0 .. K - 1``, ``(K,)``.")
    crash_reasons: _Stored[tuple[str | None, ...]] = _Stored("Crash reason (or ``None``) per "
                                                             "trajectory.")
    # The outcomes, each ``None`` without them.
    rewards: _Stored[_Arrays | None] = _Stored("The env's reward of each step, per trajectory "
                                               "``(T_i,)``; ``None`` without outcomes.")
    final_observations: _Stored[np.ndarray | None] = _Stored(
        "The observation after each trajectory's last action, ``(N, obs_dim)``, or ``None``.")
    terminated: _Stored[np.ndarray | None] = _Stored(
        "Whether each trajectory's last step terminated it, ``(N,)`` bool, or ``None``.")
    truncated: _Stored[np.ndarray | None] = _Stored(
        "Whether each trajectory's last step truncated it, ``(N,)`` bool, or ``None``.")

    def __len__(self) -> int:
        """Number of trajectories."""
        return len(self._observations)

    @property
    def mode_labels(self) -> tuple[str | None, ...]:
        """Each trajectory's mode by name, ``(N,)``: ``mode_names[mode]``, or ``None`` for -1."""
        return tuple(None if mode == NO_MODE else self._mode_names[mode]
                     for mode in self._modes.tolist())

    @property
    def metadata(self) -> dict[str, Any]:
        """A copy of the metadata dict."""
        return copy.deepcopy(self._metadata)

    @property
    def has_outcomes(self) -> bool:
        """Whether the dataset holds the outcomes (rewards, flags, final observations)."""
        return self._rewards is not None

    @property
    def lengths(self) -> np.ndarray:
        """``T_i`` per trajectory, ``(N,)`` int64."""
        return np.array([o.shape[0] for o in self._observations], dtype=np.int64)

    @property
    def num_transitions(self) -> int:
        """``sum_i T_i``."""
        return int(self.lengths.sum())

    @property
    def obs_dim(self) -> int:
        """Observation length ``obs_dim``, the width of every ``observations`` array."""
        return self._observations[0].shape[1]

    @property
    def action_dim(self) -> int:
        """Action length ``m``, the width of every ``actions`` array."""
        return self._actions[0].shape[1]

    @property
    def state_dim(self) -> int:
        """State length ``n``, the width of every ``states`` array."""
        return self._states[0].shape[1]

    def transitions(self) -> dict[str, np.ndarray]:
        """All steps of all trajectories as flat arrays, ``S = sum_i T_i`` rows.

        Returns:
            ``observations (S, obs_dim)``, ``actions (S, m)``, ``action_means (S, m)``,
            ``action_covariances (S, m, m)``, ``action_precisions (S, m, m)`` (their inverses,
            the weights of the supervised loss), ``states (S, n)`` (the state each action was
            taken in), ``trajectory_index (S,)`` and ``time_index (S,)`` (int64).
        """
        lengths = self.lengths
        covariances = np.concatenate(self._action_covariances)
        precisions = np.linalg.inv(covariances)
        return {
            "observations": np.concatenate(self._observations),
            "actions": np.concatenate(self._actions),
            "action_means": np.concatenate(self._action_means),
            "action_covariances": covariances,
            "action_precisions": 0.5 * (precisions + np.swapaxes(precisions, 1, 2)),
            "states": np.concatenate([x[:-1] for x in self._states]),
            "trajectory_index": np.repeat(np.arange(len(self), dtype=np.int64), lengths),
            "time_index": np.concatenate([np.arange(t, dtype=np.int64) for t in lengths]),
        }

    # ---------------------------------------------------------- combining
    def subset(self, indices: Sequence[int] | np.ndarray) -> DemoDataset:
        """The trajectories at ``indices`` (in that order), with the same metadata."""
        index = np.asarray(indices)
        if (index.ndim != 1 or index.size == 0 or not np.issubdtype(index.dtype, np.integer)
                or index.min() < -len(self) or index.max() >= len(self)):
            raise ValueError(f"indices must be a non-empty sequence of trajectory indices in "
                             f"[0, {len(self)}), got {indices!r}")
        pick = [int(i) for i in index]
        return DemoDataset(
            observations=[self._observations[i] for i in pick],
            actions=[self._actions[i] for i in pick],
            action_means=[self._action_means[i] for i in pick],
            action_covariances=[self._action_covariances[i] for i in pick],
            states=[self._states[i] for i in pick],
            condition_ids=self._condition_ids[pick], success=self._success[pick],
            modes=self._modes[pick], mode_names=self._mode_names,
            crash_reasons=[self._crash_reasons[i] for i in pick], metadata=self._metadata,
            **self._outcomes(pick))

    def _outcomes(self, pick: list[int]) -> dict[str, Any]:
        """The outcomes of the trajectories ``pick`` as constructor arguments ({} without)."""
        if (self._rewards is None or self._final_observations is None
                or self._terminated is None or self._truncated is None):
            return {}
        return {"rewards": [self._rewards[i] for i in pick],
                "final_observations": self._final_observations[pick],
                "terminated": self._terminated[pick], "truncated": self._truncated[pick]}

    def split(self, fraction: float, seed: int | None = None) -> tuple[DemoDataset, DemoDataset]:
        """Random split by trajectory into two datasets.

        ``round(fraction * N)`` trajectories go to the first part, the rest to the second (each
        keeps the original order).
        """
        if not (0 < fraction < 1):
            raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")
        first = round(fraction * len(self))
        if not 0 < first < len(self):
            raise ValueError(f"fraction {fraction} of {len(self)} trajectories leaves one part "
                             f"empty")
        order = np.random.default_rng(seed).permutation(len(self))
        return self.subset(np.sort(order[:first])), self.subset(np.sort(order[first:]))

    @classmethod
    def concatenate(cls, datasets: Sequence[DemoDataset],
                    metadata: dict[str, Any] | None = None) -> DemoDataset:
        """All trajectories of ``datasets`` in order.

        ``metadata`` defaults to the parts' metadata when they all agree, otherwise to
        ``{"parts": [metadata of each part]}``. The outcomes are kept when every part has them;
        if one part has none, neither has the result.

        Raises:
            ValueError: ``datasets`` is empty or holds something else than datasets, or the
                parts disagree on their dimensions or their ``mode_names``.
        """
        if len(datasets) == 0 or not all(isinstance(d, DemoDataset) for d in datasets):
            raise ValueError("concatenate needs a non-empty sequence of DemoDataset")
        dims = {(d.obs_dim, d.action_dim, d.state_dim) for d in datasets}
        if len(dims) > 1:
            raise ValueError(f"datasets disagree on (obs_dim, action_dim, state_dim): "
                             f"{sorted(dims)}")
        for i, d in enumerate(datasets):
            if d._mode_names != datasets[0]._mode_names:
                raise ValueError(f"datasets disagree on mode_names: datasets[0] has "
                                 f"{datasets[0]._mode_names!r}, datasets[{i}] has "
                                 f"{d._mode_names!r}")
        if metadata is None:
            parts = [d._metadata for d in datasets]
            metadata = parts[0] if all(p == parts[0] for p in parts) else {"parts": parts}
        outcomes: dict[str, Any] = {}
        if all(d.has_outcomes for d in datasets):
            each = [d._outcomes(list(range(len(d)))) for d in datasets]
            outcomes = {"rewards": [r for part in each for r in part["rewards"]],
                        **{name: np.concatenate([part[name] for part in each])
                           for name in ("final_observations", "terminated", "truncated")}}
        return cls(
            observations=[o for d in datasets for o in d._observations],
            actions=[a for d in datasets for a in d._actions],
            action_means=[a for d in datasets for a in d._action_means],
            action_covariances=[c for d in datasets for c in d._action_covariances],
            states=[x for d in datasets for x in d._states],
            condition_ids=np.concatenate([d._condition_ids for d in datasets]),
            success=np.concatenate([d._success for d in datasets]),
            modes=np.concatenate([d._modes for d in datasets]),
            mode_names=datasets[0]._mode_names,
            crash_reasons=[c for d in datasets for c in d._crash_reasons], metadata=metadata,
            **outcomes)

    # ----------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the dataset to ``path`` (used as given; ``.npz`` is conventional) atomically.

        Missing folders of ``path`` are created. See the module docstring for the temporary
        file, the permissions and the removal of leftovers. Two processes must not save the
        same path at once: the one that finishes first removes the other's temporary file,
        whose save then fails with ``FileNotFoundError`` (``path`` holds the complete file of
        the first).
        """
        path = os.fspath(path)
        header = {"format": FORMAT_NAME, "version": FORMAT_VERSION,
                  "num_trajectories": len(self), "modes": self._modes.tolist(),
                  "mode_names": list(self._mode_names),
                  "crash_reasons": list(self._crash_reasons), "metadata": self._metadata}
        members = {
            "header": np.array(json.dumps(header)),
            "lengths": self.lengths,
            "condition_ids": self._condition_ids,
            "success": self._success,
            **{name: np.concatenate(getattr(self, name)) for name in STEP_ARRAYS},
            "states": np.concatenate(self._states),
        }
        outcomes = self._outcomes(list(range(len(self))))
        if outcomes:
            members.update(rewards=np.concatenate(outcomes["rewards"]),
                           final_observations=outcomes["final_observations"],
                           terminated=outcomes["terminated"], truncated=outcomes["truncated"])
        write_archive(path, members)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DemoDataset:
        """Read a dataset written by :meth:`save`.

        Raises:
            FileNotFoundError: nothing at ``path``.
            OSError: ``path`` cannot be opened for reading (e.g. ``PermissionError``,
                ``IsADirectoryError``); the message names the file.
            DatasetFormatError: the file is truncated or corrupt, not a ``snnpc.DemoDataset``,
                of an unsupported version, or breaks the schema.

        A version 1 file loads without outcomes, and a version 1 or 2 file's sides load as
        modes (see the module docstring).
        """
        header, members = read_archive(os.fspath(path))
        try:
            return cls(**dataset_arguments(header, members))
        except ValueError as error:
            raise DatasetFormatError(f"{os.fspath(path)!r} breaks the {FORMAT_NAME} "
                                     f"v{header['version']} schema: {error}") from error

    def __repr__(self) -> str:
        return (f"DemoDataset({len(self)} trajectories, {self.num_transitions} steps, "
                f"obs_dim={self.obs_dim}, action_dim={self.action_dim}, "
                f"state_dim={self.state_dim})")
