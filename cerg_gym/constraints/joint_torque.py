"""``JointTorque``: the commanded torques below the actuators' limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cerg_gym.constraints.base import Constraint, SublevelBound, unit_rows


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
        return SublevelBound(offset / robot.tau_max - 1.0, slope / robot.tau_max)
