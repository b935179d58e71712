"""The native plant: an env step of the joint PD law as one ``mujoco.rollout`` call, measured by MuJoCo sensors.

On the Python path (:class:`cerg_gym.envs.plant.PlantRecorder`) the env computes the law's torque through
Pinocchio and reads MuJoCo's arrays at every physics step. For the law the CERG governs, exactly
:class:`cerg_gym.controllers.JointPD`, nothing of a physics step needs Python:

* the law is MuJoCo's actuation. The arm's torque motors become PD actuators at run time (force
  ``kp (ctrl - q) - kd qd``: gain ``kp``, bias ``(0, -kp, -kd)``, control unlimited, ``ctrl = v``), and the
  gravity compensation is MuJoCo's ``gravcomp`` on every robot body, routed through the actuators (joint
  ``actuatorgravcomp``), so that each joint's actuator force range saturates the total torque as the motors'
  ``ctrlrange`` does on the Python path. A body's ``gravcomp`` is its nominal mass over the plant's (1 unless an
  experiment changed the plant, :mod:`cerg_gym.training.mismatch`): the controller compensates with the
  governor's model, as a real controller would;
* an env step is one rollout of ``frame_skip`` steps from ``data``'s state and warm start, in place on the env's
  ``data`` (the rollout leaves it at the final state, its sleeping islands as they were);
* the measurement comes from sensors compiled into the scene (:func:`add_plant_sensors`): each robot body's
  pose (the constrained points), its inertial frame's velocity and orientation (the kinetic energy, with the
  plant's masses) and centre of mass, the arm joints' actuator force (the torque; where the plant saturates
  it, the law's torque with the gravity of the nominal masses at the sensed centres of mass) and contact
  sensors (the robot against anything, against each collidable geom that is not a soft surface, against
  itself, and the task's named pairs), whose differences are the soft and the undeclared contact.

``mj_step`` computes sensors before it integrates, so rollout row ``k`` is the state before physics step ``k``.
The measurement is of the states after each step (docs/design.md §6): rows ``1 .. K-1`` and the final state,
whose position and velocity sensors are computed after the rollout, which also makes ``data``'s position and
velocity stages current as on the Python path. The torques and contacts are those of each step's own state,
rows ``0 .. K-1``, as on the Python path. :class:`NativePlant` checks itself against Pinocchio and MuJoCo's
mass matrix at seeded states when built (:data:`CHECK_RTOL`) and raises :class:`ModelError` if they differ.
"""

from __future__ import annotations

import warnings
from types import MappingProxyType
from typing import Mapping, Sequence

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from cerg_gym import registry
from cerg_gym.controllers import JointPD
from cerg_gym.errors import ModelError
from cerg_gym.compiled import AVAILABLE as COMPILED, exact_jit
from cerg_gym.mujoco_state import FULL_PHYSICS, state_offset
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.envs.plant import as_slice

PREFIX = "cerg_plant"
# Contacts a contact sensor reports (the largest normal forces first): a robot touches a task's surfaces
# with a handful (a box face on a plane: 4-8), an unfiltered arm crushing the tower with up to 64; a step
# with more than the robot's sensor reports is named by a NativeContactWarning.
CONTACT_SLOTS = 32
ROBOT_CONTACT_SLOTS = 128
# Relative agreement of the native law and kinetic energy with Pinocchio's law and MuJoCo's mass matrix
# at the construction check: both compute the same sums in another order (rounding ~1e-15).
CHECK_RTOL = 1e-9
_CHECK_STATES = 3
_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)
_SENSOR, _OBJ = mujoco.mjtSensor, mujoco.mjtObj
_FOUND_AND_FORCE = 1 | 2  # the contact sensor's data bits: the number found and each contact's force
_MAXFORCE = 2  # the contact sensor's reduction: the largest forces first


@exact_jit
def _read_rows(during, final, states, qpos_cols, qvel_cols, torque_cols, point_cols, offsets, velocity_cols,
               body_mass, body_inertia, moving, armature, found_cols, found_weights, sums, slots, limits,
               kp, kd, v, initial, joint_cols, joint_axis, joint_anchor, subtree, nominal_mass,
               gravity, q, qd, torques, positions, kinetic, potential, touching, forces, packed,
               flags):  # pragma: no cover - compiled
    """:meth:`NativePlant`'s readable measurement (``readable_positions``, ``readable_kinetic_energy``,
    ``readable_contacts``) in one compiled pass over the step's sensor rows, into the arrays given (the same
    sums in loop order), with what the env's measurement reduces: ``packed`` the extremes of ``q``, ``qd``,
    ``u`` (2, 3n) as a :class:`~cerg_gym.prediction.base.Extremes` packs them, and ``flags``: every value
    finite (1 or 0), the largest ``|qd| / qd_max`` and ``|u| / u_max`` (``limits`` (3, n): the governor's
    speed and torque limits, then the plant's torque range) and the largest excess of a contact sensor's count
    over its ``slots``; then the step's largest ``V`` (kinetic plus potential), its largest in soft contact (0
    without), soft contact (1 or 0), the largest soft normal force, undeclared contact (1 or 0) and the largest
    undeclared force. The sensors of the state after step ``k``
    are row ``k + 1`` of ``during``, or ``final`` after the last; ``potential`` is the law's
    ``1/2 (q - v)' Kp (q - v)`` there. Where a step's torque sits at the plant's range (the sensor reads the
    saturated total), the commanded torque is the law's, ``-Kp (q - v) - Kd qd + g(q)`` at the state before
    the step, with ``g_i = -sum_b m_b gravity . (axis_i x (c_b - anchor_i))`` over the bodies ``b`` the joint
    moves (``subtree``), at their centres of mass ``c_b`` and with their nominal masses. ``body_mass`` and
    ``body_inertia`` are the model's own arrays (the plant's masses, whatever a mismatch made them), read at
    the ``moving`` bodies; ``initial`` is the full physics state before the first step."""
    steps = states.shape[0]
    n = qpos_cols.size
    finite, speed_ratio, torque_ratio, overflow = 1.0, 0.0, 0.0, -1e300
    energy_max, energy_contact, in_contact, force_max, undeclared, undeclared_max = -np.inf, -np.inf, 0.0, 0.0, 0.0, 0.0
    for j in range(3 * n):
        packed[0, j], packed[1, j] = np.inf, -np.inf
    for k in range(steps):
        after = during[k + 1] if k + 1 < steps else final
        row = during[k]
        saturated = False
        for j in range(n):
            q[k, j] = states[k, qpos_cols[j]]
            qd[k, j] = states[k, qvel_cols[j]]
            torques[k, j] = row[torque_cols[j]]
            if abs(torques[k, j]) >= limits[2, j]:
                saturated = True
        if saturated:  # the law's torque at the state before the step, whose sensors are this row
            for j in range(n):
                cols = joint_cols[j]
                # the joint's world axis and anchor: the body's rotation (columns) times the local ones, in
                # scalars (an array here would be allocated per joint and step)
                axis0, axis1, axis2 = 0.0, 0.0, 0.0
                anchor0, anchor1, anchor2 = row[cols[0]], row[cols[1]], row[cols[2]]
                for c in range(3):
                    local_axis, local_anchor = joint_axis[j, c], joint_anchor[j, c]
                    column0, column1, column2 = row[cols[3 + 3 * c]], row[cols[4 + 3 * c]], row[cols[5 + 3 * c]]
                    axis0 += column0 * local_axis
                    axis1 += column1 * local_axis
                    axis2 += column2 * local_axis
                    anchor0 += column0 * local_anchor
                    anchor1 += column1 * local_anchor
                    anchor2 += column2 * local_anchor
                weight = 0.0
                for b in range(velocity_cols.shape[0]):
                    if subtree[j, b]:
                        com = velocity_cols[b]
                        r0 = row[com[15]] - anchor0
                        r1 = row[com[16]] - anchor1
                        r2 = row[com[17]] - anchor2
                        cross0 = axis1 * r2 - axis2 * r1
                        cross1 = axis2 * r0 - axis0 * r2
                        cross2 = axis0 * r1 - axis1 * r0
                        weight -= nominal_mass[b] * (cross0 * gravity[0] + cross1 * gravity[1] + cross2 * gravity[2])
                before_q = initial[qpos_cols[j]] if k == 0 else q[k - 1, j]
                before_qd = initial[qvel_cols[j]] if k == 0 else qd[k - 1, j]
                torques[k, j] = -kp[j] * (before_q - v[j]) - kd[j] * before_qd + weight
        for j in range(n):
            for offset, value in ((0, q[k, j]), (n, qd[k, j]), (2 * n, torques[k, j])):
                packed[0, offset + j] = min(packed[0, offset + j], value)
                packed[1, offset + j] = max(packed[1, offset + j], value)
                if not np.isfinite(value):
                    finite = 0.0
            speed_ratio = max(speed_ratio, abs(qd[k, j]) / limits[0, j])
            torque_ratio = max(torque_ratio, abs(torques[k, j]) / limits[1, j])
        for p in range(point_cols.shape[0]):
            cols = point_cols[p]
            for i in range(3):
                value = after[cols[i]]
                for j in range(3):
                    value += after[cols[3 + 3 * j + i]] * offsets[p, j]
                positions[k, p, i] = value
                if not np.isfinite(value):
                    finite = 0.0
        energy = 0.0
        for b in range(velocity_cols.shape[0]):
            cols = velocity_cols[b]
            speed = 0.0
            for i in range(3):
                speed += after[cols[i]] * after[cols[i]]
            body = moving[b]
            energy += body_mass[body] * speed
            for a in range(3):
                spin = 0.0
                for i in range(3):
                    spin += after[cols[6 + 3 * a + i]] * after[cols[3 + i]]
                energy += body_inertia[body, a] * spin * spin
        for j in range(armature.size):
            energy += armature[j] * qd[k, j] * qd[k, j]
        kinetic[k] = 0.5 * energy
        stored = 0.0
        for j in range(n):
            error = q[k, j] - v[j]
            stored += error * (kp[j] * error)
        potential[k] = 0.5 * stored
        for sensor in range(found_cols.size):  # the found contacts fill a sensor's first slots
            total = 0.0
            filled = min(int(during[k, found_cols[sensor]]), slots[sensor])
            for slot in range(filled):
                total += abs(during[k, found_cols[sensor] + 1 + 4 * slot])
            sums[sensor] = total
        for c in range(found_weights.shape[1]):
            count = 0.0
            force = 0.0
            for sensor in range(found_cols.size):
                count += during[k, found_cols[sensor]] * found_weights[sensor, c]
                force += sums[sensor] * found_weights[sensor, c]
            touching[k, c] = count > 0.5
            forces[k, c] = max(force, 0.0) if count > 0.5 else 0.0
        for s in range(found_cols.size):
            overflow = max(overflow, during[k, found_cols[s]] - slots[s])
        energy = kinetic[k] + potential[k]  # the law's V at the state after the step
        energy_max = max(energy_max, energy)
        if touching[k, 0]:
            in_contact = 1.0
            energy_contact = max(energy_contact, energy)
        force_max = max(force_max, forces[k, 0])
        if touching[k, 1]:
            undeclared = 1.0
        undeclared_max = max(undeclared_max, forces[k, 1])
    flags[0], flags[1], flags[2], flags[3] = finite, speed_ratio, torque_ratio, overflow
    flags[4], flags[5], flags[6] = energy_max, energy_contact if in_contact > 0 else 0.0, in_contact
    flags[7], flags[8], flags[9] = force_max, undeclared, undeclared_max


class NativeContactWarning(UserWarning):
    """A step had more robot contacts than a contact sensor reports: the weakest forces are not summed."""


def add_plant_sensors(spec: mujoco.MjSpec, root: str, soft_geoms: Sequence[mujoco.MjsGeom],
                      pairs: Mapping[str, tuple[mujoco.MjsGeom, mujoco.MjsGeom]] = MappingProxyType({}),
                      tracked: Sequence[mujoco.MjsBody] = ()) -> None:
    """Prepare ``spec`` (before compiling) for :class:`NativePlant`: gravity compensation routed through the
    actuators on the robot (the body ``root`` and everything under it) and the sensors the measurement reads.

    ``soft_geoms`` are the task's soft surfaces; every other geom off the robot that can collide with it gets
    its own contact sensor (an unnamed one is named, since sensors refer to names); ``pairs`` names extra
    contacts a task reads (the wipe's felt on the board), ``tracked`` the robot bodies whose pose it reads
    (:class:`~cerg_gym.envs.base.Scene`'s ``contact_pairs`` and ``tracked_bodies``). The body ``gravcomp`` is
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
    return _has_sensor(model, f"{PREFIX}_contact_all")


class _ContactSensor:
    """Where one contact sensor's data starts (the number found, then each slot's force), and the geom it
    watches on its second side (-1 for none)."""

    def __init__(self, model: mujoco.MjModel, name: str) -> None:
        sensor = model.sensor(name)
        self.found = int(sensor.adr[0])
        self.slots = int(sensor.dim[0]) // 4
        self.other = int(sensor.refid[0]) if int(sensor.reftype[0]) == int(_OBJ.mjOBJ_GEOM) else -1


def arm_bodies(model: mujoco.MjModel, robot: RobotModel) -> np.ndarray:
    """The bodies of the arm's kinematic tree (every body under its first joint's root), ids."""
    root = model.body_rootid[int(model.joint(robot.joint_names[0]).bodyid[0])]
    return np.flatnonzero((model.body_rootid == root) & (np.arange(model.nbody) > 0))


def python_path_plant(model: mujoco.MjModel, robot: RobotModel) -> None:
    """Leave a scene with plant sensors to the Python path when no native plant runs it: the arm's bodies
    without MuJoCo's gravity compensation (the law computes ``g`` itself) and the sensors off (only the native
    plant reads them). The motors keep the torque control they were compiled with."""
    model.body_gravcomp[arm_bodies(model, robot)] = 0.0
    model.opt.disableflags = model.opt.disableflags | int(mujoco.mjtDisableBit.mjDSBL_SENSOR)


class NativePlant:
    """The env's plant under a :class:`JointPD` law, stepped and measured natively (module docstring).

    Args:
        model, data: the env's compiled plant (with :func:`add_plant_sensors`) and its data.
        robot: the governor's model of the arm; ``law`` the plant's law.
        points: the constrained points to measure.
        soft_geoms, undeclared_geoms: the env's soft surfaces and the geoms whose contact with the robot is
            undeclared (ids); they must be what the sensors were compiled for.
        capacity: physics steps per env step.

    It has the measurement interface of :class:`~cerg_gym.envs.plant.PlantRecorder` (``q``, ``qd``,
    ``count``, ``positions()``, ``kinetic_energy()``, ``point_index``) plus the step's torques and contacts.
    Raises :class:`ModelError` when the sensors do not match the scene or the check against Pinocchio fails.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot: RobotModel, law: JointPD,
                 points: Sequence[PointRef], soft_geoms: np.ndarray, undeclared_geoms: np.ndarray,
                 capacity: int) -> None:
        runs = registry.native_plant_law(law)
        if not runs:
            raise ModelError(f"the native plant cannot run {law!r}: {runs.reason}")
        self.model, self.data, self.robot, self.law = model, data, robot, law
        self.points = tuple(points)
        self.point_index = MappingProxyType({point: i for i, point in enumerate(self.points)})
        self.capacity = int(capacity)
        joints = [model.joint(name) for name in robot.joint_names]
        self._qpos_index = np.array([int(j.qposadr[0]) for j in joints])
        self._dofs = np.array([int(j.dofadr[0]) for j in joints])
        self._tau = model.jnt_actfrcrange[[int(j.id) for j in joints], 1].copy()
        self._actuators = np.array([_joint_actuator(model, int(j.id)) for j in joints])
        self._actuator_columns = as_slice(self._actuators)  # where the step writes v into the controls
        self._motor = (model.actuator_gainprm[self._actuators].copy(), model.actuator_biasprm[self._actuators].copy(),
                       model.actuator_biastype[self._actuators].copy(), model.actuator_ctrllimited[self._actuators].copy())
        root = model.body_rootid[int(joints[0].bodyid[0])]
        self._bodies = arm_bodies(model, robot)
        self._nominal_mass = model.body_mass[self._bodies].copy()
        self._gravcomp = np.empty(self._bodies.size)
        # the model's own arrays (views: a mismatch that scales the masses in place shows in them)
        self._body_mass, self._body_inertia, self._gravity = model.body_mass, model.body_inertia, model.opt.gravity
        self._gravcomp_masses = None  # the plant's masses (their bytes) the gravity compensation was last set for
        self._armature = model.dof_armature[self._dofs].copy()
        # sensor columns: poses and velocities per robot body, torque per arm joint
        def start(what: str, body: int) -> int:
            return int(model.sensor(f"{PREFIX}_{what}_{model.body(body).name}").adr[0])

        # each pose is 12 consecutive values (origin, then the rotation's columns); each moving body's
        # velocity 18 (linear, angular, the inertial frame's axes, then its centre of mass)
        self._pose_bodies = np.array([0] + [b for b in range(1, model.nbody)
                                            if _has_sensor(model, f"{PREFIX}_pos_{model.body(b).name}")])
        moving = [b for b in self._bodies if _has_sensor(model, f"{PREFIX}_linvel_{model.body(int(b)).name}")]
        self._moving = np.array(moving, dtype=np.int64)
        try:
            self._pose_cols = np.array([start("pos", int(b)) + np.arange(12) for b in self._pose_bodies])
            self._pose_cols_of = {int(b): cols for b, cols in zip(self._pose_bodies, self._pose_cols)}
            self._velocity_cols = np.array([start("linvel", int(b)) + np.arange(18) for b in self._moving])
            self._torque = np.array([int(model.sensor(f"{PREFIX}_torque_{name}").adr[0]) for name in robot.joint_names])
            self._all = _ContactSensor(model, f"{PREFIX}_contact_all")
            self._self = _ContactSensor(model, f"{PREFIX}_contact_self")
        except KeyError as error:
            raise ModelError(f"the plant's sensors are not add_plant_sensors' for this robot: {error}") from error
        laid_out = all(start("zaxis", int(b)) == start("pos", int(b)) + 9 for b in self._pose_bodies) and all(
            start("com", int(b)) == start("linvel", int(b)) + 15 for b in self._moving)
        if not laid_out:
            raise ModelError("the plant's pose and velocity sensors are not laid out as add_plant_sensors adds them")
        self._others = [_ContactSensor(model, model.sensor(i).name) for i in range(model.nsensor)
                        if model.sensor(i).name.startswith(f"{PREFIX}_contact_other_")]
        self._pairs = {name: _ContactSensor(model, f"{PREFIX}_contact_pair_{name}") for name in self.sensed_pairs(model)}
        # each contact the env reads is a signed sum of sensors: the soft one is the robot's contacts but
        # its own and the undeclared ones, the undeclared one the other geoms', a pair its own sensor
        sensors = [self._all, self._self, *self._others, *self._pairs.values()]
        self.contact_names = ("soft", "undeclared", *self._pairs)
        weights = np.zeros((len(sensors), len(self.contact_names)))
        weights[0, 0], weights[1, 0] = 1.0, -1.0
        others = slice(2, 2 + len(self._others))
        weights[others, 0], weights[others, 1] = -1.0, 1.0
        weights[2 + len(self._others):, 2:] = np.eye(len(self._pairs))
        self._found_cols = np.array([sensor.found for sensor in sensors])
        self._normal_cols = np.concatenate([np.arange(sensor.found + 1, sensor.found + 4 * sensor.slots, 4)
                                            for sensor in sensors])
        self._found_weights = weights
        self._sums = np.empty(len(sensors))  # the compiled reading's scratch: each sensor's normal forces
        self._slots = np.array([sensor.slots for sensor in sensors])
        self._force_weights = np.repeat(weights, [sensor.slots for sensor in sensors], axis=0)
        sensed = {sensor.other for sensor in self._others}
        collidable = {int(g) for g in undeclared_geoms if _collides_with(model, int(g), root)}
        if sensed != collidable:
            raise ModelError(f"the plant's contact sensors watch geoms {sorted(sensed)} but the robot can touch the "
                             f"undeclared geoms {sorted(collidable)} (soft geoms {sorted(map(int, soft_geoms))})")
        # where each point sits: the pose columns of the body of its joint, and its offset in that body
        layout = robot.point_layout(self.points)
        joint_bodies = np.array([0, *(int(j.bodyid[0]) for j in joints)])
        row_of_body = {int(b): i for i, b in enumerate(self._pose_bodies)}
        try:
            joint_rows = np.array([row_of_body[int(joint_bodies[j])] for j in layout.joints], dtype=np.int64)
        except KeyError as error:
            raise ModelError(f"a point is fixed to body {error} without pose sensors") from error
        self._point_cols = (self._pose_cols[joint_rows[layout.rows]] if layout.joints
                            else np.zeros((0, 12), dtype=np.int64))
        self._offsets = layout.offsets
        self._layout = layout
        # the law's gravity torque from the sensors (where the plant saturates): each joint's axis and
        # anchor in its body's frame, its body's pose columns, and the moving bodies it moves
        joint_ids = [int(j.id) for j in joints]
        self._joint_cols = self._pose_cols[[row_of_body[int(model.jnt_bodyid[j])] for j in joint_ids]]
        self._joint_axis = model.jnt_axis[joint_ids].copy()
        self._joint_anchor = model.jnt_pos[joint_ids].copy()
        self._subtree = np.array([[_descends(model, int(b), int(model.jnt_bodyid[j])) for b in self._moving]
                                  for j in joint_ids], dtype=np.bool_).reshape(len(joint_ids), self._moving.size)
        self._moving_nominal_mass = model.body_mass[self._moving].copy()
        nstate = mujoco.mj_stateSize(model, FULL_PHYSICS)
        self._qpos_cols = state_offset(model, mujoco.mjtState.mjSTATE_QPOS) + self._qpos_index
        self._qvel_cols = state_offset(model, mujoco.mjtState.mjSTATE_QVEL) + self._dofs
        self._initial = np.empty((1, nstate))
        self._warmstart = np.empty((1, model.nv))
        self._control = np.empty((1, self.capacity, model.nu))
        self._states = np.empty((1, self.capacity, nstate))
        self._rows = np.empty((1, self.capacity, model.nsensordata))
        self.compiled = COMPILED  # the measurement by _read_rows (else the readable methods)
        self._positions_out = np.empty((self.capacity, len(self.points), 3))
        self._kinetic_out = np.empty(self.capacity)
        self._potential_out = np.empty(self.capacity)
        self._touching_out = np.empty((self.capacity, len(self.contact_names)), dtype=bool)
        self._forces_out = np.empty((self.capacity, len(self.contact_names)))
        self._contact_views: dict[int, Mapping[str, tuple[np.ndarray, np.ndarray]]] = {}
        # per step length: the buffers' first rows as the rollout takes them (1, steps, ...) and as read (steps, ...)
        self._step_views: dict[int, tuple[np.ndarray, ...]] = {}
        # the data's arrays a step reads and writes, viewed once (each attribute access makes a new array; a
        # step always runs on the data given here), and the rollout's model and data lists
        self._data_ctrl, self._data_warmstart, self._data_sensordata = data.ctrl, data.qacc_warmstart, data.sensordata
        self._initial_row = self._initial[0]
        self._rollout_models, self._rollout_data = [model], [data]
        self._set_law_constants()
        self.packed = np.empty((2, 3 * robot.n))  # the last step's extremes of q, qd, u (when reduced)
        self._flags = np.empty(10)
        self.reduced = False
        self._runner = mj_rollout.Rollout(nthread=0)
        self.count = 0
        self.q = np.empty((self.capacity, robot.n))
        self.qd = np.empty((self.capacity, robot.n))
        self.torques = np.empty((self.capacity, robot.n))
        self._check_against_pinocchio()

    # ------------------------------------------------------------------ modes
    def enable(self) -> None:
        """Make the arm's motors the law's PD actuators and compensate gravity natively (``law`` and
        ``robot`` as they are now: an env's new safety spec sets them first)."""
        model, actuators = self.model, self._actuators
        self._set_law_constants()
        kp, kd = self._kp, self._kd
        model.actuator_gainprm[actuators, 0] = kp
        model.actuator_biasprm[actuators, :3] = np.stack([np.zeros_like(kp), -kp, -kd], axis=1)
        model.actuator_biastype[actuators] = int(mujoco.mjtBias.mjBIAS_AFFINE)
        model.actuator_ctrllimited[actuators] = 0
        self._gravcomp_masses = None  # whatever the model's compensation is now, set it for these masses
        self._set_gravcomp()

    def _set_law_constants(self) -> None:
        """What the compiled reading takes of the law and the governor's model: the stiffness and the limits."""
        robot = self.robot
        self._limits = np.array([robot.qd_max, robot.tau_max, self._tau])
        kp, kd = self.law.gains(robot)
        self._kp = np.array(np.broadcast_to(kp, (robot.n,)), dtype=float)
        self._kd = np.array(np.broadcast_to(kd, (robot.n,)), dtype=float)

    def disable(self) -> None:
        """Give the motors back their torque control (the Python path) and switch gravity compensation off."""
        model, actuators = self.model, self._actuators
        gain, bias, biastype, limited = self._motor
        model.actuator_gainprm[actuators] = gain
        model.actuator_biasprm[actuators] = bias
        model.actuator_biastype[actuators] = biastype
        model.actuator_ctrllimited[actuators] = limited
        model.body_gravcomp[self._bodies] = 0.0
        self._gravcomp_masses = None

    def _set_gravcomp(self) -> None:
        # the nominal masses' gravity at the plant's centres of mass: exact for a plant whose masses were
        # scaled (the mismatch experiment scales them after construction, so every step checks them)
        # compared as bytes: one memcmp of the same bits, where an elementwise comparison and its reduction
        # cost several times as much at every step
        masses = self._body_mass.tobytes()
        if masses == self._gravcomp_masses:
            return
        self._gravcomp_masses = masses
        mass = self._body_mass[self._bodies]
        self._gravcomp[:] = 0.0  # a massless body has no weight to compensate
        np.divide(self._nominal_mass, mass, out=self._gravcomp, where=mass > 0)
        self.model.body_gravcomp[self._bodies] = self._gravcomp

    # ------------------------------------------------------------------ stepping
    def step(self, v: np.ndarray, steps: int) -> None:
        """``steps`` physics steps (at most ``capacity``) under the reference ``v`` [rad], shape (n,), recorded."""
        model, data = self.model, self.data
        self._set_gravcomp()
        mujoco.mj_getState(model, data, self._initial_row, FULL_PHYSICS)
        self._warmstart[0] = self._data_warmstart
        views = self._step_views.get(steps)
        if views is None:  # the buffers' first `steps` rows, the same views every step of this length
            control, states, rows = self._control[:, :steps], self._states[:, :steps], self._rows[:, :steps]
            views = self._step_views[steps] = (control, states, rows, control[0], states[0], rows[0])
        control, states, rows, controls, states_after, rows_during = views
        controls[:] = self._data_ctrl
        controls[:, self._actuator_columns] = v
        self._runner.rollout(self._rollout_models, self._rollout_data, self._initial, control, control_spec=_CTRL,
                             skip_checks=True, nstep=steps, initial_warmstart=self._warmstart, state=states,
                             sensordata=rows)
        # the final state's position and velocity stages and sensors (rows are the states before each step)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        mujoco.mj_sensorPos(model, data)
        mujoco.mj_sensorVel(model, data)
        self.count = steps
        self._during = rows_during  # sensors of each step's own state (its torque and contacts)
        self._final = self._data_sensordata  # the state after the last step's
        if self.compiled:  # the pass also puts the law's torque where the plant saturated
            self._read(states_after, v)
            overflow = self._flags[3] > 0
        else:
            torques = self.torques[:steps]
            states_after.take(self._qpos_cols, axis=1, out=self.q[:steps])
            states_after.take(self._qvel_cols, axis=1, out=self.qd[:steps])
            self._during.take(self._torque, axis=1, out=torques)
            overflow = bool(np.any(self._during[:, self._found_cols] > self._slots))
            saturated = np.flatnonzero(np.any(np.abs(torques) >= self._tau, axis=1))
            if saturated.size:  # the commanded torque beyond the range is the law's, as on the Python path
                before = np.concatenate([self._initial[:, self._qpos_cols], self.q[: steps - 1]])
                before_speed = np.concatenate([self._initial[:, self._qvel_cols], self.qd[: steps - 1]])
                torques[saturated] = self.law.torques(self.robot, before[saturated], before_speed[saturated], v)
        self.reduced = self.compiled  # the kernel's extremes, ratios and energies are the step's
        if overflow:
            found = self._during[:, self._found_cols].max(axis=0)
            worst = int(np.argmax(found - self._slots))
            warnings.warn(NativeContactWarning(
                f"a contact sensor found {int(found[worst])} contacts in one step, more than the "
                f"{int(self._slots[worst])} it reports: the weakest forces are not summed"), stacklevel=3)

    @property
    def controls(self) -> np.ndarray:
        """The controls the last rollout applied, one row per physics step; shape (count, nu)."""
        return self._control[0, : self.count]

    def _read(self, states: np.ndarray, v: np.ndarray) -> None:
        """The compiled measurement of the step's sensor rows (``self._during``, ``self._final``) and the states
        after each step, under the reference ``v``."""
        _read_rows(self._during, self._final, states, self._qpos_cols, self._qvel_cols, self._torque,
                   self._point_cols, self._offsets, self._velocity_cols, self._body_mass, self._body_inertia,
                   self._moving, self._armature, self._found_cols,
                   self._found_weights, self._sums, self._slots, self._limits, self._kp, self._kd, v,
                   self._initial_row, self._joint_cols,
                   self._joint_axis, self._joint_anchor, self._subtree, self._moving_nominal_mass,
                   self._gravity, self.q, self.qd, self.torques, self._positions_out, self._kinetic_out,
                   self._potential_out, self._touching_out, self._forces_out, self.packed, self._flags)

    @property
    def potentials(self) -> np.ndarray:
        """The law's potential ``1/2 (q - v)' Kp (q - v)`` [J] after each step (valid when :attr:`reduced`)."""
        return self._potential_out[: self.count]

    @property
    def _after(self) -> np.ndarray:
        """Sensor rows of the states after each step (the readable methods' input)."""
        return np.concatenate([self._during[1:], self._final[None]])

    @property
    def ratios(self) -> tuple[float, float]:
        """The last step's largest ``|qd| / qd_max`` and ``|u| / u_max`` (valid when :attr:`reduced`)."""
        return float(self._flags[1]), float(self._flags[2])

    @property
    def reductions(self) -> tuple[float, float, bool, float, bool, float]:
        """The last step's largest ``V``, largest ``V`` in soft contact, soft contact, largest soft force,
        undeclared contact and largest undeclared force, as ``info["safety"]`` reports them (valid when
        :attr:`reduced`)."""
        flags = self._flags
        return (float(flags[4]), float(flags[5]), bool(flags[6] > 0), float(flags[7]), bool(flags[8] > 0),
                float(flags[9]))

    @property
    def finite(self) -> bool:
        """Whether every value of the last step is finite (valid when :attr:`reduced`)."""
        return bool(self._flags[0] > 0)

    # ------------------------------------------------------------------ measurement
    # compiled (``_read_rows``, in step) where numba is importable, else the readable methods below; the
    # two agree to rounding (tests/test_plant_measurement.py)
    def positions(self) -> np.ndarray:
        """World positions [m] of the points after each recorded step; shape (count, m, 3)."""
        return self._positions_out[: self.count] if self.compiled else self.readable_positions()

    def kinetic_energy(self) -> np.ndarray:
        """``1/2 qd' M qd`` [J] of the arm after each recorded step; shape (count,)."""
        return self._kinetic_out[: self.count] if self.compiled else self.readable_kinetic_energy()

    def contacts(self) -> Mapping[str, tuple[np.ndarray, np.ndarray]]:
        """Per physics step of the last env step: ``"soft"``, ``"undeclared"`` and each pair's ``(touching,
        normal force [N])``, shapes (count,) (:attr:`contact_names`); compiled, they are views the next step
        overwrites."""
        if not self.compiled:
            return self.readable_contacts()
        views = self._contact_views.get(self.count)
        if views is None:  # views of the compiled pass's outputs, the same arrays every step of this length
            touching, forces = self._touching_out[: self.count], self._forces_out[: self.count]
            views = self._contact_views[self.count] = MappingProxyType(
                {name: (touching[:, i], forces[:, i]) for i, name in enumerate(self.contact_names)})
        return views

    def readable_positions(self) -> np.ndarray:
        """:meth:`positions` in numpy: each point is its body's origin plus its offset along the body's axes."""
        poses = self._after[:, self._point_cols]  # (k, m, 12): origin, then the rotation's columns
        rotations = poses[..., 3:].reshape(*poses.shape[:2], 3, 3)  # rows are the axes: R transposed
        return poses[..., :3] + np.einsum("kmji,mj->kmi", rotations, self._offsets)

    def readable_kinetic_energy(self) -> np.ndarray:
        """:meth:`kinetic_energy` in numpy, from each moving body's centre-of-mass velocity, angular velocity
        and principal inertia (the plant's) and the joints' armature."""
        velocities = self._after[:, self._velocity_cols]  # (k, b, 18)
        linear, angular = velocities[..., :3], velocities[..., 3:6]
        axes = velocities[..., 6:15].reshape(*velocities.shape[:2], 3, 3)  # the inertial frame's axes, as rows
        principal = np.einsum("kbaj,kbj->kba", axes, angular)  # the angular velocity in the inertial frame
        model, bodies = self.model, self._moving
        translation = np.einsum("kbi,kbi->kb", linear, linear) @ model.body_mass[bodies]
        rotation = np.einsum("kbi,kbi,bi->k", principal, principal, model.body_inertia[bodies])
        rotors = (self.qd[: self.count] ** 2) @ self._armature
        return 0.5 * (translation + rotation + rotors)

    def readable_contacts(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """:meth:`contacts` in numpy: each contact a signed sum of the sensors' counts and normal forces."""
        rows = self._during
        counts = rows[:, self._found_cols] @ self._found_weights  # (count, contacts): whole numbers
        # a normal force is repulsive, >= 0, whichever way the sensor's contact frame faces
        forces = np.abs(rows[:, self._normal_cols]) @ self._force_weights
        touching = counts > 0.5
        forces = np.where(touching, np.maximum(forces, 0.0), 0.0)  # a difference's rounding, never negative
        return {name: (touching[:, i], forces[:, i]) for i, name in enumerate(self.contact_names)}

    def pose_during(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """World position [m] and rotation of a posed ``body`` (a tracked one, the world, a robot body with a
        joint) in each step's own state (the rows before each integration); shapes (count, 3), (count, 3, 3)."""
        cols = self._pose_cols_of.get(body)
        if cols is None:
            raise ModelError(f"body {body} has no pose sensors (add_plant_sensors' tracked bodies)")
        poses = self._during[:, cols]
        return poses[:, :3], np.swapaxes(poses[:, 3:].reshape(-1, 3, 3), 1, 2)

    @staticmethod
    def sensed_pairs(model: mujoco.MjModel) -> tuple[str, ...]:
        """The names of the contact pairs ``model``'s plant sensors measure."""
        prefix = f"{PREFIX}_contact_pair_"
        names = (model.sensor(i).name for i in range(model.nsensor))
        return tuple(name[len(prefix):] for name in names if name.startswith(prefix))

    # ------------------------------------------------------------------ check
    def _check_against_pinocchio(self) -> None:
        """The native torque, points and kinetic energy against the law on Pinocchio, the governor's points
        and ``1/2 qd' M qd`` with MuJoCo's own ``M``, at seeded states in the joint range (``ModelError``)."""
        model, robot = self.model, self.robot
        data = mujoco.MjData(model)
        gains = (model.actuator_gainprm.copy(), model.actuator_biasprm.copy(), model.actuator_biastype.copy(),
                 model.actuator_ctrllimited.copy(), model.body_gravcomp.copy())
        saved_data, self.data = self.data, data
        flags = model.opt.disableflags  # the check reads the sensors, which an env switches off while not native
        model.opt.disableflags = flags & ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        rng = np.random.default_rng(0)
        lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
        try:
            self.enable()
            for _ in range(_CHECK_STATES):
                q, v = rng.uniform(lower, upper), rng.uniform(lower, upper)
                qd = rng.uniform(-1.0, 1.0, robot.n) * np.minimum(robot.qd_max, 1.0)
                data.qpos[self._qpos_index], data.qvel[self._dofs] = q, qd
                data.ctrl[self._actuators] = v
                mujoco.mj_forward(model, data)
                # both saturate at the joint's range: MuJoCo the total, the Python path the law's torque
                law = np.clip(self.law.torque(robot, q, qd, v), -self._tau, self._tau)
                self._compare("torque [N m]", data.qfrc_actuator[self._dofs], law, q)
                self._during, self._final = data.sensordata[None].copy(), data.sensordata.copy()
                self.qd[0], self.count = qd, 1
                mass = np.zeros((model.nv, model.nv))
                mujoco.mj_fullM(model, data, mass)
                dofs = self._dofs
                kinetic, positions = self.readable_kinetic_energy(), self.readable_positions()
                self._compare("kinetic energy [J]", kinetic, 0.5 * qd @ mass[np.ix_(dofs, dofs)] @ qd, q)
                if self.points:
                    error = np.abs(positions[0] - robot.positions(q, self._layout)).max()
                    if not error <= 1e-9:
                        raise ModelError(f"the plant's sensors place the points {error:.3g} m from the governor's "
                                         f"model at q = {np.round(q, 4).tolist()}")
                if self.compiled:  # the compiled reading against the readable one
                    state = np.empty((1, self._initial.shape[1]))
                    mujoco.mj_getState(model, data, state[0], FULL_PHYSICS)
                    self._final = data.sensordata
                    self._initial[0] = state[0]  # the state "before the step" too: its sensors are the row
                    self._read(state, v)
                    self._compare("compiled kinetic energy [J]", self._kinetic_out[:1], kinetic, q)
                    self._compare("compiled point positions [m]", self._positions_out[:1].ravel(), positions.ravel(), q)
                    # the commanded torque: the sensor's where unsaturated, else the law's from the sensors
                    self._compare("compiled commanded torque [N m]", self.torques[0],
                                  self.law.torque(robot, q, qd, v), q)
        finally:
            (model.actuator_gainprm[:], model.actuator_biasprm[:], model.actuator_biastype[:],
             model.actuator_ctrllimited[:], model.body_gravcomp[:]) = gains
            self._gravcomp_masses = None  # the compensation restored is not the one enable() set
            self.data, self.count = saved_data, 0
            model.opt.disableflags = flags

    @staticmethod
    def _compare(what: str, native, reference, q) -> None:
        native, reference = np.atleast_1d(native), np.atleast_1d(reference)
        error = float(np.max(np.abs(native - reference)))
        if not error <= CHECK_RTOL * (1.0 + float(np.max(np.abs(reference)))):
            raise ModelError(f"the native plant's {what} differs from the reference by {error:.3g} at "
                             f"q = {np.round(q, 4).tolist()}: {native} vs {reference}")


def _descends(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    """Whether ``body`` is ``ancestor`` or below it in ``model``'s tree."""
    while body != ancestor and body != 0:
        body = int(model.body_parentid[body])
    return body == ancestor


def _has_sensor(model: mujoco.MjModel, name: str) -> bool:
    try:
        model.sensor(name)
    except KeyError:
        return False
    return True


def _joint_actuator(model: mujoco.MjModel, joint: int) -> int:
    """The one actuator driving ``joint`` directly (``ModelError`` if there is none or several)."""
    found = np.flatnonzero((model.actuator_trntype == int(mujoco.mjtTrn.mjTRN_JOINT)) & (model.actuator_trnid[:, 0] == joint))
    if found.size != 1:
        raise ModelError(f"joint {model.joint(joint).name!r} must have exactly one actuator, has {found.size}")
    return int(found[0])


def _collides_with(model: mujoco.MjModel, geom: int, root: int) -> bool:
    """Whether ``geom`` passes MuJoCo's contype/conaffinity filter with some geom of the robot rooted at ``root``."""
    robot = np.flatnonzero(model.body_rootid[model.geom_bodyid] == root)
    return bool(np.any((model.geom_contype[geom] & model.geom_conaffinity[robot])
                       | (model.geom_contype[robot] & model.geom_conaffinity[geom])))


class NativeSteps:
    """:class:`cerg_gym.envs.plant.TrackedSteps` of the native plant: the tracked bodies' poses from its pose
    sensors (robot bodies only) and the pairs from its contact sensors, for the last env step."""

    def __init__(self, native: NativePlant, contacts: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 bodies: Sequence[int]) -> None:
        self.bodies = tuple(bodies)
        self.count = native.count
        self._native, self._contacts = native, contacts

    def pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        return self._native.pose_during(int(body))

    def pair(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return self._contacts[name]
