"""The Franka Emika Panda, defined once for the plant (MuJoCo) and the governor (Pinocchio).

The only source of the robot is the URDF shipped by the ``example-robot-data`` PyPI package (docs/design.md §5).
:func:`panda_urdf_path` derives one cached URDF from it, and *both* simulators load that file:

* ``package://`` mesh paths become absolute paths; visual meshes point at the STL collision meshes (MuJoCo
  cannot read the DAE visual meshes, and its URDF importer discards visual geoms anyway);
* the two finger joints become ``fixed`` (fingers closed, i.e. at their zero position), so the arm has
  7 DoF in both models and the finger masses stay attached to the hand in both;
* the joints' ``<dynamics>`` tags (Gazebo damping values, not Franka's) are dropped: the plant has no joint
  damping or friction, and the governor's model has none either.

:func:`build_panda_robot` returns the governor's :class:`cerg_gym.robot.RobotModel`;
:func:`build_panda_spec` returns a :class:`mujoco.MjSpec` of the bare arm (torque motors, flange and TCP
sites) to which the environments add their scene; :func:`compile_panda` compiles a spec and checks the arm.

Frames: the flange is Pinocchio's frame ``panda_link8`` (Franka's flange frame F, 0.107 m along the z
axis of link 7) and MuJoCo's site ``flange`` on body ``panda_link8``; the tool centre point is frame
``panda_hand_tcp`` (0.1034 m beyond the flange along the hand's z axis) and site ``tcp``.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from cerg_gym.envs.arm import (ROBOT_CONAFFINITY, ROBOT_CONTYPE, arm_plant_spec, cache_dir, parse_urdf,  # noqa: F401
                               readable_meshes, write_cached)
from cerg_gym.errors import ModelError
from cerg_gym.robot import PointRef, RobotModel

# ---------------------------------------------------------------------------------------------- constants
# Franka Emika, "Robot and interface specifications", Franka Control Interface documentation
# (https://frankaemika.github.io/docs/control_parameters.html, "Limits for Panda"): joint torque limits
# tau_max and joint velocity limits dq_max. The URDF's effort/velocity limits carry the same numbers; the
# joint position limits q_min/q_max of that page are the URDF's ranges, which are read from the file.
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # [N m], shape (7,)
SPEED_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # [rad/s], shape (7,)
# Reflected rotor inertia added to every joint [kg m^2] (0.1 as in common Panda MJCF models, docs/design.md §5).
ARMATURE = 0.1
# The usual "ready" pose of the Panda [rad], shape (7,); inside the joint ranges.
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
GRAVITY = np.array([0.0, 0.0, -9.81])  # [m/s^2], world frame, both models
TIMESTEP = 0.001  # plant integration step [s]

for _constant in (TORQUE_LIMITS, SPEED_LIMITS, Q_HOME, GRAVITY):
    _constant.setflags(write=False)

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
FLANGE_FRAME = "panda_link8"
TCP_FRAME = "panda_hand_tcp"
HAND_BODY = "panda_hand"
BASE_BODY = "panda_link0"  # the arm's root body, fixed to the world: the robot is its subtree
HAND_FRAME = HAND_BODY  # the governor's frame of the hand body: the probe and the eraser are fixed to it
FLANGE_SITE = "flange"
TCP_SITE = "tcp"
FLANGE = PointRef(FLANGE_FRAME)
TCP = PointRef(TCP_FRAME)
ACTUATORS = tuple(f"{joint}_motor" for joint in ARM_JOINTS)

_DISTRIBUTION = "example-robot-data"
_URDF_IN_PACKAGE = "robots/panda_description/urdf/panda.urdf"
# Bump when the rewriting below changes, so stale cache files are not reused.
_REWRITE_VERSION = "1"


# ---------------------------------------------------------------------------------------------- the URDF
def _source_urdf() -> Path:
    """The Panda URDF installed by the ``example-robot-data`` distribution."""
    searched: list[str] = []
    try:
        dist = importlib.metadata.distribution(_DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        dist = None
    if dist is not None:
        for entry in dist.files or ():
            if entry.as_posix().endswith(_URDF_IN_PACKAGE):
                path = Path(dist.locate_file(entry)).resolve()
                if path.is_file():
                    return path
                searched.append(str(path))
    # cmeel installs the package's data under <site-packages>/cmeel.prefix/share/example-robot-data
    relative = Path("cmeel.prefix", "share", _DISTRIBUTION, _URDF_IN_PACKAGE)
    for entry in sys.path:
        if not entry:
            continue
        base = Path(entry)
        for candidate in (base / relative, *(parent / relative for parent in base.parents[:5])):
            if candidate.is_file():
                return candidate.resolve()
            searched.append(str(candidate))
    raise ModelError(
        f"cannot find {_URDF_IN_PACKAGE} of the {_DISTRIBUTION!r} package "
        f"(installed: {dist is not None}); looked at {searched[:6]}{' ...' if len(searched) > 6 else ''}; "
        f"install it with `pip install {_DISTRIBUTION}`"
    )


def _rewrite(source: Path) -> bytes:
    """The cached URDF's content: absolute STL meshes, fixed fingers, no ``<dynamics>``."""
    robot = parse_urdf(source)
    readable_meshes(robot, source)  # absolute STL meshes (the DAE visuals replaced by the collision STLs)

    joints = {joint.get("name"): joint for joint in robot.iter("joint")}
    missing = [name for name in (*ARM_JOINTS, *FINGER_JOINTS) if name not in joints]
    if missing:
        raise ModelError(f"the Panda URDF {source} lacks the joints {missing}; it has {sorted(joints)}")
    for name in FINGER_JOINTS:
        finger = joints[name]
        # At finger position 0 the child frame is the joint origin, so 'fixed' keeps the same geometry.
        finger.set("type", "fixed")
        for tag in ("axis", "limit", "mimic", "dynamics", "safety_controller", "calibration"):
            for child in finger.findall(tag):
                finger.remove(child)
    for joint in joints.values():
        for child in joint.findall("dynamics"):
            joint.remove(child)

    comment = ET.Comment(f" generated by cerg-gym envs/panda_model.py (rewrite {_REWRITE_VERSION}) from {source} ")
    comment.tail = robot.text
    robot.insert(0, comment)
    return ET.tostring(robot, encoding="utf-8", xml_declaration=True)


def panda_urdf_path() -> Path:
    """Path of the Panda URDF that both MuJoCo and Pinocchio load (see the module docstring).

    The file is derived from the ``example-robot-data`` package's ``panda.urdf`` once and cached, keyed by
    a hash of the source file, of its location (the mesh paths in it are absolute) and of the rewriting
    version. It is written atomically (temporary file, then ``os.replace``), so concurrent processes
    never read a partial file.
    """
    source = _source_urdf()
    key = hashlib.sha256()
    key.update(source.read_bytes())
    key.update(str(source).encode())
    key.update(_REWRITE_VERSION.encode())
    directory = cache_dir()
    target = directory / f"panda_{key.hexdigest()[:16]}.urdf"
    if target.is_file():
        return target
    return write_cached(target, _rewrite(source))


# ---------------------------------------------------------------------------------------------- governor
def build_panda_robot() -> RobotModel:
    """The governor's model of the Panda: 7 DoF (fingers fixed), armature :data:`ARMATURE` [kg m^2] on every
    joint, torque limits :data:`TORQUE_LIMITS` [N m], speed limits :data:`SPEED_LIMITS` [rad/s], joint ranges
    from the URDF, gravity :data:`GRAVITY`. Its flange point is :data:`FLANGE`, its tool point :data:`TCP`.
    """
    # The fingers are 'fixed' joints in panda_urdf_path(): Pinocchio merges them into the hand, as
    # locking them at 0 with buildReducedModel would.
    robot = RobotModel.from_urdf(
        panda_urdf_path(), armature=ARMATURE, tau_max=TORQUE_LIMITS.copy(), qd_max=SPEED_LIMITS.copy()
    )
    if robot.joint_names != ARM_JOINTS:
        raise ModelError(f"the Panda model's joints are {robot.joint_names}, expected {ARM_JOINTS}")
    if not np.allclose(robot.model.gravity.linear, GRAVITY):
        raise ModelError(f"Pinocchio's gravity is {robot.model.gravity.linear}, expected {GRAVITY}")
    for frame in (FLANGE_FRAME, TCP_FRAME):
        robot.frame_id(frame)  # raises ModelError naming the frames if missing
    return robot


# ---------------------------------------------------------------------------------------------- plant
def build_panda_spec() -> mujoco.MjSpec:
    """The plant: an :class:`mujoco.MjSpec` of the bare Panda, ready for a scene to be added.

    * compiled from :func:`panda_urdf_path`; static bodies are *not* fused, so every URDF link is a body
      of the same name (``panda_link0`` ... ``panda_link8``, ``panda_hand``, ``panda_hand_tcp``, fingers);
    * joints ``panda_joint1..7`` with armature :data:`ARMATURE`, no damping, stiffness or friction loss,
      actuator force range +-:data:`TORQUE_LIMITS`;
    * actuators :data:`ACTUATORS`: torque ``motor`` s with gear 1, ``ctrlrange`` +-:data:`TORQUE_LIMITS`
      [N m], ctrl-limited (the plant saturates the commanded torques);
    * sites :data:`FLANGE_SITE` (body ``panda_link8``) and :data:`TCP_SITE` (body ``panda_hand_tcp``);
    * robot geoms never collide with each other (:data:`ROBOT_CONTYPE`, :data:`ROBOT_CONAFFINITY`), but do
      with scene geoms left at MuJoCo's default contype/conaffinity;
    * timestep :data:`TIMESTEP` [s], semi-implicit (symplectic) Euler, gravity :data:`GRAVITY`.
    """
    spec = arm_plant_spec(panda_urdf_path(), armature=ARMATURE, torque_limits=TORQUE_LIMITS, timestep=TIMESTEP,
                          actuator_names=ACTUATORS)
    spec.modelname = "panda"
    spec.option.gravity = GRAVITY.copy()
    names = tuple(joint.name for joint in spec.joints)
    if names != ARM_JOINTS:
        raise ModelError(f"the Panda spec's joints are {names}, expected {ARM_JOINTS} (fingers fixed)")
    for joint in spec.joints:
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    for site_name, body_name in ((FLANGE_SITE, FLANGE_FRAME), (TCP_SITE, TCP_FRAME)):
        body = spec.body(body_name)
        if body is None:
            raise ModelError(f"the Panda spec has no body {body_name!r} for site {site_name!r}")
        body.add_site(name=site_name, pos=[0.0, 0.0, 0.0], size=[0.005, 0.005, 0.005], rgba=[1.0, 0.3, 0.0, 1.0])
    return spec


def compile_panda(spec: mujoco.MjSpec | None = None) -> mujoco.MjModel:
    """Compile ``spec`` (default: :func:`build_panda_spec`) and check the arm is as built there.

    The spec may hold a scene added to the bare arm. Returns the compiled :class:`mujoco.MjModel`; raises
    :class:`ModelError` when compilation fails or the arm's joints, armature or actuators differ.
    """
    spec = build_panda_spec() if spec is None else spec
    try:
        model = spec.compile()
    except Exception as error:  # MuJoCo raises ValueError with the compiler's message
        raise ModelError(f"the Panda spec does not compile: {error}") from error
    for name, actuator in zip(ARM_JOINTS, ACTUATORS):
        try:
            joint = model.joint(name)
            model.actuator(actuator)
        except KeyError as error:
            raise ModelError(f"the compiled Panda lacks an arm joint or actuator: {error}") from error
        if joint.type[0] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ModelError(f"joint {name!r} has type {joint.type[0]}, expected a hinge")
        armature = model.dof_armature[joint.dofadr[0]]
        if armature != ARMATURE:
            raise ModelError(f"joint {name!r} has armature {armature} kg m^2, expected {ARMATURE}")
    return model


def arm_qpos_indices(model: mujoco.MjModel) -> np.ndarray:
    """Indices into ``qpos`` of ``panda_joint1..7`` in ``model`` (a scene may add other joints); shape (7,)."""
    return np.array([int(_arm_joint(model, name).qposadr[0]) for name in ARM_JOINTS])


def arm_dof_indices(model: mujoco.MjModel) -> np.ndarray:
    """Indices into ``qvel``, ``qfrc_*`` and the rows of ``M`` of ``panda_joint1..7`` in ``model``; shape (7,)."""
    return np.array([int(_arm_joint(model, name).dofadr[0]) for name in ARM_JOINTS])


def _arm_joint(model: mujoco.MjModel, name: str):
    try:
        return model.joint(name)
    except KeyError as error:
        raise ModelError(f"the compiled model lacks the Panda joint {name!r}: {error}") from error
