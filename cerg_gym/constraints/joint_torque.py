"""``JointTorque``: the commanded torques below the actuators' limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cerg_gym.compiled import exact_jit
from cerg_gym.constraints.base import CompiledTerm, Constraint, SublevelBound, unit_rows
from cerg_gym.errors import ModelError


@exact_jit
def _reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
            bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """:class:`~cerg_gym.constraints.base.CompiledTerm`'s function of :class:`JointTorque`. ``constants``: the
    ``n`` torque limits [N m], then the slopes of the law's torque bound [N m/sqrt(J)]; its offset at ``v`` is
    ``torque_offset``."""
    n = constants.shape[0] // 2
    for i in range(n):
        out[k + i] = -(max(extremes[1, 2 * n + i], -extremes[0, 2 * n + i]) / constants[i] - 1.0)
    if sublevel:
        for i in range(n):
            bound_offset[t + i] = torque_offset[i] / constants[i] - 1.0
            bound_slope[t + i] = constants[n + i] / constants[i]


@dataclass(frozen=True)
class JointTorque(Constraint):
    """``|u_i| <= tau_max_i`` on the commanded torque; components ``|u_i| / tau_max_i - 1``."""

    name: str = "joint_torque"

    def labels(self, robot):
        return tuple(f"{self.name}[{j}]" for j in robot.joint_names)

    def values(self, robot, trajectory):
        return np.abs(trajectory.u) / robot.tau_max - 1.0

    def steady_state(self, robot, v):
        return np.abs(robot.gravity(v)) / robot.tau_max - 1.0

    def repulsion(self, robot, v):
        # d h_ss,i / dv = sign(g_i) dg_i/dv / tau_max_i; the field points down that gradient
        gradient = np.sign(robot.gravity(v))[:, None] * robot.gravity_jacobian(v)
        return -unit_rows(gradient)

    def sublevel(self, robot, law, v):
        offset, slope = law.torque_bound(robot, v)
        knees = self._knees(robot, law)
        if knees is None:
            return SublevelBound(offset / robot.tau_max - 1.0, slope / robot.tau_max)
        return SublevelBound(offset / robot.tau_max - 1.0, slope / robot.tau_max, *knees)

    @staticmethod
    def _knees(robot, law) -> tuple[np.ndarray, np.ndarray] | None:
        """The law's :meth:`~cerg_gym.controllers.GovernedLaw.torque_bound_knee`, its slope scaled as the
        components are; ``None`` without one."""
        knee = law.torque_bound_knee(robot)
        return None if knee is None else (np.asarray(knee[0], dtype=float), knee[1] / robot.tau_max)

    def compiled(self, robot, law):
        # the bound's slope is a constant of the robot and the law (GovernedLaw.torque_bound), its offset is
        # read at v: a law whose slope moves with v breaks that contract, and is refused rather than mis-bounded
        slope = law.torque_bound(robot, np.zeros(robot.n))[1]
        middle = 0.5 * (np.maximum(robot.q_lower, -np.pi) + np.minimum(robot.q_upper, np.pi))
        elsewhere = law.torque_bound(robot, middle)[1]
        if not np.array_equal(slope, elsewhere, equal_nan=True):
            raise ModelError(f"{type(law).__name__}'s torque bound has a slope that depends on v "
                             f"({slope} at v = 0, {elsewhere} mid-range): GovernedLaw.torque_bound's slope must be a "
                             "constant of the robot and the law")
        return CompiledTerm(_reduce, np.concatenate([robot.tau_max, slope]), reads_torque_offset=True,
                            bound_knees=self._knees(robot, law))
