"""Prestabilising controller laws and their Lyapunov (energy) functions: the interface a plant needs
(:class:`ControllerLaw`), the one the governor needs on top (:class:`GovernedLaw`), and the paper's two laws
(the joint PD whose damping is bounded, :class:`BoundedDampingPD`, is :mod:`cerg_gym.bounded_damping`'s).

A law object is the single definition of the arm's low-level controller: the simulated plant applies
``torque`` at every physics step and the governor's predictor integrates the same ``torque``, so gains
exist once. A law also carries its compiled forms where it has them: :meth:`GovernedLaw.chain_form` (its
terms in the chain kernel's law family) and :meth:`GovernedLaw.native_form` (its form as MuJoCo
actuators); :mod:`cerg_gym.registry` reads them. Each law also bounds what its sublevel sets ``{x : V(x, v) <= E}`` can contain, each bound
affine in ``sqrt(E)``; the terminal closure of the finite prediction horizon and the certification in
contact (``docs/contact.md``) are built from those bounds.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Callable, Sequence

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
    """What a plant needs of a controller: a law ``u = torque(robot, q, qd, v)`` that makes ``[v; 0]`` an
    equilibrium, and its energy ``V``: the kinetic energy plus the law's ``potential``."""

    @abstractmethod
    def torque(self, robot: RobotModel, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Commanded joint torques [N m]; shape (n,)."""

    @abstractmethod
    def potential(self, robot: RobotModel, q: np.ndarray, v: np.ndarray) -> float:
        """The law's virtual potential [J] at ``q`` for the reference ``v``: ``V`` without the kinetic energy."""

    def potentials(self, robot: RobotModel, qs: np.ndarray, v: np.ndarray) -> np.ndarray:
        """:meth:`potential` at each row of ``qs`` (k, n); shape (k,). A law overrides it when it can
        vectorise (the env measures every physics step of an env step at once)."""
        return np.array([self.potential(robot, q, v) for q in qs], dtype=float)

    def energy(self, robot: RobotModel, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> float:
        """Lyapunov function ``V(x, v) = 1/2 qd' M(q) qd + potential(q, v)`` [J], with ``robot``'s ``M``.

        The one definition of ``V``: the governor evaluates it on its model, the env's measurement forms
        the same sum with the plant's own mass matrix (``cerg_gym.envs.plant``)."""
        return float(0.5 * qd @ robot.mass(q) @ qd + self.potential(robot, q, v))

    @abstractmethod
    def check_robot(self, robot: RobotModel) -> None:
        """Raise ``ModelError`` when the gains do not fit the robot."""


@dataclass(frozen=True, eq=False)
class ChainLaw:
    """A law's terms in the chain kernel's law family (``cerg_gym.prediction.chain_kernel``):

    ``u = -Kp (q - v) - sat(Kd qd) - kp_f J_f(q)' (f(q) - f(v)) + g(q)``,
    ``V = 1/2 qd' M qd + 1/2 (q - v)' Kp (q - v) + 1/2 kp_f |f(q) - f(v)|^2``,

    ``f`` the position of one point, ``sat`` the clip of each joint's damping torque to ``+-damping_limit_i``.
    A term a law does not have is absent: ``Kp = 0``, no clip (``damping_limit`` ``None``: the kernel clips at
    ``inf``, which leaves every number as it was), or no ``point`` (``None``: the kernel is compiled without
    the point's code). The kernel's point spring takes the joint spring's place (its potential replaces the
    joint one), so a form with a point has ``Kp = 0``.

    Attributes:
        kp: the joint stiffness ``Kp`` [N m/rad], shape (n,).
        kd: the joint damping ``Kd`` [N m s/rad], shape (n,).
        point: ``None``, or the point spring as ``(joint, kp_f, offset_x, offset_y, offset_z)``: the point's
            joint (in the kernel's order), its stiffness [N/m] and its offset [m] in that joint's frame as the
            kernel turns it.
        damping_limit: ``None``, or the largest damping torque of each joint [N m], shape (n,), positive.
    """

    kp: np.ndarray
    kd: np.ndarray
    point: np.ndarray | None = None
    damping_limit: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.point is not None and np.any(np.asarray(self.kp) != 0.0):
            raise ModelError("a chain form with a point spring has no joint spring (Kp = 0): the kernel's point "
                             "spring takes its place")
        if self.damping_limit is not None and not np.all(np.asarray(self.damping_limit) > 0):
            raise ModelError(f"a chain form's damping limits must be positive, got {self.damping_limit!r}")


@dataclass(frozen=True, eq=False)
class NativeForm:
    """A law as MuJoCo actuators with gravity compensation (``GovernedLaw.native_form``): per joint a position
    actuator ``kp (v - q)`` and the damping ``-Kd qd``, in the same actuator when ``damping_limit`` is ``None``,
    else in a velocity actuator of its own whose force range ``+-damping_limit`` clips it:
    ``u = -Kp (q - v) - sat(Kd qd) + g(q)``.

    Attributes:
        kp, kd: ``Kp`` [N m/rad] and ``Kd`` [N m s/rad], shapes (n,).
        damping_limit: ``None``, or the largest damping torque of each joint [N m], shape (n,).
    """

    kp: np.ndarray
    kd: np.ndarray
    damping_limit: np.ndarray | None = None


class GovernedLaw(ControllerLaw):
    """What the governor needs on top: bounds over a sublevel set ``{x : V(x, v) <= E}``, each affine in
    ``sqrt(E)``: ``|quantity| <= offset + slope sqrt(E)``. The terminal closure of a finite horizon (at
    ``E = V(x_N, v)``) and the certification in contact (at ``V(x, v)`` plus the energy a surface stores,
    ``docs/contact.md``) read them; being affine in ``sqrt(E)``, the largest ``E`` a limit allows follows in
    closed form (``Constraint.sublevel``). A law without them (the impedance baseline,
    :class:`cerg_gym.impedance.CartesianImpedance`) runs on a plant but cannot be governed."""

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
    def torque_bound(self, robot: RobotModel, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``|u_i| <= offset_i + slope_i sqrt(E)`` in the set: ``(offset [N m], slope [N m/sqrt(J)])``,
        shapes (n,). The slope is a constant of the robot and the law (the compiled margins take it once);
        only the offset may depend on ``v``."""

    def torque_bound_knee(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray] | None:
        """Where :meth:`torque_bound`'s slope changes: ``(knee [sqrt(J)], slope_after [N m/sqrt(J)])``, shapes
        (n,), constants of the robot and the law, so that ``|u_i| <= offset_i + slope_i min(sqrt(E), knee_i)
        + slope_after_i max(sqrt(E) - knee_i, 0)`` (``inf`` where the slope does not change); this base's
        ``None``: the bound is affine in ``sqrt(E)`` throughout (:class:`~cerg_gym.constraints.SublevelBound`)."""
        return None

    def chain_form(self, robot: RobotModel,
                   place: Callable[[PointRef], tuple[int, np.ndarray]]) -> ChainLaw | None:
        """The law's terms in the chain kernel's family (:class:`ChainLaw`), ``place(point)`` giving a point's
        joint and offset as the kernel holds them: a law the kernel computes defines this method and returns
        them (it may raise ``ModelError`` for a robot it cannot take); this base's ``None``: the kernel does
        not compute the law (it is predicted readably). Only the class that defines this method is compiled:
        a subclass that changes the torque must define its own (:mod:`cerg_gym.registry` checks)."""
        return None

    def native_form(self, robot: RobotModel) -> NativeForm | None:
        """The law as MuJoCo actuators with gravity compensation (the rollout predictor's and an env's native
        plant's form, :class:`NativeForm`): a law that has it defines this method and returns it; this base's
        ``None``: it has no such form. Only the class that defines this method runs natively (as
        :meth:`chain_form`)."""
        return None


@dataclass(frozen=True)
class JointPD(GovernedLaw):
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

    def chain_form(self, robot, place):
        kp, kd = (np.ascontiguousarray(np.broadcast_to(gain, (robot.n,)), dtype=float) for gain in self.gains(robot))
        return ChainLaw(kp, kd)

    def native_form(self, robot):
        return NativeForm(*(np.array(np.broadcast_to(gain, (robot.n,)), dtype=float) for gain in self.gains(robot)))

    def check_robot(self, robot: RobotModel) -> None:
        for name, gain in (("kp", self.kp), ("kd", self.kd)):
            if len(gain) not in (1, robot.n):
                raise ModelError(f"JointPD {name} has {len(gain)} values for a robot with {robot.n} joints")

    def torque(self, robot, q, qd, v):
        kp, kd = self.gains(robot)
        return -kp * (q - v) - kd * qd + robot.gravity(q)

    def torques(self, robot, qs, qds, v):
        """:meth:`torque` at each row of ``qs``, ``qds`` (k, n) under one ``v``; shape (k, n)."""
        kp, kd = self.gains(robot)
        return -kp * (qs - v) - kd * qds + np.array([robot.gravity(q) for q in qs]).reshape(qs.shape)

    def potential(self, robot, q, v):
        kp, _ = self.gains(robot)
        error = q - v
        return float(0.5 * error @ (kp * error))

    def potentials(self, robot, qs, v):
        kp, _ = self.gains(robot)
        errors = qs - v
        return 0.5 * np.sum(errors * (kp * errors), axis=1)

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
class EndEffectorPD(GovernedLaw):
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

    def chain_form(self, robot, place):
        joint, offset = place(self.point)
        if joint < 0:
            raise ModelError(f"the end-effector law's point {self.point} is fixed to the base: no joint moves it")
        kd = np.ascontiguousarray(np.broadcast_to(np.asarray(self.kd, dtype=float), (robot.n,)))
        return ChainLaw(np.zeros(robot.n), kd, np.array([joint, self.kp, *offset], dtype=float))

    def torque(self, robot, q, qd, v):
        kd = self._kd
        error = robot.position(q, self.point) - robot.position(v, self.point)
        return -self.kp * robot.jacobian(q, self.point).T @ error - kd * qd + robot.gravity(q)

    def potential(self, robot, q, v):
        error = robot.position(q, self.point) - robot.position(v, self.point)
        return float(0.5 * self.kp * error @ error)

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
