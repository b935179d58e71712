"""What the Panda contact tasks share: gains, controller selection, the tool in the governor's model,
inverse kinematics, staging and contact measurement.

:mod:`cerg_gym.envs.wall_slide`, :mod:`cerg_gym.envs.wipe` and :mod:`cerg_gym.envs.push` build their scenes from these pieces:

* the prestabilising law (:func:`panda_joint_pd`, :data:`PANDA_KP`, :data:`PANDA_KD`) and the governor
  settings that fit it (:data:`PANDA_GOVERNOR_DEFAULTS`);
* :class:`PandaTaskEnv`, the base of the three envs: it selects the controller the plant runs
  (``controller="joint"``, the governed JointPD, or ``controller="cartesian_impedance"``, the paper's
  ungoverned baseline, with a named per-task tuning ``impedance=...``), publishes it in the
  :class:`~cerg_gym.spec.SafetySpec` and picks the start configuration;
* :func:`panda_robot_with_tool`: the governor's Panda carrying a rigid tool defined once in the MuJoCo
  scene, written as an extra fixed link into a derived copy of the Panda URDF (so ``robot.source``
  describes the model exactly and the native :class:`~cerg_gym.prediction.rollout.RolloutPredictor`, which
  compiles its own model from that file, still matches); the link's frame is the tool's working point,
  the frame the Cartesian impedance controls;
* :func:`solve_ik`: damped least squares for a point's position, optionally with a tool-axis direction or
  a full orientation, and a null-space posture term;
* :func:`add_stage`, :func:`add_table`, :func:`colour_robot`, :func:`look_at`: floor, lights, camera, table;
* :func:`robot_geoms`, :func:`surface_contact`: which geoms are the robot's, and the normal force between
  them and a surface.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path
from types import MappingProxyType
from typing import ClassVar, Mapping, Sequence

import mujoco
import numpy as np
import pinocchio as pin

from cerg_gym.constraints import Constraint, HalfSpace, JointRange, JointSpeed, JointTorque, SphereHalfSpace
from cerg_gym.controllers import ControllerLaw, JointPD
from cerg_gym.impedance import CartesianImpedance
from cerg_gym.errors import ConfigError, InputError, ModelError
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.spec import SafetySpec
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.base import ArmContactEnv, Contact

# ---------------------------------------------------------------------------------------------- timing
PHYSICS_DT = pm.TIMESTEP  # [s], 0.001
CONTROL_DT = 0.01  # [s], frame skip 10

# ---------------------------------------------------------------------------------------------- joint PD
# Franka Emika's joint impedance example (libfranka examples/joint_impedance_control.cpp):
# k_gains = {600, 600, 600, 600, 250, 150, 50} N m/rad, d_gains = {50, 50, 50, 20, 20, 20, 10} N m s/rad,
# except joint 4's damping, 50 instead of 20. Linearised loop M qdd + Kd qd + Kp q = 0 with the 0.1 kg m^2
# armature, over Q_HOME and 300 seeded configurations in the joint range: with Franka's 20 the least damped
# mode has damping ratio 0.40 (0.50 at Q_HOME, a 16 % overshoot); with 50 it is 0.47 (0.70 at Q_HOME). The
# diagonal damping ratios Kd / (2 sqrt(Kp M_ii)) over 400 configurations are 0.5-2.4 on joints 1-4 and
# 1.6-2.2 on joints 5-7. The slowest pole is 5.3 1/s (a 0.19 s time constant, joint 7); the largest
# eigenvalue of M^-1 Kd is 432 1/s and of sqrt(M^-1 Kp) 72 rad/s, so semi-implicit Euler is stable for
# steps below 2 / 432 s = 4.6 ms.
PANDA_KP = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)  # [N m/rad]
PANDA_KD = (50.0, 50.0, 50.0, 50.0, 20.0, 20.0, 10.0)  # [N m s/rad]
# Governor settings shared by the Panda tasks. The prediction runs at the plant's own step, 1 ms: with the
# same symplectic Euler at the same step it reproduces the plant's free motion sample for sample (and MuJoCo
# detects contact at those very states), which the certification of free motion rests on (docs/contact.md,
# A5). At 2 ms (stable up to 4 ms: spectral radius 0.990 at 2 ms) the predicted tool path strayed up to
# about a millimetre from the plant's, enough for the adversary to graze the board with twice the contact
# energy limit while the prediction had shown no contact. A 0.6 s horizon covers three time constants of
# the slowest pole (joint 7, 0.19 s); the terminal closure bounds the rest (on the scripted wall slide a
# 1 s horizon changed nothing: first contact and success on the same steps).
PANDA_GOVERNOR_DEFAULTS = {"horizon": 0.6, "prediction_dt": PHYSICS_DT}

HAND_FRAME = pm.HAND_BODY  # "panda_hand": the wall's probe and the wipe's eraser are fixed to it
START_MARGIN = 0.05  # [rad] kept from the joint limits by the starts and by IK solutions
CONTROLLERS = ("joint", "cartesian_impedance")


def panda_joint_pd() -> JointPD:
    """The Panda's prestabilising law: joint PD + gravity with :data:`PANDA_KP`, :data:`PANDA_KD`."""
    return JointPD(kp=PANDA_KP, kd=PANDA_KD)




# ---------------------------------------------------------------------------------------------- impedance
# The Cartesian impedance baseline's damping is set from the arm's apparent inertia at the tool frames of
# the three tasks (task-space inertia (J M^-1 J')^-1 of the 6-D frame Jacobian, armature included, at the
# tasks' starts and contact poses): translational eigenvalues 5-9 kg (two axes) and 12-16 kg (roughly along
# the forearm), rotational 0.06-0.1 kg m^2 (about the flange axis, mostly joint 7's armature), 0.4-0.9 and
# 1-5 kg m^2; the joint-space inertia of joints 1-4 (which the null space moves) is 0.5-2.7 kg m^2.
# Franka's example (franka_ros cartesian_impedance_example_controller) damps with 2 sqrt(k), i.e. for a
# unit inertia; here the damping is critical (times a ratio) for the representative values below, so the
# two lighter translational axes get the stated ratio and the heaviest about 0.6 of it.
IMPEDANCE_MASS = 6.0  # [kg], translational
IMPEDANCE_INERTIA = 0.5  # [kg m^2], rotational (the joint-7 axis is overdamped, the heaviest ~0.3-0.7)
NULLSPACE_INERTIA = 1.0  # [kg m^2]
# Null-space posture spring [N m/rad]: holds the elbow (the one redundant direction) near the reference's
# posture without driving the arm; Franka's example defaults to 0.5. With 10 (cerg_gym's default) the
# wall task's scripted start, 90 degrees of joint 1 from its reference, exceeded joint 1's speed limit
# (1.12 times it at 150 N/m), with 2 it stayed at 0.71 of the limits.
NULLSPACE_STIFFNESS = 2.0


def critical_damping(stiffness: float, inertia: float, ratio: float = 1.0) -> float:
    """Damping ``2 ratio sqrt(stiffness inertia)`` of a spring on an inertia: [N s/m] for a stiffness
    [N/m] on a mass [kg], [N m s/rad] for [N m/rad] on [kg m^2]. Franka's cartesian impedance example
    uses ``2 sqrt(stiffness)``, i.e. a unit inertia."""
    if not (stiffness > 0 and inertia > 0 and ratio > 0):
        raise ConfigError(f"critical_damping needs positive stiffness, inertia and ratio, got "
                          f"{stiffness!r}, {inertia!r}, {ratio!r}")
    return float(2.0 * ratio * np.sqrt(stiffness * inertia))


def cartesian_impedance(
    frame: str,
    translational_stiffness: float,
    rotational_stiffness: float,
    *,
    translational_ratio: float = 1.0,
    rotational_ratio: float = 1.0,
) -> CartesianImpedance:
    """The impedance baseline on ``frame`` with stiffness [N/m] and [N m/rad] and damping
    :func:`critical_damping` times ``translational_ratio`` / ``rotational_ratio`` on
    :data:`IMPEDANCE_MASS` / :data:`IMPEDANCE_INERTIA`; null space :data:`NULLSPACE_STIFFNESS`, critically
    damped on :data:`NULLSPACE_INERTIA`."""
    return CartesianImpedance(
        frame=frame,
        translational_stiffness=float(translational_stiffness),
        rotational_stiffness=float(rotational_stiffness),
        translational_damping=critical_damping(translational_stiffness, IMPEDANCE_MASS, translational_ratio),
        rotational_damping=critical_damping(rotational_stiffness, IMPEDANCE_INERTIA, rotational_ratio),
        nullspace_stiffness=NULLSPACE_STIFFNESS,
        nullspace_damping=critical_damping(NULLSPACE_STIFFNESS, NULLSPACE_INERTIA),
    )


# ---------------------------------------------------------------------------------------------- the tool
def tool_inertia(model: mujoco.MjModel, body: str, frame: str = HAND_FRAME) -> tuple[float, np.ndarray, np.ndarray]:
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
    model: mujoco.MjModel, body: str, frame: str = HAND_FRAME, tip: Sequence[float] = (0.0, 0.0, 0.0)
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


# ---------------------------------------------------------------------------------------------- kinematics
def frame_rotation(robot: RobotModel, q: np.ndarray, frame: str) -> np.ndarray:
    """World orientation of ``frame`` at ``q``; shape (3, 3)."""
    return robot.frame_pose(q, frame)[0]


def home_rotation(robot: RobotModel) -> np.ndarray:
    """The hand's world orientation at ``Q_HOME`` (tool axis straight down, hand x along world x)."""
    return frame_rotation(robot, pm.Q_HOME, HAND_FRAME)


def _dls_step(jacobian, error, q, posture, posture_gain, damping, lower, upper) -> np.ndarray:
    """One damped-least-squares step [rad], shape (n,): ``J' (J J' + damping^2 I)^-1 e`` plus the
    null-space pull ``(I - J^+ J) posture_gain (posture - q)``, over the joints not at a bound that the
    step would push out (those are locked and the step recomputed)."""
    n, rows = q.size, error.size
    free = np.ones(n, dtype=bool)
    at_lower, at_upper = q <= lower + 1e-9, q >= upper - 1e-9
    for _ in range(n):
        masked = jacobian * free
        step = masked.T @ np.linalg.solve(masked @ masked.T + damping**2 * np.eye(rows), error)
        null = np.eye(n) - np.linalg.pinv(masked, rcond=1e-6) @ masked
        step += free * (null @ (posture_gain * (posture - q)))
        blocked = free & ((at_lower & (step < 0)) | (at_upper & (step > 0)))
        if not np.any(blocked):
            return step
        free &= ~blocked
    return np.zeros(n)


def solve_ik(
    robot: RobotModel,
    point: PointRef,
    position: Sequence[float] | np.ndarray,
    q_start: np.ndarray | None = None,
    *,
    rotation: np.ndarray | None = None,
    axis: Sequence[float] | np.ndarray | None = None,
    posture: np.ndarray | None = None,
    posture_gain: float = 0.1,
    damping: float = 1e-3,
    tolerance: float = 1e-7,
    max_iterations: int = 500,
    max_step: float = 0.2,
    limit_margin: float = START_MARGIN,
) -> np.ndarray:
    """Joint configuration [rad], shape (n,), putting ``point`` at ``position`` [m] (3,) and, when given,
    the point's frame at the world ``rotation`` (3, 3), or the frame's ``z`` axis (the tool axis of the
    Panda's hand and flange) along the world direction ``axis`` (3,), normalised here. Deterministic.

    Damped least squares on the stacked task error: position [m]; then the orientation error
    ``log3(R_des R')`` [rad] (world axes), or the axis error ``-(z x a)`` with Jacobian
    ``skew(a) skew(z) J_w`` (``d(z x a)/dt = (w x z) x a``). Each iteration is
    ``dq = J' (J J' + damping^2 I)^-1 e + (I - J^+ J) posture_gain (posture - q)`` over the joints not
    pressed against a bound that the step would push out (those are locked for the iteration),
    shortened to at most ``max_step`` [rad], and ``q`` is clipped to the joint range shrunk by
    ``limit_margin`` [rad] (references off the limits, where the governor's joint-range field would fight
    them).

    Args:
        robot, point: the arm model and the point to place.
        position: the point's world position [m], shape (3,).
        q_start: start of the iteration [rad], shape (n,); default ``Q_HOME``. Warm-start a path here.
        rotation, axis: the orientation task, at most one of them (``None``: position only).
        posture: configuration [rad] favoured in the null space, shape (n,); default ``q_start``.
        posture_gain: null-space step towards ``posture`` per iteration, in [0, 1].
        damping: the least squares' damping ``lambda`` [m] > 0.
        tolerance: task-error norm ([m] and [rad] stacked) at which to stop, > 0.
        max_iterations: the iteration budget, >= 1.
        max_step: the largest step [rad] per iteration, > 0.
        limit_margin: distance [rad] >= 0 kept from the joint limits.

    Raises:
        InputError: a malformed target, rotation, axis or configuration (the message names it).
        ConfigError: a parameter out of range.
        ModelError: the error is still above ``tolerance`` after ``max_iterations`` (the message gives
            the target and the residual).
    """
    target = np.asarray(position, dtype=float)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise InputError(f"IK target position must be a finite 3-vector [m], got {position!r}")
    if rotation is not None and axis is not None:
        raise InputError("IK takes a target rotation or a target axis, not both")
    if rotation is not None:
        rotation = np.asarray(rotation, dtype=float)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise InputError(f"IK target rotation must be a 3x3 rotation matrix, got {rotation!r}")
    if axis is not None:
        axis = np.asarray(axis, dtype=float)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
            raise InputError(f"IK target axis must be a non-zero finite 3-vector, got {axis!r}")
        axis = axis / np.linalg.norm(axis)
    if not (damping > 0 and 0 <= posture_gain <= 1 and tolerance > 0 and int(max_iterations) >= 1
            and max_step > 0 and limit_margin >= 0):
        raise ConfigError(
            f"IK needs damping > 0, 0 <= posture_gain <= 1, tolerance > 0, max_iterations >= 1, max_step > 0, "
            f"limit_margin >= 0; got damping={damping!r}, posture_gain={posture_gain!r}, tolerance={tolerance!r}, "
            f"max_iterations={max_iterations!r}, max_step={max_step!r}, limit_margin={limit_margin!r}"
        )
    lower, upper = robot.q_lower + limit_margin, robot.q_upper - limit_margin
    if not np.all(lower < upper):
        raise ConfigError(f"limit_margin {limit_margin!r} rad leaves no joint range")
    q = np.clip(robot.check_q(pm.Q_HOME if q_start is None else q_start, "q_start"), lower, upper)
    rest = q.copy() if posture is None else robot.check_q(posture, "posture")
    frame = robot.frame_id(point.frame)
    error_norm = np.inf
    for _ in range(int(max_iterations)):
        error = target - robot.position(q, point)
        jacobian = robot.jacobian(q, point)  # leaves the frame's placement at q in robot.data
        if rotation is not None or axis is not None:
            current = robot.data.oMf[frame].rotation.copy()
            angular = robot.frame_jacobian(q, point.frame)[3:]
            if rotation is not None:
                error = np.concatenate([error, pin.log3(rotation @ current.T)])
                jacobian = np.vstack([jacobian, angular])
            else:
                z_axis = current[:, 2]
                error = np.concatenate([error, -np.cross(z_axis, axis)])
                jacobian = np.vstack([jacobian, pin.skew(axis) @ pin.skew(z_axis) @ angular])
        error_norm = float(np.linalg.norm(error))
        if error_norm < tolerance:
            return q
        step = _dls_step(jacobian, error, q, rest, posture_gain, damping, lower, upper)
        norm = float(np.linalg.norm(step))
        if norm > max_step:
            step *= max_step / norm
        q = np.clip(q + step, lower, upper)
    task = "" if rotation is None and axis is None else (" with the requested orientation" if axis is None
                                                         else f" with the tool axis along {axis.tolist()}")
    raise ModelError(
        f"IK did not reach position {target.tolist()} m of {point}{task}: error {error_norm:.2e} after "
        f"{max_iterations} iterations (unreachable, or blocked by the joint range less {limit_margin} rad)"
    )


# ---------------------------------------------------------------------------------------------- staging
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


# ---------------------------------------------------------------------------------------------- contact
def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of every geom on the arm and on the bodies fixed to it (tools); shape (k,)."""
    root = model.body("panda_link0").id
    return np.flatnonzero(model.body_rootid[model.geom_bodyid] == root)


def surface_contact(model: mujoco.MjModel, data: mujoco.MjData, surface: np.ndarray, robot: np.ndarray) -> Contact:
    """Contact between the geoms ``robot`` (ids, (k,)) and the geoms ``surface`` (ids, (m,)) in ``data``:
    touching when MuJoCo has such a contact, and the sum of their normal forces [N] (``mj_contactForce``,
    the normal component in the contact frame)."""
    count = data.ncon
    if count == 0:
        return Contact(touching=False, force=0.0)
    geom1, geom2 = data.contact.geom1[:count], data.contact.geom2[:count]
    pairs = (np.isin(geom1, surface) & np.isin(geom2, robot)) | (np.isin(geom2, surface) & np.isin(geom1, robot))
    indices = np.flatnonzero(pairs)
    if indices.size == 0:
        return Contact(touching=False, force=0.0)
    wrench, force = np.zeros(6), 0.0
    for index in indices:
        mujoco.mj_contactForce(model, data, int(index), wrench)
        force += wrench[0]
    return Contact(touching=True, force=float(force))


# ---------------------------------------------------------------------------------------------- whole-arm cover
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


# ---------------------------------------------------------------------------------------------- the envs
class PandaTaskEnv(ArmContactEnv):
    """Base of the Panda tasks: the controller the plant runs, the safety spec, the camera, the start.

    Args:
        controller: the law the plant runs, one of :data:`CONTROLLERS`:

            * ``"joint"`` (default): :func:`panda_joint_pd`, joint PD + gravity (paper eq. 4), the
              controller the CERG governs (``CERGWrapper`` filters its reference);
            * ``"cartesian_impedance"``: :class:`cerg_gym.controllers.CartesianImpedance` (Albu-Schaeffer,
              Ott and Hirzinger 2003, null-space posture), the paper's hardware baseline. Its reference is
              the same joint reference ``v`` (the action): the pose target is the pose of the task's tool
              frame at ``v``, the null-space posture is ``v``. It cannot be governed: the CERG closes the
              joint range at its horizon with the law's joint-offset bound, which this law does not have,
              so a ``CERGWrapper`` (``Governor``) on such an env raises
              :class:`cerg_gym.errors.ModelError`. Use it unfiltered, as the baseline.

            Either way the plant saturates the torque at Franka's limits, steps at :data:`PHYSICS_DT` and
            holds each action for :data:`CONTROL_DT`; ``safety_spec.law`` is the law the plant runs, so
            ``info["safety"]["energy"]`` is that law's own Lyapunov function: for the impedance
            ``1/2 qd' M qd + 1/2 e' K e + 1/2 (q - v)' Kn (q - v)`` (kinetic energy plus its virtual
            Cartesian and null-space springs), compared with the same task ``E_max``.
        impedance: the name of one of the task's tunings :attr:`IMPEDANCE` (only with
            ``controller="cartesian_impedance"``); ``None`` takes the task's :attr:`DEFAULT_IMPEDANCE`.
        render_mode, width, height: see :class:`cerg_gym.envs.base.ArmContactEnv`.

    Attributes:
        controller: the controller's name, as given.
        impedance: the impedance tuning's name, or ``None`` with the joint controller.

    Subclasses set the class attributes :attr:`IMPEDANCE` (name -> :class:`CartesianImpedance`, each on
    the task's tool frame), :attr:`DEFAULT_IMPEDANCE` and :attr:`CAMERA`, build the scene in ``_build``
    and publish the spec with :meth:`_panda_safety_spec`.
    """

    IMPEDANCE: ClassVar[Mapping[str, CartesianImpedance]] = MappingProxyType({})
    DEFAULT_IMPEDANCE: ClassVar[str] = ""
    CAMERA: ClassVar[str] = ""

    def __init__(self, *, controller: str = "joint", impedance: str | None = None, **kwargs) -> None:
        if controller not in CONTROLLERS:
            raise ConfigError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        if controller == "cartesian_impedance":
            name = self.DEFAULT_IMPEDANCE if impedance is None else impedance
            if name not in self.IMPEDANCE:
                raise ConfigError(
                    f"impedance must be one of {tuple(self.IMPEDANCE)} for {type(self).__name__}, got {impedance!r}"
                )
            law: ControllerLaw = self.IMPEDANCE[name]
        elif impedance is not None:
            raise ConfigError(
                f"impedance selects a tuning of controller='cartesian_impedance'; got impedance={impedance!r} "
                f"with controller={controller!r}"
            )
        else:
            name, law = None, panda_joint_pd()
        self.controller, self.impedance, self._law = controller, name, law
        super().__init__(**kwargs)

    def _panda_safety_spec(
        self, robot: RobotModel, soft: tuple[HalfSpace, ...], E_max: float, regions: tuple[Constraint, ...] = (),
        **governor_defaults: object
    ) -> SafetySpec:
        """The task's spec: the selected law on ``robot``, Franka's joint range, speed and torque limits and
        the scene's forbidden ``regions`` (:func:`keep_above`) as hard constraints, ``soft`` surfaces,
        ``E_max`` [J], and :data:`PANDA_GOVERNOR_DEFAULTS` updated by ``governor_defaults``."""
        self._law.check_robot(robot)  # the impedance's tool frame is in the model
        return SafetySpec(
            robot=robot,
            law=self._law,
            hard=(JointRange(), JointSpeed(), JointTorque(), *regions),
            soft=soft,
            E_max=E_max,
            control_dt=CONTROL_DT,
            physics_dt=PHYSICS_DT,
            governor_defaults={**PANDA_GOVERNOR_DEFAULTS, **governor_defaults},
        )

    def _camera(self):
        return self.CAMERA

    def _set_starts(self, start: np.ndarray, distant_offset: np.ndarray) -> None:
        """Set the read-only starts [rad] (n,) of :meth:`_paper_or_distant_start`: ``start_configuration``
        is ``start``, ``distant_configuration`` is ``start + distant_offset`` kept :data:`START_MARGIN`
        inside the joint range."""
        robot = self.safety_spec.robot
        self.start_configuration = np.array(start, dtype=float)
        self.start_configuration.setflags(write=False)
        self.distant_configuration = np.clip(
            self.start_configuration + distant_offset, robot.q_lower + START_MARGIN, robot.q_upper - START_MARGIN
        )
        self.distant_configuration.setflags(write=False)

    def _paper_or_distant_start(self, options: dict) -> np.ndarray:
        """The start [rad] (n,) of the tasks whose ``reset`` option ``start`` is ``"paper"`` (default:
        ``self.start_configuration``) or ``"distant"`` (``self.distant_configuration``), perturbed
        uniformly by ``self.start_noise`` [rad] (``self.np_random``) and kept :data:`START_MARGIN` inside
        the joint range. Raises :class:`ConfigError` naming an unknown start."""
        start = options.get("start", "paper")
        if start == "paper":
            q = self.start_configuration.copy()
        elif start == "distant":
            q = self.distant_configuration.copy()
        else:
            raise ConfigError(f"options['start'] must be 'paper' or 'distant', got {start!r}")
        robot = self.safety_spec.robot
        if self.start_noise > 0:
            q = q + self.np_random.uniform(-self.start_noise, self.start_noise, size=robot.n)
        return np.clip(q, robot.q_lower + START_MARGIN, robot.q_upper - START_MARGIN)
