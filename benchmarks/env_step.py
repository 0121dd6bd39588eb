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
wall-clock time, which is printed too for the env).

    python benchmarks/env_step.py [--steps 20000] [--rounds 5]

With ``--compare-with PATH`` it compares instead this checkout's envs with those of another
checkout of the project (e.g. ``git worktree add /tmp/env_old HEAD``): the single env, the
PyBullet vector env (``gym.make_vec``, ``--vector-envs`` vehicles) and the analytic twin
(``backend="analytic"``, ``--twin-envs`` vehicles), in every action mode, uniformly random
actions, resets and autoresets included. Each version runs in a subprocess of its own (its
``quadrotor_gym`` first on ``PYTHONPATH``), pinned to one core, the two alternating over the
rounds (the best round of each counts); it prints each version's steps per CPU second and the
ratios this checkout / PATH.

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

import gymnasium as gym
import numpy as np
import pybullet as pb

import quadrotor_gym
from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.obstacle_env import ACTION_MODES


def env_steps_per_second(
    env: QuadrotorObstacleEnv, actions: np.ndarray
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
) -> float:
    """Steps/s of a bare PyBullet loop on the env's own world (client, bodies, rays).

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
    start = time.process_time()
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
    return len(actions) / (time.process_time() - start)


def reset_milliseconds(env: QuadrotorObstacleEnv, n: int = 2000) -> float:
    start = time.process_time()
    for i in range(n):
        env.reset(seed=i)
    return (time.process_time() - start) / n * 1e3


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if args.compare_with:
        compare_versions(args)
        return
    if args.speeds:
        print(json.dumps({"imported from": quadrotor_gym.__file__, **version_speeds(args)}))
        return

    envs = {mode: QuadrotorObstacleEnv(action_mode=mode) for mode in ACTION_MODES}
    env = envs["rotor"]
    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, 4)).astype(np.float32)
    mode_actions = {mode: actions if mode == "rotor" else
                    (envs[mode].dynamics.hover_action + 0.3 * actions).astype(np.float32)
                    for mode in ACTION_MODES}
    best = {mode: (0.0, 0.0) for mode in ACTION_MODES}
    floor_best, resets = 0.0, {}
    for _ in range(args.rounds):  # all modes and the floor in every round: the same conditions
        for mode in ACTION_MODES:
            cpu, wall, mode_resets = env_steps_per_second(envs[mode], mode_actions[mode])
            best[mode] = (max(best[mode][0], cpu), max(best[mode][1], wall))
            if mode == "rotor":
                resets = mode_resets
                floor_best = max(floor_best, floor_steps_per_second(env, actions, resets))
    reset_ms = min(reset_milliseconds(env) for _ in range(args.rounds))
    for each in envs.values():
        each.close()

    env_best, env_wall = best["rotor"]
    print(f"QuadrotorObstacle-v0 (30 Hz control, 240 Hz physics, 40 beams, one core), "
          f"best of {args.rounds} rounds of {args.steps} steps, per CPU second")
    print(f"  env   : {env_best:8.0f} steps/s  ({env_wall:.0f} per wall-clock second; "
          f"{len(resets)} resets per round)")
    print(f"  floor : {floor_best:8.0f} steps/s  (bare PyBullet loop, same substeps and rays)")
    print(f"  ratio : {floor_best / env_best:8.2f}x  floor/env (target <= 1.5)")
    print(f"  reset : {reset_ms:8.3f} ms     (target < 2)")
    for mode in ACTION_MODES[1:]:
        rate, wall = best[mode]
        print(f"  {mode} mode env: {rate:8.0f} steps/s, {rate / env_best:.2f}x the rotor-mode "
              f"env's ({wall / env_wall:.2f}x per wall-clock second; target >= 0.8x)")


if __name__ == "__main__":
    main()
