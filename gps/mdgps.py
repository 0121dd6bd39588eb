"""Mirror-descent guided policy search (Montgomery & Levine 2016, Algorithm 2), generic.

:class:`MDGPSPhase` is a policy-aware trajectory phase of :class:`gps.GuidedPolicySearch`. Each
call is one MDGPS iteration over a list of local linear-Gaussian controllers (one per initial
condition, or per condition and mode: each keeps its own and they are never merged):

1. **sample**: the caller's ``sampler`` runs each controller (in the real system or a
   simulator) and returns :class:`TrajectorySamples`;
2. **local models**: dynamics fitted to the samples (:func:`gps.local_models.fit_dynamics`) or
   an analytic :class:`gps.Dynamics` linearized along them, and the cost's quadratic model;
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

Iteration 0 has no policy yet: it samples the initial controllers and hands them to the S-step
unchanged, so the policy first imitates them (as the Berkeley GPS code does), and the C-steps
start at iteration 1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from gps.c_step import CStepResult, c_step
from gps.checks import finite_array
from gps.controller import LinearGaussianController
from gps.dataset import DemoDataset
from gps.guided_policy_search import PhaseOutput
from gps.local_models import fit_dynamics, linearize_dynamics, local_cost
from gps.policy_linearization import fit_policy_linearization
from gps.protocols import Cost, CostDerivatives, Dynamics, GaussianPolicy
from gps.trajectory_distribution import LinearGaussianDynamics, expected_cost


class TrajectorySamples:
    """Sample trajectories of one local controller (float64 arrays, validated).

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

    def __repr__(self) -> str:
        return f"TrajectorySamples(N={self.states.shape[0]}, T={self.actions.shape[1]})"


#: ``(index, controller) -> TrajectorySamples``: runs local controller ``index``.
Sampler = Callable[[int, LinearGaussianController], TrajectorySamples]
#: ``(X (N, T + 1, n), U (N, T, m)) -> LinearGaussianDynamics``: a local dynamics model.
LocalDynamics = Callable[[np.ndarray, np.ndarray], LinearGaussianDynamics]


@dataclass(frozen=True, eq=False)
class MDGPSIteration:
    """What one MDGPS iteration did (:attr:`gps.GPSResult.records`).

    Attributes:
        iteration: the iteration index.
        costs: per local controller, the mean total cost of the samples this iteration drew
            from it (before its C-step), shape ``(C,)``, cost units.
        c_steps: one :class:`gps.c_step.CStepResult` per controller (new controller, ``eta``,
            KL and its bound); empty at iteration 0, which has no policy.
        step_multiplier: the multiplier of ``kl_step`` this iteration's C-steps used.
        predicted_improvement: the previous C-steps' predicted improvement, mean over the
            controllers of ``E[cost | previous pi_lin] - E[cost | previous new controller]``
            in the previous local models; ``None`` without a previous C-step.
        actual_improvement: ``E[cost | previous pi_lin]`` (previous models) minus
            ``E[cost | pi_lin]`` (this iteration's models and linearizations): how much the
            global policy improved; ``None`` without a previous C-step.
    """

    iteration: int
    costs: np.ndarray
    c_steps: tuple[CStepResult, ...]
    step_multiplier: float
    predicted_improvement: float | None
    actual_improvement: float | None

    @property
    def kl(self) -> np.ndarray:
        """The C-steps' KLs, shape ``(C,)`` (empty without C-steps), nats."""
        return np.array([result.kl for result in self.c_steps])

    @property
    def eta(self) -> np.ndarray:
        """The C-steps' multipliers, shape ``(C,)`` (empty without C-steps)."""
        return np.array([result.eta for result in self.c_steps])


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


class MDGPSPhase:
    """The MDGPS trajectory phase (see the module docstring); ``policy_aware`` is True.

    Args:
        controllers: the initial local controllers, one per condition (or condition and mode).
        sampler: ``(index, controller) -> TrajectorySamples``, at least 2 samples each.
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

    Attributes:
        controllers: the current local controllers (after the latest C-step).
        multiplier: the current step multiplier.
        etas: the current multiplier of each controller's KL constraint.

    The phase keeps its state across calls; iteration 0 resets it to the initial controllers.
    """

    policy_aware = True

    def __init__(self, controllers: Sequence[LinearGaussianController], sampler: Sampler,
                 cost: Cost | Sequence[Cost], *, kl_step: float,
                 dynamics: Dynamics | LocalDynamics | None = None, eta: float = 1.0,
                 step_bounds: tuple[float, float] = (0.01, 10.0), dual_tolerance: float = 0.1,
                 policy_prior_strength: float = 0.1) -> None:
        self.initial_controllers = tuple(controllers)
        if not self.initial_controllers or not all(
                isinstance(c, LinearGaussianController) for c in self.initial_controllers):
            raise ValueError("controllers must be a non-empty sequence of "
                             "gps.LinearGaussianController")
        if not callable(sampler):
            raise ValueError(f"sampler must be callable (index, controller) -> "
                             f"TrajectorySamples, got {sampler!r}")
        costs = ([cost] * len(self.initial_controllers) if isinstance(cost, Cost)
                 else list(cost))
        if len(costs) != len(self.initial_controllers) or not all(
                isinstance(c, Cost) for c in costs):
            raise ValueError(f"cost must be a gps.Cost or one per controller "
                             f"({len(self.initial_controllers)})")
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
        self.initial_eta, self.step_bounds = float(eta), (float(low), float(high))
        self.dual_tolerance = float(dual_tolerance)
        self.policy_prior_strength = float(policy_prior_strength)
        self._reset()

    def _reset(self) -> None:
        self.controllers = self.initial_controllers
        self.multiplier = 1.0
        self.etas = [self.initial_eta] * len(self.controllers)
        # per controller, the previous C-step's (model, cost model, pi_lin, new controller)
        self._previous: list[tuple[LinearGaussianDynamics, CostDerivatives,
                                   LinearGaussianController, LinearGaussianController]] = []

    def _sample(self, index: int) -> tuple[TrajectorySamples, float]:
        """Controller ``index``'s samples and their mean total cost."""
        controller = self.controllers[index]
        samples = self.sampler(index, controller)
        if not isinstance(samples, TrajectorySamples):
            raise TypeError(f"sampler must return gps.TrajectorySamples, got "
                            f"{type(samples).__name__}")
        shape = (samples.actions.shape[1], samples.states.shape[2], samples.actions.shape[2])
        want = (controller.horizon, controller.state_dim, controller.action_dim)
        if shape != want or samples.states.shape[0] < 2:
            raise ValueError(f"sampler returned {samples.states.shape[0]} samples of (T, n, m) "
                             f"= {shape} for controller {index}: expected at least 2 of {want}")
        with np.errstate(all="ignore"):
            totals = np.asarray(self.costs[index].evaluate(samples.states, samples.actions),
                                dtype=float)
        if totals.shape != (samples.states.shape[0],) or not np.all(np.isfinite(totals)):
            raise ValueError(f"cost.evaluate must return finite totals of shape "
                             f"({samples.states.shape[0]},) for the samples of controller "
                             f"{index}, got {totals!r}")
        return samples, float(totals.mean())

    def _linearize_policy(self, policy: GaussianPolicy, samples: TrajectorySamples
                          ) -> LinearGaussianController:
        means, covariances = policy.prob(samples.observations)
        return fit_policy_linearization(samples.states[:, :-1], means, covariances,
                                        self.policy_prior_strength)

    def _adapt_step(self, models: list[LinearGaussianDynamics], cost_models: list[CostDerivatives],
                    references: list[LinearGaussianController]) -> tuple[float, float] | None:
        """Rescale the multiplier from the previous C-steps (Berkeley's Laplace rule)."""
        if not self._previous:
            return None
        before = np.mean([expected_cost(model, reference, cost)
                          for model, cost, reference, _ in self._previous])
        predicted_after = np.mean([expected_cost(model, new, cost)
                                   for model, cost, _, new in self._previous])
        after = np.mean([expected_cost(model, reference, cost)
                         for model, cost, reference in zip(models, cost_models, references,
                                                           strict=True)])
        predicted, actual = float(before - predicted_after), float(before - after)
        self.multiplier = step_multiplier(predicted, actual, self.multiplier, self.step_bounds)
        return predicted, actual

    def __call__(self, iteration: int, policy: GaussianPolicy | None) -> PhaseOutput:
        """Run MDGPS iteration ``iteration`` against ``policy`` (``None`` at iteration 0).

        Returns:
            The samples with the new controllers' targets, and an :class:`MDGPSIteration`.
        """
        if iteration == 0:
            self._reset()
        drawn = [self._sample(index) for index in range(len(self.controllers))]
        samples = [s for s, _ in drawn]
        improvements: tuple[float, float] | None = None
        results: list[CStepResult] = []
        if policy is not None:
            if not isinstance(policy, GaussianPolicy):
                raise TypeError(f"the policy must implement gps.GaussianPolicy (prob), got "
                                f"{type(policy).__name__}")
            models = [self.local_dynamics(s.states, s.actions) for s in samples]
            cost_models = [local_cost(cost, s.states, s.actions)
                           for cost, s in zip(self.costs, samples, strict=True)]
            references = [self._linearize_policy(policy, s) for s in samples]
            improvements = self._adapt_step(models, cost_models, references)
            results = [c_step(model, cost, reference,
                              self.kl_step * self.multiplier * reference.horizon, eta,
                              tolerance=self.dual_tolerance)
                       for model, cost, reference, eta in zip(models, cost_models, references,
                                                              self.etas, strict=True)]
            self.etas = [result.eta for result in results]
            self.controllers = tuple(result.controller for result in results)
            self._previous = list(zip(models, cost_models, references, self.controllers,
                                      strict=True))
        record = MDGPSIteration(
            iteration=iteration, costs=np.array([cost for _, cost in drawn]),
            c_steps=tuple(results), step_multiplier=self.multiplier,
            predicted_improvement=None if improvements is None else improvements[0],
            actual_improvement=None if improvements is None else improvements[1])
        return PhaseOutput(dataset=self._targets(samples), record=record)

    def _targets(self, samples: list[TrajectorySamples]) -> DemoDataset:
        """The samples with the current controllers' means and covariances as targets."""
        columns: dict[str, list[np.ndarray]] = {
            "observations": [], "actions": [], "action_means": [], "action_covariances": [],
            "states": [], "condition_ids": [], "success": []}
        for index, (controller, batch) in enumerate(zip(self.controllers, samples, strict=True)):
            means = (np.einsum("tmn,stn->stm", controller.K, batch.states[:, :-1])
                     + controller.k)
            for i in range(batch.states.shape[0]):
                columns["observations"].append(batch.observations[i])
                columns["actions"].append(batch.actions[i])
                columns["action_means"].append(means[i])
                columns["action_covariances"].append(controller.covariance)
                columns["states"].append(batch.states[i])
            columns["condition_ids"].append(np.full(batch.states.shape[0], index))
            columns["success"].append(batch.success)
        return DemoDataset(
            observations=columns["observations"], actions=columns["actions"],
            action_means=columns["action_means"],
            action_covariances=columns["action_covariances"], states=columns["states"],
            condition_ids=np.concatenate(columns["condition_ids"]),
            success=np.concatenate(columns["success"]))

    def __repr__(self) -> str:
        return (f"MDGPSPhase({len(self.initial_controllers)} controllers, "
                f"kl_step={self.kl_step})")
