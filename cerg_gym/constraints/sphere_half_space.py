"""``SphereHalfSpace``: spheres fixed on the robot on one side of a plane (a whole-arm cover, a sentinel)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cerg_gym.constraints.base import CompiledTerm, SoftSurface, SublevelBound, unit_rows
from cerg_gym.constraints.plane import project, set_plane, sphere_half_space_reduce
from cerg_gym.constraints.spheres import SphereSet, set_spheres
from cerg_gym.prediction.base import stacked_points
from cerg_gym.robot import PointRef, RobotModel


@dataclass(frozen=True)
class SphereHalfSpace(SphereSet, SoftSurface):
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
        set_spheres(self)
        set_plane(self)

    def depths(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """``n . p_i(q) + r_i - offset`` [m] of every sphere: positive where it crosses the plane; shape (m,)."""
        return project(robot.positions(q, self.points), self._unit) + self._radii - self.offset

    def values(self, robot, trajectory):
        along = project(stacked_points(trajectory, self._points), self._unit)  # (N + 1, m)
        return (along + self._radii - self.offset) / self.scale

    def steady_state(self, robot, v):
        return self.depths(robot, v) / self.scale

    def repulsion(self, robot, v):
        # as HalfSpace, sphere by sphere: the pseudo-inverse maps the plane's normal into joint space
        rows = np.stack([np.linalg.pinv(robot.jacobian(v, point)) @ self._unit for point in self.points])
        return -unit_rows(rows)

    def sublevel(self, robot, law, v):
        return SublevelBound(self.depths(robot, v) / self.scale, law.point_offset_slopes(robot, self.points) / self.scale)

    def compiled(self, robot, law):
        constants = np.concatenate([self._unit, [self.offset, self.scale], self._radii,
                                    law.point_offset_slopes(robot, self.points)])
        return CompiledTerm(sphere_half_space_reduce, constants, self.points)
