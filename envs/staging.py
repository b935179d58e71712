"""Staging a Panda scene: floor, sky, lights and camera, a table, Franka's colours."""

from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from cerg_gym.errors import ConfigError

def look_at(position: Sequence[float], target: Sequence[float]) -> np.ndarray:
    """Quaternion (w, x, y, z) of a MuJoCo camera at ``position`` [m] looking at ``target`` [m], z up."""
    forward = np.asarray(target, dtype=float) - np.asarray(position, dtype=float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rotation = np.column_stack([right, up, -forward])  # a camera looks along its -z axis, y up
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rotation.flatten())
    return quat


def add_stage(
    spec: mujoco.MjSpec,
    size: tuple[int, int],
    camera: str,
    camera_pos: Sequence[float],
    camera_target: Sequence[float],
    floor_z: float = 0.0,
) -> None:
    """Floor (its surface at ``floor_z`` [m]), sky, two lights, a camera named ``camera`` at
    ``camera_pos`` [m] looking at ``camera_target`` [m] and an offscreen buffer of at least ``size``
    (width, height) [px].

    It keeps the scene's textures: :func:`cerg_gym.envs.panda_model.build_panda_spec` asks the compiler to discard
    visual elements, which drops every texture and material (and every geom that collides with nothing),
    while all of the arm's geoms collide anyway.
    """
    spec.compiler.discardvisual = False
    spec.visual.global_.offwidth = max(int(size[0]), 640)
    spec.visual.global_.offheight = max(int(size[1]), 480)
    spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]
    texture = spec.add_texture(
        name="floor_checker", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=256, height=256, rgb1=[0.55, 0.57, 0.6], rgb2=[0.45, 0.47, 0.5],
    )
    spec.add_texture(
        name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        width=256, height=256, rgb1=[0.75, 0.82, 0.9], rgb2=[0.25, 0.3, 0.38],
    )
    material = spec.add_material(name="floor", texrepeat=[8.0, 8.0], reflectance=0.05)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture.name
    # a concrete floor: friction 0.6 (rubber-soled objects on concrete), never touched by the arm
    spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.05], pos=[0.0, 0.0, float(floor_z)],
        material="floor", friction=[0.6, 0.005, 0.0001],
    )
    spec.worldbody.add_light(
        name="key", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[1.5, -1.5, 3.0], dir=[-0.4, 0.4, -1.0],
        diffuse=[0.7, 0.7, 0.7], specular=[0.2, 0.2, 0.2], castshadow=True,
    )
    spec.worldbody.add_light(
        name="fill", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[-1.5, 1.5, 2.5], dir=[0.5, -0.3, -1.0],
        diffuse=[0.3, 0.3, 0.3], specular=[0.0, 0.0, 0.0], castshadow=False,
    )
    spec.worldbody.add_camera(name=camera, pos=list(camera_pos), quat=list(look_at(camera_pos, camera_target)))


def add_table(
    spec: mujoco.MjSpec,
    top_size: Sequence[float],
    centre_x: float,
    height: float,
    rgba: Sequence[float] = (0.55, 0.4, 0.28, 1.0),
    **top: object,
) -> None:
    """A table with its top surface at ``z = 0`` (the robot's base), centred at ``(centre_x, 0)`` [m]: a
    box geom ``"table"`` of ``top_size`` [m] (x, y, thickness) with the geom attributes ``top`` (friction,
    solref, priority, ...), on four legs reaching the floor ``height`` [m] below the top. The legs are
    drawn only (they collide with nothing: the floor is static and the arm works above the top)."""
    size_x, size_y, thickness = (float(s) for s in top_size)
    if not (size_x > 0 and size_y > 0 and 0 < thickness < height):
        raise ConfigError(f"a table needs a positive top {top_size!r} thinner than its height {height!r}")
    spec.worldbody.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[size_x / 2, size_y / 2, thickness / 2],
        pos=[float(centre_x), 0.0, -thickness / 2], rgba=list(rgba), **top,
    )
    leg = (height - thickness) / 2  # half-length [m]
    shade = [0.8 * c for c in rgba[:3]] + [float(rgba[3])]
    for sx in (-1, 1):
        for sy in (-1, 1):
            spec.worldbody.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, leg], rgba=shade, contype=0, conaffinity=0,
                pos=[centre_x + sx * (size_x / 2 - 0.06), sy * (size_y / 2 - 0.06), -thickness - leg],
            )


def colour_robot(spec: mujoco.MjSpec) -> None:
    """Franka-like colours for the arm's collision meshes (white links, dark hand)."""
    for geom in spec.geoms:
        body = geom.parent.name
        if body.startswith("panda_link"):
            geom.rgba = [0.92, 0.92, 0.92, 1.0]
        elif body in ("panda_hand", "panda_leftfinger", "panda_rightfinger"):
            geom.rgba = [0.25, 0.25, 0.27, 1.0]
