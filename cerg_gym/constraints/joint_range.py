"""``JointRange``: the joints within their limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cerg_gym.compiled import exact_jit
from cerg_gym.constraints.base import CompiledTerm, Constraint, SublevelBound
from cerg_gym.errors import ConfigError, ModelError


@exact_jit
def _reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
            bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """:class:`~cerg_gym.constraints.base.CompiledTerm`'s function of :class:`JointRange`. ``constants``: the
    ``n`` upper limits, the ``n`` lower limits [rad], the law's ``n`` joint offset slopes [rad/sqrt(J)], then
    ``scale`` [rad]."""
    n = (constants.shape[0] - 1) // 3
    scale = constants[3 * n]
    for i in range(n):
        out[k + i] = -((extremes[1, i] - constants[i]) / scale)
        out[k + n + i] = -((constants[n + i] - extremes[0, i]) / scale)
    if sublevel:
        for i in range(n):
            slope = constants[2 * n + i] / scale
            bound_offset[t + i] = (v[i] - constants[i]) / scale
            bound_offset[t + n + i] = (constants[n + i] - v[i]) / scale
            bound_slope[t + i], bound_slope[t + n + i] = slope, slope


@dataclass(frozen=True)
class JointRange(Constraint):
    """``q_lower <= q <= q_upper`` from the robot's limits; components are ``(q - q_upper) / scale`` for
    every joint, then ``(q_lower - q) / scale``. ``scale`` [rad] > 0."""

    scale: float = 1.0
    name: str = "joint_range"

    def __post_init__(self) -> None:
        if not self.scale > 0:
            raise ConfigError(f"JointRange scale must be > 0 [rad], got {self.scale!r}")

    def labels(self, robot):
        return tuple(f"{self.name}[{j} upper]" for j in robot.joint_names) + tuple(
            f"{self.name}[{j} lower]" for j in robot.joint_names
        )

    def _of_q(self, robot, q):  # q: (..., n) -> (..., 2n)
        return np.concatenate([q - robot.q_upper, robot.q_lower - q], axis=-1) / self.scale

    def values(self, robot, trajectory):
        return self._of_q(robot, trajectory.q)

    def steady_state(self, robot, v):
        return self._of_q(robot, v)

    def repulsion(self, robot, v):
        eye = np.eye(robot.n)
        return np.concatenate([-eye, eye])

    def sublevel(self, robot, law, v):
        slope = law.joint_offset_slope(robot)
        return SublevelBound(self._of_q(robot, v), np.concatenate([slope, slope]) / self.scale)

    def compiled(self, robot, law):
        slope = law.joint_offset_slope(robot)
        if slope is None:  # a law that bounds no joint offset closes nothing: NaN, read as the worst candidate
            slope = np.full(robot.n, np.nan)
        constants = np.concatenate([robot.q_upper, robot.q_lower, slope, [self.scale]])
        return CompiledTerm(_reduce, constants)

    def check(self, robot, law):
        if law.joint_offset_slope(robot) is None:
            raise ModelError(
                f"{type(law).__name__} bounds no joint offset, so a joint range cannot be closed at the horizon"
            )
        if not (np.all(np.isfinite(robot.q_lower)) and np.all(np.isfinite(robot.q_upper))):
            raise ModelError(f"JointRange needs finite joint limits, got {robot.q_lower} .. {robot.q_upper}")
