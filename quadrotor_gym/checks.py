"""Checks of the envs' arguments and inputs: the env's constructor arguments, actions, states.

`check_modes`, `check_numbers` and `check_obstacles` check the arguments of
`quadrotor_gym.obstacle_env.QuadrotorObstacleEnv` (the vector envs check theirs through it),
with `real` and `integer`; `real_array` checks actions and states.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from quadrotor_gym.pybullet_world import MAX_BEAMS, PHYSICS_HZ
from quadrotor_gym.rules import OBSTACLE_HEIGHT

ACTION_MODES = ("rotor", "attitude", "velocity")
RENDER_MODES = ("human", "rgb_array")


def real(name: str, value: Any, ok: Callable[[float], bool] = lambda _: True,
         expected: str = "") -> float:
    """A constructor argument, checked to be a finite real number in range.

    Args:
        name: the argument's name, for the error message.
        value: the argument.
        ok: whether the value is in range.
        expected: the range in words, for the error message.

    Returns:
        The value as a float.

    Raises:
        ValueError: naming the argument and the value, if it is not a finite real number (a bool
            is not) or is out of range.
    """
    is_real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    number = float(value) if is_real else math.nan
    if not (math.isfinite(number) and ok(number)):
        raise ValueError(f"{name} must be a finite number{' ' + expected if expected else ''}, "
                         f"got {value!r}")
    return number


def integer(name: str, value: Any, ok: Callable[[int], bool], expected: str) -> int:
    """A constructor argument, checked to be an integer in range: `real`'s check, for integers.

    The arguments are `real`'s (``ok`` takes the value as an int).

    Returns:
        The value as an int.

    Raises:
        ValueError: naming the argument and the value, if it is not an integer (a bool or a
            float with an integral value is not) or is out of range.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not ok(int(value)):
        raise ValueError(f"{name} must be an integer {expected}, got {value!r}")
    return int(value)


def real_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """An action or a state (or a batch of them), checked to be a finite real array.

    Args:
        name: what the value is, for the error message.
        value: an array-like.
        shape: the required shape, e.g. ``(4,)`` for one action, ``(N, 12)`` for N states.

    Returns:
        The value as a float64 array (a copy).

    Raises:
        ValueError: if it is ragged, not real (complex, strings, objects), not of ``shape``
            or not finite.
    """
    try:
        array = np.asarray(value)
    except ValueError as error:  # ragged nested sequences
        raise ValueError(f"{name} must be an array of shape {shape}, got {value!r}") from error
    if array.dtype.kind not in "biuf":
        raise ValueError(f"{name} must hold real numbers, got dtype {array.dtype}: {value!r}")
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {array.shape}")
    array = array.astype(float)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return array


def check_modes(arguments: dict[str, Any]) -> tuple[int, int]:
    """Check the constructor's string arguments and the frame size.

    Args:
        arguments: the constructor's arguments by name.

    Returns:
        The frame's (width, height) in pixels.

    Raises:
        ValueError: for an unknown render mode, observation mode, action mode or camera, or a
            frame size that is not two integers >= 1.
    """
    render_mode, obs_mode = arguments["render_mode"], arguments["obs_mode"]
    action_mode, camera = arguments["action_mode"], arguments["camera"]
    if render_mode not in (None, *RENDER_MODES):
        raise ValueError(f"unknown render_mode {render_mode!r}: expected None or one of "
                         f"{RENDER_MODES}")
    if obs_mode not in ("full", "laser"):
        raise ValueError(f"unknown obs_mode {obs_mode!r}: expected 'full' or 'laser'")
    if action_mode not in ACTION_MODES:
        raise ValueError(f"unknown action_mode {action_mode!r}: expected one of "
                         f"{ACTION_MODES}")
    if camera not in ("chase", "top"):
        raise ValueError(f"unknown camera {camera!r}: expected 'chase' or 'top'")
    render_size = arguments["render_size"]
    if len(render_size) != 2:
        raise ValueError(f"render_size must be (width, height) in pixels, got {render_size!r}")
    width, height = (integer(f"render_size[{i}]", v, lambda v: v >= 1, ">= 1 (pixels)")
                     for i, v in enumerate(render_size))
    return width, height


def check_numbers(arguments: dict[str, Any]) -> dict[str, Any]:
    """Check the constructor's numbers, in the order of its signature.

    Args:
        arguments: the constructor's arguments by name (``params`` among them).

    Returns:
        The numbers by name, as floats and ints (``goal_x`` may be None).

    Raises:
        ValueError: naming the argument and its value, if one is not finite, not an integer
            where it must be, or out of its range (see the env's Args).
    """
    a, checked = arguments, dict[str, Any]()
    checked["control_hz"] = integer("control_hz", a["control_hz"],
                                    lambda v: v > 0 and PHYSICS_HZ % v == 0,
                                    f"dividing {PHYSICS_HZ}")
    checked["n_beams"] = integer("n_beams", a["n_beams"], lambda v: 1 <= v <= MAX_BEAMS,
                                 f"in [1, {MAX_BEAMS}] (PyBullet's batch ray-test limit)")
    checked["laser_fov"] = real("laser_fov", a["laser_fov"], lambda v: 0 < v <= 2 * math.pi,
                                "in (0, 2 pi]")
    checked["laser_range"] = real("laser_range", a["laser_range"], lambda v: v > 0, "> 0")
    checked["n_obstacles"] = integer("n_obstacles", a["n_obstacles"], lambda v: v >= 0, ">= 0")
    checked["obstacle_distance"] = real("obstacle_distance", a["obstacle_distance"])
    checked["obstacle_radius"] = real("obstacle_radius", a["obstacle_radius"], lambda v: v > 0,
                                      "> 0")
    checked["obstacle_spacing"] = real("obstacle_spacing", a["obstacle_spacing"])
    checked["goal_x"] = None if a["goal_x"] is None else real("goal_x", a["goal_x"])
    ground = 0.5 * a["params"].collision_height  # a centre this low touches the ground
    top = checked["max_altitude"] = real(
        "max_altitude", a["max_altitude"], lambda v: ground < v < OBSTACLE_HEIGHT,
        f"in ({ground}, {OBSTACLE_HEIGHT}) (above ground contact, below the cylinders' top)")
    checked["cruise_altitude"] = real("cruise_altitude", a["cruise_altitude"],
                                      lambda v: ground < v < top,
                                      f"in ({ground}, max_altitude = {top})")
    bound = checked["lateral_bound"] = real("lateral_bound", a["lateral_bound"],
                                            lambda v: v > 0, "> 0")
    checked["start_offset"] = real("start_offset", a["start_offset"],
                                   lambda v: 0 <= v < bound, f"in [0, lateral_bound = {bound})")
    checked["start_velocity"] = real("start_velocity", a["start_velocity"], lambda v: v >= 0,
                                     ">= 0")
    checked["max_tilt"] = real("max_tilt", a["max_tilt"], lambda v: 0 < v <= math.pi,
                               "in (0, pi]")
    for name in ("control_cost", "tilt_cost", "crash_penalty"):
        checked[name] = real(name, a[name], lambda v: v >= 0, ">= 0")
    return checked


def check_obstacles(obstacles: Sequence[Sequence[float]] | None,
                     numbers: dict[str, Any]) -> list[tuple[float, float, float]]:
    """The cylinders: the explicit ones, checked, or the row the numbers describe.

    Args:
        obstacles: the constructor's ``obstacles`` argument.
        numbers: the checked numbers (`check_numbers`).

    Returns:
        ``(x, y, radius)`` per cylinder, m, sorted by x.

    Raises:
        ValueError: for an entry that is not an ``(x, y, radius)`` triple of finite numbers
            with radius > 0.
    """
    if obstacles is None:
        obstacles = [(numbers["obstacle_distance"] + i * numbers["obstacle_spacing"], 0.0,
                      numbers["obstacle_radius"]) for i in range(numbers["n_obstacles"])]
    scene = []
    for i, obstacle in enumerate(obstacles):
        try:
            x, y, radius = obstacle
        except (TypeError, ValueError):
            raise ValueError(
                f"obstacles[{i}] must be an (x, y, radius) triple, got {obstacle!r}") from None
        scene.append((real(f"obstacles[{i}] x", x), real(f"obstacles[{i}] y", y),
                      real(f"obstacles[{i}] radius", radius, lambda v: v > 0, "> 0")))
    return sorted(scene, key=lambda o: o[0])
