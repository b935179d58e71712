"""The whole arm as spheres: a conservative cover of every collision geom from link 2 to the fingers (and of a
tool's), for soft-surface sentinels and forbidden regions (the governor constrains points, the plant
collides shapes)."""

from __future__ import annotations

from typing import Mapping, Sequence

import mujoco
import numpy as np

from cerg_gym.constraints import SphereHalfSpace
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef

# The moving links whose collision geoms can reach a surface in front of the robot (link 1 turns about the
# vertical base axis within 0.08 m of it). A tool's bodies are added by the task (``tools``).
ARM_BODIES = ("panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7",
              "panda_hand", "panda_leftfinger", "panda_rightfinger")
# A capsule is covered by spheres on its axis this many radii apart: each of radius sqrt(1 + (k / 2)^2) r
CAPSULE_SPACING = 4.0
# Slack [m] added to every radius: the spheres hold their points to rounding, whatever the arithmetic
RADIUS_SLACK = 1e-9


def _rotation(quaternion: np.ndarray) -> np.ndarray:
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, quaternion)
    return matrix.reshape(3, 3)


def _geom_hull_points(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """Points whose convex hull holds the geom, in its body's frame: a mesh's vertices (MuJoCo collides a
    mesh as their convex hull), a box's corners, another primitive's bounding-box corners."""
    rotation, position = _rotation(model.geom_quat[geom]), model.geom_pos[geom]
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = model.geom_dataid[geom]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        local = model.mesh_vert[start:start + count].astype(float)
    else:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        centre, half = model.geom_aabb[geom, :3], model.geom_aabb[geom, 3:]
        local = centre + signs * half
    return local @ rotation.T + position


def _clip_to_slab(points: np.ndarray, along: np.ndarray, low: float, high: float) -> np.ndarray:
    """Points whose convex hull is ``hull(points) ∩ {low <= along <= high}``: the points in the slab and
    where each segment between two points crosses one of its planes (every vertex of the clipped hull is
    one of these; the other crossings lie inside it)."""
    found = [points[(along >= low) & (along <= high)]]
    for plane in (low, high):
        below, above = np.flatnonzero(along < plane), np.flatnonzero(along > plane)
        if below.size and above.size:
            weight = (plane - along[below][:, None]) / (along[above][None, :] - along[below][:, None])
            start = points[below][:, None, :]
            found.append((start + weight[..., None] * (points[above][None, :, :] - start)).reshape(-1, 3))
    return np.vstack(found)


def _enclosing_sphere(points: np.ndarray, iterations: int = 200) -> tuple[np.ndarray, float]:
    """A small sphere holding ``points``: the centre moved towards the farthest point with shrinking steps
    (Badoiu and Clarkson's iteration, from the bounding box's centre), the radius the largest distance from
    it, so it holds every point whatever the centre."""
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    for k in range(iterations):
        farthest = points[np.argmax(np.sum((points - centre) ** 2, axis=1))]
        centre = centre + (farthest - centre) / (k + 2)
    return centre, float(np.max(np.linalg.norm(points - centre, axis=1))) + RADIUS_SLACK


def _hull_spheres(points: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Spheres whose union holds the convex hull of ``points``: the hull cut across its longest principal
    axis into slabs no longer than its second extent, each slab's piece of the hull in its own
    :func:`_enclosing_sphere` (a sphere is convex, so holding a piece's vertices it holds the piece)."""
    mean = points.mean(axis=0)
    _, _, axes = np.linalg.svd(points - mean, full_matrices=False)
    coordinates = (points - mean) @ axes.T
    extents = coordinates.max(axis=0) - coordinates.min(axis=0)
    longest, second = np.argsort(extents)[::-1][:2]
    along = coordinates[:, longest]
    pieces = max(1, int(np.ceil(extents[longest] / max(extents[second], 1e-9) - 1e-9)))
    cuts = np.linspace(along.min(), along.max(), pieces + 1)
    return [_enclosing_sphere(_clip_to_slab(points, along, cuts[k], cuts[k + 1])) for k in range(pieces)]


def _geom_spheres(model: mujoco.MjModel, geom: int) -> list[tuple[np.ndarray, float]] | None:
    """A sphere's or a capsule's own cover, in its body's frame (``None`` for the other kinds): the sphere
    itself; spheres on the capsule's axis ``CAPSULE_SPACING`` radii apart (a point of the capsule is within
    its radius of the axis and within half the spacing, along it, of a centre)."""
    kind, position = model.geom_type[geom], model.geom_pos[geom]
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return [(position.copy(), float(model.geom_size[geom, 0]) + RADIUS_SLACK)]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        radius, half_length = float(model.geom_size[geom, 0]), float(model.geom_size[geom, 1])
        axis = _rotation(model.geom_quat[geom])[:, 2]
        count = int(np.ceil(2 * half_length / (CAPSULE_SPACING * radius))) + 1
        spacing = 2 * half_length / (count - 1)
        covered = float(np.hypot(radius, spacing / 2)) + RADIUS_SLACK
        return [(position + axis * t, covered) for t in np.linspace(-half_length, half_length, count)]
    return None


def sphere_cover(model: mujoco.MjModel, bodies: Sequence[str] = ARM_BODIES,
                 tools: Mapping[str, str] | None = None) -> tuple[tuple[PointRef, float], ...]:
    """Spheres ``(point, radius [m])`` whose union contains every collision geom of ``bodies`` (MuJoCo
    body names, which are the governor's frame names of the same links) and of the ``tools``.

    Args:
        model: the plant.
        bodies: the links to cover, each with its spheres in its own frame.
        tools: ``{tool body: link}``: bodies fixed to a link (no joint between them, e.g. a probe fixed to
            the hand), covered in that link's frame (the governor's frame of the tool may sit elsewhere).

    Per body, a sphere or capsule geom gets its own spheres; the meshes and the other primitives of a body
    together get the spheres of :func:`_hull_spheres` over their hull's points (the meshes' vertices, the
    primitives' corners), so that a finger's pads share a few spheres. The union holds each geom itself,
    not only a hull of the spheres' corners, so a sphere cover is conservative against a box
    (:class:`~cerg_gym.constraints.SphereBox`) as well as a plane; ``tests/test_whole_arm.py`` checks it
    against every vertex and points sampled inside every geom.
    """
    spheres: list[tuple[PointRef, float]] = []
    placements = [(name, name, np.eye(3), np.zeros(3)) for name in bodies]
    for tool, link in (tools or {}).items():
        rotation, position, body = np.eye(3), np.zeros(3), model.body(tool).id
        while model.body(body).name != link:
            if model.body_jntnum[body] or model.body_parentid[body] == 0:
                raise ConfigError(f"the tool body {tool!r} is not fixed to the link {link!r} (a joint or the world is between them)")
            local = _rotation(model.body_quat[body])
            rotation, position = local @ rotation, local @ position + model.body_pos[body]
            body = model.body_parentid[body]
        placements.append((tool, link, rotation, position))
    for name, frame, rotation, position in placements:
        hull_points, placed = [], []
        for geom in np.flatnonzero(model.geom_bodyid == model.body(name).id):
            if not (model.geom_contype[geom] or model.geom_conaffinity[geom]):
                continue  # a visual geom: it collides with nothing
            own = _geom_spheres(model, geom)
            if own is None:
                hull_points.append(_geom_hull_points(model, geom))
            else:
                placed += own
        if hull_points:
            placed += _hull_spheres(np.vstack(hull_points))
        spheres += [(PointRef(frame, tuple(float(x) for x in rotation @ c + position)), r) for c, r in placed]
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
