"""What the constraints over spheres fixed on the robot share (``SphereHalfSpace``, ``SphereBox``,
``SphereCapsule``): the spheres' checks, their points and radii, labels, stored energy and the law's check;
and, for the spheres outside an object given by its signed distance (:class:`OutsideObject`), the readable
methods themselves."""

from __future__ import annotations

import numpy as np

from cerg_gym.constraints.base import SublevelBound, unit_rows
from cerg_gym.constraints.plane import spring_energy
from cerg_gym.errors import ConfigError, ModelError
from cerg_gym.prediction.base import stacked_points
from cerg_gym.robot import PointRef, RobotModel


def set_spheres(constraint) -> None:
    """Check ``constraint.spheres`` (``(PointRef, radius >= 0 [m])`` pairs, at least one; errors name the
    class) and store them as tuples, the radii in ``_radii`` (read-only) and the points in ``_points``."""
    kind = type(constraint).__name__
    spheres = tuple(constraint.spheres)
    if not spheres:
        raise ConfigError(f"{kind} needs at least one sphere")
    for sphere in spheres:
        if (len(sphere) != 2 or not isinstance(sphere[0], PointRef) or isinstance(sphere[1], bool)
                or not np.isfinite(sphere[1]) or sphere[1] < 0):
            raise ConfigError(f"{kind} spheres must be (PointRef, radius >= 0 [m]) pairs, got {sphere!r}")
    radii = np.array([float(radius) for _, radius in spheres])
    radii.setflags(write=False)
    object.__setattr__(constraint, "spheres", tuple((point, float(radius)) for point, radius in spheres))
    object.__setattr__(constraint, "_radii", radii)
    object.__setattr__(constraint, "_points", tuple(point for point, _ in spheres))  # read every tick


class SphereSet:
    """The methods of a constraint over ``spheres`` whose ``depths(robot, q)`` [m] are positive where a
    sphere crosses into the forbidden side (a mixin: no fields of its own)."""

    @property
    def points(self) -> tuple[PointRef, ...]:
        return self._points

    @property
    def radii(self) -> np.ndarray:
        """The spheres' radii [m], in order; shape (m,), read-only."""
        return self._radii

    def labels(self, robot):
        return tuple(f"{self.name}[{point.frame}#{i}]" for i, (point, _) in enumerate(self.spheres))

    def stored_energy(self, robot: RobotModel, q: np.ndarray) -> float:
        """Energy [J] the surface holds at ``q`` by its ``stiffness``: ``1/2 k max(max_i depth_i, 0)^2``."""
        if self.stiffness is None:
            return 0.0
        return spring_energy(self.stiffness, float(np.max(self.depths(robot, q))))

    def check(self, robot, law):
        for point in self.points:
            robot.frame_id(point.frame)
        for point, slope in zip(self.points, law.point_offset_slopes(robot, self.points)):
            if np.isnan(slope):
                raise ModelError(
                    f"{type(law).__name__} bounds no displacement of {point}, so {self.name} cannot be closed"
                )


class OutsideObject(SphereSet):
    """The readable methods of spheres kept outside an object of signed distance ``sd`` (positive outside):
    ``c_i = (r_i - sd(p_i(q))) / scale``. A mixin for a constraint that gives
    ``signed_distance_of_points(points)`` (..., 3) -> (...) [m] and ``outward_of_points(points)`` (..., 3),
    the unit gradient of ``sd``; ``sd`` must be 1-Lipschitz (a distance to a convex set less a constant, or a
    box's exact signed distance), which makes :meth:`sublevel` the plane's."""

    def depths(self, robot: RobotModel, q: np.ndarray) -> np.ndarray:
        """``r_i - sd(p_i(q))`` [m] of every sphere: positive where it overlaps the object; shape (m,)."""
        return self._radii - self.signed_distance_of_points(robot.positions(q, self.points))

    def values(self, robot, trajectory):
        distance = self.signed_distance_of_points(stacked_points(trajectory, self._points))  # (N + 1, m)
        return (self._radii - distance) / self.scale

    def steady_state(self, robot, v):
        return self.depths(robot, v) / self.scale

    def repulsion(self, robot, v):
        # as SphereHalfSpace, sphere by sphere, with the object's outward direction at the sphere's centre
        outward = self.outward_of_points(robot.positions(v, self.points))
        rows = np.stack([np.linalg.pinv(robot.jacobian(v, point)) @ direction
                         for point, direction in zip(self.points, outward)])
        return unit_rows(rows)

    def sublevel(self, robot, law, v):
        # sd is 1-Lipschitz: over the set, each value exceeds its value at v by at most the displacement's bound
        return SublevelBound(self.depths(robot, v) / self.scale, law.point_offset_slopes(robot, self.points) / self.scale)
