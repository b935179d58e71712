"""Prestabilising controller laws and their Lyapunov (energy) functions.

A law object is the single definition of the arm's low-level controller: the simulated plant applies
``torque`` at every physics step and the governor's predictor integrates the same ``torque``, so gains
exist once. Each law also bounds what its sublevel sets ``{x : V(x, v) <= E}`` can contain, each bound
affine in ``sqrt(E)``; the terminal closure of the finite prediction horizon and the certification in
contact (``docs/contact.md``) are built from those bounds.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pinocchio as pin

from cerg_gym.errors import ConfigError, ModelError
from cerg_gym.robot import PointRef, RobotModel


def _frozen_array(values) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


def _positive_vector(name: str, value) -> tuple[float, ...]:
    array = np.atleast_1d(np.asarray(value, dtype=float))
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)) or not np.all(array > 0):
        raise ConfigError(f"{name} must be positive finite gains, got {value!r}")
    return tuple(float(x) for x in array)


class ControllerLaw(ABC):
    """A law ``u = torque(robot, q, qd, v)`` that makes ``[v; 0]`` an equilibrium, with energy ``V``."""

    @abstractmethod
    def torque(self, robot: RobotModel, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Commanded joint torques [N m]; shape (n,)."""

    @abstractmethod
    def energy(self, robot: RobotModel, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> float:
        """Lyapunov function ``V(x, v)`` [J]: kinetic plus the law's virtual potential."""

    @abstractmethod
    def check_robot(self, robot: RobotModel) -> None:
        """Raise ``ModelError`` when the gains do not fit the robot."""

    # ---------------------------------------------------------------- what the governor needs
    # Bounds over a sublevel set {x : V(x, v) <= E}, each affine in sqrt(E): |quantity| <= offset + slope
    # sqrt(E). The terminal closure of a finite horizon (at E = V(x_N, v)) and the certification in contact
    # (at E = V(x, v) plus the energy a surface stores, docs/contact.md) read them; being affine in sqrt(E),
    # the largest E a limit allows follows in closed form (Constraint.sublevel).
    def speed_slope(self, robot: RobotModel) -> np.ndarray:
        """``|qd_i| <= slope_i sqrt(E)`` [rad/s/sqrt(J)] in the set, shape (n,): ``qd_i^2 / (2 (M^-1)_ii)
        <= 1/2 qd' M qd <= E``."""
        return np.sqrt(2.0 * robot.inverse_mass_bound)

    @abstractmethod
    def joint_offset_slope(self, robot: RobotModel) -> np.ndarray | None:
        """``|q_i - v_i| <= slope_i sqrt(E)`` [rad/sqrt(J)] in the set, shape (n,), or ``None`` when the law
        does not bound it."""

    @abstractmethod
    def point_offset_slopes(self, robot: RobotModel, points: Sequence[PointRef]) -> np.ndarray:
        """``|p(q) - p(v)| <= slope sqrt(E)`` [m/sqrt(J)] for each of ``points`` (on the robot); shape
        (len(points),), NaN where the law does not bound it."""

    @abstractmethod
    def torque_bound(self, robot: RobotModel, v: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``|u_i| <= offset_i + slope_i sqrt(E)`` in the set: ``(offset [N m], slope [N m/sqrt(J)])``,
        shapes (n,); ``None`` when the law bounds no torque."""


@dataclass(frozen=True)
class JointPD(ControllerLaw):
    """Joint-space PD with gravity compensation (paper eq. 4), energy eq. 5.

    ``u = -Kp (q - v) - Kd qd + g(q)``, ``V = 1/2 qd' M(q) qd + 1/2 (q - v)' Kp (q - v)``.

    Args:
        kp: stiffness [N m/rad], shape (n,) or a scalar for every joint.
        kd: damping [N m s/rad], shape (n,) or a scalar.
    """

    kp: tuple[float, ...]
    kd: tuple[float, ...]
    _kp: np.ndarray = field(init=False, repr=False, compare=False)
    _kd: np.ndarray = field(init=False, repr=False, compare=False)
    _slopes: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", _positive_vector("kp", self.kp))
        object.__setattr__(self, "kd", _positive_vector("kd", self.kd))
        object.__setattr__(self, "_kp", _frozen_array(self.kp))
        object.__setattr__(self, "_kd", _frozen_array(self.kd))

    def gains(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        """``(Kp, Kd)`` for the robot's joints; shapes (n,) or (1,) (broadcasts), read-only."""
        return self._kp, self._kd

    def check_robot(self, robot: RobotModel) -> None:
        for name, gain in (("kp", self.kp), ("kd", self.kd)):
            if len(gain) not in (1, robot.n):
                raise ModelError(f"JointPD {name} has {len(gain)} values for a robot with {robot.n} joints")

    def torque(self, robot, q, qd, v):
        kp, kd = self.gains(robot)
        return -kp * (q - v) - kd * qd + robot.gravity(q)

    def energy(self, robot, q, qd, v):
        kp, _ = self.gains(robot)
        error = q - v
        return float(0.5 * qd @ robot.mass(q) @ qd + 0.5 * error @ (kp * error))

    def joint_offset_slope(self, robot):
        kp, _ = self.gains(robot)
        return np.sqrt(2.0 / np.broadcast_to(kp, (robot.n,)))

    def point_offset_slopes(self, robot, points):
        # |p(q) - p(v)| <= sum_j reach_j |q_j - v_j|, maximised over 1/2 sum kp_j d_j^2 <= E (Cauchy-Schwarz)
        kp, _ = self.gains(robot)
        return np.sqrt(2.0 * np.sum(robot.points_reach(points) ** 2 / kp, axis=1))

    def torque_bound(self, robot, v):
        cached = self._slopes.get(id(robot))
        if cached is None or cached[0] is not robot:  # a constant of the robot and the gains
            cached = self._slopes[id(robot)] = (robot, self._torque_slope(robot))
        return np.abs(robot.gravity(v)), cached[1]

    def _torque_slope(self, robot: RobotModel) -> np.ndarray:
        """``|u_i| - |g_i(v)| <= slope_i sqrt(E)``; shape (n,). ``u_i + kp_i d_i + kd_i qd_i`` is ``g_i(q)``,
        within ``sum_j L_ij |d_j|`` of ``g_i(v)`` (``L = robot.gravity_jacobian_bound``), so ``|u_i| -
        |g_i(v)| <= sum_j c_ij |d_j| + kd_i |qd_i|`` with ``c = L + diag(kp)``; over ``sum_j 1/2 kp_j d_j^2
        + qd_i^2 / (2 (M^-1)_ii) <= E`` its largest value is ``sqrt(2 E (sum_j c_ij^2 / kp_j + kd_i^2
        (M^-1)_ii))`` (Cauchy-Schwarz). The bound with the PD part and the gravity part maximised apart,
        ``sqrt(2 E (kp_i + kd_i^2 (M^-1)_ii)) + |L_i| sqrt(2 E / min kp)``, also holds: the smaller is kept."""
        kp, kd = (np.broadcast_to(gain, (robot.n,)) for gain in self.gains(robot))
        inverse_mass = robot.inverse_mass_bound
        coupling = robot.gravity_jacobian_bound + np.diag(kp)  # (n, n)
        joint = np.sqrt(2.0 * (np.sum(coupling**2 / kp[None, :], axis=1) + kd**2 * inverse_mass))
        apart = np.sqrt(2.0 * (kp + kd**2 * inverse_mass)) + robot.gravity_lipschitz * np.sqrt(2.0 / np.min(kp))
        return np.minimum(joint, apart)


@dataclass(frozen=True)
class EndEffectorPD(ControllerLaw):
    """End-effector PD with gravity compensation (paper Sec. 5.1).

    ``u = -kp J(q)' (f(q) - f(v)) - Kd qd + g(q)``, ``V = 1/2 qd' M qd + 1/2 kp |f(q) - f(v)|^2``,
    where ``f`` is the position of ``point``. It steers the point, not the joints: the equilibrium set is
    ``f(q) = f(v)``, so it bounds no joint offset and joint-range constraints cannot be closed with it.

    Args:
        point: the controlled point.
        kp: Cartesian stiffness [N/m], a scalar.
        kd: joint damping [N m s/rad], shape (n,) or a scalar.
    """

    point: PointRef
    kp: float
    kd: tuple[float, ...]
    _kd: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.kp) and self.kp > 0):
            raise ConfigError(f"kp must be a positive finite stiffness [N/m], got {self.kp!r}")
        object.__setattr__(self, "kd", _positive_vector("kd", self.kd))
        object.__setattr__(self, "_kd", _frozen_array(self.kd))

    def check_robot(self, robot: RobotModel) -> None:
        robot.frame_id(self.point.frame)
        if len(self.kd) not in (1, robot.n):
            raise ModelError(f"EndEffectorPD kd has {len(self.kd)} values for a robot with {robot.n} joints")

    def torque(self, robot, q, qd, v):
        kd = self._kd
        error = robot.position(q, self.point) - robot.position(v, self.point)
        return -self.kp * robot.jacobian(q, self.point).T @ error - kd * qd + robot.gravity(q)

    def energy(self, robot, q, qd, v):
        error = robot.position(q, self.point) - robot.position(v, self.point)
        return float(0.5 * qd @ robot.mass(q) @ qd + 0.5 * self.kp * error @ error)

    def joint_offset_slope(self, robot):
        return None

    def point_offset_slopes(self, robot, points):
        # only the controlled point's displacement is in V: 1/2 kp |f(q) - f(v)|^2 <= E
        return np.array([np.sqrt(2.0 / self.kp) if point == self.point else np.nan for point in points])

    def torque_bound(self, robot, v):
        # g(q) only by its global bound: this law leaves q free within the set
        # kp |J_i| |e| + kd_i |qd_i| over 1/2 kp |e|^2 + qd_i^2 / (2 (M^-1)_ii) <= E (Cauchy-Schwarz)
        kd = np.broadcast_to(self._kd, (robot.n,))
        reach = robot.point_reach(self.point)
        return robot.gravity_bound.copy(), np.sqrt(2.0 * (self.kp * reach**2 + kd**2 * robot.inverse_mass_bound))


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

    def energy(self, robot, q, qd, v):
        error = self._pose_error(robot, q, v)
        offset = q - v
        return float(0.5 * qd @ robot.mass(q) @ qd + 0.5 * error @ (self._stiffness() * error)
                     + 0.5 * self.nullspace_stiffness * offset @ offset)

    # the impedance baseline is never governed: it bounds nothing, so no constraint can be closed with it
    def joint_offset_slope(self, robot):
        return None

    def point_offset_slopes(self, robot, points):
        return np.full(len(points), np.nan)

    def torque_bound(self, robot, v):
        return None
