"""``JointSpeed``: the joints below their speed limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cerg_gym.constraints.base import Constraint, SublevelBound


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
