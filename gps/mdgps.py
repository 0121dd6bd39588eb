"""Mirror-descent guided policy search (Montgomery & Levine 2016), off- and on-policy, generic.

:class:`MDGPSPhase` is a policy-aware trajectory phase of :class:`gps.GuidedPolicySearch`. Each
call is one MDGPS iteration over a list of local linear-Gaussian controllers (one per initial
condition, or several per condition, one per mode: each keeps its own and they are never
merged):

1. **sample**, one of two ways (``sampling``):

   - ``"controllers"`` (off-policy): the caller's ``sampler`` runs each local
     controller and returns :class:`TrajectorySamples`;
   - ``"policy"`` (on-policy; the Berkeley GPS code's ``sample_on_policy``): the
     caller's ``policy_sampler`` flies the current global policy from each condition's start
     and says which of that condition's controllers each sample belongs to (e.g. the mode it
     took). The local models, the policy's linearization and the C-step of a controller then
     live around the states the policy itself visits, and the S-step labels those states, which
     is what removes the covariate shift of imitation (the policy is trained where it goes). A
     controller that gets no sample keeps its controller this iteration (its C-step is
     ``None``), and no sample ever goes to another condition's controller;

2. **local models**: dynamics fitted to each controller's samples
   (:func:`gps.local_models.fit_dynamics`) or an analytic :class:`gps.Dynamics` linearized
   along them, and the cost's quadratic model;
3. **linearize the policy**: the global policy (a :class:`gps.GaussianPolicy`) is queried at
   the samples and fitted by a time-varying linear-Gaussian ``pi_lin``;
4. **step adaptation**: the KL step is rescaled from the previous iteration's predicted and
   actual improvement of the global policy (:func:`step_multiplier`);
5. **C-step**: each controller becomes the best one within
   ``KL(p || pi_lin) <= kl_step * multiplier * T`` (:func:`gps.c_step.c_step`);
6. the phase returns the samples with the new controllers' mean actions and covariances as
   supervised targets (a :class:`gps.DemoDataset`, whose ``transitions()`` carry the
   precisions that weight the loss), and :class:`gps.GuidedPolicySearch` runs the **S-step**,
   the caller's supervised phase, on them.

Iteration 0 has no policy yet: it samples the initial controllers (with ``sampler``, in either
mode) and hands them to the S-step unchanged, so the policy first imitates them (as the Berkeley
GPS code does), and the C-steps start at iteration 1.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gps.c_step import CStepError, CStepResult, c_step
from gps.checks import finite_array
from gps.controller import LinearGaussianController
from gps.dataset import DemoDataset
from gps.guided_policy_search import PhaseOutput
from gps.local_models import fit_dynamics, linearize_dynamics, local_cost
from gps.policy_linearization import fit_policy_linearization
from gps.protocols import Cost, CostDerivatives, Dynamics, GaussianPolicy
from gps.trajectory_distribution import LinearGaussianDynamics, expected_cost

#: How an MDGPS iteration samples (:class:`MDGPSPhase`'s ``sampling``).
SAMPLING_MODES = ("controllers", "policy")


class TrajectorySamples:
    """Sample trajectories of one local controller, or of the policy (float64, validated).

    Args:
        states: ``X``, shape ``(N, T + 1, n)``.
        actions: the executed actions ``U``, shape ``(N, T, m)``.
        observations: what the global policy sees at each step, shape ``(N, T, obs_dim)``;
            default the states ``X[:, :-1]``.
        success: whether each trajectory succeeded, ``N`` booleans; default all ``True``.
    """

    def __init__(self, states: np.ndarray, actions: np.ndarray,
                 observations: np.ndarray | None = None, success: np.ndarray | None = None
                 ) -> None:
        X = finite_array(states, "states", (None, None, None))
        if X.shape[0] == 0 or X.shape[1] < 2 or X.shape[2] == 0:
            raise ValueError(f"states must have shape (N, T + 1, n) with N, T, n >= 1, got "
                             f"{X.shape}")
        count, horizon = X.shape[0], X.shape[1] - 1
        self.states = X
        self.actions = finite_array(actions, "actions", (count, horizon, None))
        self.observations = (X[:, :-1] if observations is None
                             else finite_array(observations, "observations",
                                               (count, horizon, None)))
        self.success = (np.ones(count, dtype=bool) if success is None
                        else np.asarray(success))
        if self.success.shape != (count,) or self.success.dtype != bool:
            raise ValueError(f"success must be {count} booleans, got {success!r}")

    def __len__(self) -> int:
        return self.states.shape[0]

    def subset(self, rows: np.ndarray) -> TrajectorySamples:
        """The trajectories ``rows`` (indices or a boolean mask), in that order."""
        return TrajectorySamples(self.states[rows], self.actions[rows], self.observations[rows],
                                 self.success[rows])

    def __repr__(self) -> str:
        return f"TrajectorySamples(N={self.states.shape[0]}, T={self.actions.shape[1]})"


#: ``(index, controller) -> TrajectorySamples``: runs local controller ``index``.
Sampler = Callable[[int, LinearGaussianController], TrajectorySamples]
#: ``(condition, policy) -> (TrajectorySamples, assignment)``: flies the global policy (the
#: object the phase was called with) from condition ``condition``'s start; ``assignment``
#: holds one integer per sample, the index (into the phase's controllers) of the local
#: controller of that condition it belongs to, or ``-1`` for none.
PolicySampler = Callable[[int, Any], tuple[TrajectorySamples, np.ndarray]]
#: ``(X (N, T + 1, n), U (N, T, m)) -> LinearGaussianDynamics``: a local dynamics model.
LocalDynamics = Callable[[np.ndarray, np.ndarray], LinearGaussianDynamics]


@dataclass(frozen=True, eq=False)
class MDGPSIteration:
    """What one MDGPS iteration did (:attr:`gps.GPSResult.records`).

    Attributes:
        iteration: the iteration index.
        costs: per local controller, the mean total cost of the samples this iteration drew
            for it (before its C-step), shape ``(C,)``, cost units; NaN for a controller that
            got no sample.
        c_steps: one entry per controller: its :class:`gps.c_step.CStepResult` (new
            controller, ``eta``, KL and its bound), or ``None`` where it kept its controller
            (no sample, or a C-step that failed); empty at iteration 0, which has no policy.
        step_multiplier: the multiplier of ``kl_step`` this iteration's C-steps used.
        predicted_improvement: the previous C-steps' predicted improvement, mean over the
            controllers that had a C-step then and have samples now, of
            ``E[cost | previous pi_lin] - E[cost | previous new controller]`` in the previous
            local models; ``None`` without such a controller.
        actual_improvement: over the same controllers, ``E[cost | previous pi_lin]``
            (previous models) minus ``E[cost | pi_lin]`` (this iteration's models and
            linearizations): how much the global policy improved; ``None`` likewise.
        sampling: ``"controllers"`` or ``"policy"``: what this iteration's samples came from.
        sample_counts: per controller, the samples it got, shape ``(C,)`` integers.
        unassigned: policy samples that belonged to no controller (not trained on).
        failures: the controllers whose C-step found no ``eta`` meeting the KL bound
            (:class:`gps.CStepError`, e.g. a policy linearized along samples that crashed into
            a degenerate distribution), each with the error's message; each kept its
            controller. :attr:`failed` lists them.
    """

    iteration: int
    costs: np.ndarray
    c_steps: tuple[CStepResult | None, ...]
    step_multiplier: float
    predicted_improvement: float | None
    actual_improvement: float | None
    sampling: str = "controllers"
    sample_counts: np.ndarray | None = None
    unassigned: int = 0
    failures: Mapping[int, str] = field(default_factory=dict)

    @property
    def kl(self) -> np.ndarray:
        """The C-steps' KLs, shape ``(C,)`` (NaN where kept; empty without C-steps), nats."""
        return np.array([np.nan if result is None else result.kl for result in self.c_steps])

    @property
    def eta(self) -> np.ndarray:
        """The C-steps' multipliers, shape ``(C,)`` (NaN where kept; empty without C-steps)."""
        return np.array([np.nan if result is None else result.eta for result in self.c_steps])

    @property
    def failed(self) -> tuple[int, ...]:
        """The controllers whose C-step failed (``failures``' keys), in increasing order."""
        return tuple(sorted(self.failures))

    @property
    def kept(self) -> tuple[int, ...]:
        """The controllers that got no sample and kept their controller (no C-step)."""
        return tuple(i for i, result in enumerate(self.c_steps)
                     if result is None and i not in self.failed)


def step_multiplier(predicted: float, actual: float, previous: float,
                    bounds: tuple[float, float] = (0.01, 10.0)) -> float:
    """The Berkeley GPS code's step-size rule.

    The improvement is modelled as ``I(KL) = a KL + b KL^2`` through the predicted (linear) and
    actual improvement at the previous KL; its maximum lies at
    ``pred / (2 (pred - actual))`` times the previous KL. So the new multiplier is
    ``clip(pred / (2 max(1e-4, pred - actual)), 0.1, 5) * previous``, clipped to ``bounds``.

    Args:
        predicted: the improvement the previous C-steps predicted, cost units.
        actual: the improvement obtained, cost units.
        previous: the previous multiplier.
        bounds: ``(smallest, largest)`` multiplier.

    Returns:
        The new multiplier.
    """
    for name, value in (("predicted", predicted), ("actual", actual), ("previous", previous)):
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    change = predicted / (2.0 * max(1e-4, predicted - actual))
    return float(np.clip(np.clip(change, 0.1, 5.0) * previous, *bounds))


@dataclass(frozen=True, eq=False)
class _Batch:
    """One controller's samples of an iteration: which of the drawn ones they are."""

    samples: TrajectorySamples
    rows: np.ndarray  # each one's index among what its sampler call returned
    cost: float  # their mean total cost


class MDGPSPhase:
    """The MDGPS trajectory phase (see the module docstring); ``policy_aware`` is True.

    Args:
        controllers: the initial local controllers, one per condition (or per condition and
            mode, see ``conditions``).
        sampler: ``(index, controller) -> TrajectorySamples``, at least 2 samples each: the
            samples of every iteration with ``sampling="controllers"``, and of iteration 0
            with ``sampling="policy"``; ``None`` is allowed with ``sampling="policy"`` when the
            phase is never called at iteration 0.
        cost: the :class:`gps.Cost` every controller minimizes, or one per controller.
        kl_step: ``> 0``, the KL step in nats per time step: controller ``i``'s C-step bound is
            ``kl_step * multiplier * T_i`` (the Berkeley code's ``kl_step``).
        dynamics: the local dynamics model: ``None`` fits one to each controller's samples
            (:func:`gps.local_models.fit_dynamics`); a :class:`gps.Dynamics` is linearized along
            them; any ``(X, U) -> LinearGaussianDynamics`` callable is used as it is.
        eta: the initial C-step multiplier of every controller, ``> 0``.
        step_bounds: ``(smallest, largest)`` step multiplier, ``0 < smallest <= 1 <= largest``.
        dual_tolerance: the C-step's accepted relative slack below its KL bound, in ``(0, 1)``.
        policy_prior_strength: ``>= 0``, the prior weight (in samples) of the policy
            linearization's fit (:func:`gps.policy_linearization.fit_policy_linearization`).
        sampling: ``"controllers"`` (the default) or ``"policy"`` (see the module docstring).
        policy_sampler: ``(condition, policy) -> (TrajectorySamples, assignment)``, needed with
            ``sampling="policy"`` (see :data:`PolicySampler`).
        conditions: the condition of each controller, integers ``>= 0``; default one condition
            per controller (``0 .. C - 1``). The policy sampler is called once per condition,
            in increasing order.

    Attributes:
        controllers: the current local controllers (after the latest C-step).
        multiplier: the current step multiplier.
        etas: the current multiplier of each controller's KL constraint.

    The phase keeps its state across calls; iteration 0 resets it to the initial controllers.
    """

    policy_aware = True

    def __init__(self, controllers: Sequence[LinearGaussianController], sampler: Sampler | None,
                 cost: Cost | Sequence[Cost], *, kl_step: float,
                 dynamics: Dynamics | LocalDynamics | None = None, eta: float = 1.0,
                 step_bounds: tuple[float, float] = (0.01, 10.0), dual_tolerance: float = 0.1,
                 policy_prior_strength: float = 0.1, sampling: str = "controllers",
                 policy_sampler: PolicySampler | None = None,
                 conditions: Sequence[int] | np.ndarray | None = None) -> None:
        self.initial_controllers = tuple(controllers)
        if not self.initial_controllers or not all(
                isinstance(c, LinearGaussianController) for c in self.initial_controllers):
            raise ValueError("controllers must be a non-empty sequence of "
                             "gps.LinearGaussianController")
        if sampling not in SAMPLING_MODES:
            raise ValueError(f"sampling must be one of {SAMPLING_MODES}, got {sampling!r}")
        if not (callable(sampler) or (sampler is None and sampling == "policy")):
            raise ValueError(f"sampler must be callable (index, controller) -> "
                             f"TrajectorySamples, got {sampler!r}")
        if sampling == "policy" and not callable(policy_sampler):
            raise ValueError(f"sampling='policy' needs a policy_sampler (condition, policy) -> "
                             f"(TrajectorySamples, assignment), got {policy_sampler!r}")
        count = len(self.initial_controllers)
        self.conditions = (np.arange(count) if conditions is None
                           else np.asarray(conditions))
        if (self.conditions.shape != (count,) or self.conditions.dtype.kind not in "iu"
                or (count and self.conditions.min() < 0)):
            raise ValueError(f"conditions must hold one integer >= 0 per controller ({count}), "
                             f"got {conditions!r}")
        costs = ([cost] * count if isinstance(cost, Cost) else list(cost))
        if len(costs) != count or not all(isinstance(c, Cost) for c in costs):
            raise ValueError(f"cost must be a gps.Cost or one per controller ({count})")
        if isinstance(kl_step, bool) or not (np.isfinite(kl_step) and kl_step > 0):
            raise ValueError(f"kl_step must be a positive finite number (nats per step), got "
                             f"{kl_step!r}")
        if not (np.isfinite(eta) and eta > 0):
            raise ValueError(f"eta must be a positive finite number, got {eta!r}")
        low, high = step_bounds
        if not (np.isfinite(high) and 0 < low <= 1 <= high):
            raise ValueError(f"step_bounds must satisfy 0 < smallest <= 1 <= largest, got "
                             f"{step_bounds!r}")
        if not 0 < dual_tolerance < 1:
            raise ValueError(f"dual_tolerance must be in (0, 1), got {dual_tolerance!r}")
        if not (np.isfinite(policy_prior_strength) and policy_prior_strength >= 0):
            raise ValueError(f"policy_prior_strength must be a finite number >= 0, got "
                             f"{policy_prior_strength!r}")
        if dynamics is None:
            self.local_dynamics: LocalDynamics = fit_dynamics
        elif isinstance(dynamics, Dynamics):
            model = dynamics
            self.local_dynamics = lambda X, U: linearize_dynamics(model, X, U)
        elif callable(dynamics):
            self.local_dynamics = dynamics
        else:
            raise ValueError(f"dynamics must be None, a gps.Dynamics or a callable (X, U) -> "
                             f"LinearGaussianDynamics, got {dynamics!r}")
        self.sampler, self.costs, self.kl_step = sampler, tuple(costs), float(kl_step)
        self.sampling, self.policy_sampler = sampling, policy_sampler
        self.initial_eta, self.step_bounds = float(eta), (float(low), float(high))
        self.dual_tolerance = float(dual_tolerance)
        self.policy_prior_strength = float(policy_prior_strength)
        self._reset()

    def _reset(self) -> None:
        self.controllers = self.initial_controllers
        self.multiplier = 1.0
        self.etas = [self.initial_eta] * len(self.controllers)
        # per controller with a C-step last iteration: (model, cost model, pi_lin, new controller)
        self._previous: dict[int, tuple[LinearGaussianDynamics, CostDerivatives,
                                        LinearGaussianController, LinearGaussianController]] = {}

    def _check_shape(self, index: int, samples: TrajectorySamples, least: int) -> None:
        """Refuse samples of the wrong (T, n, m) for controller ``index``, or too few."""
        controller = self.controllers[index]
        shape = (samples.actions.shape[1], samples.states.shape[2], samples.actions.shape[2])
        want = (controller.horizon, controller.state_dim, controller.action_dim)
        if shape != want or len(samples) < least:
            raise ValueError(f"the sampler returned {len(samples)} samples of (T, n, m) = "
                             f"{shape} for controller {index}: expected at least {least} of "
                             f"{want}")

    def _mean_cost(self, index: int, samples: TrajectorySamples) -> float:
        """The mean total cost of controller ``index``'s samples (finite, or an error)."""
        with np.errstate(all="ignore"):
            totals = np.asarray(self.costs[index].evaluate(samples.states, samples.actions),
                                dtype=float)
        if totals.shape != (len(samples),) or not np.all(np.isfinite(totals)):
            raise ValueError(f"cost.evaluate must return finite totals of shape "
                             f"({len(samples)},) for the samples of controller {index}, got "
                             f"{totals!r}")
        return float(totals.mean())

    def _sample_controllers(self) -> list[_Batch | None]:
        """Every controller's own samples (``sampler``)."""
        if self.sampler is None:
            raise ValueError("this iteration samples the local controllers, and the phase has "
                             "no sampler: pass one (index, controller) -> TrajectorySamples")
        batches: list[_Batch | None] = []
        for index, controller in enumerate(self.controllers):
            samples = self.sampler(index, controller)
            if not isinstance(samples, TrajectorySamples):
                raise TypeError(f"sampler must return gps.TrajectorySamples, got "
                                f"{type(samples).__name__}")
            self._check_shape(index, samples, 2)
            batches.append(_Batch(samples, np.arange(len(samples)),
                                  self._mean_cost(index, samples)))
        return batches

    def _sample_policy(self, policy: Any) -> tuple[list[_Batch | None], int]:
        """The policy's samples from every condition, split by the controller each belongs to.

        Returns:
            Per controller its batch (``None``: no sample), and the unassigned samples' count.
        """
        assert self.policy_sampler is not None
        batches: list[_Batch | None] = [None] * len(self.controllers)
        unassigned = 0
        for condition in np.unique(self.conditions):
            drawn = self.policy_sampler(int(condition), policy)
            if not (isinstance(drawn, tuple) and len(drawn) == 2
                    and isinstance(drawn[0], TrajectorySamples)):
                raise TypeError(f"policy_sampler must return (gps.TrajectorySamples, "
                                f"assignment), got {type(drawn).__name__}")
            samples, assignment = drawn[0], np.asarray(drawn[1])
            own = np.flatnonzero(self.conditions == condition)
            if (assignment.shape != (len(samples),) or assignment.dtype.kind not in "iu"
                    or not np.all(np.isin(assignment, [-1, *own]))):
                raise ValueError(f"policy_sampler's assignment for condition {condition} must "
                                 f"hold, per sample ({len(samples)}), -1 or one of that "
                                 f"condition's controllers {own.tolist()}, got "
                                 f"{assignment.tolist()}")
            unassigned += int(np.sum(assignment == -1))
            for index in own:
                rows = np.flatnonzero(assignment == index)
                if rows.size:
                    part = samples.subset(rows)
                    self._check_shape(int(index), part, 1)
                    batches[index] = _Batch(part, rows, self._mean_cost(int(index), part))
        return batches, unassigned

    def _linearize_policy(self, policy: GaussianPolicy, samples: TrajectorySamples
                          ) -> LinearGaussianController:
        means, covariances = policy.prob(samples.observations)
        return fit_policy_linearization(samples.states[:, :-1], means, covariances,
                                        self.policy_prior_strength)

    def _adapt_step(self, models: dict[int, LinearGaussianDynamics],
                    cost_models: dict[int, CostDerivatives],
                    references: dict[int, LinearGaussianController]
                    ) -> tuple[float, float] | None:
        """Rescale the multiplier from the previous C-steps (Berkeley's Laplace rule).

        Over the controllers with a C-step last iteration and samples now; ``None`` (the
        multiplier unchanged) without any.
        """
        common = sorted(set(self._previous) & set(models))
        if not common:
            return None
        before = np.mean([expected_cost(model, reference, cost)
                          for model, cost, reference, _ in (self._previous[i] for i in common)])
        predicted_after = np.mean([expected_cost(model, new, cost)
                                   for model, cost, _, new in (self._previous[i]
                                                               for i in common)])
        after = np.mean([expected_cost(models[i], references[i], cost_models[i])
                         for i in common])
        predicted, actual = float(before - predicted_after), float(before - after)
        self.multiplier = step_multiplier(predicted, actual, self.multiplier, self.step_bounds)
        return predicted, actual

    def __call__(self, iteration: int, policy: GaussianPolicy | None) -> PhaseOutput:
        """Run MDGPS iteration ``iteration`` against ``policy`` (``None`` at iteration 0).

        Returns:
            The samples with the new controllers' targets (metadata ``controllers``: each
            trajectory's controller; ``samples``: its index among what its sampler call
            returned), and an :class:`MDGPSIteration`.
        """
        if iteration == 0:
            self._reset()
        if policy is not None and not isinstance(policy, GaussianPolicy):
            raise TypeError(f"the policy must implement gps.GaussianPolicy (prob), got "
                            f"{type(policy).__name__}")
        on_policy = self.sampling == "policy" and policy is not None
        unassigned = 0
        if on_policy:
            batches, unassigned = self._sample_policy(policy)
        else:
            batches = self._sample_controllers()
        improvements: tuple[float, float] | None = None
        results: list[CStepResult | None] = []
        failures: dict[int, str] = {}
        if policy is not None:
            active = {i: batch.samples for i, batch in enumerate(batches) if batch is not None}
            models = {i: self.local_dynamics(s.states, s.actions) for i, s in active.items()}
            cost_models = {i: local_cost(self.costs[i], s.states, s.actions)
                           for i, s in active.items()}
            references = {i: self._linearize_policy(policy, s) for i, s in active.items()}
            improvements = self._adapt_step(models, cost_models, references)
            results = []
            for i in range(len(self.controllers)):
                if i not in active:
                    results.append(None)
                    continue
                try:
                    results.append(c_step(
                        models[i], cost_models[i], references[i],
                        self.kl_step * self.multiplier * references[i].horizon, self.etas[i],
                        tolerance=self.dual_tolerance))
                except CStepError as error:  # this controller stays; the others go on
                    warnings.warn(f"MDGPS iteration {iteration}: controller {i} keeps its "
                                  f"controller: {error}", stacklevel=2)
                    failures[i] = str(error)
                    results.append(None)
            self.etas = [eta if result is None else result.eta
                         for eta, result in zip(self.etas, results, strict=True)]
            self.controllers = tuple(old if result is None else result.controller
                                     for old, result in zip(self.controllers, results,
                                                            strict=True))
            self._previous = {i: (models[i], cost_models[i], references[i],
                                  self.controllers[i]) for i in active}
        record = MDGPSIteration(
            iteration=iteration,
            costs=np.array([np.nan if batch is None else batch.cost for batch in batches]),
            c_steps=tuple(results), step_multiplier=self.multiplier,
            predicted_improvement=None if improvements is None else improvements[0],
            actual_improvement=None if improvements is None else improvements[1],
            sampling="policy" if on_policy else "controllers",
            sample_counts=np.array([0 if batch is None else len(batch.samples)
                                    for batch in batches]),
            unassigned=unassigned, failures=failures)
        return PhaseOutput(dataset=self._targets(batches), record=record)

    def _targets(self, batches: list[_Batch | None]) -> DemoDataset:
        """The samples with the current controllers' means and covariances as targets."""
        columns: dict[str, list[Any]] = {
            "observations": [], "actions": [], "action_means": [], "action_covariances": [],
            "states": [], "condition_ids": [], "success": [], "controllers": [], "samples": []}
        for index, (controller, batch) in enumerate(zip(self.controllers, batches, strict=True)):
            if batch is None:
                continue
            samples = batch.samples
            means = (np.einsum("tmn,stn->stm", controller.K, samples.states[:, :-1])
                     + controller.k)
            for i in range(len(samples)):
                columns["observations"].append(samples.observations[i])
                columns["actions"].append(samples.actions[i])
                columns["action_means"].append(means[i])
                columns["action_covariances"].append(controller.covariance)
                columns["states"].append(samples.states[i])
                columns["condition_ids"].append(int(self.conditions[index]))
                columns["success"].append(bool(samples.success[i]))
                columns["controllers"].append(index)
                columns["samples"].append(int(batch.rows[i]))
        if not columns["states"]:
            raise ValueError("no controller got a sample this iteration: nothing to train on")
        return DemoDataset(
            observations=columns["observations"], actions=columns["actions"],
            action_means=columns["action_means"],
            action_covariances=columns["action_covariances"], states=columns["states"],
            condition_ids=columns["condition_ids"], success=columns["success"],
            metadata={"controllers": columns["controllers"], "samples": columns["samples"]})

    def __repr__(self) -> str:
        return (f"MDGPSPhase({len(self.initial_controllers)} controllers, "
                f"kl_step={self.kl_step}, sampling={self.sampling!r})")
