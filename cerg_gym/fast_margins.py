"""``trajectory_margin`` for one fixed constraint list under the JointPD law, in one compiled call (DESIGN §5).

On a finite prediction every candidate of ``trajectory_margin`` is a closed-form function of a few
numbers: the per-joint extremes of ``q``, ``qd``, ``u`` (recorded by the predictor), each half-space's
maximum, the terminal energy ``V(x_N, v)``, ``v``, ``g(v)`` and each surface's ``s(v)``. A governor ticks
with the same constraints thousands of times, so :class:`FusedMargin` takes the constants of its list
once (limits, gains, the sums inside the law's bounds) and evaluates every candidate and the ``argmin``
in one numba call, instead of a few dozen small numpy calls per constraint.

It is the same computation, not an approximation: each value is formed by the same IEEE operations in
the same order as ``Constraint.maxima`` / ``Constraint.terminal`` with ``JointPD``'s bounds (no fast-math,
no FMA), and the half-space maxima, ``g(v)`` and ``s(v)`` are those methods' own numpy and Pinocchio
calls. So the :class:`~cerg_gym.margins.Margin` equals ``trajectory_margin``'s bit for bit
(``tests/test_speed_paths.py``). A non-finite prediction is not fused: the caller takes the per-sample
path, where a non-finite value counts as the worst violation.

Supported: the law exactly :class:`~cerg_gym.controllers.JointPD`; constraints exactly
:class:`JointRange`, :class:`JointSpeed`, :class:`JointTorque`, :class:`HalfSpace`. Anything else gives
``FusedMargin.build(...) is None`` and the readable path.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from cerg_gym import chain_kernel
from cerg_gym.constraints import Constraint, HalfSpace, JointRange, JointSpeed, JointTorque
from cerg_gym.controllers import ControllerLaw, JointPD
from cerg_gym.margins import Margin
from cerg_gym.prediction import Trajectory
from cerg_gym.robot import RobotModel

_RANGE, _SPEED, _TORQUE, _HALF_SPACE = 0, 1, 2, 3
_KINDS = {JointRange: _RANGE, JointSpeed: _SPEED, JointTorque: _TORQUE, HalfSpace: _HALF_SPACE}
# rows of the constant table, each (n,)
_UPPER, _LOWER, _QD_MAX, _TAU_MAX, _KP, _PD_GAIN, _INVERSE_MASS, _GRAVITY_LIPSCHITZ, _GRAVITY_BOUND = range(9)


def _exact_jit(function):
    if not chain_kernel.AVAILABLE:
        return function
    # no fast-math flags at all: every value must be the numpy expression's, bit for bit
    return chain_kernel.numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(function)


@_exact_jit
def _candidates(kinds, scales, extremes, v, gravity_v, table, kp_min, surface_maxima, surface_distances,
                surface_reach, energy, terminal, out):  # pragma: no cover - compiled
    """Fill ``out`` with ``trajectory_margin``'s candidates (per constraint: along the trajectory, then the
    terminal closure when ``terminal``), NaN read as ``-inf``; return the index of the first smallest."""
    n = v.shape[0]
    e = 0.0 if 0.0 > energy else energy  # Python's max(energy, 0.0), NaN kept
    two_e = 2.0 * e
    k = 0
    surface = 0
    for c in range(kinds.shape[0]):
        kind = kinds[c]
        scale = scales[c]
        if kind == _RANGE:
            for i in range(n):
                out[k + i] = -((extremes[1, i] - table[_UPPER, i]) / scale)
                out[k + n + i] = -((table[_LOWER, i] - extremes[0, i]) / scale)
            k += 2 * n
            if terminal:
                for i in range(n):
                    offset = np.sqrt(two_e / table[_KP, i]) / scale
                    out[k + i] = -((v[i] - table[_UPPER, i]) / scale + offset)
                    out[k + n + i] = -((table[_LOWER, i] - v[i]) / scale + offset)
                k += 2 * n
        elif kind == _SPEED:
            for i in range(n):
                out[k + i] = -(max(extremes[1, n + i], -extremes[0, n + i]) / table[_QD_MAX, i] - 1.0)
            k += n
            if terminal:
                for i in range(n):
                    out[k + i] = -(np.sqrt(two_e * table[_INVERSE_MASS, i]) / table[_QD_MAX, i] - 1.0)
                k += n
        elif kind == _TORQUE:
            for i in range(n):
                out[k + i] = -(max(extremes[1, 2 * n + i], -extremes[0, 2 * n + i]) / table[_TAU_MAX, i] - 1.0)
            k += n
            if terminal:
                offset_norm = np.sqrt(two_e / kp_min)
                for i in range(n):
                    pd = np.sqrt(two_e * table[_PD_GAIN, i])
                    gravity = min(abs(gravity_v[i]) + table[_GRAVITY_LIPSCHITZ, i] * offset_norm, table[_GRAVITY_BOUND, i])
                    out[k + i] = -((pd + gravity) / table[_TAU_MAX, i] - 1.0)
                k += n
        else:
            out[k] = -surface_maxima[surface]
            k += 1
            if terminal:
                bound = np.sqrt(two_e * surface_reach[surface])
                out[k] = -((surface_distances[surface] + bound) / scale)
                k += 1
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

    Build with :meth:`build` (``None`` when the law or a constraint is not supported, see the module).
    Calling it returns the :class:`Margin`, or ``None`` for a non-finite prediction (take
    ``trajectory_margin``'s per-sample path then).
    """

    def __init__(self, robot: RobotModel, law: JointPD, constraints: Sequence[Constraint]) -> None:
        self.robot, self.law, self.constraints = robot, law, tuple(constraints)
        n = robot.n
        kp, kd = (np.broadcast_to(gain, (n,)) for gain in law.gains(robot))
        table = np.zeros((9, n))
        table[_UPPER], table[_LOWER], table[_KP] = robot.q_upper, robot.q_lower, kp
        table[_QD_MAX], table[_TAU_MAX] = robot.qd_max, robot.tau_max
        # the sums inside JointPD's bounds, formed as the law forms them
        table[_PD_GAIN] = law.gains(robot)[0] + law.gains(robot)[1] ** 2 * robot.inverse_mass_bound
        table[_INVERSE_MASS] = robot.inverse_mass_bound
        uses_torque = any(type(c) is JointTorque for c in self.constraints)
        if uses_torque:
            table[_GRAVITY_LIPSCHITZ], table[_GRAVITY_BOUND] = robot.gravity_lipschitz, robot.gravity_bound
        self._uses_torque = uses_torque
        self._table = table
        self._kp_min = float(np.min(law.gains(robot)[0]))
        self._kinds = np.array([_KINDS[type(c)] for c in self.constraints], dtype=np.int64)
        self._scales = np.array([getattr(c, "scale", 1.0) for c in self.constraints], dtype=float)
        self._surfaces = tuple(c for c in self.constraints if type(c) is HalfSpace)
        kp_law = law.gains(robot)[0]
        self._surface_reach = np.array([np.sum(robot.point_reach(s.point) ** 2 / kp_law) for s in self._surfaces])
        labels, at_terminal = [], []
        for constraint in self.constraints:
            names = constraint.labels(robot)
            labels.append(names), at_terminal.append((False,) * len(names))
            labels.append(names), at_terminal.append((True,) * len(names))
        self._labels_with_terminal = tuple(sum(labels, ()))
        self._terminal_flags = tuple(sum(at_terminal, ()))
        self._labels_without = tuple(sum(labels[::2], ()))
        self._count = len(self._labels_with_terminal)
        self._zeros = np.zeros(n)

    @classmethod
    def build(cls, robot: RobotModel, law: ControllerLaw, constraints: Sequence[Constraint]) -> FusedMargin | None:
        """The fused margin of ``constraints``, or ``None`` when it does not apply (empty list, another law
        or constraint type, or no numba)."""
        if not chain_kernel.AVAILABLE or type(law) is not JointPD or not constraints:
            return None
        if any(type(c) not in _KINDS for c in constraints):
            return None
        return cls(robot, law, constraints)

    def __call__(self, trajectory: Trajectory, v: np.ndarray, terminal_energy: float | None,
                 kappa: float) -> Margin | None:
        """``trajectory_margin(robot, law, constraints, trajectory, v, terminal_energy, kappa)``, or
        ``None`` when the trajectory is not finite."""
        if not trajectory.extremes.finite:
            return None
        out, index = self.candidates(trajectory, v, terminal_energy)
        if terminal_energy is not None:
            return Margin(kappa * float(out[index]), self._labels_with_terminal[index], self._terminal_flags[index])
        return Margin(kappa * float(out[index]), self._labels_without[index], False)

    def candidates(self, trajectory: Trajectory, v: np.ndarray, terminal_energy: float | None) -> tuple[np.ndarray, int]:
        """Every candidate of a finite trajectory, ``-maxima`` then ``-terminal`` constraint by constraint
        (NaN as ``-inf``), and the index of the first smallest."""
        extremes = trajectory.extremes
        packed = extremes.packed
        if packed is None:
            packed = np.array([np.concatenate([extremes.q_min, extremes.qd_min, extremes.u_min]),
                               np.concatenate([extremes.q_max, extremes.qd_max, extremes.u_max])])
        robot = self.robot
        terminal = terminal_energy is not None
        surfaces = self._surfaces
        maxima = np.array([float(s.maxima(robot, trajectory)[0]) for s in surfaces]) if surfaces else self._zeros[:0]
        distances = (np.array([s.distance(robot, v) for s in surfaces]) if surfaces and terminal
                     else self._zeros[: len(surfaces)])
        gravity_v = robot.gravity(v) if self._uses_torque and terminal else self._zeros
        out = np.empty(self._count)
        index = _candidates(self._kinds, self._scales, packed, v, gravity_v, self._table, self._kp_min, maxima,
                            distances, self._surface_reach, float(terminal_energy) if terminal else 0.0, terminal, out)
        return (out if terminal else out[: len(self._labels_without)]), int(index)
