"""Animated GIFs of single rollouts, rendered offscreen by PyBullet's TinyRenderer."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from quadrotor_gym import QuadrotorObstacleEnv
from snnpc.evaluation import BatchActor
from snnpc.runfolder import write_atomic


def _frame(env: QuadrotorObstacleEnv) -> np.ndarray:
    """The env's current frame; its render mode is ``"rgb_array"``, so there always is one."""
    frame = env.render()
    if frame is None:
        raise RuntimeError("the env rendered no frame: its render_mode is not 'rgb_array'")
    return frame


def write_gif(path: Path, gif: bytes) -> None:
    """Write the bytes ``gif`` (`render_rollout`'s) to ``path`` atomically."""
    def write(tmp: str) -> None:
        Path(tmp).write_bytes(gif)

    write_atomic(path, write)


def render_rollout(actor: BatchActor, initial_state: np.ndarray, episode_id: int = 0,
                   env_kwargs: dict[str, Any] | None = None, max_steps: int = 300,
                   camera: str = "chase", size: tuple[int, int] = (320, 240),
                   frame_skip: int = 2) -> tuple[bytes, dict[str, Any]]:
    """Fly ``actor`` (a `snnpc.evaluation.BatchActor`) once from ``initial_state`` (12,).

    With the same ``episode_id`` the actor makes the same draws as in evaluation, so the
    recorded flight is the evaluated one.

    Args:
        actor: what flies.
        initial_state: the vehicle's start, shape ``(12,)``.
        episode_id: the episode index the actor seeds its draws from.
        env_kwargs: the env's keyword arguments.
        max_steps: the episode's step limit.
        camera: the env's ``camera``.
        size: the frames' ``(width, height)`` in pixels.
        frame_skip: every ``frame_skip``-th frame is kept (and the last).

    Returns:
        The animated GIF's bytes (real-time playback, looping) and the final ``info``.
    """
    env = QuadrotorObstacleEnv(render_mode="rgb_array", camera=camera, render_size=size,
                               **(env_kwargs or {}))
    try:
        obs, info = env.reset(options={"initial_state": np.asarray(initial_state, float)})
        actor.reset([episode_id])
        frames = [_frame(env)]
        for t in range(max_steps):
            action = np.asarray(actor.act(obs[None], np.ones(1, dtype=bool)))[0]
            obs, _, terminated, _, info = env.step(np.clip(action, -1, 1))
            if t % frame_skip == frame_skip - 1 or terminated:
                frames.append(_frame(env))
            if terminated:
                break
        duration_ms = int(1000 * frame_skip / env.control_hz)
    finally:
        env.close()
    images = [Image.fromarray(frame) for frame in frames]
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:],
                   duration=duration_ms, loop=0)
    return buffer.getvalue(), info
