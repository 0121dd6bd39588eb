"""The quadrotor obstacle-avoidance task on ``QuadrotorObstacle-v0``.

It holds the task's trajectory cost for iLQG (:mod:`.cost`), its demonstrations (:mod:`.solver`:
two-mode solves on the analytic model; :mod:`.rollouts`: the controllers flown in PyBullet;
:mod:`.demonstrations`: initial conditions and the collection on workers) and the glue of
mirror-descent GPS (:mod:`.mdgps`: the phase, the S-step and each iteration's record;
:mod:`.mdgps_controllers`: local controllers per condition and side; :mod:`.mdgps_samplers`
and :mod:`.mdgps_policy_sampler`: the samplers of the controllers and of the policy;
:mod:`.mdgps_adapters`: the component-following policy; :mod:`.mdgps_report`: the
per-iteration figure and table).
"""

from snnpc.tasks.quadrotor.cost import LateralGuidance, ObstacleAvoidanceCost, ObstacleCostWeights
from snnpc.tasks.quadrotor.demonstrations import (
    DemonstrationPhase,
    collect_demonstrations,
    collect_demonstrations_and_controllers,
    demonstration_summary,
    sample_conditions,
)
from snnpc.tasks.quadrotor.mdgps import episode_targets, iteration_record, mdgps_phase, s_step
from snnpc.tasks.quadrotor.mdgps_adapters import ComponentFollowingPolicy, policy_mixture
from snnpc.tasks.quadrotor.mdgps_controllers import LocalControllers, demo_settings
from snnpc.tasks.quadrotor.mdgps_policy_sampler import QuadrotorPolicySampler
from snnpc.tasks.quadrotor.mdgps_report import iterations_markdown, plot_iterations
from snnpc.tasks.quadrotor.mdgps_samplers import QuadrotorSampler, SampleOutcome
from snnpc.tasks.quadrotor.rollouts import DemoRollout, rollout_controller, rollout_controllers
from snnpc.tasks.quadrotor.solver import (
    DemoSettings,
    DemoSolution,
    obstacle_cost,
    solve_condition,
    speed_reference,
)

__all__ = [
    "ComponentFollowingPolicy",
    "DemoRollout",
    "DemoSettings",
    "DemoSolution",
    "DemonstrationPhase",
    "LateralGuidance",
    "LocalControllers",
    "ObstacleAvoidanceCost",
    "ObstacleCostWeights",
    "QuadrotorPolicySampler",
    "QuadrotorSampler",
    "SampleOutcome",
    "collect_demonstrations",
    "collect_demonstrations_and_controllers",
    "demo_settings",
    "demonstration_summary",
    "episode_targets",
    "iteration_record",
    "iterations_markdown",
    "mdgps_phase",
    "obstacle_cost",
    "plot_iterations",
    "policy_mixture",
    "rollout_controller",
    "rollout_controllers",
    "s_step",
    "sample_conditions",
    "solve_condition",
    "speed_reference",
]
