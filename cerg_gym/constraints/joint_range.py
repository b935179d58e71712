"""``JointRange``: the joints within their limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cerg_gym.constraints.base import Constraint, SublevelBound
from cerg_gym.errors import ConfigError, ModelError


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

    def check(self, robot, law):
        if law.joint_offset_slope(robot) is None:
            raise ModelError(
                f"{type(law).__name__} bounds no joint offset, so a joint range cannot be closed at the horizon"
            )
        if not (np.all(np.isfinite(robot.q_lower)) and np.all(np.isfinite(robot.q_upper))):
            raise ModelError(f"JointRange needs finite joint limits, got {robot.q_lower} .. {robot.q_upper}")
