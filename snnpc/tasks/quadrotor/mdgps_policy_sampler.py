"""On-policy MDGPS on ``QuadrotorObstacle-v0``: the global policy flown from each condition.

:class:`QuadrotorPolicySampler` flies the global policy from each condition's initial state
instead of the local controllers, several samples in lockstep per task (:func:`_fly_policy`,
on an executor or here), and assigns each sample to the controller of the side it passed. Its
samples have ``T`` steps as the controllers' do (see `snnpc.tasks.quadrotor.mdgps_samplers`),
and it replays samples saved before, so a resumed run draws nothing twice.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gps import DemoDataset, TrajectorySamples
from snnpc.tasks.quadrotor.mdgps_adapters import (
    ComponentFollowingPolicy,
    HeldConfiguration,
    MixtureFunction,
    policy_mixture,
)
from snnpc.tasks.quadrotor.mdgps_controllers import LocalControllers
from snnpc.tasks.quadrotor.mdgps_samplers import SampleOutcome
from snnpc.tasks.quadrotor.solver import SIDES, side_modes

if TYPE_CHECKING:  # torch only when a policy flies
    from torch import nn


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
    `snnpc.tasks.quadrotor.mdgps_samplers` and :func:`_fly_policy`). Each sample is assigned to
    the controller of its condition and the side it passed (or, when it did not pass the
    cylinder, the side it was on at its episode's end); one of a side that its condition has no
    controller of is assigned to none (``-1``) and not trained on. Call :meth:`begin` before
    each MDGPS iteration: its seed makes condition ``c``'s draws come from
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
