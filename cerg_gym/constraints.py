"""Hard and soft constraints as small classes on one tiny base.

Each constraint has ``m`` scalar components, each written as a *dimensionless* value ``c <= 0`` (the
physical value divided by the constraint's scale). Every constraint gives

* ``values(robot, trajectory)``: ``c`` at every predicted step, shape (N + 1, m), vectorised;
* ``maxima(robot, trajectory)``: the largest ``c`` of each component over the steps, shape (m,), equal
  bit for bit to ``values(...).max(axis=0)`` on a finite trajectory but computed from the per-joint
  extremes ``trajectory.extremes`` (each joint component is a monotone function of one recorded value,
  so its maximum sits at that value's extreme), without an (N + 1, m) intermediate;
* ``steady_state(robot, v)``: ``h_ss(v) = h(v, 0, g(v))`` (the equilibrium at ``v``), shape (m,);
* ``repulsion(robot, v)``: unit vectors in joint space pointing into the admissible set, shape (m, n),
  the directions of the repulsion fields (eqs. 9 and 18);
* ``sublevel(robot, law, v)``: an upper bound ``c <= offset + slope sqrt(E)`` over the sublevel set
  ``{x : V(x, v) <= E}`` (:class:`SublevelBound`), and ``terminal(robot, law, v, energy)`` its value at
  one energy: the terminal closure of a finite horizon at ``E = V(x_N, v)``, and the certification in
  contact at the current energy (``docs/contact.md``).

``HalfSpace`` (one point) and ``SphereHalfSpace`` (spheres covering robot parts, the whole-arm form)
keep the robot on one side of a plane; they are the constraints usable as soft, and may declare the
surface's ``stiffness``, from which the energy it stores (and can give back) is counted. ``points`` names
the robot points a constraint reads from the prediction.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from cerg_gym.errors import ConfigError, ModelError
from cerg_gym.robot import PointRef, RobotModel

if TYPE_CHECKING:
    from cerg_gym.controllers import ControllerLaw
    from cerg_gym.prediction import Trajectory


def project(points: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """``points . unit`` over the last axis, shape (..., 3) -> (...), as ``(x u0 + y u1) + z u2``.

    Written out rather than ``points @ unit`` so the rounding is fixed and no BLAS kernel chooses an
    order: the compiled margins (``cerg_gym.fast_margins``) form the same expression bit for bit.
    """
    return points[..., 0] * unit[0] + points[..., 1] * unit[1] + points[..., 2] * unit[2]


def _unit_rows(rows: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(rows, axis=-1, keepdims=True)
    return np.divide(rows, norms, out=np.zeros_like(rows), where=norms > 1e-12)


@dataclass(frozen=True, eq=False)
class SublevelBound:
    """``c <= offset + slope sqrt(E)`` for every state of the sublevel set ``{x : V(x, v) <= E}``, component
    by component (every bound of this package is affine in ``sqrt(E)``).

    Attributes:
        offset: the bound at ``E = 0``, i.e. at the equilibrium ``x = [v; 0]``; shape (m,).
        slope: its growth per ``sqrt(E)`` [1/sqrt(J)], >= 0; shape (m,).
    """

    offset: np.ndarray
    slope: np.ndarray

    def at(self, energy: float) -> np.ndarray:
        """The bound over ``{V <= energy}``; shape (m,). A negative energy counts as 0, NaN stays NaN."""
        return self.offset + self.slope * math.sqrt(max(energy, 0.0))

    def energy_limits(self, limit: float) -> np.ndarray:
        """Per component, the largest ``E`` [J] whose bound is ``<= limit``: ``((limit - offset) / slope)^2``,
        ``+inf`` for a component that does not grow, 0 where the equilibrium itself exceeds ``limit``;
        shape (m,)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.where(self.slope > 0, (limit - self.offset) / self.slope, np.inf)
        return np.where(self.offset > limit, 0.0, root * root)


def concatenate_bounds(bounds) -> SublevelBound:
    """One :class:`SublevelBound` of several constraints' components, in order."""
    bounds = list(bounds)
    return SublevelBound(np.concatenate([b.offset for b in bounds]), np.concatenate([b.slope for b in bounds]))


class Constraint(ABC):
    """A constraint ``c(q, qd, u) <= 0`` with ``m`` dimensionless components."""

    name: str

    @abstractmethod
    def labels(self, robot: RobotModel) -> tuple[str, ...]:
        """One readable name per component."""

    @abstractmethod
    def values(self, robot: RobotModel, trajectory: Trajectory) -> np.ndarray:
        """Dimensionless values along the trajectory; shape (N + 1, m)."""

    def maxima(self, robot: RobotModel, trajectory: Trajectory) -> np.ndarray:
        """Largest value of each component along the trajectory; shape (m,). NaN propagates."""
        return np.max(self.values(robot, trajectory), axis=0)

    @abstractmethod
    def steady_state(self, robot: RobotModel, v: np.ndarray) -> np.ndarray:
        """Values at the equilibrium ``(q, qd, u) = (v, 0, g(v))``; shape (m,)."""

    @abstractmethod
    def repulsion(self, robot: RobotModel, v: np.ndarray) -> np.ndarray:
        """Unit joint-space directions into the admissible set, one per component; shape (m, n)."""

    @abstractmethod
    def sublevel(self, robot: RobotModel, law: ControllerLaw, v: np.ndarray) -> SublevelBound:
        """The bound of the values over the sublevel sets ``{x : V(x, v) <= E}`` (shapes (m,))."""

    def terminal(self, robot: RobotModel, law: ControllerLaw, v: np.ndarray, energy: float) -> np.ndarray:
        """Upper bound of the values over ``{x : V(x, v) <= energy}``; shape (m,)."""
        return self.sublevel(robot, law, v).at(energy)

    def check(self, robot: RobotModel, law: ControllerLaw) -> None:
        """Raise ``ModelError`` if the constraint cannot be evaluated or closed for this robot and law."""

    @property
    def points(self) -> tuple[PointRef, ...]:
        """The robot points whose predicted positions the constraint reads (none for joint constraints)."""
        return ()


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

    def maxima(self, robot, trajectory):
        # (q - upper) / scale and (lower - q) / scale are monotone in q: their maxima are at q's extremes
        extremes = trajectory.extremes
        return np.concatenate([extremes.q_max - robot.q_upper, robot.q_lower - extremes.q_min]) / self.scale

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


@dataclass(frozen=True)
class JointSpeed(Constraint):
    """``|qd_i| <= qd_max_i``; components ``|qd_i| / qd_max_i - 1``."""

    name: str = "joint_speed"

    def labels(self, robot):
        return tuple(f"{self.name}[{j}]" for j in robot.joint_names)

    def values(self, robot, trajectory):
        return np.abs(trajectory.qd) / robot.qd_max - 1.0

    def maxima(self, robot, trajectory):
        extremes = trajectory.extremes
        return np.maximum(extremes.qd_max, -extremes.qd_min) / robot.qd_max - 1.0

    def steady_state(self, robot, v):
        return np.full(robot.n, -1.0)

    def repulsion(self, robot, v):
        # the steady state never approaches a speed limit: no repulsion
        return np.zeros((robot.n, robot.n))

    def sublevel(self, robot, law, v):
        return SublevelBound(np.full(robot.n, -1.0), law.speed_slope(robot) / robot.qd_max)


@dataclass(frozen=True)
class JointTorque(Constraint):
    """``|u_i| <= tau_max_i`` on the commanded torque; components ``|u_i| / tau_max_i - 1``."""

    name: str = "joint_torque"

    def labels(self, robot):
        return tuple(f"{self.name}[{j}]" for j in robot.joint_names)

    def values(self, robot, trajectory):
        return np.abs(trajectory.u) / robot.tau_max - 1.0

    def maxima(self, robot, trajectory):
        extremes = trajectory.extremes
        return np.maximum(extremes.u_max, -extremes.u_min) / robot.tau_max - 1.0

    def steady_state(self, robot, v):
        return np.abs(robot.gravity(v)) / robot.tau_max - 1.0

    def repulsion(self, robot, v):
        # d h_ss,i / dv = sign(g_i) dg_i/dv / tau_max_i; the field points down that gradient
        gradient = np.sign(robot.gravity(v))[:, None] * robot.gravity_jacobian(v)
        return -_unit_rows(gradient)

    def sublevel(self, robot, law, v):
        offset, slope = law.torque_bound(robot, v)
        return SublevelBound(offset / robot.tau_max - 1.0, slope / robot.tau_max)

    def check(self, robot, law):
        if law.torque_bound(robot, np.zeros(robot.n)) is None:
            raise ModelError(f"{type(law).__name__} bounds no torque, so a torque limit cannot be closed")


def _set_plane(surface) -> None:
    """Check a plane constraint's ``normal``, ``offset`` [m] and ``scale`` [m] (errors name the class) and
    store the normalised normal in ``normal`` (a tuple) and ``_unit`` (a read-only array)."""
    kind = type(surface).__name__
    normal = np.asarray(surface.normal, dtype=float)
    if normal.shape != (3,) or not np.all(np.isfinite(normal)) or np.linalg.norm(normal) < 1e-9:
        raise ConfigError(f"{kind} normal must be a non-zero finite 3-vector, got {surface.normal!r}")
    if not np.isfinite(surface.offset):
        raise ConfigError(f"{kind} offset must be finite [m], got {surface.offset!r}")
    if not surface.scale > 0:
        raise ConfigError(f"{kind} scale must be > 0 [m], got {surface.scale!r}")
    stiffness = surface.stiffness
    if stiffness is not None and (isinstance(stiffness, bool) or not (np.isfinite(stiffness) and stiffness > 0)):
        raise ConfigError(f"{kind} stiffness must be None or a positive finite stiffness [N/m], got {stiffness!r}")
    unit = normal / np.linalg.norm(normal)
    unit.setflags(write=False)
    object.__setattr__(surface, "normal", tuple(float(x) for x in unit))
    object.__setattr__(surface, "offset", float(surface.offset))
    object.__setattr__(surface, "stiffness", None if stiffness is None else float(stiffness))
    object.__setattr__(surface, "_unit", unit)


def _spring_energy(stiffness: float | None, depth: float) -> float:
    """``1/2 k max(depth, 0)^2`` [J]: what a surface of stiffness ``k`` [N/m] (``None``: none counted)
    stores when pressed ``depth`` [m] in."""
    if stiffness is None or not depth > 0:
        return 0.0
    return 0.5 * stiffness * depth * depth


@dataclass(frozen=True)
class HalfSpace(Constraint):
    """A point on the robot stays on one side of a plane: ``s(q) = n . p(q) - offset <= 0``.

    Args:
        point: the constrained point.
        normal: outward normal of the forbidden side, shape (3,); normalised here.
        offset: plane offset [m] along ``normal``.
        scale: length [m] > 0 that makes the component dimensionless, ``s(q) / scale``.
        name: shown in diagnostics (``binding``, ``violated``).
        stiffness: as a soft surface, an upper bound [N/m] of the surface's stiffness along ``normal``:
            pressed ``s > 0`` in, it stores (and can give back) at most ``1/2 stiffness s^2``, which the
            governor counts with ``V`` (:meth:`stored_energy`). ``None`` counts nothing: a surface so stiff
            that what it stores is negligible (say why where you declare it).
    """

    point: PointRef
    normal: tuple[float, float, float]
    offset: float
    scale: float = 0.1
    name: str = "half_space"
    stiffness: float | None = None
    _unit: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _set_plane(self)

    @property
    def points(self):
        return (self.point,)

    def labels(self, robot):
        return (self.name,)

    def distance_of_points(self, points: np.ndarray) -> np.ndarray:
        """``s`` [m] of world points, shape (..., 3) -> (...)."""
        return project(points, self._unit) - self.offset

    def distance(self, robot: RobotModel, q: np.ndarray) -> float:
        """``s(q)`` [m]: positive inside the forbidden side."""
        return float(self.distance_of_points(robot.position(q, self.point)))

    def values(self, robot, trajectory):
        return (self.distance_of_points(trajectory.points[self.point]) / self.scale)[:, None]

    def maxima(self, robot, trajectory):
        along = project(trajectory.points[self.point], self._unit)  # (N + 1,)
        return np.array([(along.max() - self.offset) / self.scale])

    def steady_state(self, robot, v):
        return np.array([self.distance(robot, v) / self.scale])

    def gradient(self, robot: RobotModel, v: np.ndarray) -> np.ndarray:
        """``ds/dq = J(v)' n`` [m/rad]; shape (n,)."""
        return robot.jacobian(v, self.point).T @ self._unit

    def repulsion(self, robot, v):
        # DESIGN §3: the pseudo-inverse maps the Cartesian normal into joint space (ERG_Robot)
        direction = np.linalg.pinv(robot.jacobian(v, self.point)) @ self._unit
        return -_unit_rows(direction[None, :])

    def sublevel(self, robot, law, v):
        slope = law.point_offset_slopes(robot, self.points)
        return SublevelBound(np.array([self.distance(robot, v) / self.scale]), slope / self.scale)

    def stored_energy(self, robot: RobotModel, q: np.ndarray) -> float:
        """Energy [J] the surface holds at ``q`` by its ``stiffness``: ``1/2 k max(s(q), 0)^2``."""
        if self.stiffness is None:
            return 0.0
        return _spring_energy(self.stiffness, self.distance(robot, q))

    def check(self, robot, law):
        robot.frame_id(self.point.frame)
        if np.isnan(law.point_offset_slopes(robot, self.points)).any():
            raise ModelError(
                f"{type(law).__name__} bounds no displacement of {self.point}, so {self.name} cannot be closed"
            )


@dataclass(frozen=True)
class SphereHalfSpace(Constraint):
    """Spheres fixed on the robot stay on one side of a plane: ``c_i = (n . p_i(q) + r_i - offset) / scale``.

    The whole-arm form of :class:`HalfSpace`: spheres that together contain the robot's parts near a
    surface (e.g. built from the plant's collision geoms), so that while every sphere is on its side no
    part can reach the plane. Any part between two covered ones is covered too when it lies in their
    convex hull (a rod between the hand and a tool ball): ``n . p`` is largest at a vertex of a hull.

    As a hard constraint it keeps the parts away from the plane. As a soft one it is a *contact
    sentinel*: Theorem 1's energy condition then covers a contact of these parts too (``Delta_s`` is the
    smallest over every soft component, so ``V <= E_max`` is required whenever one may touch), while the
    soft field (eq. 18), which sinks ``v`` into the surface, acts on the tool's :class:`HalfSpace` alone.

    Args:
        spheres: ``(point, radius [m])`` pairs, radius >= 0; at least one.
        normal: outward normal of the forbidden side, shape (3,); normalised here.
        offset: plane offset [m] along ``normal`` (the plane itself, not a sphere centre's limit).
        scale: length [m] > 0 that makes the components dimensionless.
        name: shown in diagnostics; component ``i`` is ``name[frame#i]``.
        stiffness: as :class:`HalfSpace`, with the deepest sphere's depth ``n . p_i + r_i - offset`` as the
            surface's compression. Spheres that only cover a part (a circumscribed cover) overstate it; a
            sentinel of a part whose contact is stiff is better left at ``None`` (say why).
    """

    spheres: tuple[tuple[PointRef, float], ...]
    normal: tuple[float, float, float]
    offset: float
    scale: float = 0.1
    name: str = "sphere_half_space"
    stiffness: float | None = None
    _unit: np.ndarray = field(init=False, repr=False, compare=False)
    _radii: np.ndarray = field(init=False, repr=False, compare=False)
    _points: tuple[PointRef, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        spheres = tuple(self.spheres)
        if not spheres:
            raise ConfigError("SphereHalfSpace needs at least one sphere")
        for sphere in spheres:
            if (len(sphere) != 2 or not isinstance(sphere[0], PointRef) or isinstance(sphere[1], bool)
                    or not np.isfinite(sphere[1]) or sphere[1] < 0):
                raise ConfigError(f"SphereHalfSpace spheres must be (PointRef, radius >= 0 [m]) pairs, got {sphere!r}")
        _set_plane(self)
        radii = np.array([float(radius) for _, radius in spheres])
        radii.setflags(write=False)
        object.__setattr__(self, "spheres", tuple((point, float(radius)) for point, radius in spheres))
        object.__setattr__(self, "_radii", radii)
        object.__setattr__(self, "_points", tuple(point for point, _ in spheres))  # read every tick

    @property
    def points(self):
        return self._points

    @property
    def radii(self) -> np.ndarray:
        """The spheres' radii [m], in order; shape (m,), read-only."""
        return self._radii

    def labels(self, robot):
        return tuple(f"{self.name}[{point.frame}#{i}]" for i, (point, _) in enumerate(self.spheres))

    def depths(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """``n . p_i(q) + r_i - offset`` [m] of every sphere: positive where it crosses the plane; shape (m,)."""
        return project(robot.positions(q, self.points), self._unit) + self._radii - self.offset

    def values(self, robot, trajectory):
        along = np.stack([project(trajectory.points[point], self._unit) for point in self.points], axis=1)  # (N + 1, m)
        return (along + self._radii - self.offset) / self.scale

    def maxima(self, robot, trajectory):
        along = np.array([np.max(project(trajectory.points[point], self._unit)) for point in self.points])  # (m,)
        return (along + self._radii - self.offset) / self.scale

    def steady_state(self, robot, v):
        return self.depths(robot, v) / self.scale

    def repulsion(self, robot, v):
        # as HalfSpace, sphere by sphere: the pseudo-inverse maps the plane's normal into joint space
        rows = np.stack([np.linalg.pinv(robot.jacobian(v, point)) @ self._unit for point in self.points])
        return -_unit_rows(rows)

    def sublevel(self, robot, law, v):
        return SublevelBound(self.depths(robot, v) / self.scale, law.point_offset_slopes(robot, self.points) / self.scale)

    def stored_energy(self, robot: RobotModel, q: np.ndarray) -> float:
        """Energy [J] the surface holds at ``q`` by its ``stiffness``: ``1/2 k max(max_i depth_i, 0)^2``."""
        if self.stiffness is None:
            return 0.0
        return _spring_energy(self.stiffness, float(np.max(self.depths(robot, q))))

    def check(self, robot, law):
        for point in self.points:
            robot.frame_id(point.frame)
        for point, slope in zip(self.points, law.point_offset_slopes(robot, self.points)):
            if np.isnan(slope):
                raise ModelError(
                    f"{type(law).__name__} bounds no displacement of {point}, so {self.name} cannot be closed"
                )
