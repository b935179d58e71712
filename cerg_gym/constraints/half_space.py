"""``HalfSpace``: a point on the robot on one side of a plane (the tool on a soft surface)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cerg_gym.constraints.base import CompiledTerm, SoftSurface, SublevelBound, unit_rows
from cerg_gym.constraints.plane import half_space_reduce, project, set_plane, spring_energy
from cerg_gym.errors import ModelError
from cerg_gym.robot import PointRef, RobotModel


@dataclass(frozen=True)
class HalfSpace(SoftSurface):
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
        set_plane(self)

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

    def steady_state(self, robot, v):
        return np.array([self.distance(robot, v) / self.scale])

    def gradient(self, robot: RobotModel, v: np.ndarray) -> np.ndarray:
        """``ds/dq = J(v)' n`` [m/rad]; shape (n,)."""
        return robot.jacobian(v, self.point).T @ self._unit

    def repulsion(self, robot, v):
        # docs/equations.md (rho_h): the pseudo-inverse maps the Cartesian normal into joint space (ERG_Robot)
        direction = np.linalg.pinv(robot.jacobian(v, self.point)) @ self._unit
        return -unit_rows(direction[None, :])

    def sublevel(self, robot, law, v):
        slope = law.point_offset_slopes(robot, self.points)
        return SublevelBound(np.array([self.distance(robot, v) / self.scale]), slope / self.scale)

    def compiled(self, robot, law):
        constants = np.concatenate([self._unit, [self.offset, self.scale], law.point_offset_slopes(robot, self.points)])
        return CompiledTerm(half_space_reduce, constants, self.points, placed_alone=True)

    def stored_energy(self, robot: RobotModel, q: np.ndarray) -> float:
        """Energy [J] the surface holds at ``q`` by its ``stiffness``: ``1/2 k max(s(q), 0)^2``."""
        if self.stiffness is None:
            return 0.0
        return spring_energy(self.stiffness, self.distance(robot, q))

    def check(self, robot, law):
        robot.frame_id(self.point.frame)
        if np.isnan(law.point_offset_slopes(robot, self.points)).any():
            raise ModelError(
                f"{type(law).__name__} bounds no displacement of {self.point}, so {self.name} cannot be closed"
            )
