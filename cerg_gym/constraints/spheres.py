"""What the constraints over spheres fixed on the robot share (``SphereHalfSpace``, ``SphereBox``): the
spheres' checks, their points and radii, labels, stored energy and the law's check."""

from __future__ import annotations

import numpy as np

from cerg_gym.constraints.plane import spring_energy
from cerg_gym.errors import ConfigError, ModelError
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
