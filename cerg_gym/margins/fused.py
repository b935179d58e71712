"""``trajectory_margin`` for one fixed constraint list under the JointPD law, in one compiled call (docs/design.md §7).

On a finite prediction every candidate of ``trajectory_margin`` is a closed-form function of a few
numbers: the per-joint extremes of ``q``, ``qd``, ``u`` (recorded by the predictor), the recorded
positions of the surfaces' points, the terminal energy ``V(x_N, v)``, ``v``, ``g(v)`` and the points'
positions at ``v``. A governor ticks with the same constraints thousands of times, so
:class:`FusedMargin` takes the constants of its list once (limits, the law's sublevel slopes, where each
surface's points sit in the prediction) and evaluates every candidate, the ``argmin`` and, when asked,
the components' :class:`~cerg_gym.constraints.SublevelBound` (the certification in contact) in one numba
call, instead of a few dozen small numpy calls per constraint: a whole-arm
sentinel's 20-30 spheres cost one pass over the recorded points, not a numpy call each.

It is the same computation, not an approximation: each value is formed by the same IEEE operations in
the same order as the readable path (``Constraint.values`` reduced to their largest over the samples,
``Constraint.sublevel``) with ``JointPD``'s bounds (no fast-math,
no FMA; projections as ``constraints.project`` writes them out), and ``g(v)`` and the positions at ``v``
are those methods' own Pinocchio calls (``RobotModel.positions`` forms each sphere's centre alike
however the points are grouped, so all sentinels' spheres are placed in one call). So the
:class:`~cerg_gym.margins.Margin` equals ``trajectory_margin``'s bit for bit (``tests/test_speed_paths.py``). A non-finite prediction is not fused: the caller takes the per-sample
path, where a non-finite value counts as the worst violation.

Supported: the law exactly :class:`~cerg_gym.controllers.JointPD`; constraints exactly
:class:`JointRange`, :class:`JointSpeed`, :class:`JointTorque`, :class:`HalfSpace`,
:class:`SphereHalfSpace`, :class:`SphereBox` (:data:`FUSED_KINDS`); :func:`cerg_gym.backends.make_margin` takes the readable
path for anything else.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from cerg_gym.prediction import chain_kernel
from cerg_gym.constraints import (
    Constraint, HalfSpace, JointRange, JointSpeed, JointTorque, SphereBox, SphereHalfSpace, SublevelBound,
)
from cerg_gym.controllers import JointPD
from cerg_gym.margins.dsm import Margin
from cerg_gym.prediction import Trajectory
from cerg_gym.robot import PointRef, RobotModel

_RANGE, _SPEED, _TORQUE, _HALF_SPACE, _SPHERES, _BOX = 0, 1, 2, 3, 4, 5
_KINDS = {JointRange: _RANGE, JointSpeed: _SPEED, JointTorque: _TORQUE, HalfSpace: _HALF_SPACE,
          SphereHalfSpace: _SPHERES, SphereBox: _BOX}
_SURFACES = (HalfSpace, SphereHalfSpace, SphereBox)  # the kinds that read recorded points
FUSED_KINDS = tuple(_KINDS)  # the constraint classes fused (exactly these: a subclass may change them)
# rows of the constant table, each (n,): limits and the law's sublevel slopes (JointPD.joint_offset_slope,
# speed_slope, the slope of torque_bound)
_UPPER, _LOWER, _QD_MAX, _TAU_MAX, _RANGE_SLOPE, _SPEED_SLOPE, _TORQUE_SLOPE = range(7)


@chain_kernel.exact_jit
def _box_parts(x, y, z, centre, axes, half):  # pragma: no cover - compiled
    """``constraints.box.box_signed_distance``'s two parts for the point ``(x, y, z)``, its operations in its
    order: the squared distance outside the box (0 inside) and the largest ``d_j`` (negative inside)."""
    x, y, z = x - centre[0], y - centre[1], z - centre[2]
    d0 = abs(x * axes[0, 0] + y * axes[0, 1] + z * axes[0, 2]) - half[0]
    d1 = abs(x * axes[1, 0] + y * axes[1, 1] + z * axes[1, 2]) - half[1]
    d2 = abs(x * axes[2, 0] + y * axes[2, 1] + z * axes[2, 2]) - half[2]
    e0 = d0 if d0 > 0.0 else 0.0
    e1 = d1 if d1 > 0.0 else 0.0
    e2 = d2 if d2 > 0.0 else 0.0
    largest = d0 if d0 > d1 else d1
    largest = largest if largest > d2 else d2
    return e0 * e0 + e1 * e1 + e2 * e2, largest


@chain_kernel.exact_jit
def _box_distance(x, y, z, centre, axes, half):  # pragma: no cover - compiled
    """``constraints.box.box_signed_distance`` of the point ``(x, y, z)``."""
    squared, largest = _box_parts(x, y, z, centre, axes, half)
    return np.sqrt(squared) + (largest if largest < 0.0 else 0.0)


@chain_kernel.exact_jit
def _candidates(kinds, scales, extremes, v, gravity_v, table, block, point_index, point_radius,
                point_slope, surface_first, surface_unit, surface_offset, surface_centre, surface_axes,
                surface_half, positions_v, energy, terminal, bounds, out, bound_offset,
                bound_slope):  # pragma: no cover - compiled
    """Fill ``out`` with ``trajectory_margin``'s candidates (per constraint: along the trajectory, then the
    terminal closure ``offset + slope sqrt(energy)`` when ``terminal``), NaN read as ``-inf``; with
    ``bounds``, fill ``bound_offset`` and ``bound_slope`` with every component's :class:`SublevelBound`,
    constraint by constraint. Return the index of the first smallest candidate.

    Surface ``s`` (the ``s``-th HalfSpace, SphereHalfSpace or SphereBox of the list) owns points
    ``surface_first[s] .. surface_first[s + 1] - 1``: point ``p`` is ``block[:, point_index[p]]`` in the
    prediction, at ``positions_v[p]`` at ``v``, with radius ``point_radius[p]`` and the law's displacement
    slope ``point_slope[p]``; a plane has ``surface_unit[s]`` and ``surface_offset[s]``, a box
    ``surface_centre[s]``, ``surface_axes[s]`` and ``surface_half[s]``."""
    n = v.shape[0]
    e = 0.0 if 0.0 > energy else energy  # Python's max(energy, 0.0), NaN kept
    root = np.sqrt(e)
    sublevel = terminal or bounds
    k = 0  # next candidate
    t = 0  # next bound component
    surface = 0
    for c in range(kinds.shape[0]):
        kind = kinds[c]
        scale = scales[c]
        if kind == _RANGE:
            for i in range(n):
                out[k + i] = -((extremes[1, i] - table[_UPPER, i]) / scale)
                out[k + n + i] = -((table[_LOWER, i] - extremes[0, i]) / scale)
            k += 2 * n
            if sublevel:
                for i in range(n):
                    upper = (v[i] - table[_UPPER, i]) / scale
                    lower = (table[_LOWER, i] - v[i]) / scale
                    slope = table[_RANGE_SLOPE, i] / scale
                    if bounds:
                        bound_offset[t + i], bound_offset[t + n + i] = upper, lower
                        bound_slope[t + i], bound_slope[t + n + i] = slope, slope
                    if terminal:
                        out[k + i] = -(upper + slope * root)
                        out[k + n + i] = -(lower + slope * root)
                t += 2 * n
                if terminal:
                    k += 2 * n
        elif kind == _SPEED:
            for i in range(n):
                out[k + i] = -(max(extremes[1, n + i], -extremes[0, n + i]) / table[_QD_MAX, i] - 1.0)
            k += n
            if sublevel:
                for i in range(n):
                    slope = table[_SPEED_SLOPE, i] / table[_QD_MAX, i]
                    if bounds:
                        bound_offset[t + i], bound_slope[t + i] = -1.0, slope
                    if terminal:
                        out[k + i] = -(-1.0 + slope * root)
                t += n
                if terminal:
                    k += n
        elif kind == _TORQUE:
            for i in range(n):
                out[k + i] = -(max(extremes[1, 2 * n + i], -extremes[0, 2 * n + i]) / table[_TAU_MAX, i] - 1.0)
            k += n
            if sublevel:
                for i in range(n):
                    offset = abs(gravity_v[i]) / table[_TAU_MAX, i] - 1.0
                    slope = table[_TORQUE_SLOPE, i] / table[_TAU_MAX, i]
                    if bounds:
                        bound_offset[t + i], bound_slope[t + i] = offset, slope
                    if terminal:
                        out[k + i] = -(offset + slope * root)
                t += n
                if terminal:
                    k += n
        else:  # a surface: its points' largest values along the trajectory, then their sublevel terms
            first, last = surface_first[surface], surface_first[surface + 1]
            m = last - first
            centre, axes, half = surface_centre[surface], surface_axes[surface], surface_half[surface]
            u0, u1, u2 = surface_unit[surface, 0], surface_unit[surface, 1], surface_unit[surface, 2]
            plane = surface_offset[surface]
            if kind == _BOX:  # the largest (r - sd) / scale over the samples, as SphereBox.values
                # (r - sd) / scale falls with sd and sqrt rises with its argument (both rounded monotonically),
                # so the largest value is the one at the smallest sd: outside the box the smallest squared
                # distance, one sqrt; inside (sd < 0 <= any outside sd) the largest d_j, the deepest
                for p in range(first, last):
                    column = point_index[p]
                    nearest_outside, deepest_inside = np.inf, np.inf
                    for sample in range(block.shape[0]):
                        squared, largest = _box_parts(block[sample, column, 0], block[sample, column, 1],
                                                      block[sample, column, 2], centre, axes, half)
                        if squared > 0.0:
                            if squared < nearest_outside:
                                nearest_outside = squared
                        elif largest < deepest_inside:
                            deepest_inside = largest
                    if deepest_inside < np.inf:
                        distance = deepest_inside if deepest_inside < 0.0 else 0.0
                    else:
                        distance = np.sqrt(nearest_outside)
                    out[k + p - first] = -((point_radius[p] - distance) / scale)
            else:  # a plane: the projections (x u0 + y u1) + z u2 of constraints.project
                for p in range(first, last):  # sample by sample (the block's memory order), the largest in out
                    column = point_index[p]
                    out[k + p - first] = block[0, column, 0] * u0 + block[0, column, 1] * u1 + block[0, column, 2] * u2
                for sample in range(1, block.shape[0]):
                    for p in range(first, last):
                        column = point_index[p]
                        value = block[sample, column, 0] * u0 + block[sample, column, 1] * u1 + block[sample, column, 2] * u2
                        if value > out[k + p - first]:
                            out[k + p - first] = value
                for p in range(first, last):
                    along = out[k + p - first]
                    if kind == _HALF_SPACE:
                        out[k + p - first] = -((along - plane) / scale)
                    else:
                        out[k + p - first] = -((along + point_radius[p] - plane) / scale)
            k += m
            if sublevel:
                for p in range(first, last):
                    if kind == _BOX:
                        distance = _box_distance(positions_v[p, 0], positions_v[p, 1], positions_v[p, 2], centre, axes, half)
                        offset = (point_radius[p] - distance) / scale
                    else:
                        at_v = positions_v[p, 0] * u0 + positions_v[p, 1] * u1 + positions_v[p, 2] * u2
                        if kind == _HALF_SPACE:
                            offset = (at_v - plane) / scale
                        else:
                            offset = (at_v + point_radius[p] - plane) / scale
                    slope = point_slope[p] / scale
                    if bounds:
                        bound_offset[t + p - first], bound_slope[t + p - first] = offset, slope
                    if terminal:
                        out[k + p - first] = -(offset + slope * root)
                t += m
                if terminal:
                    k += m
            surface += 1
    best = 0
    for i in range(k):
        if np.isnan(out[i]):
            out[i] = -np.inf
        if out[i] < out[best]:
            best = i
    return best


class FusedMargin:
    """``trajectory_margin(robot, law, constraints, ...)`` for one fixed ``constraints`` list, fused.

    Build it for a supported list (module docstring; :func:`cerg_gym.backends.make_margin` checks). Calling it
    returns the :class:`Margin`, or ``None`` for a non-finite prediction (take
    ``trajectory_margin``'s per-sample path then).
    """

    def __init__(self, robot: RobotModel, law: JointPD, constraints: Sequence[Constraint]) -> None:
        self.robot, self.law, self.constraints = robot, law, tuple(constraints)
        n = robot.n
        table = np.zeros((7, n))
        table[_UPPER], table[_LOWER] = robot.q_upper, robot.q_lower
        table[_QD_MAX], table[_TAU_MAX] = robot.qd_max, robot.tau_max
        # the law's slopes, the very arrays its readable bounds use
        table[_RANGE_SLOPE], table[_SPEED_SLOPE] = law.joint_offset_slope(robot), law.speed_slope(robot)
        uses_torque = any(type(c) is JointTorque for c in self.constraints)
        if uses_torque:
            table[_TORQUE_SLOPE] = law.torque_bound(robot, np.zeros(n))[1]
        self._uses_torque = uses_torque
        self._table = table
        self._kinds = np.array([_KINDS[type(c)] for c in self.constraints], dtype=np.int64)
        self._scales = np.array([getattr(c, "scale", 1.0) for c in self.constraints], dtype=float)
        # the surfaces' points, surface by surface, with the constants of their terms
        surfaces = [c for c in self.constraints if type(c) in _SURFACES]
        points, radii, slopes, first = [], [], [], [0]
        for surface in surfaces:
            points.extend(surface.points)
            radii.extend((0.0,) if type(surface) is HalfSpace else surface.radii)
            slopes.extend(law.point_offset_slopes(robot, surface.points))  # as the surface's sublevel forms them
            first.append(len(points))
        self._surface_points = tuple(points)
        # at v, as the readable terms place them: a HalfSpace's point by position(), spheres by positions()
        self._single_rows = tuple((first[i], s.point) for i, s in enumerate(surfaces) if type(s) is HalfSpace)
        sphere_rows = [row for i, s in enumerate(surfaces) if type(s) is not HalfSpace
                       for row in range(first[i], first[i + 1])]
        self._sphere_rows = np.array(sphere_rows, dtype=np.int64)
        self._sphere_layout = robot.point_layout([points[row] for row in sphere_rows]) if sphere_rows else None
        self._point_radius = np.array(radii, dtype=float)
        self._point_slope = np.array(slopes, dtype=float)
        self._surface_first = np.array(first, dtype=np.int64)
        planes = [type(s) is not SphereBox for s in surfaces]
        self._surface_unit = np.array([s.normal if plane else (0.0, 0.0, 0.0) for s, plane in zip(surfaces, planes)],
                                      dtype=float).reshape(len(surfaces), 3)
        self._surface_offset = np.array([s.offset if plane else 0.0 for s, plane in zip(surfaces, planes)], dtype=float)
        self._surface_centre = np.array([(0.0, 0.0, 0.0) if plane else s.centre for s, plane in zip(surfaces, planes)],
                                        dtype=float).reshape(len(surfaces), 3)
        self._surface_axes = np.array([np.zeros((3, 3)) if plane else s.axes for s, plane in zip(surfaces, planes)],
                                      dtype=float).reshape(len(surfaces), 3, 3)
        self._surface_half = np.array([(0.0, 0.0, 0.0) if plane else s.half_extents for s, plane in zip(surfaces, planes)],
                                      dtype=float).reshape(len(surfaces), 3)
        self._own_index = np.arange(len(points), dtype=np.int64)
        self._block_keys: tuple | None = None  # the last prediction's point order, and where ours sit in it
        self._block_index = self._own_index
        labels, at_terminal = [], []
        for constraint in self.constraints:
            names = constraint.labels(robot)
            labels.append(names), at_terminal.append((False,) * len(names))
            labels.append(names), at_terminal.append((True,) * len(names))
        self._labels_with_terminal = tuple(sum(labels, ()))
        self._terminal_flags = tuple(sum(at_terminal, ()))
        self._labels_without = tuple(sum(labels[::2], ()))
        self.labels = self._labels_without  # one per component, the order of a SublevelBound
        self._count = len(self._labels_with_terminal)
        self._zeros = np.zeros(n)
        self._no_positions = np.zeros((len(self._surface_points), 3))  # read only with the sublevel bound
        self._no_block = np.zeros((1, 0, 3))
        self._no_bound = np.zeros(0)

    def __call__(self, trajectory: Trajectory, v: np.ndarray, terminal_energy: float | None, kappa: float,
                 bound: bool = False) -> tuple[Margin, SublevelBound | None] | None:
        """``trajectory_margin(robot, law, constraints, trajectory, v, terminal_energy, kappa)`` and, with
        ``bound``, the components' :class:`SublevelBound` at ``v`` (``sublevel_bounds``; else ``None``);
        ``None`` when the trajectory is not finite."""
        if not trajectory.extremes.finite:
            return None
        out, index, sublevel = self.candidates(trajectory, v, terminal_energy, bound)
        if terminal_energy is not None:
            margin = Margin(kappa * float(out[index]), self._labels_with_terminal[index], self._terminal_flags[index])
        else:
            margin = Margin(kappa * float(out[index]), self._labels_without[index], False)
        return margin, sublevel

    def candidates(self, trajectory: Trajectory, v: np.ndarray, terminal_energy: float | None,
                   bound: bool = False) -> tuple[np.ndarray, int, SublevelBound | None]:
        """Every candidate of a finite trajectory, minus each component's largest value, then ``-terminal``, constraint by constraint
        (NaN as ``-inf``), the index of the first smallest, and with ``bound`` the components'
        :class:`SublevelBound` at ``v``."""
        extremes = trajectory.extremes
        packed = extremes.packed
        if packed is None:
            packed = np.array([np.concatenate([extremes.q_min, extremes.qd_min, extremes.u_min]),
                               np.concatenate([extremes.q_max, extremes.qd_max, extremes.u_max])])
        block, index_in_block = self._points_of(trajectory)
        return self.candidates_of(packed, block, index_in_block, v, terminal_energy, bound)

    def block_index(self, point_index: Mapping[PointRef, int]) -> np.ndarray:
        """Where the surfaces' points sit in a block of positions laid out by ``point_index`` (each point's
        column), for :meth:`candidates_of`; ``KeyError`` for a point the block lacks."""
        return np.array([point_index[point] for point in self._surface_points], dtype=np.int64)

    def candidates_of(self, packed: np.ndarray, block: np.ndarray, index_in_block: np.ndarray, v: np.ndarray,
                      terminal_energy: float | None = None,
                      bound: bool = False) -> tuple[np.ndarray, int, SublevelBound | None]:
        """:meth:`candidates` of samples given by their extremes ``packed`` (2, 3n: the minima, then the
        maxima of ``q``, ``qd``, ``u``) and their positions ``block`` (k, P, 3) holding the surfaces'
        points at ``index_in_block`` (:meth:`block_index`): for a caller that has them without a
        :class:`Trajectory` (the env's measurement of the plant)."""
        robot = self.robot
        terminal = terminal_energy is not None
        sublevel = terminal or bound
        if not self._surface_points:
            block, index_in_block = self._no_block, self._own_index
        positions_v = self._no_positions
        if sublevel and self._surface_points:
            positions_v = np.empty_like(self._no_positions)
            for row, point in self._single_rows:
                positions_v[row] = robot.position(v, point)
            if self._sphere_layout is not None:
                positions_v[self._sphere_rows] = robot.positions(v, self._sphere_layout)
        gravity_v = robot.gravity(v) if self._uses_torque and sublevel else self._zeros
        out = np.empty(self._count)
        offsets = np.empty(len(self.labels)) if bound else self._no_bound
        slopes = np.empty(len(self.labels)) if bound else self._no_bound
        index = _candidates(self._kinds, self._scales, packed, v, gravity_v, self._table, block,
                            index_in_block, self._point_radius, self._point_slope, self._surface_first,
                            self._surface_unit, self._surface_offset, self._surface_centre, self._surface_axes,
                            self._surface_half, positions_v,
                            float(terminal_energy) if terminal else 0.0, terminal, bound, out, offsets, slopes)
        return (out if terminal else out[: len(self._labels_without)]), int(index), (
            SublevelBound(offsets, slopes) if bound else None)

    def _points_of(self, trajectory: Trajectory) -> tuple[np.ndarray, np.ndarray]:
        """The recorded positions (N + 1, P, 3) holding the surfaces' points, and each point's index in it:
        the predictor's own block where it has one (no copy), else the points stacked."""
        if not self._surface_points:
            return self._no_block, self._own_index
        block = trajectory.point_block
        if block is None:
            return np.stack([trajectory.points[point] for point in self._surface_points], axis=1), self._own_index
        keys = tuple(trajectory.points)  # a predictor keeps one order: compared by identity, then cached
        if keys != self._block_keys:
            where = {point: i for i, point in enumerate(keys)}
            self._block_index = np.array([where[point] for point in self._surface_points], dtype=np.int64)
            self._block_keys = keys
        return block, self._block_index
