"""The guided policy search loop: trajectory optimization, then supervised learning.

Guided policy search (Levine & Abbeel 2014) splits policy search into two easy phases. The
trajectory phase computes a locally optimal linear-Gaussian controller per initial condition and
samples demonstrations from it; the supervised phase fits one global policy to all of them.
The paper (Section 2.1) runs a single iteration, which is the default here.

Multi-iteration GPS alternates the phases, and each later trajectory phase is constrained to
stay near the current policy, ``KL(p_i || pi_theta) <= epsilon`` (so the policy can follow the
controllers and the controllers visit the states the policy reaches). That is why a trajectory
phase receives the iteration index and the current policy: a KL-constrained phase adds the
policy's log-likelihood to the iLQG cost (a quadratic term per step for a Gaussian policy
linearized along the trajectory) and reads its dual step size from the previous iteration.
A phase that ignores the policy (plain demonstrations, as
``snnpc.tasks.quadrotor.DemonstrationPhase``) only supports one iteration; more need a
policy-aware phase, such as :class:`gps.MDGPSPhase` (mirror-descent GPS, Montgomery & Levine
2016). A phase may return its demonstrations with a record of what it did (a
:class:`PhaseOutput`, e.g. MDGPS's costs, KLs, multipliers and step size), which the result
keeps per iteration.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from gps.dataset import DemoDataset

PolicyT = TypeVar("PolicyT")


@dataclass(frozen=True, eq=False)
class PhaseOutput:
    """A trajectory phase's demonstrations, with a record of the iteration.

    Attributes:
        dataset: the demonstrations the supervised phase trains on.
        record: anything the phase reports about the iteration (kept in
            :attr:`GPSResult.records`).
    """

    dataset: DemoDataset
    record: Any


#: ``(iteration, policy or None) -> DemoDataset | PhaseOutput``: the trajectory phase.
TrajectoryPhase = Callable[[int, Any], DemoDataset | PhaseOutput]
#: ``dataset -> policy``: the supervised phase (e.g. an EM trainer's ``fit``).
SupervisedPhase = Callable[[DemoDataset], PolicyT]


@dataclass(frozen=True, eq=False)
class GPSResult(Generic[PolicyT]):
    """What :meth:`GuidedPolicySearch.run` produced.

    Attributes:
        policy: the policy of the last iteration.
        policies: the policy of every iteration.
        datasets: the demonstrations of every iteration.
        timings: per iteration, seconds of the ``"trajectory"`` and ``"supervised"`` phases.
        records: per iteration, the trajectory phase's record (``None`` where it returned a
            bare :class:`DemoDataset`).
    """

    policy: PolicyT
    policies: tuple[PolicyT, ...]
    datasets: tuple[DemoDataset, ...]
    timings: tuple[dict[str, float], ...]
    records: tuple[Any, ...]


class GuidedPolicySearch(Generic[PolicyT]):
    """Alternate a trajectory phase and a supervised phase for ``n_iterations``.

    Iteration ``i`` calls ``trajectory_phase(i, policy)`` (``policy`` is ``None`` at ``i = 0``,
    then the previous iteration's) and fits ``policy = supervised(dataset)`` on that
    iteration's demonstrations. A search may also start later, from a policy trained before
    (``run(policy, first_iteration)``): a pipeline that trained its first policy on its own
    hands it to the later iterations.

    Args:
        supervised: the supervised phase, ``fit(dataset) -> policy`` (for a trainer object,
            pass its bound ``fit`` method).
        trajectory_phase: ``(iteration, policy) -> DemoDataset`` (or a :class:`PhaseOutput`),
            e.g. a task's demonstration collection, or a :class:`gps.MDGPSPhase`.
        n_iterations: GPS iterations (1, as in the paper). More than one needs a
            ``trajectory_phase`` with ``policy_aware = True`` (one that constrains the
            controllers to the current policy, see the module docstring).
    """

    def __init__(self, supervised: SupervisedPhase, trajectory_phase: TrajectoryPhase,
                 n_iterations: int = 1) -> None:
        if not callable(supervised):
            raise ValueError(f"supervised must be callable (dataset -> policy), got "
                             f"{supervised!r}")
        if not callable(trajectory_phase):
            raise ValueError(f"trajectory_phase must be callable (iteration, policy) -> "
                             f"DemoDataset, got {trajectory_phase!r}")
        if isinstance(n_iterations, bool) or not isinstance(n_iterations, int) or (
                n_iterations < 1):
            raise ValueError(f"n_iterations must be a positive integer, got {n_iterations!r}")
        if n_iterations > 1 and not getattr(trajectory_phase, "policy_aware", False):
            raise ValueError(
                f"n_iterations={n_iterations} needs a policy-aware trajectory phase (attribute "
                f"policy_aware = True, e.g. iLQG with a KL constraint to the current policy); "
                f"{trajectory_phase!r} ignores the policy, so later iterations would repeat "
                f"the first")
        self.supervised = supervised
        self.trajectory_phase = trajectory_phase
        self.n_iterations = n_iterations

    def run(self, policy: PolicyT | None = None, first_iteration: int = 0
            ) -> GPSResult[PolicyT]:
        """Run iterations ``first_iteration`` to ``n_iterations - 1``; see the class docstring.

        Args:
            policy: the policy the first of them starts from (``None`` at iteration 0).
            first_iteration: where to start; later than 0 needs the policy of the iteration
                before.

        Returns:
            The policies, datasets, timings and records of the iterations run.
        """
        if isinstance(first_iteration, bool) or not isinstance(first_iteration, int) or not (
                0 <= first_iteration < self.n_iterations):
            raise ValueError(f"first_iteration must be an integer in [0, n_iterations = "
                             f"{self.n_iterations}), got {first_iteration!r}")
        if first_iteration > 0 and policy is None:
            raise ValueError(f"first_iteration={first_iteration} needs the policy of the "
                             f"iteration before")
        policies, datasets, timings, records = [], [], [], []
        for iteration in range(first_iteration, self.n_iterations):
            start = time.perf_counter()
            output = self.trajectory_phase(iteration, policy)
            dataset, record = ((output.dataset, output.record) if isinstance(output, PhaseOutput)
                               else (output, None))
            if not isinstance(dataset, DemoDataset):
                raise TypeError(f"the trajectory phase must return a gps.DemoDataset or a "
                                f"gps.PhaseOutput holding one, got {type(dataset).__name__}")
            middle = time.perf_counter()
            policy = self.supervised(dataset)
            timings.append({"trajectory": middle - start,
                            "supervised": time.perf_counter() - middle})
            policies.append(policy)
            datasets.append(dataset)
            records.append(record)
        return GPSResult(policy=policies[-1], policies=tuple(policies), datasets=tuple(datasets),
                         timings=tuple(timings), records=tuple(records))

    def __repr__(self) -> str:
        return (f"GuidedPolicySearch(supervised={self.supervised!r}, trajectory_phase="
                f"{self.trajectory_phase!r}, n_iterations={self.n_iterations})")
