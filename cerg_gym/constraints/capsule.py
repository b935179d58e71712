"""``SphereCapsule``: spheres fixed on the robot stay outside a capsule (a post, a pipe, a bar, a cable run).

A capsule is the set of points within ``radius`` of the segment from ``start`` to ``end``. The signed
distance of a point ``p`` to it is ``sd(p) = |p - s(p)| - radius``, with ``s(p)`` the segment's nearest point:
``s(p) = start + t d``, ``d = end - start``, ``t = clamp((p - start) . d / (d . d), 0, 1)`` (``t = 0`` when the
segment is a point: a ball). A sphere of radius ``r`` at ``p`` is clear of the capsule by ``sd(p) - r`` and,
when it overlaps, sinks ``r - sd(p)`` into it: both exact.

``sd`` is 1-Lipschitz in ``p`` (a distance to a convex set, less a constant), so over a sublevel set the
law's bound of each sphere's displacement ``|p(q) - p(v)| <= slope sqrt(E)`` bounds the value as it does a
plane's (``SublevelBound``). The outside of a capsule is not convex, so, as for a box, the spheres must
contain the robot's parts themselves (a cover), not only the corners of their hull.

Its compiled form (:func:`_reduce`) forms every value with the readable form's operations in their order
(:func:`segment_squared_distance`), so the two agree bit for bit (``tests/test_capsule.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cerg_gym.compiled import exact_jit
from cerg_gym.constraints.base import CompiledTerm, SoftSurface, unit_rows
from cerg_gym.constraints.plane import set_stiffness
from cerg_gym.constraints.spheres import OutsideObject, set_spheres
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef


def segment_offsets(points: np.ndarray, start: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """``p - s(p)`` [m]: from the segment ``start .. start + axis``'s nearest point to each world point;
    (..., 3) -> (..., 3). Written out term by term, in the compiled form's order."""
    x, y, z = points[..., 0] - start[0], points[..., 1] - start[1], points[..., 2] - start[2]
    length_squared = (axis[0] * axis[0] + axis[1] * axis[1]) + axis[2] * axis[2]
    if length_squared > 0.0:
        along = ((x * axis[0] + y * axis[1]) + z * axis[2]) / length_squared
        along = np.minimum(np.maximum(along, 0.0), 1.0)
    else:
        along = np.zeros_like(x)
    return np.stack([x - along * axis[0], y - along * axis[1], z - along * axis[2]], axis=-1)


def segment_squared_distance(points: np.ndarray, start: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """``|p - s(p)|^2`` [m^2] of world points (..., 3) to the segment; shape (...)."""
    offsets = segment_offsets(points, start, axis)
    return (offsets[..., 0] * offsets[..., 0] + offsets[..., 1] * offsets[..., 1]) + offsets[..., 2] * offsets[..., 2]


@exact_jit
def _squared_distance(x, y, z, constants):  # pragma: no cover - compiled
    """:func:`segment_squared_distance` of one point; ``constants`` begin with ``start`` (3) and ``axis`` (3)."""
    x, y, z = x - constants[0], y - constants[1], z - constants[2]
    a0, a1, a2 = constants[3], constants[4], constants[5]
    length_squared = (a0 * a0 + a1 * a1) + a2 * a2
    along = 0.0
    if length_squared > 0.0:
        along = ((x * a0 + y * a1) + z * a2) / length_squared
        along = along if along > 0.0 else 0.0
        along = along if along < 1.0 else 1.0
    ex, ey, ez = x - along * a0, y - along * a1, z - along * a2
    return (ex * ex + ey * ey) + ez * ez


@exact_jit
def _reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
            bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """:class:`~cerg_gym.constraints.base.CompiledTerm`'s function of :class:`SphereCapsule`. ``constants``:
    ``start`` (3), ``axis = end - start`` (3), the capsule's ``radius`` [m], ``scale`` [m], the ``m`` spheres'
    radii [m], the law's ``m`` displacement slopes [m/sqrt(J)].

    ``(r - sd) / scale`` falls with ``sd`` and ``sqrt`` rises with its argument (both rounded monotonically),
    so the largest value over the samples is the one at the smallest squared distance: one ``sqrt``."""
    radius, scale = constants[6], constants[7]
    m = (constants.shape[0] - 8) // 2
    for p in range(m):
        column = columns[first + p]
        nearest = np.inf
        for sample in range(block.shape[0]):
            squared = _squared_distance(block[sample, column, 0], block[sample, column, 1],
                                        block[sample, column, 2], constants)
            if squared < nearest:
                nearest = squared
        out[k + p] = -((constants[8 + p] - (np.sqrt(nearest) - radius)) / scale)
    if sublevel:
        for p in range(m):
            squared = _squared_distance(positions_v[first + p, 0], positions_v[first + p, 1],
                                        positions_v[first + p, 2], constants)
            bound_offset[t + p] = (constants[8 + p] - (np.sqrt(squared) - radius)) / scale
            bound_slope[t + p] = constants[8 + m + p] / scale


def _normal_to(axis: np.ndarray) -> np.ndarray:
    """A unit vector normal to ``axis`` (any, for a ball: ``axis = 0``), the way out of a capsule for a centre
    on its segment."""
    if not np.any(axis):
        return np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 * np.linalg.norm(axis) else np.array([0.0, 1.0, 0.0])
    normal = np.cross(axis, helper)
    return normal / np.linalg.norm(normal)


def _point(value, what: str) -> np.ndarray:
    point = np.asarray(value, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ConfigError(f"SphereCapsule {what} must be a finite 3-vector [m], got {value!r}")
    point.setflags(write=False)
    return point


@dataclass(frozen=True)
class SphereCapsule(OutsideObject, SoftSurface):
    """Spheres fixed on the robot stay outside a capsule: ``c_i = (r_i - sd(p_i(q))) / scale``, ``sd`` the signed
    distance to the capsule (module docstring).

    As a hard constraint a forbidden region (a post beside the table, a pipe overhead); as a soft one a
    contact sentinel of a compliant one (a padded post). A sphere of radius 0 is a point; ``start == end``
    makes the capsule a ball.

    Args:
        spheres: ``(point, radius [m])`` pairs, radius >= 0; at least one.
        start, end: the ends of the capsule's segment [m], world frame, shape (3,).
        radius: the capsule's radius [m] >= 0.
        scale: length [m] > 0 that makes the components dimensionless.
        name: shown in diagnostics; component ``i`` is ``name[frame#i]``.
        stiffness: as a soft surface, an upper bound [N/m] of its stiffness: pressed ``r_i - sd_i`` in (the
            deepest sphere), it stores at most ``1/2 stiffness depth^2``. ``None`` counts nothing (say why
            where you declare it).
    """

    spheres: tuple[tuple[PointRef, float], ...]
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float
    scale: float = 0.1
    name: str = "sphere_capsule"
    stiffness: float | None = None
    _start: np.ndarray = field(init=False, repr=False, compare=False)
    _axis: np.ndarray = field(init=False, repr=False, compare=False)
    _radii: np.ndarray = field(init=False, repr=False, compare=False)
    _points: tuple[PointRef, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_spheres(self)
        set_stiffness(self)
        start, end = _point(self.start, "start"), _point(self.end, "end")
        if isinstance(self.radius, bool) or not (np.isfinite(self.radius) and self.radius >= 0):
            raise ConfigError(f"SphereCapsule radius must be a finite length >= 0 [m], got {self.radius!r}")
        if not self.scale > 0:
            raise ConfigError(f"SphereCapsule scale must be > 0 [m], got {self.scale!r}")
        axis = end - start
        axis.setflags(write=False)
        object.__setattr__(self, "start", tuple(float(x) for x in start))
        object.__setattr__(self, "end", tuple(float(x) for x in end))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "_start", start)
        object.__setattr__(self, "_axis", axis)

    def signed_distance_of_points(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of world points (..., 3) to the capsule (positive outside); shape (...)."""
        return np.sqrt(segment_squared_distance(points, self._start, self._axis)) - self.radius

    def outward_of_points(self, points: np.ndarray) -> np.ndarray:
        """The way out of the capsule at world points (..., 3): away from the segment's nearest point (for a point
        on the segment, any direction normal to it); unit."""
        offsets = segment_offsets(points, self._start, self._axis)
        outward = unit_rows(offsets)
        outward[np.linalg.norm(offsets, axis=-1) <= 1e-12] = _normal_to(self._axis)
        return outward

    def compiled(self, robot, law):
        constants = np.concatenate([self._start, self._axis, [self.radius, self.scale], self._radii,
                                    law.point_offset_slopes(robot, self.points)])
        return CompiledTerm(_reduce, constants, self.points)
