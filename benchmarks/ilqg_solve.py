"""iLQG solve time per condition on QuadrotorObstacle-v0, and the paper-sized demonstration
collection, on one core.

Everything runs in this process, pinned to one core:

- solves: ``quadrotor.solve_condition`` for both sides of each condition (a guided solve and
  the final solve per side), with the split of ``ILQGResult.timings`` into derivatives
  (``dynamics.linearize`` + ``cost.derivatives``), backward pass and line search (candidate
  rollouts and their costs);
- baselines, on the first conditions and in the same run: the same solves with
  ``gps.FiniteDifferenceDynamics`` (central differences through one batched ``step`` call per
  linearization) and with a per-step finite-difference loop (the textbook scheme: 2 (n + m)
  single-state steps per time step);
- line search: one candidate rolled out on the model's single-state path (what iLQG does now,
  usually once per iteration) against all 11 default step sizes rolled out as one batch (the
  previous scheme);
- collection: ``quadrotor.collect_demonstrations`` with 15 conditions x 5 rollouts, one worker
  (solves plus PyBullet rollouts).

Targets: one condition under 1 s, the whole collection under 60 s.

    python benchmarks/ilqg_solve.py [--conditions 15] [--rollouts 5] [--baseline-conditions 3]
        [--save docs/results/benchmarks/ilqg_solve.json]
"""

from __future__ import annotations

import argparse
import time
from typing import Any, cast

import gymnasium as gym
import numpy as np
from results_file import benchmark_parser, machine_line, run, timed

import gps
import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from quadrotor_gym import QuadrotorObstacleEnv
from snnpc.tasks import quadrotor

SPLIT = ("derivatives", "backward_pass", "line_search")
CONDITION_TARGET = 1.0  # s per condition, both sides
COLLECTION_TARGET = 60.0  # s for the whole collection, one worker
ALPHAS = 10.0 ** np.linspace(0.0, -3.0, 11)  # the line search's default step sizes


class PerStepFiniteDifferences:
    """The model with ``linearize`` by textbook central differences: for every time step and
    coordinate, two single-state ``step`` calls (``2 (n + m)`` per time step)."""

    def __init__(self, dynamics, eps: float = 1e-6) -> None:
        self.dynamics, self.eps = dynamics, eps
        self.state_dim, self.action_dim, self.dt = dynamics.state_dim, dynamics.action_dim, \
            dynamics.dt

    def step(self, x, u):
        return self.dynamics.step(x, u)

    def linearize(self, x, u):
        n = self.state_dim
        A = np.empty((x.shape[0], n, n))
        B = np.empty((x.shape[0], n, self.action_dim))
        for t in range(x.shape[0]):
            z = np.concatenate([x[t], u[t]])
            for i in range(z.shape[0]):
                h = self.eps * max(1.0, abs(z[i]))
                plus, minus = z.copy(), z.copy()
                plus[i] += h
                minus[i] -= h
                column = (self.dynamics.step(plus[:n], plus[n:])
                          - self.dynamics.step(minus[:n], minus[n:])) / (2 * h)
                (A[t, :, i] if i < n else B[t, :, i - n])[:] = column
        return A, B


def solve_both_sides(env, x0, dynamics=None) -> dict[str, Any]:
    """Solve ``x0`` on both sides.

    Returns:
        ``seconds`` (wall, both sides), ``split`` (seconds per part of ``SPLIT``, summed over
        both sides' guided and final solves), ``iterations`` (per side, guided + final) and
        ``costs`` (per side, the final solve's cost).
    """
    start = time.perf_counter()
    split = dict.fromkeys(SPLIT, 0.0)
    iterations, costs = [], []
    for side in ("left", "right"):
        solution = quadrotor.solve_condition(env, x0, side, dynamics=dynamics)
        assert solution.nominal_side == side, f"{side} solve passed {solution.nominal_side}"
        assert solution.guided is not None  # a side was asked for
        for result in (solution.guided, solution.result):
            for key in SPLIT:
                split[key] += result.timings[key]
        iterations.append(int(solution.guided.iterations + solution.result.iterations))
        costs.append(float(solution.result.cost))
    return {"seconds": time.perf_counter() - start, "split": split, "iterations": iterations,
            "costs": costs}


def line_search_rollouts(env, x0, repeats: int = 5) -> tuple[float, float]:
    """Seconds of one closed-loop candidate rollout on single states, and of 11 candidates
    rolled out as one batch, along a converged solution."""
    dynamics = env.unwrapped.dynamics
    controller = quadrotor.solve_condition(env, x0, "left").controller()
    K, k = controller.K, controller.k

    def single() -> None:
        x = x0.copy()
        for t in range(K.shape[0]):
            x = dynamics.step(x, K[t] @ x + k[t])

    def batched() -> None:
        x = np.tile(x0, (ALPHAS.shape[0], 1))
        for t in range(K.shape[0]):
            x = dynamics.step(x, x @ K[t].T + k[t] + 0.0 * ALPHAS[:, None])

    times = []
    for rollout in (single, batched):
        best = np.inf
        for _ in range(repeats):
            tic = time.perf_counter()
            rollout()
            best = min(best, time.perf_counter() - tic)
        times.append(best)
    return times[0], times[1]


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """The solves, the baselines, the line search's rollouts and the collection, in one run.

    Returns:
        ``horizon`` (T), ``conditions``, ``rollouts``, ``seed``; ``solves`` (one
        :func:`solve_both_sides` dict per condition), ``batched_fd`` and ``per_step_fd`` (the
        same for the first ``--baseline-conditions`` conditions); ``line_search`` (seconds:
        ``single``, one candidate on single states, and ``batched``, ``candidates`` as one
        batch); ``collection`` (wall ``seconds``, and the metadata's ``solve`` and ``rollout``
        seconds summed) and ``demonstrations`` (crash rate, side counts, two-sided conditions).
    """
    print(f"iLQG on QuadrotorObstacle-v0, one core, {args.conditions} conditions, baselines on "
          f"{args.baseline_conditions}, then the {args.conditions} x {args.rollouts} collection")
    env = gym.make("QuadrotorObstacle-v0")
    model = cast(QuadrotorObstacleEnv, env.unwrapped).dynamics
    conditions = quadrotor.sample_conditions(env, args.conditions, args.seed)
    solve_both_sides(env, conditions[0])  # warm-up (imports, caches)
    solves = [solve_both_sides(env, x0) for x0 in conditions]
    subset = conditions[:args.baseline_conditions]
    batched_fd = [solve_both_sides(env, x0, gps.FiniteDifferenceDynamics(model)) for x0 in subset]
    per_step_fd = [solve_both_sides(env, x0, PerStepFiniteDifferences(model)) for x0 in subset]
    single, batched = line_search_rollouts(env, conditions[0])
    env.close()

    dataset, collection = timed(quadrotor.collect_demonstrations, n_conditions=args.conditions,
                                n_rollouts=args.rollouts, seed=args.seed, progress=False)
    summary = quadrotor.demonstration_summary(dataset)
    timings = dataset.metadata["timings"]
    return {"horizon": quadrotor.DemoSettings().horizon, "conditions": args.conditions,
            "rollouts": args.rollouts, "seed": args.seed, "solves": solves,
            "batched_fd": batched_fd, "per_step_fd": per_step_fd,
            "line_search": {"single": single, "batched": batched, "candidates": len(ALPHAS)},
            "collection": {"seconds": collection, "solve": float(sum(timings["solve"])),
                           "rollout": float(sum(timings["rollout"]))},
            "demonstrations": {key: summary[key] for key in
                               ("n_conditions", "n_trajectories", "crash_rate", "left", "right",
                                "two_sided_conditions")}}


def baseline_row(name: str, runs: list[dict[str, Any]], solves: list[dict[str, Any]]) -> str:
    """A baseline's row: its mean seconds per condition over the analytic solve's on the same
    conditions, and the largest relative difference of a side's final cost."""
    same = solves[:len(runs)]
    ratio = np.mean([r["seconds"] for r in runs]) / np.mean([s["seconds"] for s in same])
    gap = max(abs(b - a) / abs(a) for r, s in zip(runs, same, strict=True)
              for b, a in zip(r["costs"], s["costs"], strict=True))
    return (f"| {name} | {ratio:.3g}x slower ({np.mean([r['seconds'] for r in runs]):.3f} s per "
            f"condition); final costs within {gap:.1e} (relative) |")


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' tables of one result file: ``solve`` and ``collection``."""
    measured = result["measured"]
    solves = measured["solves"]
    seconds = np.array([r["seconds"] for r in solves])
    iterations = np.array([r["iterations"] for r in solves])
    split = {key: sum(r["split"][key] for r in solves) for key in SPLIT}
    total = sum(split.values())
    shares = ", ".join(f"{key.replace('_', ' ')} {value / total:.0%}"
                       for key, value in split.items())
    search = measured["line_search"]
    rows = ["| | |", "|---|---|",
            f"| iLQG, one condition (both sides) | {seconds.mean():.3f} s mean, "
            f"{seconds.max():.3f} s max (target < {CONDITION_TARGET:g} s) |",
            f"| iterations per side (guided + final) | {iterations.mean():.1f} mean, "
            f"{iterations.max()} max |",
            f"| time split | {shares}; {1e3 * total / iterations.sum():.1f} ms per iteration |",
            baseline_row("the same solves with batched finite-difference Jacobians "
                         "(`gps.FiniteDifferenceDynamics`)", measured["batched_fd"], solves),
            baseline_row("with a per-step finite-difference loop", measured["per_step_fd"],
                         solves),
            f"| line search: one candidate rolled out on single states, against "
            f"{search['candidates']} as one batch | {1e3 * search['single']:.1f} ms, "
            f"{1e3 * search['batched']:.1f} ms ({search['batched'] / search['single']:.1f}x) |"]
    collection, demos = measured["collection"], measured["demonstrations"]
    collection_rows = [
        "| | |", "|---|---|",
        f"| {measured['conditions']} x {measured['rollouts']} collection, one worker | "
        f"{collection['seconds']:.1f} s (target < {COLLECTION_TARGET:g} s): solves "
        f"{collection['solve']:.1f} s, PyBullet rollouts {collection['rollout']:.1f} s |",
        f"| demonstrations | {demos['crash_rate']:.1%} crashes, {demos['left']} left / "
        f"{demos['right']} right, {demos['two_sided_conditions']} of {demos['n_conditions']} "
        "conditions on both sides |"]
    line = machine_line(result)
    baselines = len(measured["batched_fd"])
    return {"solve": "\n".join(rows) + f"\n\nOne pinned core, T = {measured['horizon']} steps, "
                     f"{len(solves)} conditions (seed {measured['seed']}), both sides each, "
                     f"wall seconds; the baselines on the first {baselines} of them, their "
                     f"ratios to the analytic-Jacobian solves of the same conditions. {line}\n",
            "collection": "\n".join(collection_rows) + "\n\n`quadrotor.collect_demonstrations`"
                          f" (seed {measured['seed']}) in this process, wall seconds; the solves "
                          f"and rollouts from its metadata. {line}\n"}


def main() -> None:
    run(benchmark_parser(__doc__, conditions=(15, "conditions (default 15)"),
                         rollouts=(5, "rollouts per condition"),
                         baseline_conditions=(3, "conditions also solved by the "
                                                 "finite-difference baselines"), seed=0),
        "ilqg_solve", measure, tables, one_core=True)


if __name__ == "__main__":
    main()
