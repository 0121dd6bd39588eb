"""Guided policy search: iLQG trajectory optimization and mirror-descent GPS on any system.

The package also provides linear-Gaussian controllers, local linear-Gaussian models and
demonstration datasets.

The solver talks to a system only through the :class:`Dynamics` and :class:`Cost` protocols and
knows no system, as trajax's optimizers know none; a task (its cost, its conditions, its
rollouts) lives with the task, e.g. ``snnpc.tasks.quadrotor``. Depends on numpy and scipy only.
The names below are what a user calls; the rest stays importable from its module.
"""

from gps.c_step import CStepError, CStepResult, c_step, kl_regularized_lqr
from gps.controller import LinearGaussianController
from gps.dataset import DatasetFormatError, DemoDataset
from gps.finite_difference import FiniteDifferenceDynamics, finite_difference_linearize
from gps.guided_policy_search import GPSResult, GuidedPolicySearch, PhaseOutput
from gps.ilqg import ILQGResult, ilqg
from gps.kl import trajectory_kl
from gps.linear_dynamics import LinearDynamics
from gps.local_models import fit_dynamics, linearize_dynamics, local_cost
from gps.mdgps import MDGPSIteration, MDGPSPhase, TrajectorySamples, step_multiplier
from gps.policy_linearization import fit_policy_linearization, linearize_policy
from gps.protocols import Cost, CostDerivatives, Dynamics, GaussianPolicy
from gps.quadratic_cost import QuadraticCost
from gps.trajectory_distribution import LinearGaussianDynamics, expected_cost, forward_pass

__all__ = [
    "CStepError",
    "CStepResult",
    "Cost",
    "CostDerivatives",
    "DatasetFormatError",
    "DemoDataset",
    "Dynamics",
    "FiniteDifferenceDynamics",
    "GPSResult",
    "GaussianPolicy",
    "GuidedPolicySearch",
    "ILQGResult",
    "LinearDynamics",
    "LinearGaussianController",
    "LinearGaussianDynamics",
    "MDGPSIteration",
    "MDGPSPhase",
    "PhaseOutput",
    "QuadraticCost",
    "TrajectorySamples",
    "c_step",
    "expected_cost",
    "finite_difference_linearize",
    "fit_dynamics",
    "fit_policy_linearization",
    "forward_pass",
    "ilqg",
    "kl_regularized_lqr",
    "linearize_dynamics",
    "linearize_policy",
    "local_cost",
    "step_multiplier",
    "trajectory_kl",
]
