"""Env steps per second of QuadrotorObstacle-v0 against a bare PyBullet loop (the floor).

Both run in this process, pinned to one core, interleaved over several rounds (best round
counts, as these machines are noisy):

- env: ``QuadrotorObstacleEnv`` at 30 Hz control / 240 Hz physics, 40-beam laser, uniformly
  random actions, resets included;
- floor: the same world (ground, cylinder, vehicle) stepped by a plain loop doing what any
  rotor-level env must do per control step: 8 x (4 rotor forces + 1 torque + stepSimulation),
  read the base state, and one 40-ray ``rayTestBatch`` from the vehicle's position; it replays
  the env run's actions and resets, so the physics and the rays do the same work.

It also times ``reset()`` (moving the body, never rebuilding the world), and the env in the
``"attitude"`` and ``"velocity"`` action modes, whose onboard loops read PyBullet's state at
every physics step (random set points about hover, ``hover + 0.3 U(-1, 1)``; reported against
the rotor-mode env, in the same rounds).

Rates are per second of this process's CPU time (other jobs on the core inflate it less than
wall-clock time, which is printed too).

    python benchmarks/env_step.py [--steps 20000] [--rounds 5]
        [--save docs/results/benchmarks/env_step.json]

With ``--compare-with PATH`` it compares instead this checkout's envs with those of another
checkout of the project (e.g. ``git worktree add /tmp/env_old HEAD``): the single env, the
PyBullet vector env (``gym.make_vec``, ``--vector-envs`` vehicles) and the analytic twin
(``backend="analytic"``, ``--twin-envs`` vehicles), in every action mode, uniformly random
actions, resets and autoresets included. Each version runs in a subprocess of its own (its
``quadrotor_gym`` first on ``PYTHONPATH``), pinned to one core, the two alternating over the
rounds (the best round of each counts); it prints each version's steps per CPU second and the
ratios this checkout / PATH (printed only, never saved).

    python benchmarks/env_step.py --compare-with /tmp/env_old [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb
from results_file import benchmark_parser, machine_line, pin_to_one_core, print_tables, save

import quadrotor_gym
from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.obstacle_env import ACTION_MODES

RESET_CALLS = 2000  # resets timed per round
# Issue #14's targets: the env's time per step at most 1.5x the floor's, a reset under 2 ms,
# the attitude and velocity modes at least 0.8x the rotor mode's steps per second.
FLOOR_TARGET, RESET_TARGET_MS, MODE_TARGET = 1.5, 2.0, 0.8


def env_steps_per_second(
    env: gym.Env, actions: np.ndarray
) -> tuple[float, float, dict[int, list[float]]]:
    """Steps per CPU second and per wall second over ``actions`` (n, 4), resetting whenever an
    episode ends; and the resets as ``{step: start position}``."""
    env.reset(seed=0)
    resets = {}
    cpu, wall = time.process_time(), time.perf_counter()
    for i, action in enumerate(actions):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            _, info = env.reset()
            resets[i] = info["position"].tolist()
    return (len(actions) / (time.process_time() - cpu),
            len(actions) / (time.perf_counter() - wall), resets)


def floor_steps_per_second(
    env: QuadrotorObstacleEnv, actions: np.ndarray, resets: dict[int, list[float]]
) -> tuple[float, float]:
    """Steps per CPU second and per wall second of a bare PyBullet loop on the env's own world
    (client, bodies, rays).

    It applies the same rotor forces as the env run and moves the body back to the start at
    the same steps, so the physics does the same work, and casts the same 40 rays from the
    vehicle's position each step (ray cost depends on where they start).
    """
    env.reset(seed=0)
    cid, drone = env._client, env._drone
    thrusts = env.dynamics.thrusts(None, actions).tolist()
    yaw_mixer = env.params.mixer[2]
    torques = [[0.0, 0.0, float(yaw_mixer @ t)] for t in thrusts]
    rotors = [list(r) for r in env.params.rotor_positions]
    offsets = [(env.laser_range * c, env.laser_range * s)
               for c, s in zip(np.cos(env.laser_angles), np.sin(env.laser_angles), strict=True)]
    cpu, wall = time.process_time(), time.perf_counter()
    for i, (thrust, torque) in enumerate(zip(thrusts, torques, strict=True)):
        forces = [[0.0, 0.0, t] for t in thrust]
        for _ in range(env.dynamics.substeps):
            for force, r in zip(forces, rotors, strict=True):
                pb.applyExternalForce(drone, -1, force, r, pb.LINK_FRAME, physicsClientId=cid)
            pb.applyExternalTorque(drone, -1, torque, pb.LINK_FRAME, physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
        (x, y, z), _ = pb.getBasePositionAndOrientation(drone, physicsClientId=cid)
        pb.getBaseVelocity(drone, physicsClientId=cid)
        # The same 40 rays from where the vehicle is (heading fixed: no yaw rotation).
        pb.rayTestBatch([[x, y, z]] * len(offsets), [[x + dx, y + dy, z] for dx, dy in offsets],
                        physicsClientId=cid)
        if i in resets:
            pb.resetBasePositionAndOrientation(drone, resets[i], [0, 0, 0, 1],
                                               physicsClientId=cid)
            pb.resetBaseVelocity(drone, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
    return (len(actions) / (time.process_time() - cpu),
            len(actions) / (time.perf_counter() - wall))


def reset_seconds(env: QuadrotorObstacleEnv, n: int = RESET_CALLS) -> float:
    """CPU seconds per ``reset()``, over ``n`` resets with seeds 0 to n - 1."""
    start = time.process_time()
    for i in range(n):
        env.reset(seed=i)
    return (time.process_time() - start) / n


def vector_steps_per_second(env: gym.vector.VectorEnv, actions: np.ndarray) -> float:
    """Vehicle steps per CPU second over ``actions`` (steps, N, 4), autoresets included."""
    env.reset(seed=0)
    cpu = time.process_time()
    for batch in actions:
        env.step(batch)
    return actions.shape[0] * actions.shape[1] / (time.process_time() - cpu)


def version_speeds(args: argparse.Namespace) -> dict[str, float]:
    """Steps per CPU second of the single env, the vector env and the twin, in every mode.

    Only the registered env's public API, so that any version of the project can be timed.
    """
    rng = np.random.default_rng(0)
    speeds = {}
    for mode in ACTION_MODES:
        single = gym.make("QuadrotorObstacle-v0", action_mode=mode)
        cpu, _, _ = env_steps_per_second(single, rng.uniform(-1, 1, (args.single_steps, 4)))
        speeds[f"single env, {mode}"] = cpu
        single.close()
        for name, backend, n, steps in (("vector env", "pybullet", args.vector_envs,
                                         args.vector_steps),
                                        ("twin", "analytic", args.twin_envs, args.twin_steps)):
            env = gym.make_vec("QuadrotorObstacle-v0", num_envs=n, backend=backend,
                               vectorization_mode="vector_entry_point", action_mode=mode)
            speeds[f"{name} ({n}), {mode}"] = vector_steps_per_second(
                env, rng.uniform(-1, 1, (steps, n, 4)))
            env.close()
    return speeds


def compare_versions(args: argparse.Namespace) -> None:
    """Time this checkout against ``args.compare_with``, alternating, and print the ratios."""
    here = str(Path(__file__).resolve().parents[1])
    versions = {"this": here, "other": str(Path(args.compare_with).resolve())}
    child = [sys.executable, __file__, "--speeds", "--single-steps", str(args.single_steps),
             "--vector-envs", str(args.vector_envs), "--vector-steps", str(args.vector_steps),
             "--twin-envs", str(args.twin_envs), "--twin-steps", str(args.twin_steps)]
    best: dict[str, dict[str, float]] = {version: {} for version in versions}
    for round_index in range(args.rounds):
        order = list(versions) if round_index % 2 == 0 else list(versions)[::-1]
        for version in order:
            environment = {**os.environ, "PYTHONPATH": versions[version]}
            output = subprocess.run(child, env=environment, check=True, capture_output=True,
                                    text=True).stdout
            speeds = json.loads(output.splitlines()[-1])
            imported = speeds.pop("imported from")
            if not imported.startswith(versions[version]):  # PYTHONPATH did not win
                raise RuntimeError(f"timed {imported}, not {versions[version]}")
            for key, rate in speeds.items():
                best[version][key] = max(best[version].get(key, 0.0), rate)
    print(f"steps per CPU second, one core, best of {args.rounds} alternating rounds: this "
          f"checkout ({here}) / {versions['other']}")
    for key, rate in best["this"].items():
        other = best["other"][key]
        print(f"  {key:26s}: {rate:10,.0f} / {other:10,.0f}  ratio {rate / other:5.3f}")


def speeds(steps: int, rounds: int) -> dict[str, Any]:
    """The env in every action mode and the floor, ``rounds`` interleaved rounds; the resets.

    Args:
        steps: control steps per round.
        rounds: rounds; the best counts, per clock.

    Returns:
        ``{"steps", "rounds", "resets" (per round, rotor mode), "reset_calls",
        "reset_seconds" (CPU seconds per reset, best round), "env": {mode: {"cpu", "wall"}},
        "floor": {"cpu", "wall"}}``, rates in steps per second of CPU and wall-clock time.
    """
    envs = {mode: QuadrotorObstacleEnv(action_mode=mode) for mode in ACTION_MODES}
    env = envs["rotor"]
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 4)).astype(np.float32)
    mode_actions = {mode: actions if mode == "rotor" else
                    (envs[mode].dynamics.hover_action + 0.3 * actions).astype(np.float32)
                    for mode in ACTION_MODES}
    best = {mode: {"cpu": 0.0, "wall": 0.0} for mode in ACTION_MODES}
    floor = {"cpu": 0.0, "wall": 0.0}
    resets: dict[int, list[float]] = {}
    for _ in range(rounds):  # all modes and the floor in every round: the same conditions
        for mode in ACTION_MODES:
            cpu, wall, mode_resets = env_steps_per_second(envs[mode], mode_actions[mode])
            best[mode] = {"cpu": max(best[mode]["cpu"], cpu),
                          "wall": max(best[mode]["wall"], wall)}
            if mode == "rotor":
                resets = mode_resets
                floor_cpu, floor_wall = floor_steps_per_second(env, actions, resets)
                floor = {"cpu": max(floor["cpu"], floor_cpu),
                         "wall": max(floor["wall"], floor_wall)}
    reset = min(reset_seconds(env) for _ in range(rounds))
    for each in envs.values():
        each.close()
    return {"steps": steps, "rounds": rounds, "resets": len(resets), "reset_calls": RESET_CALLS,
            "reset_seconds": reset, "env": best, "floor": floor}


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table of one result file: ``speed`` (the env's modes, the floor, a reset)."""
    measured = result["measured"]
    env, floor = measured["env"], measured["floor"]
    rotor = env["rotor"]
    rows = ["| | steps/s | ratio | steps per wall-clock second | ratio, wall clock | target |",
            "|---|---|---|---|---|---|",
            f"| `QuadrotorObstacle-v0` | {rotor['cpu']:,.0f} | "
            f"{floor['cpu'] / rotor['cpu']:.2f}x the floor's time per step | "
            f"{rotor['wall']:,.0f} | {floor['wall'] / rotor['wall']:.2f}x | "
            f"<= {FLOOR_TARGET}x |",
            f"| bare PyBullet floor | {floor['cpu']:,.0f} | 1 | {floor['wall']:,.0f} | 1 | |"]
    for mode in ACTION_MODES[1:]:
        rates = env[mode]
        rows.append(f"| `action_mode=\"{mode}\"` | {rates['cpu']:,.0f} | "
                    f"{rates['cpu'] / rotor['cpu']:.2f}x the rotor-mode env's steps/s | "
                    f"{rates['wall']:,.0f} | {rates['wall'] / rotor['wall']:.2f}x | "
                    f">= {MODE_TARGET}x |")
    rows.append(f"| `reset()`, CPU time | {1e3 * measured['reset_seconds']:.3f} ms | | | | "
                f"< {RESET_TARGET_MS:.0f} ms |")
    note = (f"Best of {measured['rounds']} interleaved rounds of {measured['steps']:,} steps "
            f"on one pinned core ({measured['resets']} resets a round in the rotor mode), "
            "steps per second of the process's CPU time and of wall-clock time; a reset: "
            f"CPU time, best of {measured['rounds']} rounds of {measured['reset_calls']:,}. "
            "Targets (issue #14): the env's time per step at most "
            f"{FLOOR_TARGET}x the floor's, a reset under {RESET_TARGET_MS:.0f} ms, the attitude "
            f"and velocity modes at least {MODE_TARGET}x the rotor mode's steps/s. "
            f"{machine_line(result)}\n")
    return {"speed": "\n".join(rows) + "\n\n" + note}


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--steps", type=int, default=20000, help="control steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--compare-with", metavar="PATH",
                        help="another checkout of the project to compare the envs with")
    parser.add_argument("--single-steps", type=int, default=2000,
                        help="--compare-with: single env steps per mode and round")
    parser.add_argument("--vector-envs", type=int, default=64,
                        help="--compare-with: vehicles of the PyBullet vector env")
    parser.add_argument("--vector-steps", type=int, default=60,
                        help="--compare-with: vector env steps per mode and round")
    parser.add_argument("--twin-envs", type=int, default=256,
                        help="--compare-with: vehicles of the analytic twin")
    parser.add_argument("--twin-steps", type=int, default=200,
                        help="--compare-with: twin steps per mode and round")
    parser.add_argument("--speeds", action="store_true", help=argparse.SUPPRESS)  # a child
    args = parser.parse_args()
    if args.save and (args.compare_with or args.speeds):
        parser.error("--save saves the default run; --compare-with only prints")
    pin_to_one_core()
    if args.compare_with:
        compare_versions(args)
        return
    if args.speeds:
        print(json.dumps({"imported from": quadrotor_gym.__file__, **version_speeds(args)}))
        return

    print(f"QuadrotorObstacle-v0 (30 Hz control, 240 Hz physics, 40 beams, one core), "
          f"{args.rounds} rounds of {args.steps} steps")
    measured = speeds(args.steps, args.rounds)
    print_tables(tables(save(args.save, "env_step", sys.argv[1:], measured)))


if __name__ == "__main__":
    main()
