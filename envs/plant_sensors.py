"""The plant sensors: what :func:`add_plant_sensors` compiles into a scene for the native plant
(:mod:`cerg_gym.envs.native`), and where a model compiled with them holds what the plant measures.

A scene's spec gets, before compiling, the gravity compensation routed through the arm's actuators, a
damper actuator per arm joint (idle but for a law with a clipped damping, ``NativeForm``) and sensors of four
kinds: poses (the world's, every robot body's with a joint, the tracked bodies'), velocities,
inertial axes and centres of mass of the moving robot bodies, each arm joint's actuator force, and contact
sensors (the robot against anything, against itself, against each collidable geom that is not a soft
surface, and the task's named pairs). They are named ``{PREFIX}_{kind}_{object}``, which is how the native
plant finds them in the compiled model; a scene run on the Python path leaves them switched off
(:func:`python_path_plant`).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping, Sequence

import mujoco
import numpy as np

from cerg_gym.errors import ModelError
from cerg_gym.robot import RobotModel

PREFIX = "cerg_plant"
DAMPER_PREFIX = f"{PREFIX}_damping_"  # each arm joint's damper actuator, named after the joint
# Contacts a contact sensor reports (the largest normal forces first): a robot touches a task's surfaces
# with a handful (a box face on a plane: 4-8), an unfiltered arm crushing the tower with up to 64; a step
# with more than the robot's sensor reports is named by a NativeContactWarning (cerg_gym.envs.native).
CONTACT_SLOTS = 32
ROBOT_CONTACT_SLOTS = 128
_SENSOR, _OBJ = mujoco.mjtSensor, mujoco.mjtObj
_FOUND_AND_FORCE = 1 | 2  # the contact sensor's data bits: the number found and each contact's force
_MAXFORCE = 2  # the contact sensor's reduction: the largest forces first


def add_plant_sensors(spec: mujoco.MjSpec, root: str, soft_geoms: Sequence[mujoco.MjsGeom],
                      pairs: Mapping[str, tuple[mujoco.MjsGeom, mujoco.MjsGeom]] = MappingProxyType({}),
                      tracked: Sequence[mujoco.MjsBody] = ()) -> None:
    """Prepare ``spec`` (before compiling) for :class:`~cerg_gym.envs.native.NativePlant`: gravity compensation
    routed through the actuators on the robot (the body ``root`` and everything under it) and the sensors the
    measurement reads.

    ``soft_geoms`` are the task's soft surfaces; every other geom off the robot that can collide with it gets
    its own contact sensor (an unnamed one is named, since sensors refer to names); ``pairs`` names extra
    contacts a task reads (the wipe's felt on the board), ``tracked`` the robot bodies whose pose it reads
    (:class:`~cerg_gym.envs.scene.Scene`'s ``contact_pairs`` and ``tracked_bodies``). The body ``gravcomp`` is
    set to 1 here and to 0 at run time on the Python path (MuJoCo computes it only for a model compiled with
    some). Raises :class:`ModelError` for a missing root or unnamed pair geoms, and for explicit contact pairs
    (``<pair>``), which the contype/conaffinity filter these sensors follow does not see."""
    base = spec.body(root)
    if base is None:
        raise ModelError(f"the spec has no body {root!r} to root the robot at")
    if len(spec.pairs):
        raise ModelError("the scene has explicit contact pairs, which the plant's contact sensors do not watch")
    bodies = [base, *base.find_all(_OBJ.mjOBJ_BODY)]
    robot_geoms = [geom for body in bodies for geom in body.geoms]
    robot_ids = {id(geom) for geom in robot_geoms}
    soft_ids = {id(geom) for geom in soft_geoms}
    # poses (origin and axes, the rotation's columns) of the world, of every robot body with a joint (the
    # governor's joint frames, where the points are fixed) and of the tracked bodies; velocities and
    # inertial axes (the kinetic energy) and the centre of mass (the law's gravity torque where the plant
    # saturates) of every robot body that moves
    posed = ["world", *(body.name for body in bodies if body.joints), *(body.name for body in tracked)]
    for name in dict.fromkeys(posed):
        for kind, what in ((_SENSOR.mjSENS_FRAMEPOS, "pos"), (_SENSOR.mjSENS_FRAMEXAXIS, "xaxis"),
                           (_SENSOR.mjSENS_FRAMEYAXIS, "yaxis"), (_SENSOR.mjSENS_FRAMEZAXIS, "zaxis")):
            spec.add_sensor(name=f"{PREFIX}_{what}_{name}", type=kind, objtype=_OBJ.mjOBJ_XBODY, objname=name)
    for body in bodies:
        body.gravcomp = 1.0
        for joint in body.joints:
            joint.actgravcomp = True
        if not _moves(body, base):
            continue
        for kind, what in ((_SENSOR.mjSENS_FRAMELINVEL, "linvel"), (_SENSOR.mjSENS_FRAMEANGVEL, "angvel"),
                           (_SENSOR.mjSENS_FRAMEXAXIS, "ixaxis"), (_SENSOR.mjSENS_FRAMEYAXIS, "iyaxis"),
                           (_SENSOR.mjSENS_FRAMEZAXIS, "izaxis"), (_SENSOR.mjSENS_FRAMEPOS, "com")):
            spec.add_sensor(name=f"{PREFIX}_{what}_{body.name}", type=kind, objtype=_OBJ.mjOBJ_BODY, objname=body.name)
    for joint in (joint for body in bodies for joint in body.joints):
        spec.add_sensor(name=f"{PREFIX}_torque_{joint.name}", type=_SENSOR.mjSENS_JOINTACTFRC,
                        objtype=_OBJ.mjOBJ_JOINT, objname=joint.name)
    # each joint's damper, after the model's own actuators (whose controls stay the first): a velocity
    # actuator exerting nothing until the native plant runs a clipped damping in it (its force range the clip)
    for joint in (joint for body in bodies for joint in body.joints):
        damper = spec.add_actuator(name=f"{DAMPER_PREFIX}{joint.name}", target=joint.name,
                                   trntype=mujoco.mjtTrn.mjTRN_JOINT)
        damper.set_to_velocity(kv=0.0)
        damper.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        damper.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE

    def contact(name: str, first: tuple[mujoco.mjtObj, str], second: tuple[mujoco.mjtObj, str] | None,
                slots: int = CONTACT_SLOTS) -> None:
        sensor = spec.add_sensor(name=f"{PREFIX}_contact_{name}", type=_SENSOR.mjSENS_CONTACT,
                                 objtype=first[0], objname=first[1])
        if second is not None:
            sensor.reftype, sensor.refname = second
        sensor.intprm = np.array([_FOUND_AND_FORCE, _MAXFORCE, slots] + [0] * (sensor.intprm.size - 3))

    robot = (_OBJ.mjOBJ_XBODY, root)  # a contact sensor's XBODY side is the body's subtree
    contact("all", robot, None, ROBOT_CONTACT_SLOTS)
    contact("self", robot, robot)
    for index, geom in enumerate(spec.geoms):
        if id(geom) in robot_ids or id(geom) in soft_ids:
            continue
        if not any(_can_collide(geom, other) for other in robot_geoms):
            continue
        if not geom.name:
            geom.name = f"{PREFIX}_geom_{index}"
        contact(f"other_{geom.name}", robot, (_OBJ.mjOBJ_GEOM, geom.name))
    for name, (first, second) in pairs.items():
        if not (first.name and second.name):
            raise ModelError(f"the geoms of the contact pair {name!r} must be named")
        contact(f"pair_{name}", (_OBJ.mjOBJ_GEOM, first.name), (_OBJ.mjOBJ_GEOM, second.name))


def _moves(body: mujoco.MjsBody, base: mujoco.MjsBody) -> bool:
    """Whether a joint between ``base`` and ``body`` (both included) moves it."""
    while body is not None:
        if body.joints:
            return True
        if body is base or body.name == base.name:
            return False
        body = body.parent
    return False


def _can_collide(first: mujoco.MjsGeom, second: mujoco.MjsGeom) -> bool:
    """MuJoCo's contype/conaffinity filter (explicit pairs aside)."""
    return bool((first.contype & second.conaffinity) or (second.contype & first.conaffinity))


def has_plant_sensors(model: mujoco.MjModel) -> bool:
    """Whether ``model`` was compiled with :func:`add_plant_sensors`."""
    return has_sensor(model, f"{PREFIX}_contact_all")


def has_sensor(model: mujoco.MjModel, name: str) -> bool:
    """Whether ``model`` has a sensor called ``name``."""
    try:
        model.sensor(name)
    except KeyError:
        return False
    return True


def sensed_pairs(model: mujoco.MjModel) -> tuple[str, ...]:
    """The names of the contact pairs ``model``'s plant sensors measure."""
    prefix = f"{PREFIX}_contact_pair_"
    names = (model.sensor(i).name for i in range(model.nsensor))
    return tuple(name[len(prefix):] for name in names if name.startswith(prefix))


class ContactSensor:
    """Where one contact sensor's data starts (the number found, then each slot's force), and the geom it
    watches on its second side (-1 for none)."""

    def __init__(self, model: mujoco.MjModel, name: str) -> None:
        sensor = model.sensor(name)
        self.found = int(sensor.adr[0])
        self.slots = int(sensor.dim[0]) // 4
        self.other = int(sensor.refid[0]) if int(sensor.reftype[0]) == int(_OBJ.mjOBJ_GEOM) else -1


def collides_with(model: mujoco.MjModel, geom: int, root: int) -> bool:
    """Whether ``geom`` passes MuJoCo's contype/conaffinity filter with some geom of the robot rooted at ``root``."""
    robot = np.flatnonzero(model.body_rootid[model.geom_bodyid] == root)
    return bool(np.any((model.geom_contype[geom] & model.geom_conaffinity[robot])
                       | (model.geom_contype[robot] & model.geom_conaffinity[geom])))


def arm_bodies(model: mujoco.MjModel, robot: RobotModel) -> np.ndarray:
    """The bodies of the arm's kinematic tree (every body under its first joint's root), ids."""
    root = model.body_rootid[int(model.joint(robot.joint_names[0]).bodyid[0])]
    return np.flatnonzero((model.body_rootid == root) & (np.arange(model.nbody) > 0))


def set_dampers(model: mujoco.MjModel, dampers: np.ndarray, kd: np.ndarray, limit) -> None:
    """Make the joints' ``dampers`` (actuator ids, :func:`add_plant_sensors`') exert ``-kd qd`` [N m], clipped to
    ``+-limit`` (``inf``: not clipped); ``kd = 0``: nothing."""
    limit = np.broadcast_to(np.asarray(limit, dtype=float), kd.shape)
    model.actuator_gainprm[dampers, 0] = 0.0
    model.actuator_biasprm[dampers, :3] = 0.0
    model.actuator_biasprm[dampers, 2] = -kd
    model.actuator_biastype[dampers] = int(mujoco.mjtBias.mjBIAS_AFFINE)
    finite = np.isfinite(limit)
    model.actuator_forcelimited[dampers] = finite
    model.actuator_forcerange[dampers] = np.where(finite[:, None], np.stack([-limit, limit], axis=1), 0.0)


def python_path_plant(model: mujoco.MjModel, robot: RobotModel) -> None:
    """Leave a scene with plant sensors to the Python path when no native plant runs it: the arm's bodies
    without MuJoCo's gravity compensation (the law computes ``g`` itself) and the sensors off (only the native
    plant reads them). The motors keep the torque control they were compiled with."""
    model.body_gravcomp[arm_bodies(model, robot)] = 0.0
    model.opt.disableflags = model.opt.disableflags | int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
