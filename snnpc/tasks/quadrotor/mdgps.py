"""Mirror-descent guided policy search on ``QuadrotorObstacle-v0``: the glue of `gps.MDGPSPhase`.

`gps.MDGPSPhase` knows no system; the quadrotor task gives it its pieces, one module each:

- **local controllers** (`snnpc.tasks.quadrotor.mdgps_controllers`): one per (condition, side),
  both modes of every condition kept: those the demonstrations were flown with
  (`collect_demonstrations_and_controllers`), or re-solved from what a demonstrations file
  records;
- **the samplers**: the controllers' (`snnpc.tasks.quadrotor.mdgps_samplers`: each flown ``N``
  times from its condition's initial state in the PyBullet env, each sample ``T`` steps long)
  and the global policy's (on-policy MDGPS, `snnpc.tasks.quadrotor.mdgps_policy_sampler`: the
  policy flown from each condition, each sample assigned to the controller of the side it
  passed). Both can replay samples saved before, so a resumed run draws nothing twice;
- **the global policy** (`snnpc.tasks.quadrotor.mdgps_adapters`, which knows no system): a
  trained policy (the SNN, the MDN, or the MLP as a mixture of one Gaussian) as a
  `gps.GaussianPolicy` that follows, along each local controller's samples, the one
  configuration those samples took;
- **the report** (`snnpc.tasks.quadrotor.mdgps_report`): the per-iteration figure and table.

This module holds the loop's phases: the phase itself (:func:`mdgps_phase`: the
demonstrations' own `~snnpc.tasks.quadrotor.ObstacleAvoidanceCost`, and the env's analytic
`quadrotor_gym.QuadrotorDynamics` (exact Jacobians) linearized along the samples, or
linear-Gaussian dynamics fitted to them); the S-step's targets (:func:`episode_targets`: the
new controllers' mean actions weighted by their precisions, on the steps of each sample's
episode only, as the first iteration trained on the demonstrations; optionally floored,
:func:`floor_target_covariances`); the S-step (:func:`s_step`: the project's EM training,
`snn_policy.EMTrainer`, continued from the current policy); and each iteration's record
(:func:`iteration_record`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from gps import DemoDataset, MDGPSIteration, MDGPSPhase
from snnpc.tasks.quadrotor.mdgps_controllers import LocalControllers
from snnpc.tasks.quadrotor.mdgps_policy_sampler import QuadrotorPolicySampler
from snnpc.tasks.quadrotor.mdgps_samplers import QuadrotorSampler, SampleOutcome
from snnpc.tasks.quadrotor.solver import DemoSettings, obstacle_cost

if TYPE_CHECKING:  # torch and snn_policy only when a policy is trained
    from torch import nn

    from snn_policy import EMTrainer, TrainingHistory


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
