"""The tool a Panda task fixes to the hand: its inertia read from the MuJoCo scene, written as a fixed link
into a derived copy of the Panda URDF, so the governor's Pinocchio model carries exactly the plant's tool."""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from cerg_gym.envs import panda_model as pm
from cerg_gym.errors import InputError, ModelError
from cerg_gym.robot import RobotModel


def tool_inertia(model: mujoco.MjModel, body: str, frame: str = pm.HAND_FRAME) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass [kg], centre of mass [m] (3,) and inertia about it [kg m^2] (3, 3), in the frame of the body
    named ``frame``, of the compiled MuJoCo body ``body`` (a tool fixed to ``frame``, its child)."""
    try:
        body_id = model.body(body).id
        parent_id = model.body(frame).id
    except KeyError as error:
        raise ModelError(f"no MuJoCo body {body!r} on {frame!r} to take a tool's inertia from: {error}") from error
    if model.body_parentid[body_id] != parent_id:
        parent = model.body(int(model.body_parentid[body_id])).name
        raise ModelError(f"tool body {body!r} hangs on {parent!r}, expected {frame!r}")
    body_rotation, principal = np.zeros(9), np.zeros(9)
    mujoco.mju_quat2Mat(body_rotation, model.body_quat[body_id])
    mujoco.mju_quat2Mat(principal, model.body_iquat[body_id])
    body_rotation, principal = body_rotation.reshape(3, 3), principal.reshape(3, 3)
    com = body_rotation @ model.body_ipos[body_id] + model.body_pos[body_id]
    axes = body_rotation @ principal
    return float(model.body_mass[body_id]), com, axes @ np.diag(model.body_inertia[body_id]) @ axes.T


def _tool_urdf(link: str, mass: float, com: np.ndarray, inertia: np.ndarray, frame: str, tip: np.ndarray) -> Path:
    """The Panda URDF of :func:`cerg_gym.envs.panda_model.panda_urdf_path` with a link ``link`` fixed to ``frame``
    at ``tip`` [m] (in ``frame``, same orientation), carrying the inertia (``com`` in ``frame``; no
    ``<inertial>`` when massless); cached beside it, keyed by its content, written atomically."""
    source = pm.panda_urdf_path()
    robot = pm.parse_urdf(source)
    if robot.find(f"link[@name='{link}']") is not None:
        raise ModelError(f"the Panda URDF already has a link named {link!r}")
    number = repr  # shortest exact decimal form of a float: plant and governor agree to rounding
    element = ET.SubElement(robot, "link", name=link)
    if mass > 0:
        inertial = ET.SubElement(element, "inertial")
        ET.SubElement(inertial, "origin", xyz=" ".join(number(float(c)) for c in com - tip), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=number(float(mass)))
        ET.SubElement(
            inertial, "inertia", ixx=number(float(inertia[0, 0])), ixy=number(float(inertia[0, 1])),
            ixz=number(float(inertia[0, 2])), iyy=number(float(inertia[1, 1])), iyz=number(float(inertia[1, 2])),
            izz=number(float(inertia[2, 2])),
        )
    joint = ET.SubElement(robot, "joint", name=f"{link}_mount", type="fixed")
    ET.SubElement(joint, "parent", link=frame)
    ET.SubElement(joint, "child", link=link)
    ET.SubElement(joint, "origin", xyz=" ".join(number(float(c)) for c in tip), rpy="0 0 0")
    content = ET.tostring(robot, encoding="utf-8", xml_declaration=True)
    target = source.parent / f"panda_{link}_{hashlib.sha256(content).hexdigest()[:16]}.urdf"
    return target if target.is_file() else pm.write_cached(target, content)


def panda_robot_with_tool(
    model: mujoco.MjModel, body: str, frame: str = pm.HAND_FRAME, tip: Sequence[float] = (0.0, 0.0, 0.0)
) -> RobotModel:
    """The governor's Panda (as :func:`cerg_gym.envs.panda_model.build_panda_robot`) carrying the tool ``body`` of
    the compiled plant ``model``, rigidly fixed to ``frame``.

    The tool is defined once, in the MuJoCo scene (mass and inertia from its geoms' sizes and densities;
    a massless tool adds a frame and no inertia). It is written as an extra fixed link named ``body``
    into a derived copy of the Panda URDF, and the model is built from that file, so ``robot.source``
    describes the governor's model exactly (the native rollout predictor compiles its own model from it)
    and plant and governor keep one ``M(q)`` and ``g(q)``. The link's frame, also named ``body``, sits at
    ``tip`` [m] (3,) in ``frame`` with ``frame``'s orientation: the tool's working point (probe ball,
    felt face, pusher sphere), the frame a Cartesian impedance controls.
    """
    tip = np.asarray(tip, dtype=float)
    if tip.shape != (3,) or not np.all(np.isfinite(tip)):
        raise InputError(f"the tool's tip must be a finite 3-vector [m], got {tip!r}")
    mass, com, inertia = tool_inertia(model, body, frame)
    path = _tool_urdf(body, mass, com, inertia, frame, tip)
    robot = RobotModel.from_urdf(
        path, armature=pm.ARMATURE, tau_max=pm.TORQUE_LIMITS.copy(), qd_max=pm.SPEED_LIMITS.copy()
    )
    if robot.joint_names != pm.ARM_JOINTS:
        raise ModelError(f"the Panda-with-{body} model's joints are {robot.joint_names}, expected {pm.ARM_JOINTS}")
    return robot
