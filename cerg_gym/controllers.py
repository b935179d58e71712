"""Prestabilising controller laws and their Lyapunov (energy) functions.

A law object is the single definition of the arm's low-level controller: the simulated plant applies
``torque`` at every physics step and the governor's predictor integrates the same ``torque``, so gains
exist once. Each law also bounds what its sublevel sets ``{x : V(x, v) <= E}`` can contain; the terminal
closure of the finite prediction horizon (DESIGN §3) is built from those bounds.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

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

    # bounds over the sublevel set {V(x, v) <= E}
    def speed_bound(self, robot: RobotModel, energy: float) -> np.ndarray:
        """``|qd_i| <= bound_i`` [rad/s] in the set: ``qd_i^2 / (2 (M^-1)_ii) <= 1/2 qd' M qd <= E``."""
        return np.sqrt(2.0 * max(energy, 0.0) * robot.inverse_mass_bound)

    @abstractmethod
    def joint_offset_bound(self, robot: RobotModel, energy: float) -> np.ndarray | None:
        """``|q_i - v_i| <= bound_i`` [rad] in the set, or ``None`` when the law does not bound it."""

    @abstractmethod
    def point_offset_bound(self, robot: RobotModel, energy: float, point: PointRef) -> float | None:
        """``|p(q) - p(v)| <= bound`` [m] for a point on the robot, or ``None`` when unbounded."""

    @abstractmethod
    def torque_bound(self, robot: RobotModel, energy: float, v: np.ndarray) -> np.ndarray:
        """``|u_i| <= bound_i`` [N m] in the set; shape (n,)."""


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

    def joint_offset_bound(self, robot, energy):
        kp, _ = self.gains(robot)
        return np.sqrt(2.0 * max(energy, 0.0) / np.broadcast_to(kp, (robot.n,)))

    def point_offset_bound(self, robot, energy, point):
        # |p(q) - p(v)| <= sum_j reach_j |q_j - v_j|, maximised over 1/2 sum kp_j d_j^2 <= E
        kp, _ = self.gains(robot)
        reach = robot.point_reach(point)
        return float(np.sqrt(2.0 * max(energy, 0.0) * np.sum(reach**2 / kp)))

    def torque_bound(self, robot, energy, v):
        kp, kd = self.gains(robot)
        energy = max(energy, 0.0)
        # kp_i |d_i| + kd_i |qd_i| maximised over 1/2 kp_i d_i^2 + qd_i^2 / (2 (M^-1)_ii) <= E (Cauchy-Schwarz)
        pd = np.sqrt(2.0 * energy * (kp + kd**2 * robot.inverse_mass_bound))
        offset_norm = np.sqrt(2.0 * energy / np.min(kp))  # |q - v|_2
        gravity = np.minimum(np.abs(robot.gravity(v)) + robot.gravity_lipschitz * offset_norm, robot.gravity_bound)
        return pd + gravity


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

    def joint_offset_bound(self, robot, energy):
        return None

    def point_offset_bound(self, robot, energy, point):
        if point == self.point:
            return float(np.sqrt(2.0 * max(energy, 0.0) / self.kp))
        return None

    def torque_bound(self, robot, energy, v):
        kd = self._kd
        energy = max(energy, 0.0)
        # g(q) only by its global bound: this law leaves q free within the set
        # kp |J_i| |e| + kd_i |qd_i| over 1/2 kp |e|^2 + qd_i^2 / (2 (M^-1)_ii) <= E (Cauchy-Schwarz)
        reach = robot.point_reach(self.point)
        pd = np.sqrt(2.0 * energy * (self.kp * reach**2 + kd**2 * robot.inverse_mass_bound))
        return pd + robot.gravity_bound
