"""The laser's geometry: horizontal beams from N vehicles, for PyBullet's ray test and exactly.

All three envs take their beams from a `BeamFan` (the env's ``laser_angles``, evenly
spaced): the PyBullet envs cast them to the end points `beam_end` gives (`BeamFan.ends` for N
vehicles, `BeamFan.ends_of_one` on the single env's floats) with PyBullet's ``rayTestBatch``
(`quadrotor_gym.pybullet_world`; the vector env only those `BeamFan.to_cast` keeps); the
analytic twin computes the distances exactly, `BeamFan.scan` (`laser_scan`). The two differ
by PyBullet's ray-test tolerance (see ``docs/analytic_twin.md``), so they stay two: PyBullet's
hits lie up to 1 mm outside a cylinder (Bullet's ``btGjkConvexCast`` stops its conservative
advancement once within 1 mm of the shape), the exact scan's on it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from quadrotor_gym.rules import OBSTACLE_HEIGHT, Value

# A beam is cast by PyBullet only if it passes within this distance of a cylinder's surface
# (m). PyBullet's ray test against a cylinder (a convex cast) reports hits up to about 1 mm
# outside it, never farther, and a horizontal beam never meets the ground, so the beams left
# out are misses there too: ``laser_range``.
CAST_MARGIN = 0.05


def laser_scan(states: np.ndarray, beam_angles: np.ndarray, obstacles: np.ndarray,
               laser_range: float, obstacle_height: float = OBSTACLE_HEIGHT) -> np.ndarray:
    """Distances along horizontal beams from each vehicle's centre to the nearest cylinder.

    Beam ``j`` of vehicle ``i`` starts at the vehicle's centre and points at ``beam_angles[j]``
    from its yaw in the horizontal plane, as the single env's ``_cast_laser`` casts it. A beam
    meets cylinder ``(cx, cy, r)`` at the smaller root ``t >= 0`` of ``|p + t d - c|^2 = r^2``
    (``d`` a unit vector, so ``t`` is in metres). A beam that starts inside a cylinder does
    not see that cylinder, as PyBullet's ray test does not (beyond its 1 mm tolerance, see the
    module docstring); a vehicle there has crashed anyway. A beam sees a cylinder only at
    heights ``0 <= z < obstacle_height`` (PyBullet's cylinders stand on the ground), and the
    ground is never hit (the beams are horizontal).

    The beams are evenly spaced (as the env's ``laser_angles``, a ``linspace``), so the beams
    that can meet a cylinder are those in an angular window about its bearing, found by
    arithmetic: the exact test and root run on those few (vehicle, beam) pairs only.
    (`BeamFan` holds what depends on the angles alone; ``BeamFan(angles).scan(...)`` is this
    function.)

    Args:
        states: (N, 12) vehicle states (`quadrotor_gym.dynamics` convention); x, y, z and yaw
            are used.
        beam_angles: (B,) evenly spaced beam angles from the heading, rad, counter-clockwise
            positive (any first angle and spacing).
        obstacles: (M, 3) cylinders as (x, y, radius) in m; M may be 0.
        laser_range: the beams' length, m (> 0).
        obstacle_height: the cylinders' height above the ground, m.

    Returns:
        (N, B) distances in m, ``laser_range`` where a beam hits nothing within its range.

    Raises:
        ValueError: if the beam angles are not evenly spaced.
    """
    return BeamFan(beam_angles).scan(states, obstacles, laser_range, obstacle_height)


def beam_end(x: Value, y: Value, cos_yaw: Value, sin_yaw: Value, cos_beam: Value,
             sin_beam: Value, laser_range: float) -> tuple[Value, Value]:
    """Where a horizontal beam ends: its start plus ``laser_range`` along its direction.

    The beam at ``a`` from the heading ``psi`` points along ``(cos a cos psi - sin a sin psi,
    sin a cos psi + cos a sin psi)``, with libm's cosine and sine of the yaw (Python's
    ``math``, as the single env has always taken them): PyBullet's ray test turns round-off in
    the end points into hits that move by up to millimetres. Elementwise: floats for one beam,
    broadcasting arrays for many.

    Args:
        x: the start's x, m.
        y: its y, m.
        cos_yaw: the cosine of the vehicle's yaw.
        sin_yaw: its sine.
        cos_beam: the cosine of the beam's angle from the heading.
        sin_beam: its sine.
        laser_range: the beam's length, m.

    Returns:
        The end's x and y, m.
    """
    return (x + laser_range * (cos_beam * cos_yaw - sin_beam * sin_yaw),
            y + laser_range * (sin_beam * cos_yaw + cos_beam * sin_yaw))


class BeamFan:
    """Evenly spaced horizontal beams: their end points, which can hit a cylinder, exact hits.

    What depends on the beam angles alone is computed here once: their cosines and sines
    (numpy's, as every env has taken them) and `scan`'s windows.

    Args:
        beam_angles: (B,) evenly spaced beam angles from the heading, rad (any first angle and
            spacing).

    Raises:
        ValueError: if the beam angles are not evenly spaced.
    """

    def __init__(self, beam_angles: np.ndarray) -> None:
        angles = np.asarray(beam_angles, dtype=float)
        n_beams = angles.shape[0]
        first = angles[0]
        spacing = (angles[-1] - first) / (n_beams - 1) if n_beams > 1 else 1.0
        if np.abs(angles - (first + spacing * np.arange(n_beams))).max() > 1e-12:
            raise ValueError(f"beam_angles must be evenly spaced, got {angles.tolist()}")
        self.n_beams, self.first, self.spacing = n_beams, float(first), float(spacing)
        self.cos, self.sin = np.cos(angles), np.sin(angles)
        self._pairs = list(zip(self.cos.tolist(), self.sin.tolist(), strict=True))
        # A bearing is in [-pi, pi] and a window's half-angle at most pi / 2: the windows,
        # whole turns apart, that can hold beams (usually a turn earlier, none, a turn later),
        # as offsets in beams.
        reach = 1.5 * np.pi
        shifts = np.arange(np.ceil((angles.min() - reach) / (2.0 * np.pi)),
                           np.floor((angles.max() + reach) / (2.0 * np.pi)) + 1.0)
        self.turns = shifts[:, None] * (2.0 * np.pi / spacing)

    def ends(self, states: np.ndarray, laser_range: float) -> np.ndarray:
        """The end points of every vehicle's beams (`beam_end`), for PyBullet's ray test.

        Args:
            states: (k, 12) states; x, y, z and yaw are used.
            laser_range: the beams' length, m.

        Returns:
            (k, B, 3) the end points, m, at each vehicle's height.
        """
        yaw = states[:, 5].tolist()
        cos_yaw = np.array([math.cos(v) for v in yaw])[:, None]
        sin_yaw = np.array([math.sin(v) for v in yaw])[:, None]
        ends = np.empty((len(states), self.n_beams, 3))
        ends[:, :, 0], ends[:, :, 1] = beam_end(states[:, 0:1], states[:, 1:2], cos_yaw, sin_yaw,
                                                self.cos, self.sin, laser_range)
        ends[:, :, 2] = states[:, 2:3]
        return ends

    def ends_of_one(self, state: Sequence[float], laser_range: float) -> list[list[float]]:
        """`ends` of one vehicle, on Python floats: B end points ``[x, y, z]``, m.

        The single env's (a numpy batch of one costs it more than the list).

        Args:
            state: the vehicle's 12 state components; x, y, z and yaw are used.
            laser_range: the beams' length, m.
        """
        x, y, z, yaw = state[0], state[1], state[2], state[5]
        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        return [[*beam_end(x, y, cos_yaw, sin_yaw, c, s, laser_range), z] for c, s in self._pairs]

    @staticmethod
    def to_cast(states: np.ndarray, ends: np.ndarray,
                obstacles: list[tuple[float, float, float]]) -> np.ndarray:
        """Which beams pass within `CAST_MARGIN` of a cylinder's surface: those PyBullet must cast.

        The others are misses in PyBullet's ray test too (see `CAST_MARGIN`), ``laser_range``.

        Args:
            states: (k, 12) states; x and y are used.
            ends: (k, B, 3) the beams' end points (`ends`), m.
            obstacles: ``(x, y, radius)`` per cylinder, m.

        Returns:
            (k, B) bool.
        """
        x, y = states[:, 0:1], states[:, 1:2]
        dx, dy = ends[:, :, 0] - x, ends[:, :, 1] - y
        length2 = dx * dx + dy * dy
        near = np.zeros(dx.shape, dtype=bool)
        for ox, oy, radius in obstacles:
            # Closest approach of each beam segment to the cylinder's axis, in the plane.
            t = ((ox - x) * dx + (oy - y) * dy) / length2
            np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)  # np.clip's values
            gap_x, gap_y = x + t * dx - ox, y + t * dy - oy
            near |= gap_x * gap_x + gap_y * gap_y <= (radius + CAST_MARGIN) ** 2
        return near

    def scan(self, states: np.ndarray, obstacles: np.ndarray, laser_range: float,
             obstacle_height: float = OBSTACLE_HEIGHT) -> np.ndarray:
        """`laser_scan` of these beams.

        Args:
            states: (N, 12) vehicle states; x, y, z and yaw are used.
            obstacles: (M, 3) cylinders as (x, y, radius) in m; M may be 0.
            laser_range: the beams' length, m (> 0).
            obstacle_height: the cylinders' height above the ground, m.

        Returns:
            (N, B) distances in m, ``laser_range`` where a beam hits nothing within range.
        """
        states = np.asarray(states, dtype=float)
        n, n_beams, spacing = states.shape[0], self.n_beams, self.spacing
        scan = np.full((n, n_beams), float(laser_range))
        flat = scan.reshape(-1)  # a view: (vehicle, beam) is entry vehicle * B + beam
        cylinders = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        if not len(cylinders):
            return scan
        x, y, z, yaw = states[:, 0], states[:, 1], states[:, 2], states[:, 5]
        in_height = (z >= 0.0) & (z < obstacle_height)
        cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
        for cx, cy, radius in cylinders:
            fx, fy = x - cx, y - cy
            distance2 = fx * fx + fy * fy
            c = distance2 - radius * radius  # >= 0 outside the cylinder
            # Outside it, at its heights, and near enough: a hit is at least d - r away.
            near = in_height & (c >= 0.0) & (c < laser_range * (laser_range + 2.0 * radius))
            rows = np.flatnonzero(near)
            if not len(rows):
                continue
            cos_k, sin_k = cos_yaw, sin_yaw
            if len(rows) < n:  # gather the vehicles near it (all of them: no copies)
                fx, fy, c, distance2 = fx[rows], fy[rows], c[rows], distance2[rows]
                cos_k, sin_k = cos_yaw[rows], sin_yaw[rows]
            # (p - c) in the heading's frame; the beam at angle a has (p - c) . d = half_b =
            # forward cos a + left sin a = -|p - c| cos(a - bearing), and meets the circle iff
            # half_b <= 0 and half_b^2 >= c, i.e. |a - bearing| <= asin(r / |p - c|).
            forward, left = fx * cos_k + fy * sin_k, fy * cos_k - fx * sin_k
            centre = (np.arctan2(-left, -forward) - self.first) / spacing  # in beams
            # Widened by 1e-9 rad, far above the round-off of the bearing and the half-angle,
            # so that the windows hold every beam the exact test below keeps.
            half = ((np.arcsin(np.minimum(radius / np.sqrt(distance2), 1.0)) + 1e-9)
                    / abs(spacing))
            low = np.maximum(np.ceil((centre - half) + self.turns), 0.0)  # (turns, k)
            count = np.minimum(np.floor((centre + half) + self.turns), n_beams - 1.0) - low + 1.0
            windows = np.flatnonzero(count > 0.0)  # the windows that hold a beam
            if not len(windows):
                continue
            count = count.ravel()[windows].astype(np.intp)
            first_beam = low.ravel()[windows].astype(np.intp)
            # The (vehicle, beam) pairs of those windows: count[w] consecutive beams from
            # first_beam[w]; a window's vehicle is its index modulo k.
            ends = np.cumsum(count)
            beam = np.repeat(first_beam - ends + count, count) + np.arange(ends[-1])
            row = np.repeat(windows % len(rows), count)
            half_b = forward[row] * self.cos[beam] + left[row] * self.sin[beam]
            # The exact test, half_b <= 0 and half_b^2 >= c (so the root's argument >= 0).
            discriminant = half_b * half_b - c[row]
            hit = (half_b <= 0.0) & (discriminant >= 0.0)
            # A (vehicle, beam) pair is in one window at most (a window spans under a turn).
            index = (row if len(rows) == n else rows[row]) * n_beams + beam
            index, half_b, discriminant = index[hit], half_b[hit], discriminant[hit]
            t = -half_b - np.sqrt(discriminant)  # the nearer root
            flat[index] = np.minimum(flat[index], t)
        return scan
