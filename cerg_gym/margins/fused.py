"""``trajectory_margin`` for one fixed constraint list, in compiled code: each constraint by its own compiled
form (docs/design.md §7, "Adding a constraint").

On a finite prediction every candidate of ``trajectory_margin`` is a closed-form function of a few
numbers: the per-joint extremes of ``q``, ``qd``, ``u`` (recorded by the predictor), the recorded
positions of the constraints' points, the terminal energy ``V(x_N, v)``, ``v``, the law's torque bound at
``v`` and the points' positions at ``v``. A governor ticks with the same constraints thousands of times, so
:class:`FusedMargin` takes each constraint's :class:`~cerg_gym.constraints.base.CompiledTerm` once (its
constants: limits, the law's sublevel slopes, where its points sit in the prediction) and calls the terms'
compiled functions in the list's order, then finds the ``argmin`` in one more compiled call, instead of a
few dozen small numpy calls per constraint: a whole-arm sentinel's 20-30 spheres cost one pass over the
recorded points, not a numpy call each. This module knows no constraint kind: a new constraint brings its
compiled form in its own file (``CompiledTerm``), and :mod:`cerg_gym.registry` decides whether a list is
fused.

It is the same computation, not an approximation: each value is formed by the same IEEE operations in
the same order as the readable path (``Constraint.values`` reduced to their largest over the samples,
``Constraint.sublevel``; no fast-math, no FMA), and the law's torque bound and the positions at ``v`` are
the readable methods' own calls (``RobotModel.positions`` forms each sphere's centre alike however the
points are grouped, so every grouped point is placed in one call). So the
:class:`~cerg_gym.margins.Margin` equals ``trajectory_margin``'s bit for bit (``tests/test_speed_paths.py``).
A non-finite prediction is not fused: the caller takes the per-sample path, where a non-finite value counts
as the worst violation.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from cerg_gym.compiled import exact_jit
from cerg_gym.constraints import Constraint, SublevelBound
from cerg_gym.controllers import GovernedLaw
from cerg_gym.margins.dsm import Margin
from cerg_gym.prediction import Trajectory
from cerg_gym.robot import PointRef, RobotModel


class _ValuesOnly:
    """The law of a :class:`FusedMargin` built for the values along samples alone (``law=None``): every
    sublevel slope NaN, so that a terminal closure or a bound would show as NaN, not as a number (it refuses
    them anyway)."""

    @staticmethod
    def joint_offset_slope(robot):
        return np.full(robot.n, np.nan)

    speed_slope = joint_offset_slope

    @staticmethod
    def point_offset_slopes(robot, points):
        return np.full(len(points), np.nan)

    @staticmethod
    def torque_bound(robot, v):
        return np.full(robot.n, np.nan), np.full(robot.n, np.nan)

    @staticmethod
    def torque_bound_knee(robot):
        return None


@exact_jit
def _finish(out, terminal, terminal_index, bound_offset, bound_slope, knee, slope_after,
            root):  # pragma: no cover - compiled
    """With ``terminal``, the terminal candidates ``out[terminal_index[j]] = -(offset_j + slope_j min(root,
    knee_j) + slope_after_j max(root - knee_j, 0))`` (``SublevelBound.at``; ``knee_j = inf``, ``slope_after_j =
    0`` where no slope changes: the affine bound, the same number); then the index of the first smallest of
    ``out``, NaN read (and written) as ``-inf``."""
    if terminal:
        for j in range(terminal_index.shape[0]):
            out[terminal_index[j]] = -(bound_offset[j] + bound_slope[j] * min(root, knee[j])
                                       + slope_after[j] * max(root - knee[j], 0.0))
    best = 0
    for i in range(out.shape[0]):
        if np.isnan(out[i]):
            out[i] = -np.inf
        if out[i] < out[best]:
            best = i
    return best


class FusedMargin:
    """``trajectory_margin(robot, law, constraints, ...)`` for one fixed ``constraints`` list, fused.

    Build it for a list whose every constraint has a compiled form (:func:`cerg_gym.registry.margin_path`
    checks). Calling it returns the :class:`Margin`, or ``None`` for a non-finite prediction (take
    ``trajectory_margin``'s per-sample path then). With ``law=None`` it reduces the values along samples
    alone (:meth:`candidates_of` without a terminal energy or a bound: a measurement, which no law enters).
    """

    def __init__(self, robot: RobotModel, law: GovernedLaw | None, constraints: Sequence[Constraint]) -> None:
        self.robot, self.law, self.constraints = robot, law, tuple(constraints)
        terms = []
        for constraint in self.constraints:
            term = constraint.compiled(robot, _ValuesOnly if law is None else law)
            if term is None:
                raise TypeError(f"{constraint!r} has no compiled form: cerg_gym.registry.margin_path chooses the "
                                "readable path for it")
            terms.append(term)
        points, firsts = [], []
        for term in terms:
            firsts.append(len(points))
            points.extend(term.points)
        # where each term writes, constraint by constraint: its m candidates along the samples, then (with the
        # terminal closure) its m terminal candidates, and its m bound components
        counts = [len(constraint.labels(robot)) for constraint in self.constraints]
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        self._calls = tuple((term.function, term.constants, first, int(2 * start), int(start))
                            for term, first, start in zip(terms, firsts, starts))
        self._terminal_index = np.array([2 * start + count + p for start, count in zip(starts, counts)
                                         for p in range(count)], dtype=np.int64)
        self._surface_points = tuple(points)
        # the components' knees (SublevelBound.knee), constants of the law: inf and 0 where none
        knees = [term.bound_knees or (np.full(count, np.inf), np.zeros(count)) for term, count in zip(terms, counts)]
        self._knee = np.concatenate([np.zeros(0), *(k[0] for k in knees)])
        self._slope_after = np.concatenate([np.zeros(0), *(k[1] for k in knees)])
        self._has_knees = any(term.bound_knees is not None for term in terms)
        self._uses_torque = any(term.reads_torque_offset for term in terms)
        # at v, as the readable terms place them: a lone point by position(), the others by one positions()
        self._single_rows = tuple((first + i, point) for term, first in zip(terms, firsts) if term.placed_alone
                                  for i, point in enumerate(term.points))
        grouped = [first + i for term, first in zip(terms, firsts) if not term.placed_alone
                   for i in range(len(term.points))]
        self._sphere_rows = np.array(grouped, dtype=np.int64)
        self._sphere_layout = robot.point_layout([points[row] for row in grouped]) if grouped else None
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
        self._zeros = np.zeros(robot.n)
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
        if sublevel and self.law is None:
            raise TypeError("a FusedMargin built without a law reduces the values along samples only")
        if not self._surface_points:
            block, index_in_block = self._no_block, self._own_index
        positions_v = self._no_positions
        if sublevel and self._surface_points:
            positions_v = np.empty_like(self._no_positions)
            for row, point in self._single_rows:
                positions_v[row] = robot.position(v, point)
            if self._sphere_layout is not None:
                positions_v[self._sphere_rows] = robot.positions(v, self._sphere_layout)
        torque_offset = self.law.torque_bound(robot, v)[0] if self._uses_torque and sublevel else self._zeros
        energy = float(terminal_energy) if terminal else 0.0
        root = 0.0 if 0.0 > energy else math.sqrt(energy)  # of Python's max(E, 0.0): NaN kept
        out = np.empty(self._count if terminal else len(self._labels_without))
        offsets = np.empty(len(self.labels)) if sublevel else self._no_bound
        slopes = np.empty(len(self.labels)) if sublevel else self._no_bound
        for function, constants, first, k_terminal, k in self._calls:
            function(constants, first, v, packed, block, index_in_block, positions_v, torque_offset, sublevel,
                     out, k_terminal if terminal else k, offsets, slopes, k)
        index = _finish(out, terminal, self._terminal_index, offsets, slopes, self._knee, self._slope_after, root)
        if not bound:
            return out, int(index), None
        knees = (self._knee, self._slope_after) if self._has_knees else ()
        return out, int(index), SublevelBound(offsets, slopes, *knees)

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
