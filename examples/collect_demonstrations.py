"""iLQG demonstrations for the quadrotor obstacle course (the paper's Section 4.3, Figure 4).

1. One initial state, solved by iLQG on the analytic model for passing the cylinder on the left
   and on the right; each linear-Gaussian controller is flown once in PyBullet.
2. The paper-sized set: 15 conditions x 5 noisy rollouts, every condition on both sides, saved
   as a ``gps.DemoDataset`` with a top-view plot of all trajectories beside it.

    python examples/collect_demonstrations.py [--out demos/demos.npz] [--workers 2]
    python examples/collect_demonstrations.py --conditions 2 --rollouts 2   # a quick set
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snnpc.tasks import quadrotor
from snnpc.tasks.quadrotor.summary import format_summary, plot_demonstrations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demos/demos.npz"))
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--conditions", type=int, default=15,
                        help="initial states (the paper's 15)")
    parser.add_argument("--rollouts", type=int, default=5, help="noisy rollouts per condition")
    args = parser.parse_args()

    # 1. Both modes from one state.
    env = gym.make("QuadrotorObstacle-v0")
    x0 = quadrotor.sample_conditions(env, 1, seed=0)[0]
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        solution = quadrotor.solve_condition(env, x0, side)
        rollout = quadrotor.rollout_controller(env, solution.controller(), x0, rng)
        print(f"{side:5s}: iLQG cost {solution.result.cost:.2f} in {solution.solve_time:.2f} s "
              f"({solution.result.reason}); PyBullet rollout: {len(rollout.actions)} steps, "
              f"passed {rollout.side}, success {rollout.success}")
    env.close()

    # 2. The demonstration set (an existing file is overwritten here; `snnpc demos` refuses).
    dataset = quadrotor.collect_demonstrations(n_conditions=args.conditions,
                                               n_rollouts=args.rollouts, seed=0,
                                               n_workers=args.workers)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    dataset.save(args.out)
    plot_demonstrations(dataset, args.out.with_suffix(".png"))
    print(format_summary(quadrotor.demonstration_summary(dataset)))
    flat = dataset.transitions()
    print(f"supervised targets: observations {flat['observations'].shape}, action means "
          f"{flat['action_means'].shape}, precisions {flat['action_precisions'].shape}")
    print(f"saved {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
