"""Guided policy search: iLQG trajectory optimization on any system, linear-Gaussian controllers
and demonstration datasets.

The solver talks to a system only through the :class:`Dynamics` and :class:`Cost` protocols.
"""

from gps.controller import LinearGaussianController
from gps.dataset import DatasetFormatError, DemoDataset
from gps.finite_difference import FiniteDifferenceDynamics, finite_difference_linearize
from gps.ilqg import MU_CONVERGED, ILQGIteration, ILQGResult, ilqg
from gps.linear_dynamics import LinearDynamics
from gps.protocols import Cost, CostDerivatives, Dynamics
from gps.quadratic_cost import QuadraticCost

__all__ = [
    "MU_CONVERGED",
    "Cost",
    "CostDerivatives",
    "DatasetFormatError",
    "DemoDataset",
    "Dynamics",
    "FiniteDifferenceDynamics",
    "ILQGIteration",
    "ILQGResult",
    "LinearDynamics",
    "LinearGaussianController",
    "QuadraticCost",
    "finite_difference_linearize",
    "ilqg",
]
