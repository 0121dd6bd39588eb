"""Steps per second of the analytic twin (N = 1024) against the single PyBullet env, one core.

Both run in this process, pinned to one core with one thread everywhere (OpenMP, MKL,
OpenBLAS, torch), interleaved over several rounds (the best round counts, as these machines
are noisy), in the rotor and the velocity action mode:

- twin: `quadrotor_gym.analytic_twin.AnalyticVectorEnv` with 1024 vehicles (the registered
  ``vector_entry_point`` with ``backend="analytic"``), uniformly random actions, autoreset
  included; env steps per second = vehicles x vector steps / time;
- baseline: one `QuadrotorObstacleEnv` (PyBullet), the same kind of actions, resets included.

Issue #14's target: the twin at least 100x the baseline's steps per second. Both clocks are
printed: wall time, and this process's CPU time, which other jobs sharing the core do not
inflate (the process is single-threaded, so on an idle core the two agree).

Then it measures how far the twin's states are from PyBullet's on the same actions from the
same starts (the table of docs/analytic_twin.md): flights from the env's start draws, in an
open course (no cylinder, wide bounds, so that no contact or crash rule intervenes), under
actions about hover (rotor mode: the attitude loop's thrusts on PyBullet's state at each
control step, which keep the vehicle up; velocity mode: random set points).

    python benchmarks/analytic_twin.py [--envs 1024] [--steps 200] [--rounds 3] [--flights 32]
        [--save docs/results/benchmarks/analytic_twin.json]
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_name] = "1"  # before numpy loads its BLAS

import argparse  # noqa: E402 (after the thread settings)
import time  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from results_file import benchmark_parser, machine_line, run  # noqa: E402
from vector_env import vector_rates  # noqa: E402 (the same clock)

import quadrotor_gym  # noqa: E402, F401 (registers QuadrotorObstacle-v0)
from quadrotor_gym import AttitudeController, QuadrotorObstacleEnv  # noqa: E402

MODES = ("rotor", "velocity")
HORIZONS = (1, 10, 100)
BLOCKS = ("position (m)", "angles (rad)", "velocity (m/s)", "body rates (rad/s)")
TARGET = 100.0  # issue #14: the twin at least 100x the single PyBullet env's steps per second


def single_steps_per_second(env: gym.Env, actions: np.ndarray) -> tuple[float, float]:
    """Steps per CPU and per wall second over ``actions`` (steps, 4), resets included."""
    env.reset(seed=0)
    cpu, wall = time.process_time(), time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.process_time() - cpu), len(actions) / (time.perf_counter() - wall)


def speed(args: argparse.Namespace) -> dict[str, Any]:
    """Best steps/s per mode and clock: ``{mode: {"twin": {wall, cpu}, "pybullet": {...}}}``."""
    rng = np.random.default_rng(0)
    print(f"QuadrotorObstacle-v0, one core, uniformly random actions, best of {args.rounds} "
          f"rounds: twin {args.envs} vehicles x {args.steps} steps, PyBullet "
          f"{args.single_steps} steps")
    measured: dict[str, Any] = {}
    for mode in MODES:
        twin = gym.make_vec("QuadrotorObstacle-v0", num_envs=args.envs,
                            vectorization_mode="vector_entry_point", backend="analytic",
                            action_mode=mode)
        single = QuadrotorObstacleEnv(action_mode=mode)
        # The single env gets a TimeLimit of its own: the same 300-step episodes as the twin.
        limited = gym.wrappers.TimeLimit(single, max_episode_steps=300)
        twin_actions = rng.uniform(-1, 1, (args.steps, args.envs, 4))
        single_actions = rng.uniform(-1, 1, (args.single_steps, 4))
        twin_best, single_best = np.zeros(2), np.zeros(2)  # (CPU, wall)
        for _ in range(args.rounds):
            twin_best = np.maximum(twin_best, vector_rates(twin, twin_actions))
            single_best = np.maximum(single_best,
                                     single_steps_per_second(limited, single_actions))
        twin.close()
        limited.close()
        measured[mode] = {"twin": {"cpu": twin_best[0], "wall": twin_best[1]},
                          "pybullet": {"cpu": single_best[0], "wall": single_best[1]}}
        for clock, i in (("CPU", 0), ("wall", 1)):
            print(f"  {mode:8s} ({clock:4s}): twin {twin_best[i]:10,.0f} steps/s, PyBullet "
                  f"{single_best[i]:7,.0f} steps/s, ratio {twin_best[i] / single_best[i]:6.1f}x "
                  f"(target >= {TARGET:.0f})")
    return measured


def agreement(args: argparse.Namespace) -> dict[str, Any]:
    """Per mode, horizon k and state block: the max and median over flights of the worst error.

    ``{mode: {str(k): {block: {"max": m, "median": m}}}}``, in the block's units.
    """
    horizons = HORIZONS
    course = {"n_obstacles": 0, "lateral_bound": 50.0, "max_altitude": 7.9, "max_tilt": np.pi}
    rng = np.random.default_rng(0)
    print(f"State difference twin - PyBullet after k steps on the same actions, {args.flights} "
          "flights from the env's start draws")
    measured: dict[str, Any] = {}
    for mode in MODES:
        single = QuadrotorObstacleEnv(action_mode=mode, **course)
        twin = gym.make_vec("QuadrotorObstacle-v0", num_envs=args.flights,
                            vectorization_mode="vector_entry_point", backend="analytic",
                            max_episode_steps=None, action_mode=mode, **course)
        hold = AttitudeController(single.params)
        starts, actions, reference = [], [], []
        for flight in range(args.flights):
            _, info = single.reset(seed=flight)
            states, applied = [info["state"]], []
            for _ in range(horizons[-1]):
                if mode == "rotor":  # rotor levels of the attitude loop holding a level hover
                    set_point = hold.hover_action + np.r_[0.0, rng.uniform(-0.1, 0.1, 3)]
                    thrusts = hold.rotor_thrusts(states[-1], set_point)
                    action = 2.0 * thrusts / single.params.max_thrust - 1.0
                else:
                    action = rng.uniform(-1, 1, 4)
                _, _, terminated, truncated, info = single.step(action)
                assert not (terminated or truncated), "the open course ends no flight"
                states.append(info["state"])
                applied.append(action)
            starts.append(states[0])
            actions.append(applied)
            reference.append(states)
        actions_array, reference_array = np.array(actions), np.array(reference)
        _, info = twin.reset(options={"initial_state": np.array(starts)})
        twin_states = [info["state"]]
        for k in range(horizons[-1]):
            _, _, terminated, truncated, info = twin.step(actions_array[:, k])
            assert not (terminated | truncated).any()
            twin_states.append(info["state"])
        difference = np.abs(np.array(twin_states).transpose(1, 0, 2) - reference_array)
        measured[mode] = {}
        for k in horizons:
            measured[mode][str(k)] = {}
            for name, first in zip(BLOCKS, range(0, 12, 3), strict=True):
                worst = difference[:, k, first:first + 3].max(axis=1)
                measured[mode][str(k)][name] = {"max": float(worst.max()),
                                                "median": float(np.median(worst))}
        single.close()
        twin.close()
    return measured


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' tables of one result file: ``speed`` and ``agreement``."""
    measured = result["measured"]
    speed_rows = ["| mode | twin, env steps/s | PyBullet env, steps/s | ratio | target |",
                  "|---|---|---|---|---|"]
    for mode, rates in measured["speed"].items():
        twin, single = rates["twin"]["cpu"], rates["pybullet"]["cpu"]
        speed_rows.append(f"| {mode} | {twin:,.0f} | {single:,.0f} | {twin / single:.0f}x "
                          f"| >= {TARGET:.0f}x |")
    flights = measured["flights"]
    agreement_rows = ["| mode | k | " + " | ".join(BLOCKS) + " |",
                      "|---|---|" + "---|" * len(BLOCKS)]
    for mode, by_horizon in measured["agreement"].items():
        for k, blocks in by_horizon.items():
            cells = [f"{blocks[b]['max']:.1e} ({blocks[b]['median']:.1e})" for b in BLOCKS]
            agreement_rows.append(f"| {mode} | {k} | " + " | ".join(cells) + " |")
    line = machine_line(result)
    return {"speed": "\n".join(speed_rows) + "\n\nPer second of the process's CPU time, best of "
                     f"{measured['rounds']} rounds. {line}\n",
            "agreement": "\n".join(agreement_rows) + f"\n\nMax over {flights} flights (median "
                         f"in brackets) of the largest error in each block. {line}\n"}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """The speeds (`speed`) and the agreement (`agreement`)."""
    return {"rounds": args.rounds, "flights": args.flights, "speed": speed(args),
            "agreement": agreement(args)}


def main() -> None:
    run(benchmark_parser(__doc__, envs=(1024, "vehicles of the twin"),
                         steps=(200, "twin vector steps per round"),
                         single_steps=(5000, "PyBullet env steps per round"), rounds=3,
                         flights=(32, "flights for the agreement with PyBullet")),
        "analytic_twin", measure, tables, one_core=True, torch_threads=1)


if __name__ == "__main__":
    main()
