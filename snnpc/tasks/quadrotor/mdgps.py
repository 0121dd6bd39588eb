"""Mirror-descent guided policy search on ``QuadrotorObstacle-v0``: the glue of `gps.MDGPSPhase`.

`gps.MDGPSPhase` knows no system; this module gives it the quadrotor task's pieces:

- **local controllers** (:class:`LocalControllers`): one per (condition, side), re-solved with
  :func:`~snnpc.tasks.quadrotor.solve_condition` from what a demonstrations file records
  (:meth:`LocalControllers.solve`), so both modes of every condition are kept and never merged;
  saved and loaded as plain arrays;
- **the samplers**: :class:`QuadrotorSampler` flies a controller in the PyBullet env from its
  condition's initial state (:func:`~snnpc.tasks.quadrotor.rollout_controller`), ``N`` times,
  and keeps the episodes' outcomes (side, crash, success); :class:`QuadrotorPolicySampler`
  (on-policy MDGPS) flies the global policy from each condition's initial state instead and
  assigns each sample to the controller of the side it passed. Both can replay samples saved
  before, so a resumed run draws nothing twice;
- **the cost and dynamics** (:func:`mdgps_phase`): the demonstrations' own
  `~snnpc.tasks.quadrotor.ObstacleAvoidanceCost`, and the env's analytic
  `quadrotor_gym.QuadrotorDynamics` (exact Jacobians) linearized along the samples, or
  linear-Gaussian dynamics fitted to them;
- **the global policy** (:class:`ComponentFollowingPolicy`): a trained policy (the SNN, the
  MDN, or the MLP as a mixture of one Gaussian) as a `gps.GaussianPolicy` that follows, along
  each local controller's samples, the one configuration those samples took;
- **the S-step** (:func:`s_step`): the project's EM training (`snn_policy.EMTrainer`), continued
  from the current policy, on the new controllers' mean actions weighted by their precisions
  (:func:`episode_targets`).

**Fixed-length samples.** MDGPS needs ``T`` steps (the controllers' horizon) from every sample,
while an episode ends at the goal line (about 130 of 150 steps), at a crash or at the env's
time limit. A sample is therefore the episode's first ``T`` steps and, when the episode ended
sooner, its continuation in the same PyBullet world with the same controller (or policy) and
noise: the vehicle flies on past the goal line, or stays where it crashed (the policy's samples
hold the crashed state, see :func:`_fly_policy`). The local models and the cost see all ``T``
steps; the S-step trains on the steps of the episode only (:func:`episode_targets`), as the
first iteration did on the demonstrations.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from tqdm.auto import tqdm

from gps import (
    DemoDataset,
    LinearGaussianController,
    MDGPSIteration,
    MDGPSPhase,
    TrajectorySamples,
)
from snnpc.tasks.quadrotor.cost import ObstacleCostWeights
from snnpc.tasks.quadrotor.demonstrations import (
    SIDES,
    DemoSettings,
    obstacle_cost,
    rollout_controller,
    side_modes,
    solve_condition,
)

if TYPE_CHECKING:  # torch and snn_policy only when a policy is linearized or trained
    import torch
    from torch import nn

    from snn_policy import SNN, EMTrainer, TrainingHistory

_CONTROLLER_MEMBERS = ("K", "k", "covariance", "condition_ids", "sides", "initial_states")


# -- local controllers -------------------------------------------------------------------------


def demo_settings(dataset: DemoDataset) -> DemoSettings:
    """The :class:`DemoSettings` a demonstrations file was collected with (its metadata).

    Raises:
        ValueError: the metadata holds no settings (not from ``collect_demonstrations``).
    """
    saved = dataset.metadata.get("settings")
    if not isinstance(saved, dict) or not isinstance(saved.get("weights"), dict):
        raise ValueError("the dataset's metadata has no 'settings' of collect_demonstrations: "
                         "cannot re-solve its controllers")
    return DemoSettings(**{**saved, "weights": ObstacleCostWeights(**saved["weights"])})


def _solve_sides(task: tuple[str, dict[str, Any], np.ndarray, tuple[str, ...], DemoSettings]
                 ) -> list[LinearGaussianController]:
    """One condition's controllers, one per side: ``(env id, env kwargs, x0, sides, settings)``."""
    env_id, env_kwargs, x0, sides, settings = task
    env = gym.make(env_id, **env_kwargs)
    try:
        return [solve_condition(env, x0, side, settings).controller() for side in sides]
    finally:
        env.close()


@dataclass(frozen=True, eq=False)
class LocalControllers:
    """MDGPS's local controllers, one per (condition, side), in that order.

    Attributes:
        controllers: ``C`` controllers of a common horizon ``T`` (for the quadrotor,
            ``n = 12`` states and ``m = 4`` actions).
        condition_ids: the condition of each, ``(C,)`` integers.
        sides: the side each was solved for, ``"left"`` (+y) or ``"right"``.
        initial_states: the initial state of each one's condition, ``(C, n)``.
    """

    controllers: tuple[LinearGaussianController, ...]
    condition_ids: np.ndarray
    sides: tuple[str, ...]
    initial_states: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "controllers", tuple(self.controllers))
        count = len(self.controllers)
        if count == 0 or not all(isinstance(c, LinearGaussianController)
                                 for c in self.controllers):
            raise ValueError("controllers must be a non-empty sequence of "
                             "gps.LinearGaussianController")
        shapes = {(c.horizon, c.action_dim, c.state_dim) for c in self.controllers}
        if len(shapes) != 1:
            raise ValueError(f"the controllers must share (T, m, n), got {sorted(shapes)}")
        object.__setattr__(self, "condition_ids", np.asarray(self.condition_ids, dtype=np.int64))
        object.__setattr__(self, "initial_states",
                           np.asarray(self.initial_states, dtype=float))
        object.__setattr__(self, "sides", tuple(self.sides))
        n = self.controllers[0].state_dim
        if (self.condition_ids.shape != (count,) or len(self.sides) != count
                or self.initial_states.shape != (count, n)):
            raise ValueError(f"need one condition id, side and initial state ({n},) per "
                             f"controller ({count})")
        if any(side not in SIDES for side in self.sides):
            raise ValueError(f"sides must be 'left' or 'right', got {self.sides!r}")

    def __len__(self) -> int:
        return len(self.controllers)

    @property
    def horizon(self) -> int:
        """``T``, the controllers' common number of steps."""
        return self.controllers[0].horizon

    def replace(self, controllers: Sequence[LinearGaussianController]) -> LocalControllers:
        """The same conditions and sides with other controllers (e.g. after a C-step)."""
        return LocalControllers(tuple(controllers), self.condition_ids, self.sides,
                                self.initial_states)

    @classmethod
    def solve(cls, dataset: DemoDataset, executor: Executor | None = None,
              progress: bool = False) -> LocalControllers:
        """Re-solve the iLQG controllers of a demonstrations file, every side it planned.

        Everything comes from the file's metadata (env id and kwargs, initial states, solver
        settings, each condition's plan): a condition planned ``"both"`` gives two
        controllers, left then right; one planned for one side, or ``"natural"``, gives the
        controller of the side its rollouts were planned on. iLQG is deterministic, so these
        are the controllers that produced the demonstrations.

        Args:
            dataset: from `~snnpc.tasks.quadrotor.collect_demonstrations`.
            executor: any `concurrent.futures.Executor` to solve the conditions on (one task
                each); None solves them here.
            progress: show a progress bar over conditions.
        """
        metadata = dataset.metadata
        missing = [key for key in ("env_id", "env_kwargs", "initial_states", "sides",
                                   "planned_sides") if key not in metadata]
        if missing:
            raise ValueError(f"the dataset's metadata lacks {missing}: not from "
                             f"collect_demonstrations")
        settings = demo_settings(dataset)
        states = np.asarray(metadata["initial_states"], dtype=float)
        planned = list(metadata["planned_sides"])
        tasks = []
        for condition, plan in enumerate(metadata["sides"]):
            if plan == "both":
                sides: tuple[str, ...] = SIDES
            else:
                sides = tuple(side for side in SIDES if any(
                    p == side and c == condition
                    for p, c in zip(planned, dataset.condition_ids.tolist(), strict=True)))
            tasks.append((metadata["env_id"], dict(metadata["env_kwargs"]), states[condition],
                          sides, settings))
        bar = tqdm(total=len(tasks), desc="local controllers", unit="condition",
                   disable=not progress)
        futures = (None if executor is None
                   else [executor.submit(_solve_sides, task) for task in tasks])
        solved = []
        try:
            for i, task in enumerate(tasks):
                solved.append(_solve_sides(task) if futures is None else futures[i].result())
                bar.update()
        finally:
            bar.close()
        return cls(controllers=tuple(c for per_condition in solved for c in per_condition),
                   condition_ids=np.array([i for i, task in enumerate(tasks) for _ in task[3]]),
                   sides=tuple(side for task in tasks for side in task[3]),
                   initial_states=np.array([task[2] for task in tasks for _ in task[3]]))

    def save(self, path: str | Path) -> None:
        """Write the controllers as arrays to ``path`` (``.npz``, written as named).

        Members: ``K (C, T, m, n)``, ``k (C, T, m)``, ``covariance (C, T, m, m)``,
        ``condition_ids (C,)``, ``sides (C,)`` strings and ``initial_states (C, n)``.
        """
        with open(path, "wb") as file:
            np.savez(file, K=np.stack([c.K for c in self.controllers]),
                     k=np.stack([c.k for c in self.controllers]),
                     covariance=np.stack([c.covariance for c in self.controllers]),
                     condition_ids=self.condition_ids, sides=np.array(self.sides),
                     initial_states=self.initial_states)

    @classmethod
    def load(cls, path: str | Path) -> LocalControllers:
        """The controllers :meth:`save` wrote.

        Raises:
            ValueError: the file lacks a member or holds inconsistent arrays.
        """
        with np.load(path, allow_pickle=False) as archive:
            missing = [name for name in _CONTROLLER_MEMBERS if name not in archive.files]
            if missing:
                raise ValueError(f"{path} is not a LocalControllers file: it lacks {missing}")
            arrays = {name: archive[name] for name in _CONTROLLER_MEMBERS}
        return cls(controllers=tuple(LinearGaussianController(K, k, cov) for K, k, cov in zip(
                       arrays["K"], arrays["k"], arrays["covariance"], strict=True)),
                   condition_ids=arrays["condition_ids"],
                   sides=tuple(str(side) for side in arrays["sides"]),
                   initial_states=arrays["initial_states"])

    def matches(self, other: LocalControllers, rtol: float = 1e-6, atol: float = 1e-9) -> bool:
        """Whether ``other`` has the same conditions, sides and (to tolerance) controllers.

        The controllers are compared by their gains, offsets and covariances.
        """
        if (len(self) != len(other) or self.sides != other.sides
                or not np.array_equal(self.condition_ids, other.condition_ids)):
            return False
        return all(a.K.shape == b.K.shape and all(
            np.allclose(getattr(a, name), getattr(b, name), rtol=rtol, atol=atol)
            for name in ("K", "k", "covariance"))
            for a, b in zip(self.controllers, other.controllers, strict=True))


# -- sampling ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SampleOutcome:
    """How one sample's episode ended (before any continuation to ``T`` steps).

    Attributes:
        length: the episode's steps within the horizon, ``min(episode steps, T)``.
        success: whether it crossed the goal line.
        side: where it passed the first cylinder (``None``: it did not reach it).
        crash_reason: the env's crash reason (``None``: no crash).
    """

    length: int
    success: bool
    side: str | None
    crash_reason: str | None


class QuadrotorSampler:
    """The MDGPS sampler: ``(index, controller) -> gps.TrajectorySamples``, in the PyBullet env.

    Controller ``index`` flies ``n_samples`` times from ``controllers.initial_states[index]``
    (:func:`~snnpc.tasks.quadrotor.rollout_controller`: ``u = clip(K x + k + e)``,
    ``e ~ N(0, Sigma)``), each continued to the horizon ``T`` in the same world when its episode
    ended sooner (see the module docstring). Call :meth:`begin` before each MDGPS iteration:
    its seed makes the draws of controller ``index`` come from
    ``SeedSequence(seed.entropy, spawn_key=seed.spawn_key + (index,))``, and a saved samples
    dataset (:meth:`dataset`) given as ``replay`` is returned instead of new rollouts.

    Args:
        controllers: the local controllers (their conditions' initial states are used; the
            controllers themselves are the phase's).
        n_samples: samples per controller and iteration, ``>= 2``.
        env_id: the env's registered id.
        **env_kwargs: its keyword arguments (those of the demonstrations).

    Attributes:
        outcomes: per controller index sampled in the current iteration, its samples'
            :class:`SampleOutcome`.
    """

    def __init__(self, controllers: LocalControllers, n_samples: int,
                 env_id: str = "QuadrotorObstacle-v0", **env_kwargs: Any) -> None:
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 2:
            raise ValueError(f"n_samples must be an integer >= 2 (MDGPS fits local models to "
                             f"the samples), got {n_samples!r}")
        self.local = controllers
        self.n_samples = n_samples
        self.env_id, self.env_kwargs = env_id, dict(env_kwargs)
        self.env = gym.make(env_id, **env_kwargs)
        action_space = self.env.action_space
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"need a Box action space, got {action_space}")
        self._low, self._high = action_space.low.astype(float), action_space.high.astype(float)
        self._seed: np.random.SeedSequence | None = None
        self._replay: DemoDataset | None = None
        self._latest: dict[int, TrajectorySamples] = {}
        self.outcomes: dict[int, list[SampleOutcome]] = {}

    def begin(self, seed: np.random.SeedSequence, replay: DemoDataset | None = None) -> None:
        """Start an iteration: draws from ``seed``, or the saved samples ``replay``."""
        if not isinstance(seed, np.random.SeedSequence):
            raise TypeError(f"seed must be a numpy.random.SeedSequence, got {seed!r}")
        self._seed, self._replay = seed, replay
        self._latest, self.outcomes = {}, {}

    def __call__(self, index: int, controller: LinearGaussianController) -> TrajectorySamples:
        """Controller ``index``'s samples this iteration (drawn, or replayed)."""
        if self._seed is None:
            raise RuntimeError("call begin(seed) before sampling")
        if not 0 <= index < len(self.local):
            raise ValueError(f"index must be in [0, {len(self.local)}), got {index!r}")
        if controller.horizon != self.local.horizon:
            raise ValueError(f"controller {index} has {controller.horizon} steps, the local "
                             f"controllers {self.local.horizon}")
        if self._replay is None:
            samples, outcomes = self._draw(index, controller)
        else:
            samples, outcomes = self._replayed(index)
        self._latest[index], self.outcomes[index] = samples, outcomes
        return samples

    def _draw(self, index: int, controller: LinearGaussianController
              ) -> tuple[TrajectorySamples, list[SampleOutcome]]:
        assert self._seed is not None
        rng = np.random.default_rng(np.random.SeedSequence(
            self._seed.entropy, spawn_key=(*self._seed.spawn_key, index)))
        horizon = controller.horizon
        columns: dict[str, list[np.ndarray]] = {"states": [], "actions": [], "observations": []}
        outcomes = []
        for _ in range(self.n_samples):
            episode = rollout_controller(self.env, controller, self.local.initial_states[index],
                                         rng)
            length = min(len(episode.actions), horizon)
            states, actions = list(episode.states[:length + 1]), list(episode.actions[:length])
            observations = list(episode.observations[:length])
            observation = episode.final_observation  # where a shorter episode flies on
            scene = self.env.unwrapped  # past the episode's end: no wrapper checks its order
            for t in range(length, horizon):
                mean = controller.mean(t, states[-1])
                action = np.clip(mean + controller.chol[t] @ rng.standard_normal(mean.shape[0]),
                                 self._low, self._high)
                observations.append(np.asarray(observation, dtype=float))
                actions.append(action)
                observation, _, _, _, info = scene.step(action)
                states.append(np.asarray(info["state"], dtype=float))
            columns["states"].append(np.array(states))
            columns["actions"].append(np.array(actions))
            columns["observations"].append(np.array(observations))
            outcomes.append(SampleOutcome(length=length, success=episode.success,
                                          side=episode.side, crash_reason=episode.crash_reason))
        samples = TrajectorySamples(
            np.stack(columns["states"]), np.stack(columns["actions"]),
            np.stack(columns["observations"]),
            success=np.array([outcome.success for outcome in outcomes]))
        return samples, outcomes

    def _replayed(self, index: int) -> tuple[TrajectorySamples, list[SampleOutcome]]:
        replay = self._replay
        assert replay is not None
        rows = [i for i, c in enumerate(replay.metadata["controllers"]) if c == index]
        if not rows:
            raise ValueError(f"the replayed samples hold none of controller {index}")
        lengths, passed = replay.metadata["episode_lengths"], replay.mode_labels
        outcomes = [SampleOutcome(length=int(lengths[i]), success=bool(replay.success[i]),
                                  side=passed[i], crash_reason=replay.crash_reasons[i])
                    for i in rows]
        samples = TrajectorySamples(np.stack([replay.states[i] for i in rows]),
                                    np.stack([replay.actions[i] for i in rows]),
                                    np.stack([replay.observations[i] for i in rows]),
                                    success=np.array([o.success for o in outcomes]))
        return samples, outcomes

    def actions_for(self, observations: np.ndarray) -> np.ndarray:
        """The executed actions ``(N, T, m)`` of this iteration's samples ``observations``.

        Raises:
            ValueError: no samples of this iteration have these observations.
        """
        for samples in self._latest.values():
            if samples.observations is observations:
                return samples.actions
        for samples in self._latest.values():
            if samples.observations.shape == np.shape(observations) and np.array_equal(
                    samples.observations, observations):
                return samples.actions
        raise ValueError("these observations are none of this iteration's samples: the "
                         "component-following policy needs their actions")

    def dataset(self, targets: DemoDataset, metadata: dict[str, Any] | None = None
                ) -> DemoDataset:
        """This iteration's samples with the phase's targets, as a dataset to save.

        Args:
            targets: the phase's output (`gps.PhaseOutput.dataset`): every sample's ``T``
                steps with the new controllers' means and covariances as targets, ordered by
                controller and then sample, as drawn.
            metadata: more metadata to keep (e.g. the iteration).

        Returns:
            The same trajectories with their episodes' outcomes: ``condition_ids`` the
            conditions, ``modes`` (the sides passed, of the mode names `SIDES`),
            ``crash_reasons`` and ``success`` from the env, and in ``metadata`` the env id and
            kwargs, ``controllers`` (each trajectory's controller index) and
            ``episode_lengths`` (:class:`SampleOutcome`).
        """
        indices = [index for index in sorted(self.outcomes) for _ in self.outcomes[index]]
        outcomes = [o for index in sorted(self.outcomes) for o in self.outcomes[index]]
        if len(targets) != len(outcomes):
            raise ValueError(f"targets hold {len(targets)} trajectories, this iteration drew "
                             f"{len(outcomes)}")
        return DemoDataset(
            observations=targets.observations, actions=targets.actions,
            action_means=targets.action_means, action_covariances=targets.action_covariances,
            states=targets.states, condition_ids=self.local.condition_ids[indices],
            success=[o.success for o in outcomes],
            modes=side_modes([o.side for o in outcomes]), mode_names=SIDES,
            crash_reasons=[o.crash_reason for o in outcomes],
            metadata={**(metadata or {}), "generator": "snnpc.tasks.quadrotor.mdgps",
                      "env_id": self.env_id, "env_kwargs": self.env_kwargs,
                      "controllers": indices,
                      "episode_lengths": [o.length for o in outcomes]})

    def close(self) -> None:
        """Close the env."""
        self.env.close()

    def __repr__(self) -> str:
        return (f"QuadrotorSampler({len(self.local)} controllers, n_samples={self.n_samples}, "
                f"{self.env_id}, {self.env_kwargs})")


# -- sampling the global policy (on-policy MDGPS) -----------------------------------------------


@dataclass(frozen=True, eq=False)
class _PolicyFlight:
    """One condition's policy samples of an iteration (picklable, for an executor)."""

    env_id: str
    env_kwargs: dict[str, Any]
    model: nn.Module
    x0: np.ndarray
    n_samples: int
    horizon: int
    seed: np.random.SeedSequence
    draws: str = "step"


def _fly_round(mixture: MixtureFunction, envs: Sequence[gym.Env],
               rngs: Sequence[np.random.Generator], x0: np.ndarray, horizon: int,
               held: HeldConfiguration | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[SampleOutcome]]:
    """One lockstep round of :func:`_fly_policy`: one sample per env, ``rngs[i]`` env ``i``'s.

    With ``held`` (an SNN's `HeldConfiguration`), each sample draws its units' uniforms once,
    first from its generator, and flies the configuration they pick at every step.
    """
    action_space = envs[0].action_space
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"need a Box action space, got {action_space}")
    low, high = action_space.low.astype(float), action_space.high.astype(float)
    count = len(envs)
    first = [env.reset(options={"initial_state": x0}) for env in envs]
    infos = [info for _, info in first]
    observation = np.array([np.asarray(o, dtype=float) for o, _ in first])
    states = np.empty((count, horizon + 1, len(infos[0]["state"])))
    states[:, 0] = [info["state"] for info in infos]
    actions = np.empty((count, horizon, low.shape[0]))
    observations = np.empty((count, horizon, observation.shape[1]))
    outcomes: list[SampleOutcome | None] = [None] * count
    crashed = np.zeros(count, dtype=bool)
    uniforms = (None if held is None else
                np.array([rng.random(held.n_units) for rng in rngs]).reshape(count, -1))
    for t in range(horizon):
        observations[:, t] = observation
        if held is None:
            log_weights, all_means, all_stds = mixture(observation)
            weights = np.exp(log_weights - log_weights.max(axis=1, keepdims=True))
            cdf = np.cumsum(weights / weights.sum(axis=1, keepdims=True), axis=1)
            picked = [min(int(np.searchsorted(cdf[i], rng.random(), side="right")),
                          cdf.shape[1] - 1) for i, rng in enumerate(rngs)]
            means, stds = all_means[np.arange(count), picked], all_stds[np.arange(count), picked]
        else:
            assert uniforms is not None
            means, stds = held(observation, uniforms)
        for i, (env, rng) in enumerate(zip(envs, rngs, strict=True)):
            actions[i, t] = np.clip(means[i] + stds[i] * rng.standard_normal(means.shape[1]),
                                    low, high)
            if crashed[i]:  # the vehicle stays where it crashed
                states[i, t + 1] = states[i, t]
                continue
            if outcomes[i] is None:
                obs, _, terminated, truncated, info = env.step(actions[i, t])
                if terminated or truncated:
                    outcomes[i] = SampleOutcome(length=t + 1, success=bool(info["success"]),
                                                side=info["side"],
                                                crash_reason=info["crash_reason"])
            else:  # past the episode's end: no wrapper checks its order
                obs, _, _, _, info = env.unwrapped.step(actions[i, t])
            crashed[i] = info["crash_reason"] is not None
            observation[i], infos[i] = obs, info
            states[i, t + 1] = info["state"]
    final = [SampleOutcome(length=horizon, success=bool(info["success"]), side=info["side"],
                           crash_reason=info["crash_reason"]) if outcome is None
             else outcome  # None: still flying after T steps
             for outcome, info in zip(outcomes, infos, strict=True)]
    return states, actions, observations, final


#: Envs (PyBullet worlds) of one :func:`_fly_policy` task, each flying its share of the samples
#: one after another: the policy sees up to this many observations per call, and a task builds
#: no more worlds (about 0.2 s each).
LOCKSTEP = 5


def _fly_policy(task: _PolicyFlight) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                             list[SampleOutcome], list[str]]:
    """Fly ``task.model`` ``n_samples`` times from ``x0``, each continued to ``horizon`` steps.

    The samples fly in rounds of up to `LOCKSTEP` in lockstep, one env (PyBullet world) each,
    reset from ``x0`` at every round, so the policy sees a round's observations in one batch
    per step. The action of sample ``i`` at each step is drawn from the policy's mixture at
    its observation: a configuration from its weights (inverse CDF of one uniform), then that
    configuration's Gaussian (its mean plus its std times standard normal draws), clipped to
    the action space; all from sample ``i``'s generator, the ``i``-th child of ``task.seed``.
    With ``task.draws="episode"`` an SNN's sample draws one uniform per Bernoulli unit first
    and keeps them for the horizon (`HeldConfiguration`), so its configuration changes only
    where a firing probability crosses its uniform; other models draw per step whatever
    ``draws`` says.
    After a crash the vehicle stays where it crashed (the state is held, and the policy keeps
    acting on the last observation) instead of tumbling on in PyBullet, whose states after
    contact (a flipped vehicle near the Euler angles' singularity) would make the analytic
    model's Jacobians, and so the C-step's local model, meaningless.

    Returns:
        ``states (N, T + 1, n)``, ``actions (N, T, m)``, ``observations (N, T, obs_dim)``,
        each sample's :class:`SampleOutcome` and the side it is assigned to: the side the env
        says it passed, or for one that did not pass the first cylinder (a crash before it,
        or too slow), the side of the cylinder's axis its last episode state lies on.
    """
    import torch

    torch.set_num_threads(1)
    mixture = policy_mixture(task.model)
    held = HeldConfiguration.of(task.model) if task.draws == "episode" else None
    rngs = [np.random.default_rng(child) for child in task.seed.spawn(task.n_samples)]
    envs = [gym.make(task.env_id, **task.env_kwargs)
            for _ in range(min(LOCKSTEP, task.n_samples))]
    try:
        obstacles = getattr(envs[0].unwrapped, "obstacles", ())
        axis = float(obstacles[0][1]) if obstacles else 0.0
        rounds = [_fly_round(mixture, envs[:len(rngs[first:first + len(envs)])],
                             rngs[first:first + len(envs)], task.x0, task.horizon, held)
                  for first in range(0, task.n_samples, len(envs))]
    finally:
        for env in envs:
            env.close()
    states, actions, observations = (np.concatenate([r[i] for r in rounds]) for i in range(3))
    outcomes = [o for r in rounds for o in r[3]]
    sides = [o.side if o.side is not None
             else ("left" if states[i, o.length, 1] >= axis else "right")
             for i, o in enumerate(outcomes)]
    return states, actions, observations, outcomes, sides


class QuadrotorPolicySampler:
    """The on-policy MDGPS sampler: ``(condition, policy) -> (gps.TrajectorySamples, assignment)``.

    The global policy (a :class:`ComponentFollowingPolicy` made by
    :meth:`ComponentFollowingPolicy.of`, whose ``model`` it flies) is flown from each
    condition's initial state ``n_samples`` times per local controller of that condition (a
    condition with both sides draws ``2 n_samples``, as the controllers' sampler would), each
    sample continued to the horizon ``T`` in the same world when its episode ended sooner (see
    the module docstring and :func:`_fly_policy`). Each sample is assigned to the controller of
    its condition and the side it passed (or, when it did not pass the cylinder, the side it was
    on at its episode's end); one of a side that its condition has no controller of is
    assigned to none (``-1``) and not trained on. Call :meth:`begin` before each MDGPS
    iteration: its seed makes condition ``c``'s draws come from
    ``SeedSequence(seed.entropy, spawn_key=seed.spawn_key + (c,))``, so they do not depend on
    the executor, and a saved samples dataset (:meth:`dataset`) given as ``replay`` is returned
    instead of new flights.

    Args:
        controllers: the local controllers (their conditions, sides and initial states).
        n_samples: samples per local controller of a condition and iteration, ``>= 1``.
        env_id: the env's registered id.
        executor: any `concurrent.futures.Executor` to fly the conditions on, one task each,
            all submitted at an iteration's first call; None flies them here.
        draws: how an SNN's samples draw their configurations: ``"step"`` (afresh at every
            step from the enumerated mixture) or ``"episode"`` (one uniform per Bernoulli unit
            held for the sample, as `snnpc.actors.ComponentActor`'s); the MLP and the MDN
            always draw per step.
        **env_kwargs: the env's keyword arguments (those of the demonstrations).

    Attributes:
        outcomes: per condition sampled in the current iteration, its samples'
            :class:`SampleOutcome`, in the order drawn.
        assigned_sides: per condition, the side each sample was assigned by.
    """

    def __init__(self, controllers: LocalControllers, n_samples: int,
                 env_id: str = "QuadrotorObstacle-v0", executor: Executor | None = None,
                 draws: str = "step", **env_kwargs: Any) -> None:
        from snnpc.actors import check_draws

        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
        self.draws = check_draws(draws)
        self.local, self.n_samples = controllers, n_samples
        self.env_id, self.env_kwargs, self.executor = env_id, dict(env_kwargs), executor
        self.conditions = {int(c): [i for i in range(len(controllers))
                                    if controllers.condition_ids[i] == c]
                           for c in np.unique(controllers.condition_ids)}
        self._seed: np.random.SeedSequence | None = None
        self._replay: DemoDataset | None = None
        self._pending: dict[int, Future] = {}
        self._latest: list[TrajectorySamples] = []
        self.outcomes: dict[int, list[SampleOutcome]] = {}
        self.assigned_sides: dict[int, list[str]] = {}

    def begin(self, seed: np.random.SeedSequence, replay: DemoDataset | None = None) -> None:
        """Start an iteration: draws from ``seed``, or the saved samples ``replay``."""
        if not isinstance(seed, np.random.SeedSequence):
            raise TypeError(f"seed must be a numpy.random.SeedSequence, got {seed!r}")
        for future in self._pending.values():
            future.cancel()
        self._seed, self._replay, self._pending = seed, replay, {}
        self._latest, self.outcomes, self.assigned_sides = [], {}, {}

    def _task(self, condition: int, model: nn.Module) -> _PolicyFlight:
        assert self._seed is not None
        first = self.conditions[condition][0]
        return _PolicyFlight(
            env_id=self.env_id, env_kwargs=self.env_kwargs, model=model,
            x0=self.local.initial_states[first],
            n_samples=self.n_samples * len(self.conditions[condition]),
            horizon=self.local.horizon,
            seed=np.random.SeedSequence(self._seed.entropy,
                                        spawn_key=(*self._seed.spawn_key, condition)),
            draws=self.draws)

    def __call__(self, condition: int, policy: ComponentFollowingPolicy
                 ) -> tuple[TrajectorySamples, np.ndarray]:
        """Condition ``condition``'s policy samples this iteration, and their controllers.

        Args:
            condition: one of the controllers' condition ids.
            policy: a :class:`ComponentFollowingPolicy` with its ``model`` (its mixture is
                what flies).

        Returns:
            ``N`` samples of ``T`` steps (``states (N, T + 1, 12)``, ``actions (N, T, 4)``,
            the observations), drawn or replayed, and each one's controller index (``-1``:
            none).

        Raises:
            RuntimeError: :meth:`begin` was not called.
            ValueError: an unknown condition, or a policy without its model.
        """
        if self._seed is None:
            raise RuntimeError("call begin(seed) before sampling")
        if condition not in self.conditions:
            raise ValueError(f"condition must be one of {sorted(self.conditions)}, got "
                             f"{condition!r}")
        if self._replay is not None:
            return self._replayed(condition)
        model = getattr(policy, "model", None)
        if model is None:
            raise ValueError("the policy sampler flies the policy's network: pass a "
                             "ComponentFollowingPolicy made by ComponentFollowingPolicy.of")
        if self.executor is not None and not self._pending:
            self._pending = {c: self.executor.submit(_fly_policy, self._task(c, model))
                             for c in self.conditions}
        flown = (self._pending[condition].result() if self._pending
                 else _fly_policy(self._task(condition, model)))
        states, actions, observations, outcomes, sides = flown
        samples = TrajectorySamples(states, actions, observations,
                                    success=np.array([o.success for o in outcomes]))
        return self._keep(condition, samples, outcomes, sides)

    def _keep(self, condition: int, samples: TrajectorySamples, outcomes: list[SampleOutcome],
              sides: list[str]) -> tuple[TrajectorySamples, np.ndarray]:
        """Record a condition's samples; their controllers (``-1``: none of that side)."""
        of_side = {self.local.sides[i]: i for i in self.conditions[condition]}
        self._latest.append(samples)
        self.outcomes[condition], self.assigned_sides[condition] = outcomes, sides
        return samples, np.array([of_side.get(side, -1) for side in sides], dtype=np.int64)

    def _replayed(self, condition: int) -> tuple[TrajectorySamples, np.ndarray]:
        replay = self._replay
        assert replay is not None
        metadata = replay.metadata
        controllers, order = metadata["controllers"], metadata["samples"]
        rows = sorted((order[i], i) for i, c in enumerate(controllers)
                      if int(self.local.condition_ids[c]) == condition)
        dropped = [(entry["sample"], entry) for entry in metadata.get("unassigned", [])
                   if entry["condition"] == condition]
        if not rows:
            raise ValueError(f"the replayed samples hold none of condition {condition}")
        lengths, passed = metadata["episode_lengths"], replay.mode_labels
        drawn = {s: SampleOutcome(length=int(lengths[i]), success=bool(replay.success[i]),
                                  side=passed[i], crash_reason=replay.crash_reasons[i])
                 for s, i in rows}
        drawn.update({s: SampleOutcome(length=e["length"], success=e["success"],
                                       side=e["side"], crash_reason=e["crash_reason"])
                      for s, e in dropped})
        assigned = metadata["assigned_sides"]
        sides = {s: assigned[i] for s, i in rows} | {s: e["assigned_side"] for s, e in dropped}
        picked = [i for _, i in rows]
        samples = TrajectorySamples(np.stack([replay.states[i] for i in picked]),
                                    np.stack([replay.actions[i] for i in picked]),
                                    np.stack([replay.observations[i] for i in picked]),
                                    success=np.array([drawn[s].success for s, _ in rows]))
        self._latest.append(samples)
        self.outcomes[condition] = [drawn[s] for s in sorted(drawn)]
        self.assigned_sides[condition] = [sides[s] for s in sorted(sides)]
        return samples, np.array([controllers[i] for i in picked], dtype=np.int64)

    def actions_for(self, observations: np.ndarray) -> np.ndarray:
        """The executed actions ``(N, T, m)`` of this iteration's samples ``observations``.

        Each of the ``N`` trajectories is looked up among the samples drawn (or replayed) so
        far this iteration, so a controller's share of a condition's samples is found too.

        Raises:
            ValueError: some trajectory is none of this iteration's samples.
        """
        observations = np.asarray(observations)
        found = []
        for trajectory in observations:
            match = next((batch.actions[j] for batch in self._latest
                          for j in range(len(batch))
                          if batch.observations[j].shape == trajectory.shape
                          and np.array_equal(batch.observations[j], trajectory)), None)
            if match is None:
                raise ValueError("these observations are none of this iteration's samples: "
                                 "the component-following policy needs their actions")
            found.append(match)
        return np.stack(found)

    def dataset(self, targets: DemoDataset, metadata: dict[str, Any] | None = None
                ) -> DemoDataset:
        """This iteration's samples with the phase's targets, as a dataset to save.

        Args:
            targets: the phase's output (`gps.PhaseOutput.dataset`): the assigned samples'
                ``T`` steps with their new controllers' means and covariances, with metadata
                ``controllers`` and ``samples`` (each one's controller, and its index among
                its condition's samples).
            metadata: more metadata to keep (e.g. the iteration).

        Returns:
            The same trajectories with their episodes' outcomes: ``condition_ids``, ``modes``
            (the sides passed, of the mode names `SIDES`), ``crash_reasons`` and ``success``
            from the env, and in ``metadata`` the env id and kwargs, ``sampling``
            (``"policy"``), ``controllers``, ``samples``, ``assigned_sides``,
            ``episode_lengths`` and ``unassigned`` (the outcome of every sample assigned to no
            controller, which is not saved).
        """
        indices, order = targets.metadata["controllers"], targets.metadata["samples"]
        pairs = [(int(self.local.condition_ids[c]), s) for c, s in zip(indices, order,
                                                                        strict=True)]
        missing = [pair for pair in pairs if pair[0] not in self.outcomes]
        if missing:
            raise ValueError(f"targets hold samples of conditions {sorted(set(missing))} that "
                             f"this iteration did not draw")
        outcomes = [self.outcomes[c][s] for c, s in pairs]
        kept = set(pairs)
        unassigned = [{"condition": c, "sample": s, "assigned_side": self.assigned_sides[c][s],
                       **dataclasses.asdict(o)}
                      for c in sorted(self.outcomes) for s, o in enumerate(self.outcomes[c])
                      if (c, s) not in kept]
        return DemoDataset(
            observations=targets.observations, actions=targets.actions,
            action_means=targets.action_means, action_covariances=targets.action_covariances,
            states=targets.states, condition_ids=[c for c, _ in pairs],
            success=[o.success for o in outcomes],
            modes=side_modes([o.side for o in outcomes]), mode_names=SIDES,
            crash_reasons=[o.crash_reason for o in outcomes],
            metadata={**(metadata or {}), "generator": "snnpc.tasks.quadrotor.mdgps",
                      "env_id": self.env_id, "env_kwargs": self.env_kwargs,
                      "sampling": "policy", "controllers": list(indices),
                      "samples": list(order),
                      "assigned_sides": [self.assigned_sides[c][s] for c, s in pairs],
                      "episode_lengths": [o.length for o in outcomes],
                      "unassigned": unassigned})

    def close(self) -> None:
        """Cancel what is still pending on the executor (the envs are the tasks' own)."""
        for future in self._pending.values():
            future.cancel()
        self._pending = {}

    def __repr__(self) -> str:
        return (f"QuadrotorPolicySampler({len(self.conditions)} conditions, n_samples="
                f"{self.n_samples}, draws={self.draws!r}, {self.env_id}, {self.env_kwargs})")


def episode_targets(samples: DemoDataset) -> DemoDataset:
    """The S-step's data: each sample of :meth:`QuadrotorSampler.dataset` cut to its episode.

    Trajectory ``i`` keeps its first ``episode_lengths[i]`` steps (and the state after them),
    so the policy is fitted where the env's episodes fly, as on the demonstrations.
    """
    lengths = samples.metadata.get("episode_lengths")
    if not isinstance(lengths, list) or len(lengths) != len(samples):
        raise ValueError("samples must come from QuadrotorSampler.dataset (episode_lengths)")
    return DemoDataset(
        observations=[o[:n] for o, n in zip(samples.observations, lengths, strict=True)],
        actions=[a[:n] for a, n in zip(samples.actions, lengths, strict=True)],
        action_means=[a[:n] for a, n in zip(samples.action_means, lengths, strict=True)],
        action_covariances=[c[:n] for c, n in zip(samples.action_covariances, lengths,
                                                  strict=True)],
        states=[x[:n + 1] for x, n in zip(samples.states, lengths, strict=True)],
        condition_ids=samples.condition_ids, success=samples.success, modes=samples.modes,
        mode_names=samples.mode_names, crash_reasons=samples.crash_reasons,
        metadata=samples.metadata)



def covariance_floor(covariances: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """The smallest covariances at least ``covariances`` and ``floors`` (Loewner order).

    For ``A`` (a covariance) and ``B`` (its floor), both symmetric positive definite:
    ``B^(1/2) max(I, B^(-1/2) A B^(-1/2)) B^(1/2)``, computed with ``B``'s Cholesky factor ``L``
    in place of ``B^(1/2)``; the result ``C`` has ``C >= A`` and ``C >= B`` and equals ``B``
    where ``A <= B``.

    Args:
        covariances: ``(..., m, m)``.
        floors: the same shape.
    """
    covariances, floors = np.asarray(covariances, float), np.asarray(floors, float)
    if covariances.shape != floors.shape or covariances.shape[-1:] != covariances.shape[-2:-1]:
        raise ValueError(f"need covariances and floors of one shape (..., m, m), got "
                         f"{covariances.shape} and {floors.shape}")
    chol = np.linalg.cholesky(floors)
    inverse = np.linalg.inv(chol)
    whitened = inverse @ covariances @ np.swapaxes(inverse, -1, -2)
    values, vectors = np.linalg.eigh(0.5 * (whitened + np.swapaxes(whitened, -1, -2)))
    lifted = (vectors * np.maximum(values, 1.0)[..., None, :]) @ np.swapaxes(vectors, -1, -2)
    floored = chol @ lifted @ np.swapaxes(chol, -1, -2)
    return 0.5 * (floored + np.swapaxes(floored, -1, -2))


def floor_target_covariances(samples: DemoDataset, floors: LocalControllers) -> DemoDataset:
    """:meth:`QuadrotorSampler.dataset`'s samples with covariances floored by ``floors``'.

    Sample ``i`` of controller ``c = metadata["controllers"][i]`` gets at step ``t`` the
    :func:`covariance_floor` of its target covariance and
    ``floors.controllers[c].covariance[t]``: with the demonstrations' controllers as the
    floors, the S-step weights its targets no more than the first iteration weighted the
    demonstrations, although each C-step's covariance is bounded by the policy's own.

    Raises:
        ValueError: ``samples`` has no ``controllers`` metadata, or their horizons differ.
    """
    indices = samples.metadata.get("controllers")
    if not isinstance(indices, list) or len(indices) != len(samples):
        raise ValueError("samples must come from QuadrotorSampler.dataset (controllers)")
    covariances = []
    for index, covariance in zip(indices, samples.action_covariances, strict=True):
        floor = floors.controllers[index].covariance
        if covariance.shape[0] > floor.shape[0]:
            raise ValueError(f"a sample of controller {index} has {covariance.shape[0]} steps, "
                             f"its floor {floor.shape[0]}")
        covariances.append(covariance_floor(covariance, floor[:covariance.shape[0]]))
    return DemoDataset(
        observations=samples.observations, actions=samples.actions,
        action_means=samples.action_means, action_covariances=covariances,
        states=samples.states, condition_ids=samples.condition_ids, success=samples.success,
        modes=samples.modes, mode_names=samples.mode_names,
        crash_reasons=samples.crash_reasons, metadata=samples.metadata)

# -- the global policy as MDGPS sees it ------------------------------------------------------------

#: ``observations (B, obs_dim) -> (log weights (B, K), means (B, K, m), stds (B, K, m))``: a
#: Gaussian mixture over ``K`` configurations per observation (log weights sum to 1 over ``K``).
MixtureFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def require_diagonal(model: nn.Module) -> None:
    """Refuse a model with a full output covariance: MDGPS reads a std per action dimension.

    Raises:
        ValueError: ``model`` (or an `snn_policy.SNNPolicy`'s SNN) has
            ``output_covariance="full"``.
    """
    from snn_policy import SNNPolicy

    network = model.snn if isinstance(model, SNNPolicy) else model
    if getattr(network, "output_covariance", "diagonal") != "diagonal":
        raise ValueError("MDGPS's policy mixture has a std per action dimension; this model has "
                         "output_covariance='full'")


def policy_mixture(model: nn.Module) -> MixtureFunction:
    """A trained model's exact action mixture (`snn_policy.ConditionalGaussianMixture.mixture`).

    An `snn_policy.SNNPolicy` is fed through its features extractor (the observation
    normalization) as when it acts; a bare `snn_policy.SNN` or `snn_policy.MDN` takes the
    observations as they are (it normalizes them itself); an SB3 ``ActorCriticPolicy`` with a
    diagonal Gaussian action distribution (``MlpPolicy``, the MLP row) is a mixture of one
    component, its mean action and ``exp(log_std)``. Computed without gradients, returned as
    float64.

    Raises:
        TypeError: ``model`` is none of these.
        ValueError: its covariance is full (see :func:`require_diagonal`).
    """
    import torch
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    from snn_policy import ConditionalGaussianMixture, SNNPolicy, actor_latent

    if isinstance(model, ActorCriticPolicy) and not isinstance(model, SNNPolicy) and not (
            isinstance(model.action_dist, DiagGaussianDistribution)):
        raise TypeError(f"need an SB3 policy with a DiagGaussian action distribution, got "
                        f"{type(model.action_dist).__name__}")
    require_diagonal(model)
    if isinstance(model, ActorCriticPolicy):
        policy = model
        actor = partial(actor_latent, policy)
        if isinstance(policy, SNNPolicy):
            snn = policy.snn

            def network(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
                return snn.mixture(actor(x))
        else:
            def network(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
                means = policy.action_net(actor(x))[:, None]
                return (means.new_zeros(means.shape[:2]), means,
                        policy.log_std.exp().expand_as(means))
    elif isinstance(model, ConditionalGaussianMixture):
        bare = model

        def network(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            return bare.mixture(x)
    else:
        raise TypeError(f"need an SNNPolicy or a ConditionalGaussianMixture (or an SB3 "
                        f"Gaussian policy), got {type(model).__name__}")

    @torch.no_grad()
    def mixture(observations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = torch.as_tensor(np.asarray(observations), dtype=torch.float32)
        log_weights, means, stds = network(x)
        return (log_weights.double().numpy(), means.double().numpy(),
                stds.double().numpy())

    return mixture


@dataclass(frozen=True)
class HeldConfiguration:
    """An SNN's configuration picked by held uniforms, as a function of the observations.

    Unit j is on while its uniform is below its firing probability (common random numbers, as
    `snnpc.actors.ComponentActor` with ``draws="episode"``): ``observations (N, obs_dim)`` and
    ``uniforms (N, n_units)`` give the picked configuration's mean and std, ``(N, m)`` each,
    float64. Made by :meth:`of`.

    Attributes:
        network: the SNN's components for inputs ``(N, input_dim)`` and uniforms ``(1, N, k)``.
        actor: what feeds the SNN (an `snn_policy.SNNPolicy`'s features and actor layers), or
            None for a bare `snn_policy.SNN`.
        n_units: k, the Bernoulli units.
    """

    network: SNN
    actor: Callable[[torch.Tensor], torch.Tensor] | None
    n_units: int

    @classmethod
    def of(cls, model: nn.Module) -> HeldConfiguration | None:
        """An `snn_policy.SNNPolicy`'s or `snn_policy.SNN`'s, with Bernoulli units.

        None for any other model (an MDN's components have no units).

        Raises:
            ValueError: a full output covariance (see :func:`require_diagonal`).
        """
        from snn_policy import SNN, SNNPolicy, actor_latent

        require_diagonal(model)
        if isinstance(model, SNNPolicy) and model.snn.n_stochastic:
            return cls(model.snn, partial(actor_latent, model), model.snn.n_stochastic)
        if isinstance(model, SNN) and model.n_stochastic:
            return cls(model, None, model.n_stochastic)
        return None

    def __call__(self, observations: np.ndarray, uniforms: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The picked configurations' means and stds, ``(N, m)`` each, without gradients."""
        import torch

        with torch.no_grad():
            x = torch.as_tensor(np.asarray(observations), dtype=torch.float32)
            if self.actor is not None:
                x = self.actor(x)
            components = self.network.components_from_uniforms(
                x, torch.as_tensor(uniforms, dtype=torch.float32)[None])
            means, stds = components.means[0], components.log_std.exp().expand_as(
                components.means)[0]
        return means.double().numpy(), stds.double().numpy()


class ComponentFollowingPolicy:
    """A mixture policy as a `gps.GaussianPolicy`: the component its samples follow.

    MDGPS linearizes the global policy around each local controller's samples and keeps the
    controller within a KL bound of that linearization. A stochastic network's action
    distribution is a mixture over configurations ``h`` (the SNN's Bernoulli units): around
    the samples of a controller that passes the cylinder on the left, one configuration
    swerves left and another right. The mixture's mean (or a Gaussian matched to its moments)
    averages the two sides, an action straight at the cylinder, with a covariance that spans
    both: exactly the averaging of modes that a deterministic network suffers and that the
    SNN exists to avoid. The C-step would then pull every controller towards the obstacle and
    the S-step would fit that. So this policy linearizes the one component that the samples
    follow: the configuration of highest posterior given the whole trajectory,

        k* = argmax_k sum_{n, t} [log p(h_k | o_nt) + log N(u_nt; mu_k(o_nt), diag(std_k^2))],

    over the ``N`` samples ``n`` and steps ``t`` of one call (`gps.MDGPSPhase` calls once per
    local controller, with all its samples), and reports that component's mean and
    covariance at every step. A left controller is then compared with the policy's left
    mode, a right one with its right mode. With on-policy sampling the samples are the
    policy's own, split by the side they passed (:class:`QuadrotorPolicySampler`), so the
    component followed is the one the policy itself used on that side. The MLP is a mixture
    of one component, which is then always the one followed; the MDN's components play the
    SNN's configurations.

    Args:
        mixture: the policy's mixture (:func:`policy_mixture`).
        actions_of: ``observations (N, T, obs_dim) -> executed actions (N, T, m)`` for a
            :meth:`prob` called without actions (e.g. :meth:`QuadrotorSampler.actions_for`).
        model: the network ``mixture`` was made from (:meth:`of`), which
            :class:`QuadrotorPolicySampler` flies; None when only linearized.

    Attributes:
        chosen: the configuration chosen at each call so far, in order.
    """

    def __init__(self, mixture: MixtureFunction,
                 actions_of: Callable[[np.ndarray], np.ndarray] | None = None,
                 model: nn.Module | None = None) -> None:
        if not callable(mixture):
            raise ValueError(f"mixture must be callable, got {mixture!r}")
        self.mixture, self.actions_of, self.model = mixture, actions_of, model
        self.chosen: list[int] = []

    @classmethod
    def of(cls, model: nn.Module, actions_of: Callable[[np.ndarray], np.ndarray] | None = None
           ) -> ComponentFollowingPolicy:
        """The policy of a trained network (:func:`policy_mixture`), which it keeps as ``model``."""
        return cls(policy_mixture(model), actions_of, model)

    def follow(self, observations: np.ndarray, actions: np.ndarray
               ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """The component the trajectories ``(observations, actions)`` follow.

        Args:
            observations: ``(N, T, obs_dim)``.
            actions: the actions taken, ``(N, T, m)``.

        Returns:
            ``(k*, log_posterior (K,), means (N, T, m), stds (N, T, m))``: the chosen
            configuration, the normalized log posterior of every configuration, and the chosen
            one's means and standard deviations at every step.
        """
        observations, actions = np.asarray(observations, float), np.asarray(actions, float)
        if observations.ndim != 3 or actions.shape[:2] != observations.shape[:2] or (
                actions.ndim != 3):
            raise ValueError(f"need observations (N, T, obs_dim) and actions (N, T, m), got "
                             f"{observations.shape} and {actions.shape}")
        count, horizon, m = actions.shape
        log_weights, means, stds = self.mixture(observations.reshape(count * horizon, -1))
        components = log_weights.shape[1]
        if (log_weights.shape != (count * horizon, components)
                or means.shape != (count * horizon, components, m) or stds.shape != means.shape):
            raise ValueError(f"the mixture returned {log_weights.shape}, {means.shape}, "
                             f"{stds.shape} for {count * horizon} observations and {m} actions")
        u = actions.reshape(count * horizon, 1, m)
        log_normal = -0.5 * (((u - means) / stds) ** 2 + 2.0 * np.log(stds)
                             + math.log(2.0 * math.pi)).sum(axis=2)
        score = (log_weights + log_normal).sum(axis=0)
        best = int(np.argmax(score))
        shift = score.max()
        log_posterior = score - (shift + np.log(np.exp(score - shift).sum()))
        return (best, log_posterior, means[:, best].reshape(count, horizon, m),
                stds[:, best].reshape(count, horizon, m))

    def prob(self, observations: np.ndarray, actions: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Means ``(N, T, m)`` and diagonal covariances ``(N, T, m, m)`` of the followed component.

        Args:
            observations: ``(N, T, obs_dim)``.
            actions: the actions taken there, ``(N, T, m)``; default ``actions_of``'s.

        Raises:
            ValueError: no actions given and no ``actions_of``.
        """
        if actions is None:
            if self.actions_of is None:
                raise ValueError("prob needs the samples' actions: pass them, or actions_of")
            actions = self.actions_of(observations)
        best, _, means, stds = self.follow(observations, actions)
        self.chosen.append(best)
        covariances = np.einsum("ntm,mk->ntmk", stds**2, np.eye(stds.shape[-1]))
        return means, covariances

    def __repr__(self) -> str:
        return f"ComponentFollowingPolicy(chosen={self.chosen})"


# -- the phase, the S-step and the records ---------------------------------------------------------


def mdgps_phase(controllers: LocalControllers, sampler: QuadrotorSampler | None,
                settings: DemoSettings, kl_step: float, fitted_dynamics: bool = False,
                policy_sampler: QuadrotorPolicySampler | None = None, **phase_kwargs: Any
                ) -> MDGPSPhase:
    """`gps.MDGPSPhase` for the quadrotor: its cost and (by default) its analytic model.

    Args:
        controllers: the initial local controllers.
        sampler: their sampler (``None`` with a ``policy_sampler``: the phase then samples the
            policy at every iteration it is called for, and cannot run iteration 0).
        settings: the demonstrations' settings (the cost's weights, speed reference, margin).
        kl_step: ``> 0``, nats per step (see `gps.MDGPSPhase`).
        fitted_dynamics: fit linear-Gaussian dynamics to the samples instead of linearizing
            the env's `quadrotor_gym.QuadrotorDynamics` along them.
        policy_sampler: with one, the phase samples the global policy (``sampling="policy"``,
            the controllers' conditions as its conditions); without, the controllers.
        **phase_kwargs: more `gps.MDGPSPhase` arguments (``eta``, ``step_bounds``, ...).
    """
    if sampler is None and policy_sampler is None:
        raise ValueError("mdgps_phase needs a sampler of the controllers or a policy_sampler")
    env_id, env_kwargs = ((sampler.env_id, sampler.env_kwargs) if sampler is not None else
                          (policy_sampler.env_id, policy_sampler.env_kwargs))  # type: ignore
    env = gym.make(env_id, **env_kwargs)
    try:
        dynamics = getattr(env.unwrapped, "dynamics", None)
        if dynamics is None:
            raise ValueError(f"the sampler's env {env_id} has no analytic dynamics")
        cost = obstacle_cost(env, settings)
    finally:
        env.close()
    return MDGPSPhase(controllers.controllers, sampler, cost, kl_step=kl_step,
                      dynamics=None if fitted_dynamics else dynamics,
                      sampling="controllers" if policy_sampler is None else "policy",
                      policy_sampler=policy_sampler,
                      conditions=controllers.condition_ids.tolist(),
                      **phase_kwargs)


def s_step(policy: nn.Module, dataset: DemoDataset | Sequence[DemoDataset], trainer: EMTrainer,
           epochs: int, precision_scale: float = 1.0, progress: bool = False
           ) -> tuple[nn.Module, TrainingHistory]:
    """MDGPS's S-step: EM training continued from ``policy`` on the new controllers' targets.

    A copy of ``policy`` is fitted to ``dataset.transitions()``: the mean actions as targets,
    weighted by their precisions times ``precision_scale``. Its observation normalization, its
    output layer and the modes it found are kept (the projection continues from the current
    policy), so ``trainer`` must not reset them.

    Args:
        policy: the current global policy, any model `snn_policy.EMTrainer` trains (the SNN's
            `snn_policy.SNNPolicy`, the MLP's SB3 ``MlpPolicy``, the `snn_policy.MDN`); left
            unchanged.
        dataset: the targets (:func:`episode_targets`), or several datasets trained on together
            (e.g. the demonstrations and every iteration's targets so far).
        trainer: an `snn_policy.EMTrainer` with ``annealing=None, init_output=False``.
        epochs: passes over the data.
        precision_scale: factor on the targets' precisions (e.g. the first iteration's
            ``TrainingHistory.precision_scale`` times the run's own scale).
        progress: show a progress bar.

    Returns:
        The trained copy (in eval mode) and its training history.
    """
    if trainer.annealing is not None or trainer.init_output:
        raise ValueError("the S-step continues from the current policy: pass an EMTrainer "
                         "with annealing=None and init_output=False")
    if not (math.isfinite(precision_scale) and precision_scale > 0):
        raise ValueError(f"precision_scale must be a positive finite number, got "
                         f"{precision_scale!r}")
    parts = [dataset] if isinstance(dataset, DemoDataset) else list(dataset)
    if not parts:
        raise ValueError("the S-step needs at least one dataset")
    model = copy.deepcopy(policy)
    data = (parts[0] if len(parts) == 1 else DemoDataset.concatenate(parts)).transitions()
    history = trainer.fit(model, data["observations"], data["action_means"],
                          target_precisions=data["action_precisions"] * precision_scale,
                          epochs=epochs, progress=progress)
    return model.eval(), history


def iteration_record(record: MDGPSIteration, outcomes: dict[int, list[SampleOutcome]],
                     chosen: Sequence[int], iteration: int) -> dict[str, Any]:
    """A JSON-ready summary of one MDGPS iteration.

    Args:
        record: the phase's record of the iteration.
        outcomes: the sampler's outcomes of it (per controller, or per condition for the
            policy's samples).
        chosen: the configuration the policy followed for each controller that had a C-step,
            in their order.
        iteration: the iteration's number in the run (the first, supervised one is 1).

    Returns:
        ``iteration``; ``sampling`` (``"controllers"`` or ``"policy"``); ``cost`` (mean total
        cost of the samples, over the controllers that got some) and ``costs`` (per
        controller, ``None`` where none); ``crash_rate`` and ``success_rate`` of the samples'
        episodes; ``kl``, ``kl_bound`` and ``eta`` (means over the C-steps, nats and cost
        units per nat) with ``kls``, ``kl_bounds`` and ``etas`` per controller (``None``
        where it kept its controller); ``kept`` (those controllers: no sample this
        iteration), ``failed`` and ``failures`` (those whose C-step found no multiplier
        meeting the bound, and why: they kept their controllers too), ``sample_counts`` (per
        controller) and ``unassigned`` (samples of no controller); ``step_multiplier``,
        ``predicted_improvement``, ``actual_improvement``; ``components`` (per controller,
        ``chosen``, ``None`` where it had no sample).
    """
    episodes = [o for index in sorted(outcomes) for o in outcomes[index]]
    steps = record.c_steps
    kls = [None if step is None else step.kl for step in steps]
    bounds = [None if step is None else step.kl_bound for step in steps]
    etas = [None if step is None else step.eta for step in steps]
    components: list[int | None] = []
    followed = iter(chosen)  # one per controller with samples (a failed C-step's too)
    for index, step in enumerate(steps):
        sampled = step is not None or index in record.failed
        components.append(int(next(followed)) if sampled else None)

    def mean(values: Sequence[float | None]) -> float | None:
        present = [v for v in values if v is not None]
        return float(np.mean(present)) if present else None

    costs = [None if not math.isfinite(c) else float(c) for c in record.costs]
    counts = ([] if record.sample_counts is None else
              [int(c) for c in record.sample_counts])
    return {
        "iteration": iteration, "sampling": record.sampling,
        "cost": mean(costs), "costs": costs,
        "crash_rate": float(np.mean([o.crash_reason is not None for o in episodes])),
        "success_rate": float(np.mean([o.success for o in episodes])),
        "kl": mean(kls), "kls": kls, "kl_bound": mean(bounds), "kl_bounds": bounds,
        "eta": mean(etas), "etas": etas,
        "kept": list(record.kept), "failed": list(record.failed),
        "failures": [record.failures[i] for i in record.failed], "sample_counts": counts,
        "unassigned": len(episodes) - sum(counts) if counts else 0,
        "step_multiplier": record.step_multiplier,
        "predicted_improvement": record.predicted_improvement,
        "actual_improvement": record.actual_improvement,
        "components": components,
    }


def plot_iterations(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Cost, crash rate and KL per iteration (``gps_iterations.png``), written atomically.

    Args:
        path: the PNG to write.
        rows: per policy and iteration, ``iteration``, ``policy`` (the guided policy's first
            row, e.g. ``SNN(15)``: one line each; absent: one policy) and ``cost``,
            ``crash_rate`` (of the samples), ``kl``, ``kl_bound`` and ``policy_crash_rate``
            (of the policy's test rollouts); ``None`` where an iteration has no value (the
            first has no C-step).
    """
    # matplotlib (and torch, which snnpc.runfolder loads) only when reporting
    from matplotlib.figure import Figure

    from snnpc.runfolder import write_atomic

    policies = list(dict.fromkeys(row.get("policy", "") for row in rows))

    def series(policy: str, key: str) -> tuple[list[int], list[float]]:
        pairs = [(row["iteration"], row[key]) for row in rows
                 if row.get("policy", "") == policy and row.get(key) is not None]
        return [i for i, _ in pairs], [float(v) for _, v in pairs]

    fig = Figure(figsize=(10, 3.4))
    cost_ax, crash_ax, kl_ax = fig.subplots(1, 3)
    for n, policy in enumerate(policies):
        color = f"C{n}"
        label = f"{policy} " if policy else ""
        cost_ax.plot(*series(policy, "cost"), "o-", color=color, label=policy or None)
        crash_ax.plot(*series(policy, "crash_rate"), "o-", color=color,
                      label=f"{label}samples")
        crash_ax.plot(*series(policy, "policy_crash_rate"), "s--", color=color,
                      label=f"{label}policy (test)")
        kl_ax.plot(*series(policy, "kl"), "o-", color=color, label=f"{label}KL(p || pi_lin)")
        kl_ax.plot(*series(policy, "kl_bound"), ":", color=color, label=f"{label}bound")
    cost_ax.set(xlabel="iteration", ylabel="mean total cost of the samples",
                title="trajectory cost")
    crash_ax.set(xlabel="iteration", ylabel="crash rate", ylim=(-0.05, 1.05),
                 title="crashes")
    kl_ax.set(xlabel="iteration", ylabel="nats per trajectory", title="C-step KL")
    for ax in (cost_ax, crash_ax, kl_ax):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
        ax.set_xticks(sorted({row["iteration"] for row in rows}))
        ax.tick_params(labelsize=7)
    fig.suptitle("mirror-descent guided policy search, per iteration (means over seeds)",
                 fontsize=9)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


def iterations_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The per-iteration table (markdown) of :func:`plot_iterations`'s rows.

    A row's ``sampling`` (``"policy"`` or ``"controllers"``) says what its samples came
    from; the header says so when all agree.
    """

    def cell(value: Any, fmt: str) -> str:
        return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)
                                        ) else format(value, fmt)

    modes = {row["sampling"] for row in rows if row.get("sampling") is not None}
    source = {"policy": "the global policy from each condition's start (on-policy; each "
                        "sample assigned to the local controller of the side it passed)",
              "controllers": "the local controllers"}
    sampled = source[modes.pop()] if len(modes) == 1 else "the local controllers or the policy"
    lines = ["## Guided policy search, per iteration", "",
             f"Iteration 1 is the supervised phase on the demonstrations; each later one samples "
             f"{sampled}, runs the C-step (KL to the policy's followed component within the "
             f"bound) and fits the policy to the new controllers' actions at the samples' "
             f"states. Sample cost and crash rate are of that iteration's samples; KL in nats "
             f"per trajectory, means over controllers and seeds.", "",
             "| iteration | policy | sample cost | sample %crash | KL | KL bound | eta "
             "| step multiplier | policy %crash | policy side entropy |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        crash = row.get("crash_rate")
        policy_crash = row.get("policy_crash_rate")
        lines.append(
            f"| {row['iteration']} | {row['method']} | {cell(row.get('cost'), '.1f')} "
            f"| {cell(None if crash is None else 100 * crash, '.1f')} "
            f"| {cell(row.get('kl'), '.2f')} | {cell(row.get('kl_bound'), '.2f')} "
            f"| {cell(row.get('eta'), '.3g')} | {cell(row.get('step_multiplier'), '.3g')} "
            f"| {cell(None if policy_crash is None else 100 * policy_crash, '.1f')} "
            f"| {cell(row.get('policy_side_entropy'), '.2f')} |")
    return "\n".join(lines) + "\n"
