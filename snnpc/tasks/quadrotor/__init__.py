"""The quadrotor obstacle-avoidance task on ``QuadrotorObstacle-v0``.

It holds the task's trajectory cost for iLQG (:mod:`.cost`), its demonstrations
(:mod:`.demonstrations`: initial conditions, two-mode solves on the analytic model, rollouts in
PyBullet) and the glue of mirror-descent GPS (:mod:`.mdgps`: local controllers per condition
and side, the samplers of the controllers and of the policy, the component-following policy,
the S-step).
"""

from snnpc.tasks.quadrotor.cost import LateralGuidance, ObstacleAvoidanceCost, ObstacleCostWeights
from snnpc.tasks.quadrotor.demonstrations import (
    DemonstrationPhase,
    DemoRollout,
    DemoSettings,
    DemoSolution,
    collect_demonstrations,
    demonstration_summary,
    obstacle_cost,
    rollout_controller,
    rollout_controllers,
    sample_conditions,
    solve_condition,
    speed_reference,
)
from snnpc.tasks.quadrotor.mdgps import (
    ComponentFollowingPolicy,
    LocalControllers,
    QuadrotorPolicySampler,
    QuadrotorSampler,
    SampleOutcome,
    demo_settings,
    episode_targets,
    iteration_record,
    iterations_markdown,
    mdgps_phase,
    plot_iterations,
    policy_mixture,
    s_step,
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
