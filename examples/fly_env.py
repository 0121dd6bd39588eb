"""Fly QuadrotorObstacle-v0 and save pictures of it.

Three short flights from the same start, each holding one action: hover thrust on all rotors
(the vehicle glides on at its initial velocity and passes the cylinder on the left), a slight
roll to the right (it drifts right into the cylinder), and uniformly random rotor commands (it
flips within a second). Saves ``flight.png``: a top view of the three paths around the
cylinder beside frames from the chase and top cameras.

    python examples/fly_env.py --out runs/flight
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import quadrotor_gym  # noqa: F401  (registers QuadrotorObstacle-v0)


def fly(env: gym.Env, start: np.ndarray, policy, frames_at: tuple[int, ...] = ()):
    """Run one episode from ``start``; returns positions (T+1, 3), final info, frames."""
    _, info = env.reset(options={"initial_state": start})
    positions, frames = [info["position"]], []
    for t in range(env.spec.max_episode_steps):
        if t in frames_at:
            frames.append(env.render())
        _, _, terminated, truncated, info = env.step(policy(t))
        positions.append(info["position"])
        if terminated or truncated:
            break
    return np.array(positions), info, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/flight"), help="output folder")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    env = gym.make("QuadrotorObstacle-v0", render_mode="rgb_array", render_size=(400, 300))
    base = env.unwrapped
    hover = base.dynamics.hover_action
    rng = np.random.default_rng(args.seed)
    start = np.zeros(12)
    start[[1, 2, 6]] = [0.9, base.cruise_altitude, 1.5]  # y = 0.9 m, z = 1.5 m, vx = 1.5 m/s
    roll_right = hover + np.array([-0.002, 0.002, 0.002, -0.002])  # more thrust on the left
    flights = {
        "hover thrust": lambda t: hover,
        "slight right roll": lambda t: roll_right,
        "random rotors": lambda t: rng.uniform(-1, 1, 4),
    }
    results = {}
    for name, policy in flights.items():
        frames_at = (40,) if name == "hover thrust" else ()
        path, info, frames = fly(env, start, policy, frames_at)
        results[name] = (path, info, frames)
        outcome = "success" if info["success"] else f"crash ({info['crash_reason']})"
        print(f"{name:18s}: {len(path) - 1:3d} steps, {outcome}, side={info['side']}")
    base.camera = "top"
    top_frame = env.render()
    env.close()

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    for (ox, oy, radius) in base.obstacles:
        ax.add_patch(plt.Circle((ox, oy), radius, color="tab:red", alpha=0.6))
    for name, (path, info, _) in results.items():
        ax.plot(path[:, 0], path[:, 1], label=name)
        if info["crashed"]:
            ax.plot(*path[-1, :2], "kx", markersize=10)
    ax.axvline(base.goal_x, color="k", linestyle="--", linewidth=0.8, label="goal line")
    ax.set(xlabel="x (m)", ylabel="y (m, left +)", title="top view", aspect="equal")
    ax.set_xlim(-0.5, base.goal_x + 0.5)
    ax.set_ylim(-1.5, 1.5)
    ax.legend(loc="lower left", fontsize=8)
    axes[1].imshow(results["hover thrust"][2][0])
    axes[1].set_title("chase camera, t = 1.33 s")
    axes[2].imshow(top_frame)
    axes[2].set_title("top camera, end of last flight")
    for a in axes[1:]:
        a.axis("off")
    fig.tight_layout()
    out = args.out / "flight.png"
    fig.savefig(out, dpi=100)
    print(f"saved {out}")


if __name__ == "__main__":
    main()
