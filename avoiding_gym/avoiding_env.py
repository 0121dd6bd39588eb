"""D3IL's Avoiding task in the plane: pass six obstacles in three rows and reach a goal line.

The geometry is that of D3IL (Jia et al., ICLR 2024, repository ``ALRhub/d3il``): the obstacles
of ``environments/d3il/envs/gym_avoiding_env/gym_avoiding/envs/objects/avoiding_objects.py``
(``get_obj_list``), the start ``init_end_eff_pos`` of the same file, and the goal line, mode
rule and collision test of ``.../gym_avoiding/envs/avoiding.py`` (``ObstacleAvoidanceEnv``:
``check_mode``, ``check_success``, ``check_failure``). Coordinates are D3IL's robot-base frame
in metres: the end effector travels along +y, x is lateral.
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

DT = 0.035  # s per step: D3IL steps MuJoCo 35 times at 1 ms per env step
START_POSITION = (0.525, -0.28)  # m: D3IL's init_end_eff_pos (x, y)
ROW_Y = (-0.1, 0.08, 0.26)  # m: first row at -0.1, rows 0.18 apart
ROW_OBSTACLE_X = ((0.5,), (0.425, 0.575), (0.35, 0.5, 0.65))  # m, 0.075 offsets around 0.5
ROW_OBSTACLE_RADIUS = (0.03, 0.025, 0.025)  # m: MuJoCo cylinder sizes (radius, half-height)
ROD_RADIUS = 0.01  # m: the Panda's rod (panda_rod.xml, cylinder "rod:geom")
GOAL_Y = 0.35  # m: -0.1 + 2.5 * 0.18; success is y > GOAL_Y
# A row's gap is read at the first step whose y is at least ROW_Y - MODE_WINDOW (D3IL's
# check_mode: within 0.03 of rows 1 and 2, at or past row 3).
MODE_WINDOW = (0.03, 0.03, 0.0)
GAPS_PER_ROW = (2, 3, 4)  # one more gap than obstacles in each row
N_MODES = math.prod(GAPS_PER_ROW)  # 24
OBSTACLES: tuple[tuple[float, float, float], ...] = tuple(
    (x, y, radius)
    for y, xs, radius in zip(ROW_Y, ROW_OBSTACLE_X, ROW_OBSTACLE_RADIUS, strict=True)
    for x in xs
)  # (x, y, radius) in m, row by row, increasing x within a row
# The desired position is clipped to this box (ours: D3IL's arm is bounded by its reach).
WORKSPACE_LOW = (0.0, -0.5)
WORKSPACE_HIGH = (1.0, 0.5)
MAX_START_NOISE = 0.1  # m: a start this far from START_POSITION is still below the first row
RENDER_VIEW = ((0.1, -0.35), (0.9, 0.45))  # m: the (x, y) box an rgb_array frame shows

_BACKGROUND = (245, 245, 240)
_OBSTACLE = (200, 60, 50)
_GOAL = (90, 180, 90)
_PATH = (120, 120, 120)
_DESIRED = (240, 150, 30)
_POSITION = (40, 70, 200)


def mode_index(gaps: Sequence[int]) -> int:
    """The mode of a rollout from the gap it passed in each row.

    Args:
        gaps: ``(g_1, g_2, g_3)``, the gap of each row counted from low x: ``g_1`` in
            {0, 1}, ``g_2`` in {0, 1, 2}, ``g_3`` in {0, 1, 2, 3}.

    Returns:
        ``12 g_1 + 4 g_2 + g_3``, in [0, 24).

    Raises:
        ValueError: if ``gaps`` is not three gaps in range.
    """
    if len(gaps) != len(GAPS_PER_ROW) or not all(
            isinstance(g, numbers.Integral) and 0 <= g < n
            for g, n in zip(gaps, GAPS_PER_ROW, strict=True)):
        raise ValueError(f"gaps must be 3 integers in [0, {GAPS_PER_ROW}), got {gaps!r}")
    index = 0
    for g, n in zip(gaps, GAPS_PER_ROW, strict=True):
        index = index * n + int(g)
    return index


def mode_gaps(mode: int) -> tuple[int, int, int]:
    """The gaps ``(g_1, g_2, g_3)`` of a mode, the inverse of `mode_index`.

    Raises:
        ValueError: if ``mode`` is not an integer in [0, 24).
    """
    if isinstance(mode, bool) or not isinstance(mode, numbers.Integral) or not (
            0 <= mode < N_MODES):
        raise ValueError(f"mode must be an integer in [0, {N_MODES}), got {mode!r}")
    rest, g3 = divmod(int(mode), GAPS_PER_ROW[2])
    g1, g2 = divmod(rest, GAPS_PER_ROW[1])
    return g1, g2, g3


def _real(name: str, value: Any, ok: Callable[[float], bool], expected: str) -> float:
    """A constructor argument, checked to be a finite real number (not a bool) in range.

    Raises:
        ValueError: naming the argument, the range and the value.
    """
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    number = float(value) if real else math.nan
    if not (math.isfinite(number) and ok(number)):
        raise ValueError(f"{name} must be a finite number {expected}, got {value!r}")
    return number


def _segment_hits(start: Sequence[float], end: Sequence[float], centre: Sequence[float],
                  reach: float) -> bool:
    """Whether the segment ``start -> end`` comes within ``reach`` of ``centre`` (all in m)."""
    (x0, y0), (x1, y1), (cx, cy) = start, end, centre
    dx, dy = x1 - x0, y1 - y0
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0.0 else min(1.0, max(0.0, ((cx - x0) * dx + (cy - y0) * dy) / length2))
    ex, ey = x0 + t * dx - cx, y0 + t * dy - cy
    return ex * ex + ey * ey <= reach * reach


class AvoidingEnv(gym.Env[np.ndarray, np.ndarray]):
    """D3IL's Avoiding: move a rod from a start to a goal line past six obstacles.

    ## Description
    A vertical rod (D3IL: held by a Franka Panda under Cartesian position control) moves in
    the plane from ``START_POSITION`` = (0.525, -0.28) m along +y to the goal line ``y = 0.35``
    m, past six cylinders in three rows (D3IL's ``avoiding_objects.py``):

    | row | y (m) | obstacle x (m)      | radius (m) | gaps |
    |-----|-------|---------------------|------------|------|
    | 1   | -0.10 | 0.5                 | 0.03       | 2    |
    | 2   | 0.08  | 0.425, 0.575        | 0.025      | 3    |
    | 3   | 0.26  | 0.35, 0.5, 0.65     | 0.025      | 4    |

    Rows of 1, 2 and 3 obstacles leave 2, 3 and 4 gaps (the outer two of a row are open on one
    side), so there are 2 x 3 x 4 = 24 ways through: D3IL's 24 modes. A mode is
    ``12 g_1 + 4 g_2 + g_3`` (`mode_index`), ``g_k`` the gap passed in row ``k`` counted from
    low x.

    **Dynamics** (a first-order lag; ours, as D3IL's robot tracks the desired position with
    its own controller): the action moves the desired position ``d``, clipped to the workspace
    ``[0, 1] x [-0.5, 0.5]`` m; the rod's position ``p`` follows it,

        d_{t+1} = clip(d_t + a_t),    p_{t+1} = p_t + tracking_gain (d_{t+1} - p_t).

    With ``tracking_gain = 1`` the rod is a kinematic point (``p = d``). One step is 35 ms.

    ## Action Space
    ``Box(-max_step, max_step, (2,), float32)``: the change of the desired position ``(dx,
    dy)`` in m per step, as D3IL's dataset (``avoiding_dataset.py``: the difference of
    consecutive ``des_c_pos``). Out-of-range entries are clipped; a wrong shape, non-real or
    non-finite entries raise ``ValueError``.

    ## Observation Space
    ``Box(float32)`` of 4 entries, D3IL's ``obs_dim = 4`` (``avoiding_dataset.py``:
    ``des_c_pos[:2]`` then ``c_pos[:2]``):

    | index | observation             | range        | unit |
    |-------|-------------------------|--------------|------|
    | 0     | desired position x      | [0, 1]       | m    |
    | 1     | desired position y      | [-0.5, 0.5]  | m    |
    | 2     | rod position x          | [0, 1]       | m    |
    | 3     | rod position y          | [-0.5, 0.5]  | m    |

    It is the env's whole state (with the gaps passed so far, see Info).

    ## Rewards
    1 on the step that reaches the goal line, 0 otherwise (D3IL's ``get_reward`` returns
    nothing; its benchmark scores success and mode entropy).

    ## Starting State
    ``d_0 = p_0 = START_POSITION + u``, ``u ~ U(-start_noise, start_noise)^2``, drawn from
    ``np_random`` at every reset (D3IL's start is fixed: ``start_noise = 0``, the default).

    ## Episode End
    Terminated on a crash, when the rod's segment ``p_t -> p_{t+1}`` comes within an
    obstacle's radius plus the rod's (0.01 m) of its axis (D3IL: any MuJoCo contact of the rod
    with a cylinder; ``info["crash_reason"] = "obstacle"``), or on success, ``p_y > 0.35`` m
    without a crash. Truncated by the registered env's time limit, 150 steps (5.25 s; D3IL's
    ``max_episode_steps``).

    ## Info
    ``desired_position`` (2,) and ``position`` (2,), m; ``gaps``: the gap passed in each row,
    -1 for a row not yet passed; ``mode``: `mode_index` of ``gaps`` once all three rows are
    passed, else None; ``success``; ``crashed``; ``crash_reason`` (None or ``"obstacle"``);
    ``obstacle``: the index in `OBSTACLES` of the cylinder touched, else None.

    A row's gap is read, as D3IL's ``check_mode`` does, from ``p_x`` at the first step with
    ``p_y >= ROW_Y - MODE_WINDOW`` (0.03 m before rows 1 and 2, at row 3): it is the number of
    the row's obstacles whose x is below ``p_x``. (D3IL reads rows 1 and 2 only while ``|p_y -
    ROW_Y| <= 0.03``, and leaves ``p_x`` exactly on an obstacle's x unassigned; neither differs
    for steps shorter than 0.06 m off an obstacle's axis.)

    ## Rendering
    ``"rgb_array"``: a top view of ``[0.1, 0.9] x [-0.35, 0.45]`` m (+y up) of ``render_size``
    pixels, drawn with numpy: obstacles, goal line, the rod's path so far, the desired
    position and the rod.

    Args:
        render_mode: None or ``"rgb_array"``.
        max_step: bound of each action entry, m per step; > 0.
        tracking_gain: fraction of the gap to the desired position the rod closes per step;
            in (0, 1].
        start_noise: half-width of the uniform start offset per axis, m; in [0, 0.1].
        render_size: (width, height) of rgb_array frames in pixels, integers >= 1.

    Raises:
        ValueError: naming the argument and its value, if one is unknown, not a finite number
            or out of range.
    """

    # Not a ClassVar: gymnasium's Env declares ``metadata`` per instance.
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 1.0 / DT}  # noqa: RUF012

    def __init__(self, render_mode: str | None = None, max_step: float = 0.02,
                 tracking_gain: float = 0.5, start_noise: float = 0.0,
                 render_size: tuple[int, int] = (240, 240)) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}: expected None or "
                             f"'rgb_array'")
        self.render_mode = render_mode
        self.max_step = _real("max_step", max_step, lambda v: v > 0, "> 0 (m per step)")
        self.tracking_gain = _real("tracking_gain", tracking_gain, lambda v: 0 < v <= 1,
                                   "in (0, 1]")
        self.start_noise = _real("start_noise", start_noise,
                                 lambda v: 0 <= v <= MAX_START_NOISE,
                                 f"in [0, {MAX_START_NOISE}] (m)")
        if (not isinstance(render_size, Sequence) or len(render_size) != 2 or not all(
                isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= 1
                for v in render_size)):
            raise ValueError(f"render_size must be (width, height), integers >= 1, got "
                             f"{render_size!r}")
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.action_space = spaces.Box(-self.max_step, self.max_step, (2,), dtype=np.float32)
        low, high = np.array(WORKSPACE_LOW * 2), np.array(WORKSPACE_HIGH * 2)
        self.observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32),
                                            dtype=np.float32)
        self._reaches = [radius + ROD_RADIUS for _, _, radius in OBSTACLES]
        self._desired: list[float] | None = None  # set by reset
        self._position: list[float] = list(START_POSITION)
        self._gaps = [-1, -1, -1]
        self._path: list[tuple[float, float]] = []  # the rod's positions, when rendering
        self._background: np.ndarray | None = None  # drawn on the first render

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at the start drawn as Starting State says; return (obs, info).

        Args:
            seed: seeds ``np_random`` (the start draw).
            options: none are known; None or ``{}``.

        Raises:
            ValueError: on any option.
        """
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}: AvoidingEnv has none")
        offset = self.np_random.uniform(-self.start_noise, self.start_noise, 2)
        start = [START_POSITION[0] + float(offset[0]), START_POSITION[1] + float(offset[1])]
        self._desired, self._position = list(start), list(start)
        self._gaps = [-1, -1, -1]
        self._path = [(start[0], start[1])]
        return self._observation(), self._info(None)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the desired position by ``action`` (2,), m, clipped to ``[-max_step, max_step]``.

        Returns:
            ``(observation, reward, terminated, truncated, info)``; ``truncated`` is always
            False (the registered env's time limit truncates).

        Raises:
            ResetNeeded: before the first `reset`.
            ValueError: if ``action`` is not a finite real array of shape (2,).
        """
        if self._desired is None:
            raise ResetNeeded("call reset() before step()")
        try:
            array = np.asarray(action)
        except ValueError as error:  # ragged nested sequences
            raise ValueError(f"action must be an array of shape (2,), got {action!r}") from error
        if array.dtype.kind not in "biuf" or array.shape != (2,):
            raise ValueError(f"action must be a real array of shape (2,), got dtype "
                             f"{array.dtype}, shape {array.shape}")
        values: list[float] = array.astype(float).tolist()
        if not all(map(math.isfinite, values)):
            raise ValueError(f"action must be finite, got {values}")
        bound, gain = self.max_step, self.tracking_gain
        before = self._position
        for i, value in enumerate(values):
            move = min(bound, max(-bound, value))
            self._desired[i] = min(WORKSPACE_HIGH[i], max(WORKSPACE_LOW[i],
                                                           self._desired[i] + move))
        self._position = [p + gain * (d - p) for p, d in zip(before, self._desired, strict=True)]
        x, y = self._position
        if self.render_mode == "rgb_array":
            self._path.append((x, y))
        low, high = min(before[1], y), max(before[1], y)
        touched = next((i for i, ((ox, oy, _), reach) in enumerate(
            zip(OBSTACLES, self._reaches, strict=True))
            if low - reach <= oy <= high + reach
            and _segment_hits(before, self._position, (ox, oy), reach)), None)
        for row, gap in enumerate(self._gaps):
            if gap < 0 and y >= ROW_Y[row] - MODE_WINDOW[row]:
                self._gaps[row] = sum(ox < x for ox in ROW_OBSTACLE_X[row])
        success = touched is None and y > GOAL_Y
        return (self._observation(), float(success), touched is not None or success, False,
                self._info(touched))

    def render(self) -> np.ndarray | None:
        """The current frame as a ``(height, width, 3)`` uint8 RGB array (see Rendering).

        None unless ``render_mode`` is ``"rgb_array"``.

        Raises:
            ResetNeeded: before the first `reset`.
        """
        if self.render_mode != "rgb_array":
            return None
        if self._desired is None:
            raise ResetNeeded("call reset() before render()")
        if self._background is None:
            self._background = self._draw_background()
        frame = self._background.copy()
        points = np.array(self._path)
        for start, end in itertools.pairwise(points):
            length = float(np.abs(self._to_pixels(end) - self._to_pixels(start)).max())
            line = start + np.linspace(0, 1, max(2, math.ceil(2 * length)))[:, None] * (
                end - start)
            self._paint_points(frame, line, _PATH)
        self._paint_disc(frame, self._desired, 0.5 * ROD_RADIUS, _DESIRED)
        self._paint_disc(frame, self._position, ROD_RADIUS, _POSITION)
        return frame

    # -- internals -----------------------------------------------------------------------

    def _observation(self) -> np.ndarray:
        assert self._desired is not None
        return np.array([*self._desired, *self._position], dtype=np.float32)

    def _info(self, touched: int | None) -> dict[str, Any]:
        assert self._desired is not None
        passed = all(g >= 0 for g in self._gaps)
        return {
            "desired_position": np.array(self._desired),
            "position": np.array(self._position),
            "gaps": tuple(self._gaps),
            "mode": mode_index(self._gaps) if passed else None,
            "success": touched is None and self._position[1] > GOAL_Y,
            "crashed": touched is not None,
            "crash_reason": None if touched is None else "obstacle",
            "obstacle": touched,
        }

    def _scale(self) -> tuple[float, float]:
        """Pixels per metre along x and y."""
        (x0, y0), (x1, y1) = RENDER_VIEW
        width, height = self.render_size
        return width / (x1 - x0), height / (y1 - y0)

    def _to_pixels(self, point: np.ndarray) -> np.ndarray:
        """(column, row) pixel coordinates of an (x, y) point in m (+y up)."""
        (x0, _), (_, y1) = RENDER_VIEW
        sx, sy = self._scale()
        return np.array([(point[0] - x0) * sx, (y1 - point[1]) * sy])

    def _paint_points(self, frame: np.ndarray, points: np.ndarray,
                      colour: tuple[int, int, int]) -> None:
        """Colour the pixels under ``points`` (K, 2), m; points outside the view are skipped."""
        (x0, _), (_, y1) = RENDER_VIEW
        sx, sy = self._scale()
        columns = np.floor((points[:, 0] - x0) * sx).astype(int)
        rows = np.floor((y1 - points[:, 1]) * sy).astype(int)
        height, width = frame.shape[:2]
        inside = (columns >= 0) & (columns < width) & (rows >= 0) & (rows < height)
        frame[rows[inside], columns[inside]] = colour

    def _paint_disc(self, frame: np.ndarray, centre: Sequence[float], radius: float,
                    colour: tuple[int, int, int]) -> None:
        """Colour a disc of ``radius`` m (at least one pixel) around ``centre`` (x, y), m."""
        sx, sy = self._scale()
        column, row = self._to_pixels(np.asarray(centre))
        rx, ry = max(radius * sx, 0.75), max(radius * sy, 0.75)
        height, width = frame.shape[:2]
        rows = np.arange(max(0, math.floor(row - ry)), min(height, math.ceil(row + ry) + 1))
        columns = np.arange(max(0, math.floor(column - rx)),
                            min(width, math.ceil(column + rx) + 1))
        inside = (((columns[None, :] + 0.5 - column) / rx) ** 2
                  + ((rows[:, None] + 0.5 - row) / ry) ** 2) <= 1.0
        frame[rows[:, None], columns[None, :]] = np.where(
            inside[:, :, None], np.array(colour, dtype=np.uint8),
            frame[rows[:, None], columns[None, :]])

    def _draw_background(self) -> np.ndarray:
        """The frame without the rod: background, goal line and obstacles."""
        width, height = self.render_size
        frame = np.empty((height, width, 3), dtype=np.uint8)
        frame[:] = _BACKGROUND
        _, sy = self._scale()
        goal_row = int(self._to_pixels(np.array([0.0, GOAL_Y]))[1])
        thickness = max(1, round(0.005 * sy))
        frame[max(0, goal_row - thickness):max(0, goal_row + thickness)] = _GOAL
        for x, y, radius in OBSTACLES:
            self._paint_disc(frame, (x, y), radius, _OBSTACLE)
        return frame
