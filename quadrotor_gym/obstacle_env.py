"""Quadrotor obstacle avoidance on PyBullet: fly past a tall cylinder seen by a planar laser.

`QuadrotorObstacleEnv` is one vehicle in a PyBullet world of its own. It flies, reads and
senses the vehicle with `quadrotor_gym.pybullet_world` (and `quadrotor_gym.laser`'s beams), as
the PyBullet vector env flies N, and judges each step with `quadrotor_gym.rules` (crashes,
success, side, reward on its Python floats; the observation as a batch of one), as the vector
envs (`quadrotor_gym.vector_env`, `quadrotor_gym.analytic_twin`) judge N vehicles on arrays.
Its arguments are checked by `quadrotor_gym.checks`.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import tempfile
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from quadrotor_gym.checks import (
    ACTION_MODES,
    RENDER_MODES,
    check_modes,
    check_numbers,
    check_obstacles,
    real_array,
)
from quadrotor_gym.dynamics import STATE_DIM, QuadrotorDynamics
from quadrotor_gym.laser import BeamFan
from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.params import IRIS, QuadrotorParams
from quadrotor_gym.pybullet_world import (
    MAX_BEAMS,
    PHYSICS_HZ,
    WORLD_GROUP,
    Rotors,
    add_vehicle,
    body_state,
    build_course,
    cast_rays,
    contact_codes,
    place_vehicles,
)
from quadrotor_gym.rules import (
    CRASH_REASONS,
    OBSTACLE_HEIGHT,
    ON_FLOATS,
    SIDES,
    Course,
    Rules,
    body_velocity,
    observation_space,
)

# Names other modules have taken from here, where they were defined before.
__all__ = ["ACTION_MODES", "DEFAULT_METADATA", "MAX_BEAMS", "OBSTACLE_HEIGHT", "PHYSICS_HZ",
           "RENDER_MODES", "_WORLD_GROUP", "QuadrotorObstacleEnv", "add_vehicle", "body_state",
           "build_course"]

_WORLD_GROUP = WORLD_GROUP  # the laser's collision group, by the name the tests import
# What is set after construction (by reset, step and gym.make's spec), beside PyBullet's world: a
# copy of the env carries these (see QuadrotorObstacleEnv.__getstate__).
_EPISODE_ATTRIBUTES = ("spec", "_np_random", "_np_random_seed", "_state_list", "_state",
                       "_quaternion", "_body_velocity", "_cos_tilt", "_side")
# The checked numbers the env keeps as attributes of the same names (`check_numbers`).
_KEPT_NUMBERS = ("control_hz", "laser_range", "cruise_altitude", "start_offset",
                 "start_velocity", "max_altitude", "lateral_bound", "max_tilt", "control_cost",
                 "tilt_cost", "crash_penalty")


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


class QuadrotorObstacleEnv(gym.Env, Course):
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
    # The task's attributes (the checked arguments, `_KEPT_NUMBERS` among them) are declared by
    # `quadrotor_gym.rules.Course`. The last finite state read (`_read_state`), as Python floats
    # (``_state_list``, None: no episode, reset is needed) and as an array; Bullet's quaternion
    # of it, its body-frame velocity and tilt cosine. The rules run on the floats. The side
    # passed: a code of `quadrotor_gym.rules.SIDES`.
    _state: np.ndarray
    _quaternion: Sequence[float]
    _body_velocity: list[float]
    _cos_tilt: float
    _side: int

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
        arguments = {name: value for name, value in locals().items() if name != "self"}
        self._init_kwargs: dict[str, Any] = copy.deepcopy(arguments)
        self.render_size = check_modes(arguments)
        numbers = check_numbers(arguments)
        self.obstacles = check_obstacles(obstacles, numbers)
        for name in _KEPT_NUMBERS:
            setattr(self, name, numbers[name])
        self.render_mode, self.obs_mode, self.action_mode = render_mode, obs_mode, action_mode
        self.camera, self.params = camera, params
        self.metadata = {**DEFAULT_METADATA, "render_fps": self.control_hz}
        self.goal_x = (numbers["goal_x"] if numbers["goal_x"] is not None
                       else (self.obstacles[-1][0] if self.obstacles else 0.0) + 3.5)
        self.controller = ({"attitude": AttitudeController, "velocity": VelocityController}
                           [action_mode](params) if action_mode != "rotor" else None)
        self.dynamics = QuadrotorDynamics(params, 1.0 / PHYSICS_HZ, PHYSICS_HZ // self.control_hz,
                                          self.controller)
        n_beams, laser_fov = numbers["n_beams"], numbers["laser_fov"]
        if laser_fov >= 2 * np.pi:  # full circle: do not cast the same beam twice
            self.laser_angles = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
        else:
            self.laser_angles = np.linspace(-laser_fov / 2, laser_fov / 2, n_beams)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        box = self.observation_space = observation_space(obs_mode, n_beams)
        self._rules = Rules(self, self.dynamics.hover_action, box, ON_FLOATS)
        self._obs_dim = box.shape[0]
        self._fan = BeamFan(self.laser_angles)
        self._rotors = Rotors(params, self.controller, self.dynamics.substeps)
        self._client = -1
        self._state_list: list[float] | None = None  # set by reset (see `_read_state`)
        self._side = 0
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
        self._vehicles = {self._drone: 0}  # the vehicle's row in the rules' batch of one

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
            state = real_array("initial_state", options["initial_state"], (STATE_DIM,))
        else:
            state = np.zeros(STATE_DIM)
            offset, velocity = self.start_offset, self.start_velocity
            draw = self.np_random.uniform([-offset, *[-velocity] * 3], [offset, *[velocity] * 3])
            state[1], state[6:9] = draw[0], draw[1:]
            state[2] = self.cruise_altitude
        place_vehicles(self._client, [self._drone], state[None])
        self._side = 0
        if not self._read_state():
            self._state_list = None  # no episode: step() needs a new reset
            raise ValueError(f"initial_state {state.tolist()} is not finite in PyBullet")
        return self._observe(crash=0, success=False)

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
        state = self._current_state()
        values = [min(1.0, max(-1.0, v)) for v in real_array("action", action, (4,)).tolist()]
        self._rotors.fly(self._client, [self._drone], [values], [state])
        finite = self._read_state()  # if not, the state is the last finite one
        contact = (contact_codes(pb.getContactPoints(bodyA=self._drone,
                                                     physicsClientId=self._client),
                                 self._vehicles, self._ground, 1)[0] if finite else 0)
        crash, success, reward, self._side = self._rules.judge(
            self._current_state()[0:3], state[0], values, self._cos_tilt, contact, True,
            finite, self._side)
        obs, info = self._observe(crash, success)
        if self.render_mode == "human":
            self._follow_camera()
        return obs, reward, crash != 0 or success, False, info

    def render(self) -> np.ndarray | None:
        """The current frame as a ``(height, width, 3)`` uint8 RGB array.

        None unless ``render_mode`` is ``"rgb_array"``.
        """
        if self.render_mode != "rgb_array":
            return None
        if self._state_list is None:
            raise ResetNeeded("call reset() before render()")
        width, height = self.render_size
        state = self._state
        position = state[0:3]
        if self.camera == "chase":
            yaw = state[5]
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
        """`body_state` of the vehicle: state, quaternion, rotation at the current physics step."""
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
        velocity = body_velocity(r, state[6:9])
        if not all(map(math.isfinite, state + velocity)):
            return False
        self._state_list, self._quaternion, self._body_velocity = state, quaternion, velocity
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

    def _cast_laser(self) -> np.ndarray:
        """Raw laser distances in metres (n_beams,), ``laser_range`` where nothing is hit.

        Beams start at the vehicle's centre; the vehicle's own body is excluded from the ray
        test by its collision filter group. Every beam is cast (leaving out those that cannot
        hit, as the vector env does, saves a single env less than the test costs it).
        """
        state = self._current_state()
        ends = self._fan.ends_of_one(state, self.laser_range)
        return self.laser_range * np.array(cast_rays(self._client, [state[0:3]] * len(ends), ends))

    def _observe(self, crash: int, success: bool) -> tuple[np.ndarray, dict[str, Any]]:
        """The observation and info of the current state.

        Args:
            crash: the crash reason's code (`quadrotor_gym.rules.CRASH_REASONS`).
            success: whether the vehicle reached the goal.
        """
        laser = self._cast_laser()
        state, floats = self._state, self._current_state()
        observation = np.empty(self._obs_dim, dtype=np.float32)
        self._rules.observe(laser, [*floats[3:6], *self._body_velocity, *floats[9:12], floats[2]],
                            observation)
        reason = CRASH_REASONS[crash]
        info = {
            "position": state[0:3].copy(),
            "quaternion": np.array(self._quaternion),
            "velocity": state[6:9].copy(),
            "angular_velocity": state[9:12].copy(),
            "state": state.copy(),
            "laser": laser,
            "crashed": reason is not None,
            "crash_reason": reason,
            "success": bool(success),
            "side": SIDES[self._side],
        }
        return observation, info

    def _follow_camera(self) -> None:
        pb.resetDebugVisualizerCamera(3.0, -90.0 + math.degrees(self._state[5]), -25.0,
                                      self._state[0:3].tolist(), physicsClientId=self._client)
