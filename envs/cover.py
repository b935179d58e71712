"""The whole arm as spheres: a conservative cover of every collision geom from link 2 to the fingers, for
soft-surface sentinels and forbidden regions (the governor constrains points, the plant collides meshes)."""

from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from cerg_gym.constraints import SphereHalfSpace
from cerg_gym.robot import PointRef

# The moving links whose collision geoms can reach a surface in front of the robot (link 1 turns about the
# vertical base axis within 0.08 m of it); the tool's own bodies are covered by the tool's HalfSpace.
ARM_BODIES = ("panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7",
              "panda_hand", "panda_leftfinger", "panda_rightfinger")


def _box_spheres(centre: np.ndarray, half: np.ndarray, rotation: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Spheres holding the box ``centre +- half`` (in a frame turned by ``rotation`` from the body's): cut
    along its longest side into equal pieces no longer than its middle side, each piece's circumscribed
    sphere, with its centre in the body frame."""
    order = np.argsort(half)  # smallest, middle, longest side
    longest, middle = order[2], order[1]
    pieces = max(1, int(np.ceil(half[longest] / max(half[middle], 1e-9) - 1e-9)))
    piece = half.copy()
    piece[longest] = half[longest] / pieces
    radius = float(np.linalg.norm(piece))
    spheres = []
    for k in range(pieces):
        local = centre.copy()
        local[longest] += -half[longest] + (2 * k + 1) * piece[longest]
        spheres.append((rotation @ local, radius))
    return spheres


def sphere_cover(model: mujoco.MjModel, bodies: Sequence[str] = ARM_BODIES) -> tuple[tuple[PointRef, float], ...]:
    """Spheres ``(point, radius [m])`` that contain every collision geom of ``bodies`` (MuJoCo body names,
    which are the governor's frame names of the same links).

    From MuJoCo's bounding box of each geom in its own frame (``geom_aabb``; for a mesh that of its convex
    hull, which is what MuJoCo collides): a body's mesh gets the spheres of its own box, a body of
    primitives only (a finger's pads) those of the box around all of them in the body frame (fewer spheres
    for the prediction to track). Conservative by construction, no fitting.
    """
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    spheres: list[tuple[PointRef, float]] = []
    for name in bodies:
        placed: list[tuple[np.ndarray, float]] = []
        primitive_corners = []
        for geom in np.flatnonzero(model.geom_bodyid == model.body(name).id):
            rotation = np.empty(9)
            mujoco.mju_quat2Mat(rotation, model.geom_quat[geom])
            rotation = rotation.reshape(3, 3)
            centre, half = model.geom_aabb[geom, :3], model.geom_aabb[geom, 3:]
            if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH:
                placed += [(model.geom_pos[geom] + c, r) for c, r in _box_spheres(centre, half, rotation)]
            else:
                primitive_corners.append((centre + corners * half) @ rotation.T + model.geom_pos[geom])
        if primitive_corners:
            points = np.vstack(primitive_corners)
            low, high = points.min(axis=0), points.max(axis=0)
            placed += _box_spheres((low + high) / 2, (high - low) / 2, np.eye(3))
        spheres += [(PointRef(name, tuple(float(x) for x in c)), r) for c, r in placed]
    return tuple(spheres)


# ---------------------------------------------------------------------------------------------- forbidden regions
# Length [m] that makes a forbidden region's components dimensionless: the hard field (eq. 9) then acts within
# zeta * 5 cm = 1.5 cm of the plane and keeps the steady state delta_h * 5 cm = 5 mm clear of it.
REGION_SCALE = 0.05


def keep_above(spheres: Sequence[tuple[PointRef, float]], height: float, name: str) -> SphereHalfSpace:
    """A forbidden region, as a hard constraint: every sphere ``(point, radius [m])`` (the arm's cover and
    its tool's) stays above the horizontal plane ``z = height`` [m], a floor or a table top the arm must
    never touch."""
    return SphereHalfSpace(tuple(spheres), normal=(0.0, 0.0, -1.0), offset=-float(height), scale=REGION_SCALE,
                           name=name)
