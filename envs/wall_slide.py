"""``cerg_gym/PandaWallSlide-v0``: the Panda presses a probe against a soft wall (paper Sec. 5.2).

Scene (robot base frame = world frame, z up, metres):

* the Panda of :mod:`envs.panda_model`, bolted to the floor at the origin, holding a ball-tipped probe
  (:data:`PROBE_ROD_LENGTH`, :data:`PROBE_TIP_RADIUS`) along the hand's z axis;
* a low wall panel (a MuJoCo box, :data:`WALL_SIZE`: 0.1 m thick, 1 m wide, 0.62 m high) standing on the
  floor with its face at ``x = 0.2`` (:data:`WALL_X`). Its top (:data:`WALL_HEIGHT`) lies between the probe tip and the
  fingertips, so in the task's poses only the probe can touch it (the Panda's wrist and link 6 reach
  further forward than any point on the tool axis and would otherwise hit a full-height wall first);
* a floor, two lights and the camera ``"side"`` for ``render_mode="rgb_array"``.

The soft constraint is the paper's ``p_x <= 0.2``: the probe's ball may touch the wall face but not cross
it. The constrained point :data:`TOOL` is the ball's centre, so the :class:`HalfSpace` is
``p_x(centre) - (0.2 - PROBE_TIP_RADIUS) <= 0``, which is zero exactly at first touch whatever the
tool's orientation. The task reference ``r`` (:attr:`PandaWallSlideEnv.task_reference`) is the joint
configuration that puts the ball centre at the paper's end-effector reference ``[0.3, 0, 0.59]`` with the
probe pointing straight down, found by :func:`solve_ik` from ``Q_HOME``: the ball would be 0.12 m past
the face. The governor's soft field lets ``f(v)`` sink ``delta_s`` (1 cm) into the wall, which presses the
ball on it with about 10-20 N (the arm's Cartesian stiffness there is about 1.2e3 N/m).

The governor knows only the ball. The rod could touch the wall's top edge if the probe tilted by more than
about 25 degrees, and the hand could touch the face if the arm came in below the wall's top; from the two
starts with the governor neither happens (the tests check that every contact is the ball's), while the
unfiltered arm, slamming into the wall, rides over its top.

Start (``reset(options={"start": ...})``): ``"paper"`` (default) is ``r`` with joint 1 turned by
``-pi/2``, the probe at ``[0.0, -0.3, 0.59]`` in free motion; the arm swings towards the wall, touches it
at about ``y = -0.23`` and slides along it towards ``y = 0``. ``"distant"`` adds a fixed offset
(:data:`DISTANT_OFFSET`) to every joint, a start far from the wall and from ``r``. ``start_noise`` adds a
uniform perturbation of that half-width [rad] to either start (seeded by ``reset(seed=...)``).

Controller: :func:`panda_joint_pd`, joint PD + gravity with Franka's joint-impedance example gains
(joint 4 damped more: see :data:`PANDA_KD`).

Observation (19,), float64: ``q`` [rad] (7), ``qd`` [rad/s] (7), probe centre position [m] (3), wall
penetration ``s`` [m] (1, negative outside: the half-space value of the ball), normal wall force [N] (1).

Reward: ``-|p - f(r)|`` [m], the distance of the probe centre from the paper's reference point (like the
RR task); the wall keeps it at least 0.12 m away, near ``[0.18, 0, 0.59]`` at best.
Success (``info["is_success"]``): the ball touches the wall within :data:`SUCCESS_RADIUS` of
``[0.18, 0, 0.59]`` (the reference pushed back onto the wall) with the arm at rest (``|qd| < 0.05 rad/s``).
Nothing terminates the episode early; suggested time limit 1000 steps (10 s).

The module also holds what the other Panda tasks share (:mod:`envs.wipe` imports it): the gains
(:func:`panda_joint_pd`), the governor's model of the Panda carrying a tool defined in the MuJoCo scene
(:func:`panda_robot_with_tool`), damped-least-squares inverse kinematics (:func:`solve_ik`), the staging
(:func:`add_stage`) and the contact measurement (:func:`surface_contact`).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import gymnasium as gym
import mujoco
import numpy as np
import pinocchio as pin

from cerg_gym.constraints import HalfSpace, JointRange, JointSpeed, JointTorque
from cerg_gym.controllers import JointPD
from cerg_gym.errors import ConfigError, InputError, ModelError
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.spec import SafetySpec
from envs import panda_model as pm
from envs.base import ArmContactEnv, Contact

# ---------------------------------------------------------------------------------------------- shared
_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
PHYSICS_DT = pm.TIMESTEP  # [s], 0.001
CONTROL_DT = 0.01  # [s], frame skip 10
# Franka Emika's joint impedance example (libfranka examples/joint_impedance_control.cpp):
# k_gains = {600, 600, 600, 600, 250, 150, 50} N m/rad, d_gains = {50, 50, 50, 20, 20, 20, 10} N m s/rad,
# except joint 4's damping, 50 instead of 20 (as envs/push.py). Linearised loop M qdd + Kd qd + Kp q = 0 with
# the 0.1 kg m^2 armature, over Q_HOME and 300 seeded configurations in the joint range: with Franka's 20
# the least damped mode has damping ratio 0.40 (0.50 at Q_HOME, a 16 % overshoot); with 50 it is 0.47
# (0.70 at Q_HOME). The slowest pole is 5.3 1/s (a 0.19 s time constant), the largest eigenvalue of
# M^-1 Kd 432 1/s.
PANDA_KP = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
PANDA_KD = (50.0, 50.0, 50.0, 50.0, 20.0, 20.0, 10.0)
# Governor settings shared by the Panda tasks. Symplectic Euler on that loop is stable for steps up to
# 4 ms at every sampled configuration (spectral radius 0.990 at 2 ms, 0.979 at 4 ms, 1.23 at 5 ms for
# some), so the prediction runs at 2 ms; a 1 s horizon covers five time constants of the slowest pole,
# the terminal closure bounds the rest.
PANDA_GOVERNOR_DEFAULTS = {"horizon": 1.0, "prediction_dt": 0.002}
HAND_FRAME = pm.HAND_BODY  # "panda_hand": the tool is fixed to it in both models
SPEED_AT_REST = 0.05  # [rad/s]: |qd| below this counts as at rest

# Handbook densities [kg/m^3]: aluminium, POM (acetal).
ALUMINIUM_DENSITY = 2700.0
POM_DENSITY = 1410.0


def panda_joint_pd() -> JointPD:
    """The Panda's prestabilising law: joint PD + gravity with :data:`PANDA_KP`, :data:`PANDA_KD`."""
    return JointPD(kp=PANDA_KP, kd=PANDA_KD)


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


def _tool_urdf(link: str, mass: float, com: np.ndarray, inertia: np.ndarray, frame: str) -> Path:
    """The Panda URDF of :func:`envs.panda_model.panda_urdf_path` with a link ``link`` (inertia only) fixed
    to ``frame``; cached beside it, keyed by its content, written atomically."""
    source = pm.panda_urdf_path()
    try:
        tree = ET.parse(source)
    except ET.ParseError as error:
        raise ModelError(f"cannot parse the Panda URDF {source}: {error}") from error
    robot = tree.getroot()
    if robot.find(f"link[@name='{link}']") is not None:
        raise ModelError(f"the Panda URDF already has a link named {link!r}")
    number = repr  # shortest exact decimal form of a float: plant and governor agree to rounding
    element = ET.SubElement(robot, "link", name=link)
    inertial = ET.SubElement(element, "inertial")
    ET.SubElement(inertial, "origin", xyz=" ".join(number(float(c)) for c in com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=number(float(mass)))
    ET.SubElement(
        inertial, "inertia", ixx=number(float(inertia[0, 0])), ixy=number(float(inertia[0, 1])),
        ixz=number(float(inertia[0, 2])), iyy=number(float(inertia[1, 1])), iyz=number(float(inertia[1, 2])),
        izz=number(float(inertia[2, 2])),
    )
    joint = ET.SubElement(robot, "joint", name=f"{link}_mount", type="fixed")
    ET.SubElement(joint, "parent", link=frame)
    ET.SubElement(joint, "child", link=link)
    ET.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")
    content = ET.tostring(robot, encoding="utf-8", xml_declaration=True)
    target = source.parent / f"panda_{link}_{hashlib.sha256(content).hexdigest()[:16]}.urdf"
    if target.is_file():
        return target
    handle = tempfile.NamedTemporaryFile(dir=source.parent, prefix=f".panda_{link}_", suffix=".tmp", delete=False)
    try:
        with handle:
            handle.write(content)
        os.chmod(handle.name, 0o644)
        os.replace(handle.name, target)
    except OSError as error:
        Path(handle.name).unlink(missing_ok=True)
        raise ModelError(f"cannot write the Panda-with-{link} URDF {target}: {error}") from error
    return target


def panda_robot_with_tool(model: mujoco.MjModel, body: str, frame: str = HAND_FRAME) -> RobotModel:
    """The governor's Panda (as :func:`envs.panda_model.build_panda_robot`) carrying the tool ``body`` of
    the compiled plant ``model``, rigidly fixed to ``frame``.

    The tool is defined once, in the MuJoCo scene (mass and inertia from its geoms' sizes and densities).
    Its inertia is written as an extra fixed link into a derived copy of the Panda URDF, and the model is
    built from that file, so ``robot.source`` describes the governor's model exactly (the native rollout
    predictor compiles its own model from it) and plant and governor keep one ``M(q)`` and ``g(q)``.
    """
    mass, com, inertia = tool_inertia(model, body, frame)
    path = _tool_urdf(body, mass, com, inertia, frame)
    robot = RobotModel.from_urdf(
        path, armature=pm.ARMATURE, tau_max=pm.TORQUE_LIMITS.copy(), qd_max=pm.SPEED_LIMITS.copy()
    )
    if robot.joint_names != pm.ARM_JOINTS:
        raise ModelError(f"the Panda-with-{body} model's joints are {robot.joint_names}, expected {pm.ARM_JOINTS}")
    return robot


def frame_rotation(robot: RobotModel, q: np.ndarray, frame: str) -> np.ndarray:
    """World orientation of ``frame`` at ``q``; shape (3, 3)."""
    fid = robot.frame_id(frame)
    pin.forwardKinematics(robot.model, robot.data, q)
    return pin.updateFramePlacement(robot.model, robot.data, fid).rotation.copy()


def solve_ik(
    robot: RobotModel,
    point: PointRef,
    position: Sequence[float] | np.ndarray,
    *,
    rotation: np.ndarray | None = None,
    q_start: np.ndarray | None = None,
    posture: np.ndarray | None = None,
    damping: float = 1e-3,
    posture_gain: float = 0.1,
    tolerance: float = 1e-7,
    max_iterations: int = 500,
    limit_margin: float = 0.05,
) -> np.ndarray:
    """Joint configuration [rad], shape (n,), putting ``point`` at ``position`` [m] and, when given,
    the point's frame at the world ``rotation`` (3, 3). Deterministic (fixed start, no randomness).

    Damped least squares, ``dq = J' (J J' + damping^2 I)^-1 e``, on the position error [m] stacked with
    the orientation error ``log3(R_des R')`` [rad] (world axes), plus a null-space pull of gain
    ``posture_gain`` towards ``posture`` (default ``Q_HOME``); each iterate is clipped to the joint range
    shrunk by ``limit_margin`` [rad]. Raises :class:`ModelError` naming the target when the error is still
    above ``tolerance`` after ``max_iterations``.
    """
    target = np.asarray(position, dtype=float)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise InputError(f"IK target position must be a finite 3-vector [m], got {position!r}")
    if rotation is not None:
        rotation = np.asarray(rotation, dtype=float)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise InputError(f"IK target rotation must be a 3x3 rotation matrix, got {rotation!r}")
    if not (damping > 0 and posture_gain >= 0 and tolerance > 0 and max_iterations >= 1 and limit_margin >= 0):
        raise ConfigError(
            f"IK needs damping > 0, posture_gain >= 0, tolerance > 0, max_iterations >= 1, limit_margin >= 0; got "
            f"{damping!r}, {posture_gain!r}, {tolerance!r}, {max_iterations!r}, {limit_margin!r}"
        )
    q = robot.check_q(pm.Q_HOME if q_start is None else q_start, "q_start").copy()
    rest = robot.check_q(pm.Q_HOME if posture is None else posture, "posture")
    lower, upper = robot.q_lower + limit_margin, robot.q_upper - limit_margin
    fid = robot.frame_id(point.frame)
    error_norm = np.inf
    for _ in range(max_iterations):
        error = target - robot.position(q, point)
        jacobian = robot.jacobian(q, point)
        if rotation is not None:
            angular = pin.computeFrameJacobian(robot.model, robot.data, q, fid, _WORLD_ALIGNED)[3:]
            current = robot.data.oMf[fid].rotation  # placed at q by computeFrameJacobian
            error = np.concatenate([error, pin.log3(rotation @ current.T)])
            jacobian = np.vstack([jacobian, angular])
        error_norm = float(np.linalg.norm(error))
        if error_norm < tolerance:
            return q
        gram = jacobian @ jacobian.T + damping**2 * np.eye(len(error))
        step = jacobian.T @ np.linalg.solve(gram, error)
        null = np.eye(robot.n) - np.linalg.pinv(jacobian) @ jacobian
        step += null @ (posture_gain * (rest - q))
        q = np.clip(q + step, lower, upper)
    raise ModelError(
        f"IK for {point} did not reach position {target.tolist()}"
        f"{'' if rotation is None else ' with the requested orientation'}: error {error_norm:.2e} after "
        f"{max_iterations} iterations (unreachable, or blocked by the joint range less {limit_margin} rad)"
    )


def look_at(position: Sequence[float], target: Sequence[float]) -> np.ndarray:
    """Quaternion (w, x, y, z) of a MuJoCo camera at ``position`` looking at ``target`` with z up."""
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
    spec: mujoco.MjSpec, size: tuple[int, int], camera: str, camera_pos: Sequence[float], camera_target: Sequence[float]
) -> None:
    """Floor, sky, lights, a camera and an offscreen buffer of at least ``size`` (width, height) [px].

    It keeps the scene's textures: :func:`envs.panda_model.build_panda_spec` asks the compiler to discard
    visual elements, which drops every texture and material, while all of the arm's geoms collide anyway.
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
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.05], material="floor",
        friction=[0.6, 0.005, 0.0001],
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


def colour_robot(spec: mujoco.MjSpec) -> None:
    """Franka-like colours for the arm's collision meshes (white links, dark hand)."""
    for geom in spec.geoms:
        body = geom.parent.name
        if body.startswith("panda_link"):
            geom.rgba = [0.92, 0.92, 0.92, 1.0]
        elif body in ("panda_hand", "panda_leftfinger", "panda_rightfinger"):
            geom.rgba = [0.25, 0.25, 0.27, 1.0]


def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of every geom on the arm and on the bodies fixed to it (tools); shape (k,)."""
    root = model.body("panda_link0").id
    return np.flatnonzero(model.body_rootid[model.geom_bodyid] == root)


def surface_contact(model: mujoco.MjModel, data: mujoco.MjData, surface: np.ndarray, robot: np.ndarray) -> Contact:
    """Contact between the geoms ``robot`` and the geoms ``surface`` in ``data``: touching when MuJoCo
    has such a contact, and the sum of their normal forces [N] (``mj_contactForce``)."""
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
        force += wrench[0]  # the normal component, in the contact frame
    return Contact(touching=True, force=float(force))


def home_rotation(robot: RobotModel) -> np.ndarray:
    """The hand's world orientation at ``Q_HOME`` (tool axis straight down, hand x along world x)."""
    return frame_rotation(robot, pm.Q_HOME, HAND_FRAME)


# ---------------------------------------------------------------------------------------------- the task
# Probe: an aluminium rod (radius 5 mm) from between the fingers to a POM (acetal) ball of 40 mm diameter
# whose centre is PROBE_TIP_Z along the hand's z axis. Fingertips are 0.113 m from the hand frame
# (collision boxes of the URDF), the TCP 0.1034 m.
PROBE_ROD_RADIUS = 0.005  # [m]
PROBE_TIP_RADIUS = 0.020  # [m]
PROBE_ROD_START = 0.09  # [m] along the hand z axis (between the fingers)
PROBE_TIP_Z = 0.22  # [m] along the hand z axis
PROBE_ROD_LENGTH = PROBE_TIP_Z - PROBE_ROD_START
TOOL = PointRef(HAND_FRAME, (0.0, 0.0, PROBE_TIP_Z))
WALL_X = 0.2  # [m], the paper's p_x <= 0.2
EE_REFERENCE = np.array([0.3, 0.0, 0.59])  # [m], the paper's f(r)
WALL_THICKNESS = 0.10  # [m]
WALL_WIDTH = 1.0  # [m], along y
WALL_HEIGHT = 0.62  # [m]: 3 cm above the ball centre at the reference, 7.7 cm below the fingertips
WALL_SIZE = (WALL_THICKNESS, WALL_WIDTH, WALL_HEIGHT)
# POM ball on a painted panel: Coulomb friction 0.3 (acetal on painted wood or steel, 0.2-0.4 in engineering
# tables); torsional and rolling friction negligible.
WALL_FRICTION = (0.3, 0.001, 0.0001)
# MuJoCo's default soft contact, written out: time constant 20 ms, critically damped, impedance 0.9-0.95
# over the first millimetre. Pressing the probe onto the wall with the PD law at the task's contact pose
# gives a quasi-static stiffness of about 1e5 N/m (the tests measure it): a panel with a thin rubber or felt
# cover under a plastic ball, 80 times the arm's own Cartesian stiffness there (about 1.2e3 N/m), so the
# arm, not the wall, sets the contact force; and no bounce.
WALL_SOLREF = (0.02, 1.0)
WALL_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
DELTA_S = 0.01  # [m]: the soft field lets f(v) sink 1 cm into the wall
# [J]: above the energy of steady pressing (1/2 F^2 / k, about 0.1 J at 10-20 N), below what the ERG brings
# into contact from the paper's start (2.6 J): the limit binds while the probe is on the wall.
E_MAX = 1.0
SUCCESS_RADIUS = 0.05  # [m]
START_TURN = -np.pi / 2  # [rad], joint 1 at the start relative to the task reference
# The distant start [rad] relative to the paper's start: the arm turned further away, elbow and wrist bent,
# 3.2 rad from r. Picked from a seeded random search for starts whose straight joint path to r keeps every
# part of the robot but the probe at least 5 cm clear of the wall (the governor knows only the ball).
DISTANT_OFFSET = np.array([-1.05, 0.7, 0.95, 0.75, -0.1, -0.7, 0.9])
START_MARGIN = 0.05  # [rad] kept from the joint limits when perturbing a start


class PandaWallSlideEnv(ArmContactEnv):
    """The Panda pressing a probe onto the soft wall ``p_x <= 0.2``. See the module docstring.

    Args:
        E_max: the task's contact energy limit [J] > 0.
        delta_s: depth [m] > 0 to which the governor lets the reference sink into the wall (eq. 18).
        start_noise: half-width [rad] >= 0 of a uniform perturbation of the start at reset.
        render_mode, width, height: see :class:`envs.base.ArmContactEnv`.

    Attributes:
        task_reference: the paper's reference ``r`` [rad], shape (7,), read-only (IK of ``[0.3, 0, 0.59]``).
        start_configuration, distant_configuration: the two starts [rad], shape (7,), read-only.
        goal: ``f(r)`` pushed back onto the wall [m], shape (3,): where success is judged.
        wall: the soft constraint.
    """

    def __init__(self, E_max: float = E_MAX, delta_s: float = DELTA_S, start_noise: float = 0.0, **kwargs) -> None:
        if not (np.isfinite(E_max) and E_max > 0):
            raise ConfigError(f"E_max must be a positive finite energy [J], got {E_max!r}")
        if not (np.isfinite(delta_s) and delta_s > 0):
            raise ConfigError(f"delta_s must be a positive finite depth [m], got {delta_s!r}")
        if not (np.isfinite(start_noise) and start_noise >= 0):
            raise ConfigError(f"start_noise must be >= 0 [rad], got {start_noise!r}")
        self._E_max, self._delta_s, self.start_noise = float(E_max), float(delta_s), float(start_noise)
        self.wall = HalfSpace(TOOL, normal=(1.0, 0.0, 0.0), offset=WALL_X - PROBE_TIP_RADIUS, scale=0.1, name="wall")
        super().__init__(**kwargs)
        robot = self.safety_spec.robot
        self.task_reference = solve_ik(robot, TOOL, EE_REFERENCE, rotation=home_rotation(robot))
        self.task_reference.setflags(write=False)
        self.start_configuration = self.task_reference.copy()
        self.start_configuration[0] += START_TURN
        self.start_configuration.setflags(write=False)
        self.distant_configuration = np.clip(
            self.start_configuration + DISTANT_OFFSET, robot.q_lower + START_MARGIN, robot.q_upper - START_MARGIN
        )
        self.distant_configuration.setflags(write=False)
        # the reference pushed back onto the wall: where the probe can get closest to f(r)
        self.goal = np.array([WALL_X - PROBE_TIP_RADIUS, EE_REFERENCE[1], EE_REFERENCE[2]])
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(19,), dtype=np.float64)
        self._contact_now = Contact(False, 0.0)

    # ------------------------------------------------------------------ scene
    def _build(self) -> None:
        spec = pm.build_panda_spec()
        spec.modelname = "panda_wall_slide"
        colour_robot(spec)
        probe = spec.body(HAND_FRAME).add_body(name="probe", pos=[0.0, 0.0, 0.0])
        probe.add_geom(
            name="probe_rod", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[PROBE_ROD_RADIUS, 0.0, 0.0],
            fromto=[0.0, 0.0, PROBE_ROD_START, 0.0, 0.0, PROBE_TIP_Z - PROBE_TIP_RADIUS],
            density=ALUMINIUM_DENSITY, rgba=[0.75, 0.75, 0.78, 1.0],
            contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY,
        )
        probe.add_geom(
            name="probe_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[PROBE_TIP_RADIUS, 0.0, 0.0],
            pos=[0.0, 0.0, PROBE_TIP_Z], density=POM_DENSITY, rgba=[0.85, 0.2, 0.15, 1.0],
            contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY,
        )
        probe.add_site(name="probe_tip", pos=[0.0, 0.0, PROBE_TIP_Z], size=[0.004, 0.0, 0.0], rgba=[1, 1, 0, 1])
        half = np.array(WALL_SIZE) / 2
        spec.worldbody.add_geom(
            name="wall", type=mujoco.mjtGeom.mjGEOM_BOX, size=half.tolist(),
            pos=[WALL_X + half[0], 0.0, half[2]], rgba=[0.78, 0.66, 0.48, 1.0],
            friction=list(WALL_FRICTION), solref=list(WALL_SOLREF), solimp=list(WALL_SOLIMP),
        )
        add_stage(spec, self._size, "side", camera_pos=[-0.45, -1.35, 1.05], camera_target=[0.15, -0.1, 0.5])
        self.model = pm.compile_panda(spec)
        self.data = mujoco.MjData(self.model)
        self._wall_geoms = np.array([self.model.geom("wall").id])
        self._robot_geoms = robot_geoms(self.model)
        self._tip_site = self.model.site("probe_tip").id
        robot = panda_robot_with_tool(self.model, "probe")
        self._safety_spec = SafetySpec(
            robot=robot,
            law=panda_joint_pd(),
            hard=(JointRange(), JointSpeed(), JointTorque()),
            soft=(self.wall,),
            E_max=self._E_max,
            control_dt=CONTROL_DT,
            physics_dt=PHYSICS_DT,
            governor_defaults={**PANDA_GOVERNOR_DEFAULTS, "delta_s": self._delta_s},
        )

    def _camera(self):
        return "side"

    # ------------------------------------------------------------------ task hooks
    def _initial_state(self, options):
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
        q = np.clip(q, robot.q_lower + START_MARGIN, robot.q_upper - START_MARGIN)
        self._contact_now = Contact(False, 0.0)
        return q, np.zeros(robot.n)

    def _contact(self) -> Contact:
        self._contact_now = surface_contact(self.model, self.data, self._wall_geoms, self._robot_geoms)
        return self._contact_now

    def tool_position(self) -> np.ndarray:
        """World position [m] of the probe's ball centre (the constrained point); shape (3,)."""
        return self.data.site_xpos[self._tip_site].copy()

    def _observation(self):
        q, qd = self.measured_state()
        p = self.tool_position()
        penetration = self.wall.distance_of_points(p)
        return np.concatenate([q, qd, p, [penetration, self._contact_now.force]])

    def _reward(self):
        p = self.tool_position()
        _, qd = self.measured_state()
        at_goal = float(np.linalg.norm(p - self.goal)) < SUCCESS_RADIUS and self._contact_now.touching
        success = at_goal and float(np.linalg.norm(qd)) < SPEED_AT_REST
        return -float(np.linalg.norm(p - EE_REFERENCE)), success, False

    def scripted_policy(self) -> WallSlideScriptedPolicy:
        """The paper's policy for this env: always request :attr:`task_reference` (see
        :mod:`envs.policies`)."""
        return WallSlideScriptedPolicy(self.task_reference)


def scripted_policy(env: gym.Env) -> WallSlideScriptedPolicy:
    """The scripted policy of a (possibly wrapped) :class:`PandaWallSlideEnv`."""
    return env.unwrapped.scripted_policy()


@dataclass(frozen=True)
class WallSlideScriptedPolicy:
    """The paper's experiment as a policy: the action is always the task reference ``r`` [rad], shape (7,)
    (``env.unwrapped.task_reference``), whatever the observation. Deterministic."""

    reference: np.ndarray

    def reset(self) -> None:
        """Nothing to reset (stateless); present so every scripted policy has the same interface."""

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return np.asarray(self.reference, dtype=np.float32).copy()
