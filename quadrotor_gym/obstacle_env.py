"""Quadrotor obstacle avoidance on PyBullet: fly past a tall cylinder seen by a planar laser."""

from __future__ import annotations

import copy
import math
import numbers
import os
import sys
import tempfile
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from quadrotor_gym.dynamics import STATE_DIM, QuadrotorDynamics
from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.params import IRIS, QuadrotorParams

PHYSICS_HZ = 240
# Collision filter groups (explicit: PyBullet puts static bodies in group 2 by default). The
# vehicle collides with the world; laser rays test the world group only, never the vehicle.
_WORLD_GROUP, _VEHICLE_GROUP = 0b0100, 0b1000
ACTION_MODES = ("rotor", "attitude", "velocity")
OBSTACLE_HEIGHT = 8.0  # m: above max_altitude, so the cylinder cannot be overflown
# The most laser beams: PyBullet's rayTestBatch refuses more rays than
# MAX_RAY_INTERSECTION_BATCH_SIZE (16384) in one call and, at exactly that many, returns one hit
# fewer (PyBullet 3.2.7); so 16383.
MAX_BEAMS: int = pb.MAX_RAY_INTERSECTION_BATCH_SIZE - 1
RENDER_MODES = ("human", "rgb_array")
# What is set after construction (by reset, step and gym.make's spec), beside PyBullet's world: a
# copy of the env carries these (see QuadrotorObstacleEnv.__getstate__).
_EPISODE_ATTRIBUTES = ("spec", "_np_random", "_np_random_seed", "_state_list", "_state",
                       "_quaternion", "_body_velocity", "_cos_tilt", "_side")


def _display_available() -> bool:
    """Whether PyBullet's GUI (``render_mode="human"``) can open a window in this process.

    On Linux and the other X11 systems PyBullet's GUI opens the X display that ``DISPLAY`` names,
    and ends the whole process when it cannot (a Wayland session serves it through XWayland,
    which sets ``DISPLAY``); macOS and Windows always have their window system.
    """
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY"))


# An env's metadata but for its render_fps: "human" only where a display is (decided once,
# at import; see Rendering in QuadrotorObstacleEnv's docstring).
DEFAULT_METADATA: dict[str, Any] = {
    "render_modes": [mode for mode in RENDER_MODES if mode != "human" or _display_available()],
    "render_fps": 30}


def _real(name: str, value: Any, ok: Callable[[float], bool] = lambda _: True,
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
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    number = float(value) if real else math.nan
    if not (math.isfinite(number) and ok(number)):
        raise ValueError(f"{name} must be a finite number{' ' + expected if expected else ''}, "
                         f"got {value!r}")
    return number


def _integer(name: str, value: Any, ok: Callable[[int], bool], expected: str) -> int:
    """A constructor argument, checked to be an integer in range.

    Args:
        name: the argument's name, for the error message.
        value: the argument.
        ok: whether the value is in range.
        expected: the range in words, for the error message.

    Returns:
        The value as an int.

    Raises:
        ValueError: naming the argument and the value, if it is not an integer (a bool or a
            float with an integral value is not) or is out of range.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not ok(int(value)):
        raise ValueError(f"{name} must be an integer {expected}, got {value!r}")
    return int(value)


def _real_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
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


def _to_body(rotation: Sequence[float], vector: Sequence[float]) -> list[float]:
    """A world-frame 3-vector in the body frame; Python floats for speed.

    Args:
        rotation: the row-major body-to-world rotation (9 floats, as
            `pybullet.getMatrixFromQuaternion` returns it).
        vector: the world-frame 3-vector.
    """
    r, (vx, vy, vz) = rotation, vector
    return [r[0] * vx + r[3] * vy + r[6] * vz, r[1] * vx + r[4] * vy + r[7] * vz,
            r[2] * vx + r[5] * vy + r[8] * vz]


def body_state(client: int, body: int) -> tuple[list[float], Sequence[float], Sequence[float]]:
    """A vehicle's 12-dim state as PyBullet holds it, as Python floats.

    The single env and `quadrotor_gym.vector_env.PyBulletVectorEnv` read every state with it
    (at every physics step in the attitude and velocity modes), so both get the same floats.

    Args:
        client: the PyBullet client.
        body: the vehicle's body id.

    Returns:
        The state (12 floats, `quadrotor_gym.dynamics` convention: position, ZYX Euler angles,
        world velocity, body rates), Bullet's quaternion (x, y, z, w) and the row-major
        body-to-world rotation matrix (9 floats). The body rates are `_to_body`'s, inlined.
    """
    # Positional arguments: PyBullet parses them faster than keywords.
    position, quaternion = pb.getBasePositionAndOrientation(body, client)
    velocity, (wx, wy, wz) = pb.getBaseVelocity(body, client)
    r = pb.getMatrixFromQuaternion(quaternion)
    state = [*position, *pb.getEulerFromQuaternion(quaternion), *velocity,
             r[0] * wx + r[3] * wy + r[6] * wz, r[1] * wx + r[4] * wy + r[7] * wz,
             r[2] * wx + r[5] * wy + r[8] * wz]
    return state, quaternion, r


def build_course(client: int, obstacles: Sequence[tuple[float, float, float]],
                 gravity: float) -> tuple[int, list[int]]:
    """Set up a PyBullet world for the course: physics settings, the ground and the cylinders.

    The single env and `quadrotor_gym.vector_env.PyBulletVectorEnv` build their worlds with it
    (and `add_vehicle`), so both simulate the same scene.

    Args:
        client: the PyBullet client, freshly connected.
        obstacles: ``(x, y, radius)`` per cylinder, m.
        gravity: gravitational acceleration, m/s^2.

    Returns:
        The ground's body id and the cylinders' body ids, all in the world collision group.
    """
    pb.setGravity(0, 0, -gravity, physicsClientId=client)
    pb.setPhysicsEngineParameter(
        fixedTimeStep=1.0 / PHYSICS_HZ,
        numSubSteps=0,
        deterministicOverlappingPairs=1,
        physicsClientId=client,
    )
    ground_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
    ground_visual = pb.createVisualShape(
        pb.GEOM_BOX, halfExtents=[30, 30, 0.01], rgbaColor=[0.85, 0.85, 0.8, 1],
        physicsClientId=client,
    )
    ground = pb.createMultiBody(
        0, ground_shape, ground_visual, basePosition=[0, 0, 0], physicsClientId=client
    )
    pb.setCollisionFilterGroupMask(ground, -1, _WORLD_GROUP, -1, physicsClientId=client)
    obstacle_ids = []
    for x, y, radius in obstacles:
        shape = pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=radius, height=OBSTACLE_HEIGHT, physicsClientId=client
        )
        visual = pb.createVisualShape(
            pb.GEOM_CYLINDER, radius=radius, length=OBSTACLE_HEIGHT,
            rgbaColor=[0.8, 0.3, 0.2, 1], physicsClientId=client,
        )
        body = pb.createMultiBody(
            0, shape, visual, basePosition=[x, y, OBSTACLE_HEIGHT / 2], physicsClientId=client
        )
        pb.setCollisionFilterGroupMask(body, -1, _WORLD_GROUP, -1, physicsClientId=client)
        obstacle_ids.append(body)
    return ground, obstacle_ids


def add_vehicle(client: int, params: QuadrotorParams, altitude: float) -> int:
    """Add one vehicle to a world `build_course` set up.

    The vehicle is a flat cylinder (``collision_radius``, ``collision_height``) with the
    vehicle's mass and inertia, no damping, never asleep, in the vehicle collision group: it
    collides with the world group only, so vehicles in one world never touch each other, and
    laser rays that test the world group never see a vehicle.

    Args:
        client: the PyBullet client.
        params: the vehicle's parameters.
        altitude: the height it is created at, m (reset moves it).

    Returns:
        Its body id.
    """
    p = params
    body_shape = pb.createCollisionShape(
        pb.GEOM_CYLINDER, radius=p.collision_radius, height=p.collision_height,
        physicsClientId=client,
    )
    body_visual = pb.createVisualShape(
        pb.GEOM_CYLINDER, radius=p.collision_radius, length=p.collision_height,
        rgbaColor=[0.2, 0.3, 0.8, 1], physicsClientId=client,
    )
    body = pb.createMultiBody(
        p.mass, body_shape, body_visual, basePosition=[0, 0, altitude], physicsClientId=client,
    )
    pb.setCollisionFilterGroupMask(body, -1, _VEHICLE_GROUP, _WORLD_GROUP, physicsClientId=client)
    pb.changeDynamics(
        body, -1, localInertiaDiagonal=list(p.inertia), linearDamping=0.0, angularDamping=0.0,
        activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=client,
    )
    return body


class QuadrotorObstacleEnv(gym.Env):
    """A quadrotor flies along +x past vertical cylinders, sensing them with a planar laser.

    ## Description
    A rigid-body quadrotor (default: the 3DR Iris, see `quadrotor_gym.params`) is simulated by
    PyBullet in DIRECT mode at 240 Hz. It starts near ``x = 0`` at cruise altitude and must reach
    the goal line ``x = goal_x`` behind one tall cylinder (the paper's scene; count, radius and
    distance configurable). The laser cannot see past the cylinder, so from straight in front of
    it passing left and passing right are equally good: the optimal behaviour is two-modal.

    Each rotor's thrust is applied at its rotor position and the rotors' drag torque at the
    body, re-applied at every physics step; actions are held between control steps (zero-order
    hold, ``control_hz`` = 30 by default, i.e. 8 physics steps). PyBullet's default damping is
    switched off; there is no aerodynamic drag. `dynamics` is the matching analytic model.

    ## Action Space
    ``Box(-1, 1, (4,), float32)``, in one of three action modes (out-of-range entries are
    clipped; NaN/inf, non-real entries such as complex ones, or a wrong shape raise
    ``ValueError``):

    | ``action_mode`` | action                                                | hover        |
    |-----------------|-------------------------------------------------------|--------------|
    | ``"rotor"``     | rotor thrusts ``T_i = (a_i + 1) / 2 T_max``           | 0.041 each   |
    | ``"attitude"``  | collective thrust ``(a_0 + 1) / 2 4 T_max``; roll,    | (0.041, 0,   |
    |                 | pitch, yaw set points ``0.5 a_{1:3}`` rad             | 0, 0)        |
    | ``"velocity"``  | world velocity set points ``(3 a_0, 3 a_1, 1.5 a_2)`` | (0, 0, 0, 0) |
    |                 | m/s; yaw set point ``0.5 a_3`` rad                    |              |

    ``T_max`` = 7.07 N for the Iris; rotor order in `quadrotor_gym.params`. The set points of
    the last two modes are tracked by an onboard loop that runs at every physics step on
    PyBullet's state (`quadrotor_gym.onboard_control`), as a flight controller does under
    offboard set points; `dynamics` includes the loop.

    ## Observation Space
    ``Box(float32)``. With ``obs_mode="full"`` (default), 50 entries:

    | index   | observation                                        | range      | unit  |
    |---------|----------------------------------------------------|------------|-------|
    | 0-39    | laser distances / ``laser_range`` (1 = no hit)     | [0, 1]     | -     |
    | 40-42   | roll, pitch, yaw (ZYX Euler)                       | [-pi, pi]  | rad   |
    | 43-45   | linear velocity in the body frame                  | [-20, 20]  | m/s   |
    | 46-48   | angular velocity in the body frame                 | [-40, 40]  | rad/s |
    | 49      | altitude z                                         | [0, 10]    | m     |

    There is no absolute horizontal position. With ``obs_mode="laser"``, only entries 0-39 (the
    paper's observation). Beam ``i`` points at ``laser_angles[i]`` (radians from the heading,
    counter-clockwise positive) in the horizontal plane through the vehicle's centre.

    ## Rewards
    Per step: forward progress ``x_{t+1} - x_t`` (m), minus ``control_cost * |a - a_hover|^2``
    (``a_hover`` the hover action of the action mode),
    minus ``tilt_cost * tilt^2`` (tilt: angle of the body z axis from vertical, rad), minus
    ``crash_penalty`` on the step that crashes. A ``"diverged"`` step gives ``-crash_penalty``
    alone.

    ## Starting State
    ``x = 0``, ``y ~ U(-start_offset, start_offset)``, ``z = cruise_altitude``, level, yaw 0,
    each world velocity component ``~ U(-start_velocity, start_velocity)``, no rotation. An exact
    12-dim state (`quadrotor_gym.dynamics` convention) can be set with
    ``reset(options={"initial_state": x0})``: finite and real, else ``ValueError``.

    ## Episode End
    Terminated on a crash (``info["crash_reason"]``: ``"obstacle"`` contact with a cylinder,
    ``"ground"``, ``"altitude"`` above ``max_altitude``, ``"out_of_bounds"`` beyond
    ``lateral_bound`` or behind ``x = -2``, ``"flip"`` tilt above ``max_tilt``, ``"diverged"``
    a non-finite physics state, e.g. from an initial rate of 1e300 rad/s, where observation and
    info hold the last finite state) or on crossing the goal line (``info["success"]``).
    Truncated only by the time limit of the registered env (300 steps, 10 s).

    ## Info
    ``position`` (3,), ``quaternion`` (x, y, z, w), ``velocity`` (world, 3), ``angular_velocity``
    (body, 3), ``state`` (12,), ``laser`` (raw distances in m), ``crashed``, ``crash_reason``,
    ``success``, ``side`` (``"left"`` for +y, ``"right"`` for -y, fixed when the vehicle passes
    the first cylinder's x, else None).

    ## Rendering
    ``"rgb_array"`` renders offscreen with PyBullet's TinyRenderer and works anywhere.
    ``"human"`` opens PyBullet's GUI, which needs a display: ``metadata["render_modes"]`` lists
    it only where one is available, decided once when this module is imported (``DISPLAY`` set
    on Linux and the other X11 systems, always on macOS and Windows); the class's own lists it
    always, so that ``gym.make`` hands ``"human"`` to the constructor. So
    `gymnasium.utils.env_checker.check_env`, which makes the env in every listed mode, passes
    headless. Without a display, ``render_mode="human"`` (constructed directly or through
    ``gym.make``) raises ``RuntimeError`` saying so: PyBullet's GUI would end the process, and a
    window of any other kind has no display either. `gymnasium.wrappers.RecordVideo`
    records ``"rgb_array"`` frames; it needs moviepy: ``pip install "snnpc[video]"``.

    ## Copying and Pickling
    `copy.deepcopy`, `copy.copy` and pickle (also of the env inside gym.make's wrappers) give an
    independent env: it is rebuilt from the constructor's arguments with its own PyBullet client
    (in a fresh process too), and carries the whole dynamic state: PyBullet's world as Bullet
    holds it (the vehicle's pose and velocities, the contact points), the env's episode (the
    state read last, the side passed, whether reset is needed), the ``np_random`` generator's
    state and the spec. Both then continue bit for bit alike, in contact too. The env keeps no
    other state between steps: an action is held only within its step, and the onboard loops
    are stateless. A closed env copies as a closed env. A ``"human"`` env can be copied only
    into another process: PyBullet allows one GUI per process.

    Args:
        render_mode: None, ``"rgb_array"`` (offscreen TinyRenderer) or ``"human"`` (GUI; see
            Rendering).
        obs_mode: ``"full"`` or ``"laser"``.
        action_mode: ``"rotor"`` (rotor thrusts), ``"attitude"`` (thrust and attitude set
            points) or ``"velocity"`` (velocity and yaw set points) for the onboard loop.
        control_hz: control rate in Hz; an integer dividing 240.
        n_beams: number of laser beams, an integer in [1, 16383] (`MAX_BEAMS`, PyBullet's
            batch ray-test limit).
        laser_fov: laser field of view in rad, centred on the heading; in (0, 2 pi].
        laser_range: laser range in m, > 0.
        n_obstacles: number of cylinders, in a row along +x at y = 0; an integer >= 0.
        obstacle_distance: x of the first cylinder's axis, m.
        obstacle_radius: cylinder radius, m, > 0.
        obstacle_spacing: distance between consecutive cylinders, m.
        obstacles: explicit ``(x, y, radius)`` per cylinder, radius > 0; overrides the four
            above.
        goal_x: x of the goal line; default 3.5 m past the last cylinder.
        cruise_altitude: starting altitude, m; above the ground-contact height (half the
            vehicle's ``collision_height``) and below ``max_altitude``.
        start_offset: half-width of the uniform lateral start offset, m; in [0, lateral_bound).
        start_velocity: half-width of the uniform start velocity per axis, m/s, >= 0.
        max_altitude: altitude bound, m; below the cylinders' top (8 m).
        lateral_bound: |y| bound, m, > 0.
        max_tilt: tilt bound, rad; in (0, pi].
        control_cost, tilt_cost, crash_penalty: reward weights, >= 0.
        camera: ``"chase"`` (behind the vehicle) or ``"top"`` (over the course) for rgb_array.
        render_size: (width, height) of rgb_array frames in pixels, integers >= 1.
        params: vehicle parameters.

    Raises:
        ValueError: naming the argument and its value, if one is unknown (the strings), not
            finite, not an integer where it must be, or out of its range above.
        RuntimeError: for ``render_mode="human"`` without a display (see Rendering), or if
            PyBullet's GUI cannot connect.
    """

    # Not a ClassVar: gymnasium's Env declares ``metadata`` per instance. The class lists every
    # mode, so that gym.make passes "human" to the constructor, whose error says a display is
    # missing, rather than wrapping "rgb_array" in the pygame-based HumanRendering; __init__
    # sets the instance's own, "human" only where a display is (see Rendering), which
    # check_env and the wrappers read. The class-level dict itself is never mutated.
    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 30}  # noqa: RUF012

    def __init__(
        self,
        render_mode: str | None = None,
        obs_mode: str = "full",
        action_mode: str = "rotor",
        control_hz: int = 30,
        n_beams: int = 40,
        laser_fov: float = math.pi,
        laser_range: float = 5.0,
        n_obstacles: int = 1,
        obstacle_distance: float = 3.5,
        obstacle_radius: float = 0.5,
        obstacle_spacing: float = 3.0,
        obstacles: Sequence[Sequence[float]] | None = None,
        goal_x: float | None = None,
        cruise_altitude: float = 1.5,
        start_offset: float = 0.3,
        start_velocity: float = 0.2,
        max_altitude: float = 3.0,
        lateral_bound: float = 3.0,
        max_tilt: float = 1.0,
        control_cost: float = 0.005,
        tilt_cost: float = 0.05,
        crash_penalty: float = 10.0,
        camera: str = "chase",
        render_size: tuple[int, int] = (320, 240),
        params: QuadrotorParams = IRIS,
    ) -> None:
        # The arguments as given, first thing (locals() holds only them here), copied so that a
        # caller's later change to a list (obstacles) does not reach them: a copy of the env is
        # rebuilt from them (see __getstate__).
        self._init_kwargs: dict[str, Any] = copy.deepcopy(
            {name: value for name, value in locals().items() if name != "self"})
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
        if len(render_size) != 2:
            raise ValueError(f"render_size must be (width, height) in pixels, got {render_size!r}")
        width, height = (_integer(f"render_size[{i}]", v, lambda v: v >= 1, ">= 1 (pixels)")
                         for i, v in enumerate(render_size))
        control_hz = _integer("control_hz", control_hz,
                              lambda v: v > 0 and PHYSICS_HZ % v == 0, f"dividing {PHYSICS_HZ}")
        n_beams = _integer("n_beams", n_beams, lambda v: 1 <= v <= MAX_BEAMS,
                           f"in [1, {MAX_BEAMS}] (PyBullet's batch ray-test limit)")
        laser_fov = _real("laser_fov", laser_fov, lambda v: 0 < v <= 2 * math.pi, "in (0, 2 pi]")
        laser_range = _real("laser_range", laser_range, lambda v: v > 0, "> 0")
        n_obstacles = _integer("n_obstacles", n_obstacles, lambda v: v >= 0, ">= 0")
        obstacle_distance = _real("obstacle_distance", obstacle_distance)
        obstacle_radius = _real("obstacle_radius", obstacle_radius, lambda v: v > 0, "> 0")
        obstacle_spacing = _real("obstacle_spacing", obstacle_spacing)
        if goal_x is not None:
            goal_x = _real("goal_x", goal_x)
        ground = 0.5 * params.collision_height  # a centre this low touches the ground
        max_altitude = _real(
            "max_altitude", max_altitude, lambda v: ground < v < OBSTACLE_HEIGHT,
            f"in ({ground}, {OBSTACLE_HEIGHT}) (above ground contact, below the cylinders' top)")
        cruise_altitude = _real("cruise_altitude", cruise_altitude,
                                lambda v: ground < v < max_altitude,
                                f"in ({ground}, max_altitude = {max_altitude})")
        lateral_bound = _real("lateral_bound", lateral_bound, lambda v: v > 0, "> 0")
        start_offset = _real("start_offset", start_offset, lambda v: 0 <= v < lateral_bound,
                             f"in [0, lateral_bound = {lateral_bound})")
        start_velocity = _real("start_velocity", start_velocity, lambda v: v >= 0, ">= 0")
        max_tilt = _real("max_tilt", max_tilt, lambda v: 0 < v <= math.pi, "in (0, pi]")
        control_cost = _real("control_cost", control_cost, lambda v: v >= 0, ">= 0")
        tilt_cost = _real("tilt_cost", tilt_cost, lambda v: v >= 0, ">= 0")
        crash_penalty = _real("crash_penalty", crash_penalty, lambda v: v >= 0, ">= 0")
        if obstacles is None:
            obstacles = [
                (obstacle_distance + i * obstacle_spacing, 0.0, obstacle_radius)
                for i in range(n_obstacles)
            ]
        scene = []
        for i, obstacle in enumerate(obstacles):
            try:
                x, y, radius = obstacle
            except (TypeError, ValueError):
                raise ValueError(
                    f"obstacles[{i}] must be an (x, y, radius) triple, got {obstacle!r}") from None
            scene.append((_real(f"obstacles[{i}] x", x), _real(f"obstacles[{i}] y", y),
                          _real(f"obstacles[{i}] radius", radius, lambda v: v > 0, "> 0")))
        self.obstacles: list[tuple[float, float, float]] = sorted(scene, key=lambda o: o[0])

        self.render_mode = render_mode
        self.metadata = {**DEFAULT_METADATA, "render_fps": control_hz}
        self.obs_mode = obs_mode
        self.action_mode = action_mode
        self.params = params
        self.control_hz = control_hz
        self.controller = ({"attitude": AttitudeController, "velocity": VelocityController}
                           [action_mode](params) if action_mode != "rotor" else None)
        self.dynamics = QuadrotorDynamics(params, 1.0 / PHYSICS_HZ, PHYSICS_HZ // control_hz,
                                          self.controller)
        self.laser_range = laser_range
        if laser_fov >= 2 * np.pi:  # full circle: do not cast the same beam twice
            self.laser_angles = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
        else:
            self.laser_angles = np.linspace(-laser_fov / 2, laser_fov / 2, n_beams)
        self.goal_x = (
            goal_x if goal_x is not None
            else (self.obstacles[-1][0] if self.obstacles else 0.0) + 3.5
        )
        self.cruise_altitude = cruise_altitude
        self.start_offset = start_offset
        self.start_velocity = start_velocity
        self.max_altitude = max_altitude
        self.lateral_bound = lateral_bound
        self.max_tilt = max_tilt
        self.control_cost = control_cost
        self.tilt_cost = tilt_cost
        self.crash_penalty = crash_penalty
        self.camera = camera
        self.render_size = (width, height)

        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        laser_low, laser_high = np.zeros(n_beams), np.ones(n_beams)
        if obs_mode == "full":
            proprio_high = np.array([np.pi] * 3 + [20.0] * 3 + [40.0] * 3 + [10.0])
            proprio_low = -proprio_high
            proprio_low[-1] = 0.0
            laser_low = np.concatenate([laser_low, proprio_low])
            laser_high = np.concatenate([laser_high, proprio_high])
        self.observation_space = spaces.Box(
            laser_low.astype(np.float32), laser_high.astype(np.float32), dtype=np.float32
        )
        self._proprio_bounds = (
            self.observation_space.low[n_beams:].tolist(),
            self.observation_space.high[n_beams:].tolist(),
        )

        self._hover_action = self.dynamics.hover_action.tolist()
        self._half_max_thrust = 0.5 * params.max_thrust
        self._beam_directions = list(
            zip(np.cos(self.laser_angles).tolist(), np.sin(self.laser_angles).tolist(), strict=True)
        )
        self._client = -1
        self._state_list: list[float] | None = None  # set by reset
        self._side: str | None = None
        self._build_world()

    # -- world ---------------------------------------------------------------------------

    def _build_world(self) -> None:
        # Read again here, not only at import: PyBullet's GUI would end the whole process
        # without a display.
        if self.render_mode == "human" and not _display_available():
            raise RuntimeError("render_mode='human' opens PyBullet's GUI, which needs a display, "
                               "and DISPLAY is not set; use render_mode='rgb_array' (offscreen "
                               "frames; gymnasium.wrappers.RecordVideo saves them as a video)")
        mode = pb.GUI if self.render_mode == "human" else pb.DIRECT
        self._client = pb.connect(mode)
        if self._client < 0:
            raise RuntimeError(f"cannot connect to PyBullet (render_mode={self.render_mode!r}; "
                               "PyBullet allows one GUI per process)")
        cid = self._client
        # Frees the client (about 28 MB) when the env is garbage-collected unclosed; `close` runs
        # it early. It runs at most once, so it never disconnects a later env that PyBullet
        # gave the same client id.
        self._disconnect = weakref.finalize(self, pb.disconnect, physicsClientId=cid)
        self._ground, self._obstacle_ids = build_course(cid, self.obstacles, self.params.gravity)
        self._drone = add_vehicle(cid, self.params, self.cruise_altitude)
        self._rotor_positions = [list(r) for r in self.params.rotor_positions]
        self._yaw_mixer = self.params.mixer[2].tolist()

    # -- gymnasium API -------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode and return ``(observation, info)``.

        The start state is drawn as the class docstring's Starting State says, or set exactly with
        ``options={"initial_state": x0}``; ``seed`` seeds the draw.

        Raises:
            ValueError: on an unknown option, or an ``initial_state`` that is not a finite real
                array of shape (12,) or that PyBullet cannot hold as finite numbers (e.g. rates
                near the float limit, which overflow when turned into the world frame).
        """
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"initial_state"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}: expected 'initial_state'")
        if "initial_state" in options:
            state = _real_array("initial_state", options["initial_state"], (STATE_DIM,))
        else:
            state = np.zeros(STATE_DIM)
            offset, velocity = self.start_offset, self.start_velocity
            draw = self.np_random.uniform([-offset, *[-velocity] * 3], [offset, *[velocity] * 3])
            state[1], state[6:9] = draw[0], draw[1:]
            state[2] = self.cruise_altitude
        quaternion = pb.getQuaternionFromEuler(state[3:6].tolist())
        rotation = np.array(pb.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
        cid = self._client
        pb.resetBasePositionAndOrientation(
            self._drone, state[0:3].tolist(), quaternion, physicsClientId=cid
        )
        pb.resetBaseVelocity(
            self._drone, state[6:9].tolist(), (rotation @ state[9:12]).tolist(),
            physicsClientId=cid,
        )
        self._side = None
        if not self._read_state():
            self._state_list = None  # no episode: step() needs a new reset
            raise ValueError(f"initial_state {state.tolist()} is not finite in PyBullet")
        obs, info = self._observe(crash_reason=None, success=False)
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` (4,), clipped to [-1, 1], through the physics steps of one control step.

        Returns:
            ``(observation, reward, terminated, truncated, info)``; ``truncated`` is always
            False (the registered env's time limit truncates). If the physics state became
            non-finite, the step is a ``"diverged"`` crash on the last finite state.

        Raises:
            ResetNeeded: before the first `reset`.
            ValueError: if ``action`` is not a finite real array of shape (4,).
        """
        if self._state_list is None:
            raise ResetNeeded("call reset() before step()")
        values = [min(1.0, max(-1.0, v)) for v in _real_array("action", action, (4,)).tolist()]
        x_before = self._state_list[0]
        # PyBullet's calls take positional arguments here: it parses them faster than keywords.
        cid, drone, frame = self._client, self._drone, pb.LINK_FRAME
        force, torque, simulate = pb.applyExternalForce, pb.applyExternalTorque, pb.stepSimulation
        p0, p1, p2, p3 = self._rotor_positions
        m0, m1, m2, m3 = self._yaw_mixer
        # Each thrust at its rotor and the rotors' drag torque at the body, before each physics
        # step (Bullet clears external forces after every step). The drag torque is summed from
        # 0.0 in the rotors' order.
        if self.controller is None:  # thrusts held over the control step
            t0, t1, t2, t3 = [(v + 1.0) * self._half_max_thrust for v in values]
            f0, f1, f2, f3 = [0.0, 0.0, t0], [0.0, 0.0, t1], [0.0, 0.0, t2], [0.0, 0.0, t3]
            drag = [0.0, 0.0, 0.0 + m0 * t0 + m1 * t1 + m2 * t2 + m3 * t3]
            for _ in range(self.dynamics.substeps):
                force(drone, -1, f0, p0, frame, cid)
                force(drone, -1, f1, p1, frame, cid)
                force(drone, -1, f2, p2, frame, cid)
                force(drone, -1, f3, p3, frame, cid)
                torque(drone, -1, drag, frame, cid)
                simulate(cid)
        else:  # the onboard loop, on the current physics state
            loop, state = self.controller.hold(values), self._state_list
            for substep in range(self.dynamics.substeps):
                if substep:
                    state = body_state(cid, drone)[0]  # `_physics_state`, inlined
                t0, t1, t2, t3 = loop(state)
                force(drone, -1, [0.0, 0.0, t0], p0, frame, cid)
                force(drone, -1, [0.0, 0.0, t1], p1, frame, cid)
                force(drone, -1, [0.0, 0.0, t2], p2, frame, cid)
                force(drone, -1, [0.0, 0.0, t3], p3, frame, cid)
                torque(drone, -1, [0.0, 0.0, 0.0 + m0 * t0 + m1 * t1 + m2 * t2 + m3 * t3], frame,
                       cid)
                simulate(cid)
        if not self._read_state():  # progress and tilt of a non-finite state mean nothing
            obs, info = self._observe("diverged", success=False)
            return obs, -self.crash_penalty, True, False, info

        x, y = self._state_list[0:2]
        crash_reason = self._crash_reason()
        success = crash_reason is None and x >= self.goal_x
        if self._side is None and self.obstacles and x >= self.obstacles[0][0]:
            self._side = "left" if y >= self.obstacles[0][1] else "right"
        tilt = math.acos(min(1.0, max(-1.0, self._cos_tilt)))
        control = sum((v - h) ** 2 for v, h in zip(values, self._hover_action, strict=True))
        reward = x - x_before - self.control_cost * control - self.tilt_cost * tilt**2
        if crash_reason is not None:
            reward -= self.crash_penalty
        obs, info = self._observe(crash_reason, success)
        if self.render_mode == "human":
            self._follow_camera()
        return obs, float(reward), crash_reason is not None or success, False, info

    def render(self) -> np.ndarray | None:
        """The current frame as a ``(height, width, 3)`` uint8 RGB array.

        None unless ``render_mode`` is ``"rgb_array"``.
        """
        if self.render_mode != "rgb_array":
            return None
        if self._state_list is None:
            raise ResetNeeded("call reset() before render()")
        width, height = self.render_size
        position = self._state[0:3]
        if self.camera == "chase":
            yaw = self._state[5]
            eye = position + np.array([-2.5 * math.cos(yaw), -2.5 * math.sin(yaw), 1.2])
            target = position + np.array([1.5 * math.cos(yaw), 1.5 * math.sin(yaw), -0.3])
            up = [0, 0, 1]
        else:
            centre = np.array([self.goal_x / 2, 0.0, 0.0])
            eye, target, up = centre + np.array([0, 0, self.goal_x + 4.0]), centre, [1, 0, 0]
        cid = self._client
        view = pb.computeViewMatrix(eye.tolist(), list(target), up, physicsClientId=cid)
        projection = pb.computeProjectionMatrixFOV(
            60.0, width / height, 0.1, 50.0, physicsClientId=cid
        )
        _, _, rgba, _, _ = pb.getCameraImage(
            width, height, view, projection, renderer=pb.ER_TINY_RENDERER, physicsClientId=cid
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    def close(self) -> None:
        """Disconnect from the PyBullet server; calling it again does nothing.

        An env that is never closed disconnects when it is garbage-collected.
        """
        self._disconnect()
        self._client = -1

    # -- copying and pickling ------------------------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        """A snapshot of the env, from which `__setstate__` builds an independent copy.

        Pickle, `copy.copy` and `copy.deepcopy` go through this pair (see Copying and Pickling
        in the class docstring). The snapshot is a copy: the env stepping on leaves it as it is.

        Returns:
            ``"kwargs"``: the constructor's arguments; ``"world"``: PyBullet's world as the bytes
            of a ``.bullet`` file (see `_save_world`), None if the env is closed; ``"episode"``:
            the attributes set after construction (`_EPISODE_ATTRIBUTES`: the state read last,
            the side, whether reset is needed, the np_random generator, made now if the env has
            none yet, and the spec).
        """
        # An unseeded env makes its generator on first use; make it now, so that the copy's
        # resets draw what the original's do.
        _ = self.np_random
        episode = {name: value for name, value in vars(self).items()
                   if name in _EPISODE_ATTRIBUTES}
        return {"kwargs": copy.deepcopy(self._init_kwargs),
                "world": self._save_world() if self._client >= 0 else None,
                "episode": copy.deepcopy(episode)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Become the env of a `__getstate__` snapshot, with a PyBullet client of its own.

        Args:
            state: what `__getstate__` returned, possibly in another process.

        Raises:
            RuntimeError: for a ``"human"`` env where no GUI can be opened (see the class's
                Raises).
        """
        self.__init__(**state["kwargs"])  # type: ignore[misc]  # this class's own arguments
        if state["world"] is None:
            self.close()
        else:
            self._restore_world(state["world"])
        vars(self).update(state["episode"])

    def _save_world(self) -> bytes:
        """PyBullet's world, as the bytes of the ``.bullet`` file `pybullet.saveBullet` writes.

        The file holds each body's state as Bullet holds it and the contact manifolds, so the
        world restored from it steps on bit for bit as this one. Reading the vehicle's pose and
        velocities and setting them again would not: getBasePositionAndOrientation turns
        Bullet's quaternion into a rotation matrix and back (nine orientations in ten come back
        changed, by up to 4e-16), and the contact points, with the impulses the solver
        warm-starts from, would be lost (6 mm apart after 1.3 s resting on the ground, in one
        trial).
        """
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder, "world.bullet")
            pb.saveBullet(str(path), physicsClientId=self._client)
            return path.read_bytes()

    def _restore_world(self, world: bytes) -> None:
        """Set this env's PyBullet world to one `_save_world` saved.

        Args:
            world: the ``.bullet`` file's bytes, from an env built with the same arguments (the
                file restores the state of bodies that must already exist, in the same order).
        """
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder, "world.bullet")
            path.write_bytes(world)
            pb.restoreState(fileName=str(path), physicsClientId=self._client)

    # -- internals -----------------------------------------------------------------------

    def _physics_state(self) -> tuple[list[float], Sequence[float], Sequence[float]]:
        """`body_state` of the vehicle: state, quaternion, rotation at the current physics step.

        The onboard loops read it at every physics step.
        """
        return body_state(self._client, self._drone)

    def _read_state(self) -> bool:
        """Read the vehicle's state from PyBullet into ``_state`` (12,) if it is finite.

        Scalar work is done on Python floats: for 3-vectors that is several times faster than
        numpy, and this runs at every control step.

        Returns:
            Whether the state and the body-frame velocity were finite and were read. If not (the
            physics overflowed), the last state read stays. PyBullet clamps each base velocity
            and rate component to 100 (m/s, rad/s), so a finite state cannot run away.
        """
        state, quaternion, r = self._physics_state()
        body_velocity = _to_body(r, state[6:9])
        if not all(map(math.isfinite, state + body_velocity)):
            return False
        self._state_list, self._quaternion, self._body_velocity = state, quaternion, body_velocity
        self._cos_tilt = r[8]
        self._state = np.array(state)
        return True

    def state(self) -> np.ndarray:
        """A copy of the current 12-dim state (see `quadrotor_gym.dynamics`)."""
        return self._state.copy()

    def _current_state(self) -> list[float]:
        """The state read by the last `_read_state`, as Python floats (12,)."""
        if self._state_list is None:
            raise ResetNeeded("call reset() first")
        return self._state_list

    def _cast_laser(self) -> list[float]:
        """Raw laser distances in metres (n_beams floats), ``laser_range`` where nothing is hit.

        Beams start at the vehicle's centre; the vehicle's own body is excluded from the ray
        test by its collision filter group.
        """
        state = self._current_state()
        x, y, z = state[0:3]
        yaw = state[5]
        cos_yaw, sin_yaw, reach = math.cos(yaw), math.sin(yaw), self.laser_range
        ends = [
            [x + reach * (c * cos_yaw - s * sin_yaw), y + reach * (s * cos_yaw + c * sin_yaw), z]
            for c, s in self._beam_directions
        ]
        hits = pb.rayTestBatch(
            [[x, y, z]] * len(ends), ends, collisionFilterMask=_WORLD_GROUP,
            physicsClientId=self._client,
        )
        return [reach * h[2] for h in hits]  # a miss has hit fraction 1

    def _crash_reason(self) -> str | None:
        x, y, z = self._current_state()[0:3]
        radius = self.params.collision_radius
        for contact in pb.getContactPoints(bodyA=self._drone, physicsClientId=self._client):
            return "ground" if contact[2] == self._ground else "obstacle"
        for ox, oy, orad in self.obstacles:
            if (x - ox) ** 2 + (y - oy) ** 2 <= (orad + radius) ** 2:
                return "obstacle"
        if z <= 0.5 * self.params.collision_height:
            return "ground"
        if z > self.max_altitude:
            return "altitude"
        if abs(y) > self.lateral_bound or x < -2.0:
            return "out_of_bounds"
        if self._cos_tilt < math.cos(self.max_tilt):
            return "flip"
        return None

    def _observe(self, crash_reason: str | None,
                 success: bool) -> tuple[np.ndarray, dict[str, Any]]:
        laser = self._cast_laser()
        scale = 1.0 / self.laser_range
        values = [d * scale for d in laser]
        state = self._current_state()
        if self.obs_mode == "full":
            proprio = [*state[3:6], *self._body_velocity, *state[9:12], state[2]]
            low, high = self._proprio_bounds
            values += [min(hi, max(lo, v)) for v, lo, hi in zip(proprio, low, high, strict=True)]
        info = {
            "position": np.array(state[0:3]),
            "quaternion": np.array(self._quaternion),
            "velocity": np.array(state[6:9]),
            "angular_velocity": np.array(state[9:12]),
            "state": self._state.copy(),
            "laser": np.array(laser),
            "crashed": crash_reason is not None,
            "crash_reason": crash_reason,
            "success": bool(success),
            "side": self._side,
        }
        return np.array(values, dtype=np.float32), info

    def _follow_camera(self) -> None:
        pb.resetDebugVisualizerCamera(
            3.0, -90.0 + math.degrees(self._state[5]), -25.0, self._state[0:3].tolist(),
            physicsClientId=self._client,
        )
