"""PROTOTYPE (design study, not the project's code): ``SelfClearance``, pairs of robot bodies (each a set of
spheres) kept ``clearance`` apart. Component k (one per body pair): ``c_k = (clearance - D_k(q)) / scale``,
``D_k = min over its sphere pairs (i, j) of |p_i - p_j| - (r_i + r_j)``."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cerg_gym.compiled import exact_jit
from cerg_gym.constraints.base import CompiledTerm, Constraint, SublevelBound, unit_rows
from cerg_gym.prediction.base import stacked_points


@exact_jit
def _reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
            bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """constants: clearance, scale, m, T (sphere pairs), starts (m + 1), i (T), j (T), rr = r_i + r_j (T),
    slopes (m) [m/sqrt(J)]. Per sphere pair the smallest squared distance over the samples, one sqrt, less rr
    (x -> sqrt(x) - rr rounds monotonically, so this is the readable per-sample minimum's minimum)."""
    clearance, scale = constants[0], constants[1]
    m, total = int(constants[2]), int(constants[3])
    starts, ii, jj, rr = 4, 4 + m + 1, 4 + m + 1 + total, 4 + m + 1 + 2 * total
    slopes = rr + total
    samples = block.shape[0]
    for c in range(m):
        nearest = np.inf
        for s in range(int(constants[starts + c]), int(constants[starts + c + 1])):
            a, b = columns[first + int(constants[ii + s])], columns[first + int(constants[jj + s])]
            smallest = np.inf
            for n in range(samples):
                dx = block[n, a, 0] - block[n, b, 0]
                dy = block[n, a, 1] - block[n, b, 1]
                dz = block[n, a, 2] - block[n, b, 2]
                squared = (dx * dx + dy * dy) + dz * dz
                if squared < smallest:
                    smallest = squared
            gap = np.sqrt(smallest) - constants[rr + s]
            if gap < nearest:
                nearest = gap
        out[k + c] = -((clearance - nearest) / scale)
    if sublevel:
        for c in range(m):
            nearest = np.inf
            for s in range(int(constants[starts + c]), int(constants[starts + c + 1])):
                a, b = first + int(constants[ii + s]), first + int(constants[jj + s])
                dx = positions_v[a, 0] - positions_v[b, 0]
                dy = positions_v[a, 1] - positions_v[b, 1]
                dz = positions_v[a, 2] - positions_v[b, 2]
                gap = np.sqrt((dx * dx + dy * dy) + dz * dz) - constants[rr + s]
                if gap < nearest:
                    nearest = gap
            bound_offset[t + c] = (clearance - nearest) / scale
            bound_slope[t + c] = constants[slopes + c] / scale


@dataclass(frozen=True)
class SelfClearance(Constraint):
    """pairs: ((label, spheres_a, spheres_b), ...), spheres as (PointRef, radius) on two bodies (or rigid
    groups) with a joint between them. pair_slopes: per pair, a bound [m/sqrt(J)] of |(p_i - p_j)(q) -
    (p_i - p_j)(v)| / sqrt(E) over every sphere pair of it (the law's; None: s_i + s_j, point_offset_slopes)."""

    pairs: tuple
    clearance: float = 0.01
    scale: float = 0.05
    name: str = "self"
    pair_slopes: tuple | None = None
    _points: tuple = field(init=False, repr=False, compare=False)
    _i: np.ndarray = field(init=False, repr=False, compare=False)
    _j: np.ndarray = field(init=False, repr=False, compare=False)
    _rr: np.ndarray = field(init=False, repr=False, compare=False)
    _starts: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        index, radius = {}, {}
        for _, a, b in self.pairs:
            for p, r in (*a, *b):
                index.setdefault(p, len(index)); radius[p] = r
        I, J, RR, starts = [], [], [], [0]
        for _, a, b in self.pairs:
            for pa, ra in a:
                for pb, rb in b:
                    I.append(index[pa]); J.append(index[pb]); RR.append(ra + rb)
            starts.append(len(I))
        object.__setattr__(self, "_points", tuple(index))
        for key, value in (("_i", np.array(I)), ("_j", np.array(J)), ("_rr", np.array(RR, dtype=float)),
                           ("_starts", np.array(starts))):
            object.__setattr__(self, key, value)

    @property
    def points(self):
        return self._points

    def labels(self, robot):
        return tuple(f"{self.name}[{label}]" for label, _, _ in self.pairs)

    def _gaps(self, positions):  # (..., P, 3) -> (..., T)
        d = positions[..., self._i, :] - positions[..., self._j, :]
        return np.sqrt((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]) - self._rr

    def _distances(self, positions):  # (..., P, 3) -> (..., m)
        gaps = self._gaps(positions)
        return np.stack([gaps[..., s:e].min(axis=-1) for s, e in zip(self._starts[:-1], self._starts[1:])], axis=-1)

    def values(self, robot, trajectory):
        return (self.clearance - self._distances(stacked_points(trajectory, self._points))) / self.scale

    def steady_state(self, robot, v):
        return (self.clearance - self._distances(robot.positions(v, self._points))) / self.scale

    def repulsion(self, robot, v):
        # the nearest sphere pair's gradient: d D / dv = n' (J_i - J_j), n = unit(p_i - p_j); the min-norm joint
        # motion that separates them along n, pinv(J_i - J_j) n, as the other sphere constraints map a direction
        positions = robot.positions(v, self._points)
        gaps = self._gaps(positions)
        rows = []
        for s, e in zip(self._starts[:-1], self._starts[1:]):
            w = s + int(np.argmin(gaps[s:e]))
            pi, pj = self._points[self._i[w]], self._points[self._j[w]]
            n = positions[self._i[w]] - positions[self._j[w]]
            n = n / max(np.linalg.norm(n), 1e-12)
            rows.append(np.linalg.pinv(robot.jacobian(v, pi) - robot.jacobian(v, pj)) @ n)
        return unit_rows(np.array(rows))

    def _slopes(self, robot, law):
        if self.pair_slopes is not None:
            return np.asarray(self.pair_slopes, dtype=float)
        s = law.point_offset_slopes(robot, self._points)
        return np.array([(s[self._i[a:b]] + s[self._j[a:b]]).max() for a, b in zip(self._starts[:-1], self._starts[1:])])

    def sublevel(self, robot, law, v):
        return SublevelBound(self.steady_state(robot, v), self._slopes(robot, law) / self.scale)

    def compiled(self, robot, law):
        m, total = len(self.pairs), len(self._i)
        constants = np.concatenate([[self.clearance, self.scale, m, total], self._starts, self._i, self._j, self._rr,
                                    self._slopes(robot, law)])
        return CompiledTerm(_reduce, constants, self._points)
