"""The paper's hardware baseline: Cartesian impedance control with a null-space posture, not governed."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from cerg_gym.controllers import ControllerLaw
from cerg_gym.errors import ConfigError
from cerg_gym.robot import RobotModel


@dataclass(frozen=True)
class CartesianImpedance(ControllerLaw):
    """Cartesian impedance control with null-space posture (Albu-Schaeffer, Ott and Hirzinger 2003).

    The paper's hardware baseline, a torque-level law *not* governed by the CERG. Its reference is the
    same joint reference ``v`` as the governed controller's: the pose target is the pose of ``frame`` at
    ``v`` and the null-space posture is ``v`` itself.

    ``u = J' (K e - D J qd) + N (Kn (v - q) - Dn qd) + C(q, qd) qd + g(q)``, with ``e`` the pose error
    (position; orientation as the rotation vector of ``R_d R'``), ``J`` the frame's (6, n) Jacobian and
    ``N = I - J' J#'`` the dynamically consistent null-space projector, ``J# = M^-1 J' (J M^-1 J')^-1``.
    Energy: ``1/2 qd' M qd + 1/2 e' K e + 1/2 (q - v)' Kn (q - v)``, the kinetic energy plus the law's
    virtual springs.

    Args:
        frame: the controlled frame.
        translational_stiffness [N/m], rotational_stiffness [N m/rad] > 0.
        translational_damping [N s/m], rotational_damping [N m s/rad] > 0.
        nullspace_stiffness [N m/rad], nullspace_damping [N m s/rad] > 0.
    """

    frame: str
    translational_stiffness: float
    rotational_stiffness: float
    translational_damping: float
    rotational_damping: float
    nullspace_stiffness: float = 10.0
    nullspace_damping: float = 3.0
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("translational_stiffness", "rotational_stiffness", "translational_damping",
                     "rotational_damping", "nullspace_stiffness", "nullspace_damping"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive finite gain, got {value!r}")

    def check_robot(self, robot: RobotModel) -> None:
        robot.frame_id(self.frame)

    def _stiffness(self) -> np.ndarray:
        return np.repeat([self.translational_stiffness, self.rotational_stiffness], 3)

    def _target(self, robot, v) -> tuple[np.ndarray, np.ndarray]:
        # v is held over many physics steps: keep the pose of the last one
        key = (id(robot), v.tobytes())
        if self._cache.get("key") != key:
            self._cache.update(key=key, pose=robot.frame_pose(v, self.frame))
        return self._cache["pose"]

    def _pose_error(self, robot, q, v) -> np.ndarray:
        rotation, position = robot.frame_pose(q, self.frame)
        target_rotation, target_position = self._target(robot, np.asarray(v, dtype=float))
        return np.concatenate([target_position - position, pin.log3(target_rotation @ rotation.T)])

    def torque(self, robot, q, qd, v):
        jacobian = robot.frame_jacobian(q, self.frame)  # (6, n)
        error = self._pose_error(robot, q, v)
        damping = np.repeat([self.translational_damping, self.rotational_damping], 3)
        wrench = self._stiffness() * error - damping * (jacobian @ qd)
        mass = robot.mass(q)
        inverse_mass = np.linalg.inv(mass)
        task_inertia_inverse = jacobian @ inverse_mass @ jacobian.T
        consistent_inverse = inverse_mass @ jacobian.T @ np.linalg.pinv(task_inertia_inverse, rcond=1e-6)
        nullspace = np.eye(robot.n) - jacobian.T @ consistent_inverse.T
        posture = self.nullspace_stiffness * (v - q) - self.nullspace_damping * qd
        return jacobian.T @ wrench + nullspace @ posture + robot.bias(q, qd)

    def potential(self, robot, q, v):
        error = self._pose_error(robot, q, v)
        offset = q - v
        return float(0.5 * error @ (self._stiffness() * error) + 0.5 * self.nullspace_stiffness * offset @ offset)
