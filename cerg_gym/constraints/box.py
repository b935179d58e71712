"""``SphereBox``: spheres fixed on the robot stay outside an oriented box (a finite surface or region).

A :class:`~cerg_gym.constraints.SphereHalfSpace` keeps the robot on one side of an *infinite* plane, so a
part that passes above a wall of finite height, or beside a tower, counts as touching it. A box is the
object itself (a wall, a whiteboard, a tower, a table top): its value is the exact signed distance of
each sphere to the box, so it only binds where the sphere can really meet the object.

The signed distance of a point ``p`` to the box of centre ``c``, unit axes ``a_j`` (rows of ``axes``)
and half extents ``h_j``: with ``l_j = a_j . (p - c)`` and ``d_j = |l_j| - h_j``,
``sd(p) = |max(d, 0)| + min(max_j d_j, 0)``, the Euclidean distance to the box outside it and minus the
distance to its surface inside. A sphere of radius ``r`` at ``p`` is clear of the box by ``sd(p) - r``
and, when it overlaps, sinks ``r - sd(p)`` into it (the translation that separates it): both exact.

``sd`` is 1-Lipschitz in ``p``, so over a sublevel set the law's bound of each sphere's displacement
``|p(q) - p(v)| <= slope sqrt(E)`` bounds the value as it does a plane's (``SublevelBound``).

Unlike a half-space, the outside of a box is not convex: a segment whose two ends are clear of the box
can cross its edge. So the spheres must contain the robot's parts themselves
(a cover of each part, such as ``cerg_gym.envs.cover.sphere_cover``), not only the corners of their convex hull.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cerg_gym.compiled import AVAILABLE as COMPILED, exact_jit
from cerg_gym.constraints.base import CompiledTerm, SoftSurface, unit_rows
from cerg_gym.constraints.plane import set_stiffness, spring_energy
from cerg_gym.constraints.spheres import OutsideObject, set_spheres
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef, RobotModel

IDENTITY_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def box_coordinates(points: np.ndarray, centre: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """``l_j = a_j . (p - c)``: world points (..., 3) in the box's frame, (..., 3).

    Written out term by term (as :func:`cerg_gym.constraints.project`), so that the compiled form
    (:func:`box_parts`) forms the same numbers bit for bit."""
    x, y, z = points[..., 0] - centre[0], points[..., 1] - centre[1], points[..., 2] - centre[2]
    return np.stack([x * axes[j, 0] + y * axes[j, 1] + z * axes[j, 2] for j in range(3)], axis=-1)


def box_signed_distance(points: np.ndarray, centre: np.ndarray, axes: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance [m] of world points (..., 3) to the box: positive outside (the Euclidean
    distance), negative inside (minus the distance to the nearest face); shape (...)."""
    local = box_coordinates(points, centre, axes)
    d0, d1, d2 = (np.abs(local[..., j]) - half[j] for j in range(3))
    e0, e1, e2 = np.maximum(d0, 0.0), np.maximum(d1, 0.0), np.maximum(d2, 0.0)
    outside = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    inside = np.minimum(np.maximum(np.maximum(d0, d1), d2), 0.0)
    return outside + inside


def box_outward(points: np.ndarray, centre: np.ndarray, axes: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The gradient of :func:`box_signed_distance` (unit, world frame; (..., 3)): from the nearest point of
    the box towards ``p`` outside it, along the nearest face's normal inside (on an edge or at the
    centre, one of the nearest faces)."""
    local = box_coordinates(points, centre, axes)
    d = np.abs(local) - half
    sign = np.where(local < 0.0, -1.0, 1.0)
    excess = np.maximum(d, 0.0) * sign
    outside = np.any(d > 0.0, axis=-1, keepdims=True)
    nearest = np.eye(3)[np.argmax(d, axis=-1)] * sign
    gradient_local = np.where(outside, unit_rows(excess), nearest)
    return gradient_local @ axes


@exact_jit
def box_parts(x, y, z, box):  # pragma: no cover - compiled
    """:func:`box_signed_distance`'s two parts for the point ``(x, y, z)``, its operations in its order: the
    squared distance outside the box (0 inside) and the largest ``d_j`` (negative inside). ``box``: the
    centre (3), the axes row by row (9), the half extents (3)."""
    x, y, z = x - box[0], y - box[1], z - box[2]
    d0 = abs(x * box[3] + y * box[4] + z * box[5]) - box[12]
    d1 = abs(x * box[6] + y * box[7] + z * box[8]) - box[13]
    d2 = abs(x * box[9] + y * box[10] + z * box[11]) - box[14]
    e0 = d0 if d0 > 0.0 else 0.0
    e1 = d1 if d1 > 0.0 else 0.0
    e2 = d2 if d2 > 0.0 else 0.0
    largest = d0 if d0 > d1 else d1
    largest = largest if largest > d2 else d2
    return e0 * e0 + e1 * e1 + e2 * e2, largest


@exact_jit
def _reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
            bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """:class:`~cerg_gym.constraints.base.CompiledTerm`'s function of :class:`SphereBox`. ``constants``: the
    box as :func:`box_parts` reads it (15), ``scale`` [m], the ``m`` radii [m], the law's ``m`` displacement
    slopes [m/sqrt(J)].

    ``(r - sd) / scale`` falls with ``sd``, and ``sqrt`` rises with its argument (both rounded
    monotonically), so the largest value over the samples is the one at the smallest ``sd``: outside the
    box the smallest squared distance, one ``sqrt``; inside (``sd < 0 <=`` any outside ``sd``) the largest
    ``d_j``, the deepest."""
    scale = constants[15]
    m = (constants.shape[0] - 16) // 2
    for p in range(m):
        column = columns[first + p]
        nearest_outside, deepest_inside = np.inf, np.inf
        for sample in range(block.shape[0]):
            squared, largest = box_parts(block[sample, column, 0], block[sample, column, 1],
                                         block[sample, column, 2], constants)
            if squared > 0.0:
                if squared < nearest_outside:
                    nearest_outside = squared
            elif largest < deepest_inside:
                deepest_inside = largest
        if deepest_inside < np.inf:
            distance = deepest_inside if deepest_inside < 0.0 else 0.0
        else:
            distance = np.sqrt(nearest_outside)
        out[k + p] = -((constants[16 + p] - distance) / scale)
    if sublevel:
        for p in range(m):
            squared, largest = box_parts(positions_v[first + p, 0], positions_v[first + p, 1],
                                         positions_v[first + p, 2], constants)
            distance = np.sqrt(squared) + (largest if largest < 0.0 else 0.0)
            bound_offset[t + p] = (constants[16 + p] - distance) / scale
            bound_slope[t + p] = constants[16 + m + p] / scale


@exact_jit
def _signed_distances(points, box, out):  # pragma: no cover - compiled
    """:func:`box_signed_distance` of world points (m, 3) into ``out`` (m,), by :func:`box_parts` (the
    operations of its numpy expression: the same numbers)."""
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if np.isnan(x + y + z):  # numpy's NaN (box_parts' comparisons would read it as 0)
            out[i] = np.nan
            continue
        squared, largest = box_parts(x, y, z, box)
        out[i] = np.sqrt(squared) + (largest if largest < 0.0 else 0.0)


def set_stiffness_spheres(constraint) -> None:
    """Check ``constraint.stiffness_spheres`` (``None``, or distinct indices of its spheres, at least one) and
    store it as a tuple."""
    chosen = constraint.stiffness_spheres
    if chosen is None:
        return
    chosen = tuple(chosen)
    count = len(constraint.spheres)
    if (not chosen or len(set(chosen)) != len(chosen)
            or not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) and 0 <= i < count for i in chosen)):
        raise ConfigError(f"{type(constraint).__name__} stiffness_spheres must be distinct indices of its {count} "
                          f"spheres, got {constraint.stiffness_spheres!r}")
    object.__setattr__(constraint, "stiffness_spheres", tuple(int(i) for i in chosen))


@dataclass(frozen=True)
class SphereBox(OutsideObject, SoftSurface):
    """Spheres fixed on the robot stay outside an oriented box: ``c_i = (r_i - sd(p_i(q))) / scale``.

    The finite form of :class:`~cerg_gym.constraints.SphereHalfSpace`, with all it has: as a hard
    constraint a forbidden region (a table top of finite size), as a soft one a contact *sentinel* of a
    finite surface (a wall, a board, a tower): the energy condition applies only where a sphere can meet
    the box. A sphere of radius 0 is a point.

    Args:
        spheres: ``(point, radius [m])`` pairs, radius >= 0; at least one.
        centre: the box's centre [m], world frame, shape (3,).
        half_extents: its half sizes [m] > 0 along its axes, shape (3,).
        axes: its axes in the world frame, the rows of a rotation matrix (3, 3), orthonormal to 1e-9 (so
            that ``sd`` is 1-Lipschitz to that precision).
        scale: length [m] > 0 that makes the components dimensionless.
        name: shown in diagnostics; component ``i`` is ``name[frame#i]``.
        stiffness: as a soft surface, an upper bound [N/m] of the box's stiffness: pressed ``r_i - sd_i``
            in (the deepest sphere), it stores at most ``1/2 stiffness depth^2``. ``None`` counts nothing
            (say why where you declare it).
        stiffness_spheres: ``None`` (every sphere's depth counts), or the indices of the spheres whose depth
            the stored energy reads: those that hold a touching part exactly (a tool's ball), where the other
            spheres are larger than their parts and would count a surface they do not touch (say what the
            others' contact stores where you declare it).
    """

    spheres: tuple[tuple[PointRef, float], ...]
    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    axes: tuple[tuple[float, float, float], ...] = IDENTITY_AXES
    scale: float = 0.1
    name: str = "sphere_box"
    stiffness: float | None = None
    stiffness_spheres: tuple[int, ...] | None = None
    _centre: np.ndarray = field(init=False, repr=False, compare=False)
    _half: np.ndarray = field(init=False, repr=False, compare=False)
    _axes: np.ndarray = field(init=False, repr=False, compare=False)
    _box: np.ndarray = field(init=False, repr=False, compare=False)  # as box_parts reads it
    _radii: np.ndarray = field(init=False, repr=False, compare=False)
    _points: tuple[PointRef, ...] = field(init=False, repr=False, compare=False)
    _stiffness_layout: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_spheres(self)
        set_stiffness(self)
        set_stiffness_spheres(self)
        centre = np.asarray(self.centre, dtype=float)
        if centre.shape != (3,) or not np.all(np.isfinite(centre)):
            raise ConfigError(f"SphereBox centre must be a finite 3-vector [m], got {self.centre!r}")
        half = np.asarray(self.half_extents, dtype=float)
        if half.shape != (3,) or not np.all(np.isfinite(half)) or not np.all(half > 0):
            raise ConfigError(f"SphereBox half_extents must be three positive finite lengths [m], got {self.half_extents!r}")
        axes = np.asarray(self.axes, dtype=float)
        if axes.shape != (3, 3) or not np.all(np.isfinite(axes)) or np.max(np.abs(axes @ axes.T - np.eye(3))) > 1e-9:
            raise ConfigError(f"SphereBox axes must be the rows of a rotation matrix, got {self.axes!r}")
        if np.linalg.det(axes) < 0:
            raise ConfigError(f"SphereBox axes must be right-handed (det > 0), got {self.axes!r}")
        if not self.scale > 0:
            raise ConfigError(f"SphereBox scale must be > 0 [m], got {self.scale!r}")
        for array in (centre, half, axes):
            array.setflags(write=False)
        object.__setattr__(self, "centre", tuple(float(x) for x in centre))
        object.__setattr__(self, "half_extents", tuple(float(x) for x in half))
        object.__setattr__(self, "axes", tuple(tuple(float(x) for x in row) for row in axes))
        object.__setattr__(self, "_centre", centre)
        object.__setattr__(self, "_half", half)
        object.__setattr__(self, "_axes", axes)
        object.__setattr__(self, "_box", np.concatenate([centre, axes.ravel(), half]))

    def stored_energy(self, robot: RobotModel, q: np.ndarray) -> float:
        """Energy [J] the box holds at ``q`` by its ``stiffness``: ``1/2 k max(max_i depth_i, 0)^2`` over every
        sphere, or over ``stiffness_spheres`` where it names some."""
        chosen = self.stiffness_spheres
        if self.stiffness is None or chosen is None:
            return super().stored_energy(robot, q)
        # the named spheres alone, by one forward kinematics of their points (read every tick); a point's
        # position is the same bit for bit however the points are grouped (RobotModel.positions)
        cached = self._stiffness_layout.get(id(robot))
        if cached is None or cached[0] is not robot:
            cached = self._stiffness_layout[id(robot)] = (robot, robot.point_layout([self._points[i] for i in chosen]))
        depths = self._radii[list(chosen)] - self.signed_distance_of_points(robot.positions(q, cached[1]))
        return spring_energy(self.stiffness, float(np.max(depths)))

    def signed_distance_of_points(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of world points (..., 3) to the box (positive outside); shape (...). Compiled
        for a list of points (m, 3) where numba is (the field's steady state and ``S``, every tick)."""
        if COMPILED and points.ndim == 2:
            out = np.empty(points.shape[0])
            _signed_distances(points, self._box, out)
            return out
        return box_signed_distance(points, self._centre, self._axes, self._half)

    def outward_of_points(self, points: np.ndarray) -> np.ndarray:
        """The box's outward direction at world points (..., 3): :func:`box_outward`."""
        return box_outward(points, self._centre, self._axes, self._half)

    def compiled(self, robot, law):
        constants = np.concatenate([self._box, [self.scale], self._radii,
                                    law.point_offset_slopes(robot, self.points)])
        return CompiledTerm(_reduce, constants, self.points)
