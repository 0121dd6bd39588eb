"""The rules of ``QuadrotorObstacle-v0``, written once for one vehicle or a batch of them.

Crashes, success, the side passed, rewards, the body-frame velocity and the observation are
judged here for all three envs: the single env (`quadrotor_gym.obstacle_env.QuadrotorObstacleEnv`),
the PyBullet vector env (`quadrotor_gym.vector_env.PyBulletVectorEnv`) and the analytic twin
(`quadrotor_gym.analytic_twin.AnalyticVectorEnv`). The laser's geometry (the beams' end points
for PyBullet's ray test, which beams to cast, the twin's exact scan) is
`quadrotor_gym.laser`'s, for the same three. An env supplies what its simulator knows: the
states, the contacts it reports (as codes of `CRASH_REASONS`), each vehicle's rotation, and the
laser distances; `Rules` does the rest.

Each rule is written once, elementwise: `Rules.judge` and `body_velocity` take each quantity
as a float for one vehicle or as an array over a batch, and run on numpy arrays in the vector
envs and on Python floats in the single env, through the same code (`Elementwise` holds the
few functions that differ between the two: squares, arc cosines, clips, the first rule that
holds). The single env does not run them as a numpy batch of one: a numpy call on one element
costs about 1 us, the judgement and the body-frame velocity take some 80 of them, and as a batch
of one they made the single env 0.55x as fast (measured; on floats they cost it about 5 us a
step). `Rules.observe`, which
fills a float32 array anyway, is a numpy batch for all three (the single env a batch of one),
as are the laser's beams (`quadrotor_gym.laser`). Every rule is the single env's, operation for
operation, so that each env keeps its numbers bit for bit: every operation is elementwise, the
sums run in the single env's order, and a selection picks the same value.

Three things stay apart, for bit identity:

- **squares and arc cosines**: libm's (Python's ``v ** 2`` and ``math.acos``, as the single env
  has always taken them) in the PyBullet envs, numpy's in the twin (`LIBM_ARRAYS`,
  `NUMPY_ARRAYS`). Numpy's ``square`` and ``arccos`` differ from libm's in the last bit for
  about 0.1% and 8% of arguments, so one choice for all would change either the PyBullet envs'
  numbers or the twin's (which takes numpy's: a Python loop over 1024 vehicles would cost it
  more than the rest of its rules).
- **the attitude** the rules see: Bullet's own rotation in the PyBullet envs, that of the Euler
  angles in the twin, which has no other: they differ by round-off. An env hands the rules its
  rotation's (2, 2) entry (the tilt cosine) and the rotation itself (`body_velocity`).
- **the infos**: a dict of one vehicle's values in the single env, masked ``(N, ...)`` arrays
  in the vector envs, as gymnasium's two APIs have them; the values are the same
  (`CRASH_REASONS` and `SIDES` turn the codes into them).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from quadrotor_gym.dynamics import QuadrotorDynamics
from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.params import QuadrotorParams

OBSTACLE_HEIGHT = 8.0  # m: above max_altitude, so the cylinder cannot be overflown
BEHIND_START = -2.0  # m: a vehicle behind this x is out of bounds
# Crash reasons and sides as small integer codes (0: none); the infos' values come from
# indexing these tables.
CRASH_REASONS = np.array([None, "obstacle", "ground", "altitude", "out_of_bounds", "flip",
                          "diverged"], dtype=object)
OBSTACLE, GROUND, ALTITUDE, OUT_OF_BOUNDS, FLIP, DIVERGED = range(1, 7)
SIDES = np.array([None, "left", "right"], dtype=object)
LEFT, RIGHT = 1, 2
# A quantity of the rules: a float (a bool, an int code) for one vehicle, or a (k,) numpy
# array over k vehicles.
Value = Any


class Course:
    """The task an env holds: the single env's constructor arguments, checked, and what they make.

    Declared once, here, for the three envs, which derive from it: `QuadrotorObstacleEnv` sets
    these attributes from its arguments, and the vector envs take them over from a single env
    built with theirs (`COURSE_ATTRIBUTES`). `Rules` reads the course, bounds, reward weights
    and laser of them. See `QuadrotorObstacleEnv` for each argument's meaning and units.
    """

    obs_mode: str
    action_mode: str
    params: QuadrotorParams
    control_hz: int
    controller: AttitudeController | VelocityController | None  # None in the rotor mode
    dynamics: QuadrotorDynamics
    laser_range: float
    laser_angles: np.ndarray  # (n_beams,) beam angles from the heading, rad
    obstacles: list[tuple[float, float, float]]  # (x, y, radius) per cylinder, m
    goal_x: float
    cruise_altitude: float
    start_offset: float
    start_velocity: float
    max_altitude: float
    lateral_bound: float
    max_tilt: float
    control_cost: float
    tilt_cost: float
    crash_penalty: float


COURSE_ATTRIBUTES = tuple(Course.__annotations__)  # the names, in their order above


@dataclass(frozen=True)
class Elementwise:
    """The elementwise functions the rules take, on floats or on numpy arrays.

    Attributes:
        square: ``v ** 2``.
        arccos: the arc cosine, rad.
        absolute: ``|v|``.
        clip: ``clip(v, low, high)``, a bound on a tie (as Python's ``min(high, max(low, v))``
            and numpy's ``minimum(maximum(v, low), high)`` both give it).
        first: ``first(rules, otherwise)``: of the ``(condition, value)`` pairs ``rules``, the
            value of the first whose condition holds, else ``otherwise`` (a new array for
            arrays).
    """

    square: Callable[[Value], Value]
    arccos: Callable[[Value], Value]
    absolute: Callable[[Value], Value]
    clip: Callable[[Value, float, float], Value]
    first: Callable[[Sequence[tuple[Value, Value]], Value], Value]


def _libm_square(values: np.ndarray) -> np.ndarray:
    """Elementwise ``v ** 2`` of a 1-d array on Python floats (libm's pow)."""
    return np.array([v**2 for v in values.tolist()])


def _libm_arccos(values: np.ndarray) -> np.ndarray:
    """Elementwise ``math.acos`` of a 1-d array (libm's acos), rad."""
    return np.array([math.acos(v) for v in values.tolist()])


def _clip_arrays(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """``minimum(maximum(v, low), high)``: np.clip's values."""
    return np.minimum(np.maximum(values, low), high)


def _first_of_floats(rules: Sequence[tuple[bool, Any]], otherwise: Any) -> Any:
    """The value of the first rule that holds, else ``otherwise``."""
    for holds, value in rules:
        if holds:
            return value
    return otherwise


def _first_of_arrays(rules: Sequence[tuple[Value, Value]], otherwise: Value) -> np.ndarray:
    """Per row, the value of the first rule that holds, else ``otherwise``: a new (k,) array.

    Args:
        rules: ``(condition, value)`` pairs: a condition (k,) bool (or a bool for all rows),
            a value a scalar or (k,).
        otherwise: a scalar or (k,): the value where no rule holds.
    """
    out = (otherwise.copy() if isinstance(otherwise, np.ndarray)
           else np.full(len(rules[0][0]), otherwise))
    for holds, value in reversed(rules):  # the first rule that holds is written last
        out[holds] = value[holds] if isinstance(value, np.ndarray) else value
    return out


# One vehicle on Python floats (the single env).
ON_FLOATS = Elementwise(square=lambda v: v**2, arccos=math.acos, absolute=abs,
                        clip=lambda v, low, high: min(high, max(low, v)),
                        first=_first_of_floats)
# A batch on numpy arrays, with libm's squares and arc cosines (the PyBullet vector env).
LIBM_ARRAYS = Elementwise(square=_libm_square, arccos=_libm_arccos, absolute=np.abs,
                          clip=_clip_arrays, first=_first_of_arrays)
# A batch on numpy arrays throughout (the analytic twin).
NUMPY_ARRAYS = Elementwise(square=np.square, arccos=np.arccos, absolute=np.abs,
                           clip=_clip_arrays, first=_first_of_arrays)


def body_velocity(rotation: Sequence[Value], velocity: Sequence[Value]) -> list[Value]:
    """A world-frame velocity in the body frame: the transposed rotation times it.

    Each component is summed in one order, ``r0 vx + r3 vy + r6 vz`` and so on (the single
    env's, and that of the ``einsum`` the twin took before: the same floats).

    Args:
        rotation: the row-major body-to-world rotation's 9 entries (as
            `pybullet.getMatrixFromQuaternion` returns them), each a float or a (k,) array.
        velocity: the world-frame velocity's 3 components, m/s, each a float or (k,).

    Returns:
        The body-frame velocity's 3 components, m/s.
    """
    r, (vx, vy, vz) = rotation, velocity
    return [r[0] * vx + r[3] * vy + r[6] * vz, r[1] * vx + r[4] * vy + r[7] * vz,
            r[2] * vx + r[5] * vy + r[8] * vz]


def observation_space(obs_mode: str, n_beams: int) -> spaces.Box:
    """The env's observation space: the laser in [0, 1], then (full) the proprioception's.

    Args:
        obs_mode: ``"full"`` or ``"laser"``.
        n_beams: the number of laser beams.

    Returns:
        The float32 Box of the laser distances over their range (``n_beams`` entries in
        [0, 1]) and, for the full observation, the bounds of the Euler angles (+-pi rad), the
        body-frame velocity (+-20 m/s), the body rates (+-40 rad/s) and the altitude ([0, 10]
        m).
    """
    low, high = np.zeros(n_beams), np.ones(n_beams)
    if obs_mode == "full":
        proprio_high = np.array([np.pi] * 3 + [20.0] * 3 + [40.0] * 3 + [10.0])
        proprio_low = -proprio_high
        proprio_low[-1] = 0.0
        low, high = np.concatenate([low, proprio_low]), np.concatenate([high, proprio_high])
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


class Rules:
    """The env's rules for one vehicle or a batch: crashes, success, sides, rewards, observations.

    Args:
        course: the env whose rules these are (its checked arguments, see `Course`).
        hover_action: (4,) the action mode's hover action (the reward's control cost is the
            squared distance from it).
        observation_space: the env's (single) observation space, whose bounds clip the full
            observation's proprioception (angles, body velocity, rates, altitude).
        elementwise: `ON_FLOATS` (one vehicle), `LIBM_ARRAYS` or `NUMPY_ARRAYS` (a batch), see
            the module docstring.
    """

    def __init__(self, course: Course, hover_action: np.ndarray, observation_space: spaces.Box,
                 elementwise: Elementwise) -> None:
        radius = course.params.collision_radius
        # Python's pow, as the single env takes the squared reach of each cylinder.
        self._cylinders = [(ox, oy, (orad + radius) ** 2) for ox, oy, orad in course.obstacles]
        self._ground = 0.5 * course.params.collision_height  # a centre this low touches it
        self._max_altitude, self._lateral_bound = course.max_altitude, course.lateral_bound
        self._min_cos_tilt = math.cos(course.max_tilt)
        self._goal_x = course.goal_x
        self._control_cost, self._tilt_cost = course.control_cost, course.tilt_cost
        self._crash_penalty = course.crash_penalty
        self._hover_action = np.asarray(hover_action, dtype=float).tolist()
        self._n_beams = len(course.laser_angles)
        self._laser_scale = 1.0 / course.laser_range
        # The proprioception's bounds (10 floats each), or None for the laser observation.
        self._proprio = (None if course.obs_mode != "full" else
                         (observation_space.low[self._n_beams:].tolist(),
                          observation_space.high[self._n_beams:].tolist()))
        self._math = elementwise

    def crash_code(self, x: Value, y: Value, z: Value, cos_tilt: Value,
                   contact: Value) -> Value:
        """The crash reason, as a code of `CRASH_REASONS` (0: none).

        A contact the simulator reports first, then the geometric rules in this order: the
        centre within ``radius + collision_radius`` of a cylinder's axis (``"obstacle"``), at
        or below half the ``collision_height`` (``"ground"``), above ``max_altitude``,
        ``|y|`` beyond ``lateral_bound`` or ``x`` behind `BEHIND_START` (``"out_of_bounds"``),
        a tilt beyond ``max_tilt`` (``"flip"``).

        Args:
            x: the position's x, m (a float, or (k,) for k vehicles; so the others).
            y: its y, m.
            z: its altitude, m.
            cos_tilt: the cosine of the tilt (the rotation's (2, 2) entry).
            contact: the contact the simulator reports (`OBSTACLE`, `GROUND` or 0).

        Returns:
            The code.
        """
        m = self._math
        inside: Value = False
        for ox, oy, reach in self._cylinders:
            inside = inside | (m.square(x - ox) + m.square(y - oy) <= reach)
        return m.first(((contact != 0, contact), (inside, OBSTACLE), (z <= self._ground, GROUND),
                        (z > self._max_altitude, ALTITUDE),
                        ((m.absolute(y) > self._lateral_bound) | (x < BEHIND_START),
                         OUT_OF_BOUNDS),
                        (cos_tilt < self._min_cos_tilt, FLIP)), 0)

    def judge(self, position: Sequence[Value], x_before: Value, actions: Sequence[Value],
              cos_tilt: Value, contact: Value, flying: Value, finite: Value,
              side: Value) -> tuple[Value, Value, Value, Value]:
        """One control step's outcome: crash reason, success, reward and side passed.

        A vehicle that flew this step (``flying``) and whose state stayed finite may crash
        (`crash_code`), reach the goal line (``x >= goal_x``, not crashing) and pass the first
        cylinder (its side fixed once: `LEFT` for ``y`` at or above its axis, else `RIGHT`);
        its reward is the forward progress, less ``control_cost`` times the squared distance
        of its action from the hover action, ``tilt_cost`` times its tilt squared, and
        ``crash_penalty`` if it crashed. One whose state became non-finite is a `DIVERGED`
        crash with reward ``-crash_penalty``; one that did not fly, nothing and 0.

        Args:
            position: x, y, z after the step, m (a diverged vehicle's last finite ones); each
                a float, or (k,) for k vehicles (so the others).
            x_before: x before the step, m.
            actions: the 4 action components, clipped to [-1, 1].
            cos_tilt: the tilt cosine after the step.
            contact: the contact the simulator reports (`OBSTACLE`, `GROUND` or 0).
            flying: whether the vehicle flew this step (a bool, or (k,) bool).
            finite: whether its state stayed finite.
            side: the side passed before the step (a code of `SIDES`).

        Returns:
            ``(crash code, success, reward, side)``.
        """
        m = self._math
        x, y, z = position
        moved = flying & finite
        diverged = flying ^ moved
        grounded = flying ^ True  # not flying (for a bool as for an array)
        crash = m.first(((grounded, 0), (diverged, DIVERGED)),
                        self.crash_code(x, y, z, cos_tilt, contact))
        crashed = crash != 0
        success = moved & (crash == 0) & (x >= self._goal_x)
        if self._cylinders:
            ox, oy, _ = self._cylinders[0]
            passed = moved & (side == 0) & (x >= ox)
            side = m.first(((passed & (y >= oy), LEFT), (passed, RIGHT)), side)
        tilt = m.arccos(m.clip(cos_tilt, -1.0, 1.0))
        a0, a1, a2, a3 = actions
        h0, h1, h2, h3 = self._hover_action
        control = (m.square(a0 - h0) + m.square(a1 - h1) + m.square(a2 - h2)
                   + m.square(a3 - h3))
        reward = (x - x_before - self._control_cost * control - self._tilt_cost * m.square(tilt)
                  - self._crash_penalty * crashed)
        reward = m.first(((grounded, 0.0), (diverged, -self._crash_penalty)), reward)
        return crash, success, reward, side

    def observe(self, laser: np.ndarray, proprio: Sequence[Value], out: np.ndarray) -> None:
        """Observations from the laser and the proprioception, written into ``out``.

        The laser distances over ``laser_range``, then, for the full observation, the Euler
        angles, the body-frame velocity, the body rates and the altitude, each clipped to the
        observation space's bounds (ties to the bound, as the single env's Python clip);
        computed in float64 and rounded to float32 as written.

        Args:
            laser: (n_beams,) raw laser distances of one vehicle, m, or (k, n_beams) of k.
            proprio: the proprioception's 10 quantities (roll, pitch, yaw in rad; the
                body-frame velocity in m/s, `body_velocity`; the body rates in rad/s; the
                altitude in m), each a float, or (k,) for k vehicles; only the full observation
                reads them.
            out: (obs_dim,) float32 for one vehicle, (k, obs_dim) for k, written over.
        """
        n_beams = self._n_beams
        out[..., :n_beams] = laser * self._laser_scale
        if self._proprio is not None:
            clip = self._math.clip
            out[..., n_beams:] = np.array([clip(v, low, high) for v, low, high
                                           in zip(proprio, *self._proprio, strict=True)]).T
