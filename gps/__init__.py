"""Guided policy search: iLQG trajectory optimization on any system, linear-Gaussian controllers
and demonstration datasets.

The solver talks to a system only through the :class:`Dynamics` and :class:`Cost` protocols.
The quadrotor-specific parts are :mod:`gps.costs` (the obstacle-avoidance cost, which needs no
simulator) and :mod:`gps.demos` (conditions, two-mode solves and PyBullet rollouts on
``QuadrotorObstacle-v0``); the names of :mod:`gps.demos` are imported on first use, so
``import gps`` does not load the simulator.
"""

from typing import Any

from gps.controller import LinearGaussianController
from gps.costs import LateralGuidance, ObstacleAvoidanceCost, ObstacleCostWeights
from gps.dataset import DatasetFormatError, DemoDataset
from gps.finite_difference import FiniteDifferenceDynamics, finite_difference_linearize
from gps.guided_policy_search import GPSResult, GuidedPolicySearch
from gps.ilqg import MU_CONVERGED, ILQGIteration, ILQGResult, ilqg
from gps.linear_dynamics import LinearDynamics
from gps.protocols import Cost, CostDerivatives, Dynamics
from gps.quadratic_cost import QuadraticCost

_DEMO_NAMES = ("DemoSettings", "DemoSolution", "Rollout", "collect_demonstrations",
               "demonstration_summary", "obstacle_cost", "rollout_controller",
               "sample_conditions", "solve_condition", "speed_reference")

__all__ = [
    "MU_CONVERGED",
    "Cost",
    "CostDerivatives",
    "DatasetFormatError",
    "DemoDataset",
    "DemoSettings",
    "DemoSolution",
    "Dynamics",
    "FiniteDifferenceDynamics",
    "GPSResult",
    "GuidedPolicySearch",
    "ILQGIteration",
    "ILQGResult",
    "LateralGuidance",
    "LinearDynamics",
    "LinearGaussianController",
    "ObstacleAvoidanceCost",
    "ObstacleCostWeights",
    "QuadraticCost",
    "Rollout",
    "collect_demonstrations",
    "demonstration_summary",
    "finite_difference_linearize",
    "ilqg",
    "obstacle_cost",
    "rollout_controller",
    "sample_conditions",
    "solve_condition",
    "speed_reference",
]


def __getattr__(name: str) -> Any:
    if name in _DEMO_NAMES:
        from gps import demos

        return getattr(demos, name)
    raise AttributeError(f"module 'gps' has no attribute {name!r}")
