"""MDGPS's samples of the local controllers, flown in the PyBullet env.

:class:`QuadrotorSampler` flies a controller from its condition's initial state
(:func:`~snnpc.tasks.quadrotor.rollout_controller`), ``N`` times, and keeps the episodes'
outcomes (:class:`SampleOutcome`: side, crash, success); it can replay samples saved before, so a
resumed run draws nothing twice. The policy's samples (on-policy MDGPS) are
:mod:`~snnpc.tasks.quadrotor.mdgps_policy_sampler`'s.

**Fixed-length samples.** MDGPS needs ``T`` steps (the controllers' horizon) from every sample,
while an episode ends at the goal line (about 130 of 150 steps), at a crash or at the env's
time limit. A sample is therefore the episode's first ``T`` steps and, when the episode ended
sooner, its continuation in the same PyBullet world with the same controller (or policy) and
noise: the vehicle flies on past the goal line, or stays where it crashed (the policy's samples
hold the crashed state, see :class:`~snnpc.tasks.quadrotor.QuadrotorPolicySampler`). The local
models and the cost see all ``T`` steps; the S-step trains on the steps of the episode only
(:func:`~snnpc.tasks.quadrotor.episode_targets`), as the first iteration did on the
demonstrations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gps import DemoDataset, LinearGaussianController, TrajectorySamples
from snnpc.tasks.quadrotor.mdgps_controllers import LocalControllers
from snnpc.tasks.quadrotor.rollouts import rollout_controller
from snnpc.tasks.quadrotor.solver import SIDES, side_modes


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
