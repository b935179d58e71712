"""``JointSpeed``: the joints below their speed limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cerg_gym.compiled import exact_jit
from cerg_gym.constraints.base import CompiledTerm, Constraint, SublevelBound


@exact_jit
def _reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
            bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """:class:`~cerg_gym.constraints.base.CompiledTerm`'s function of :class:`JointSpeed`. ``constants``: the
    ``n`` speed limits [rad/s], then the law's ``n`` speed slopes [rad/s/sqrt(J)]."""
    n = constants.shape[0] // 2
    for i in range(n):
        out[k + i] = -(max(extremes[1, n + i], -extremes[0, n + i]) / constants[i] - 1.0)
    if sublevel:
        for i in range(n):
            bound_offset[t + i], bound_slope[t + i] = -1.0, constants[n + i] / constants[i]


@dataclass(frozen=True)
class JointSpeed(Constraint):
    """``|qd_i| <= qd_max_i``; components ``|qd_i| / qd_max_i - 1``."""

    name: str = "joint_speed"

    def labels(self, robot):
        return tuple(f"{self.name}[{j}]" for j in robot.joint_names)

    def values(self, robot, trajectory):
        return np.abs(trajectory.qd) / robot.qd_max - 1.0

    def steady_state(self, robot, v):
        return np.full(robot.n, -1.0)

    def repulsion(self, robot, v):
        # the steady state never approaches a speed limit: no repulsion
        return np.zeros((robot.n, robot.n))

    def sublevel(self, robot, law, v):
        return SublevelBound(np.full(robot.n, -1.0), law.speed_slope(robot) / robot.qd_max)

    def compiled(self, robot, law):
        return CompiledTerm(_reduce, np.concatenate([robot.qd_max, law.speed_slope(robot)]))
