"""The native plant: an env step of a joint PD law as one ``mujoco.rollout`` call, measured by MuJoCo sensors.

On the Python path (:class:`cerg_gym.envs.plant.PlantRecorder`) the env computes the law's torque through
Pinocchio and reads MuJoCo's arrays at every physics step. For a law with a native form
(``GovernedLaw.native_form``: :class:`cerg_gym.controllers.JointPD`, :class:`~cerg_gym.controllers.BoundedDampingPD`),
nothing of a physics step needs Python:

* the law is MuJoCo's actuation. The arm's torque motors become PD actuators at run time (force
  ``kp (ctrl - q) - kd qd``: gain ``kp``, bias ``(0, -kp, -kd)``, control unlimited, ``ctrl = v``; a clipped
  damping instead in each joint's damper, a velocity actuator ``-kd qd`` whose force range is the clip, the
  motor's bias ``(0, -kp, 0)``), and the
  gravity compensation is MuJoCo's ``gravcomp`` on every robot body, routed through the actuators (joint
  ``actuatorgravcomp``), so that each joint's actuator force range saturates the total torque as the motors'
  ``ctrlrange`` does on the Python path. A body's ``gravcomp`` is its nominal mass over the plant's (1 unless an
  experiment changed the plant, :mod:`cerg_gym.training.campaigns.mismatch`): the controller compensates with the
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

The scene's side, :func:`add_plant_sensors` and finding its sensors in a compiled model, is
:mod:`cerg_gym.envs.plant_sensors`; the reading of the sensor rows, compiled and readable,
:mod:`cerg_gym.envs.native_reading`; the check when built, :mod:`cerg_gym.envs.native_check`. Their public
names are importable from here too.
"""

from __future__ import annotations

import warnings
from types import MappingProxyType
from typing import Mapping, Sequence

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from cerg_gym import registry
from cerg_gym.controllers import GovernedLaw
from cerg_gym.errors import ModelError
from cerg_gym.compiled import AVAILABLE as COMPILED
from cerg_gym.mujoco_state import FULL_PHYSICS, state_offset
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.envs.plant import as_slice
from cerg_gym.envs.native_check import CHECK_RTOL, check_native_plant
from cerg_gym.envs.native_reading import SensorReading
# the scene's side, its public names importable from here too
from cerg_gym.envs.plant_sensors import (  # noqa: F401
    CONTACT_SLOTS, DAMPER_PREFIX, PREFIX, ROBOT_CONTACT_SLOTS, ContactSensor, add_plant_sensors, arm_bodies,
    collides_with, set_dampers,
    has_plant_sensors, has_sensor, python_path_plant, sensed_pairs,
)

__all__ = ["CHECK_RTOL", "CONTACT_SLOTS", "NativeContactWarning", "NativePlant", "NativeSteps", "PREFIX",
           "ROBOT_CONTACT_SLOTS", "add_plant_sensors", "arm_bodies", "has_plant_sensors", "python_path_plant"]

_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)


class NativeContactWarning(UserWarning):
    """A step had more robot contacts than a contact sensor reports: the weakest forces are not summed."""


class NativePlant(SensorReading):
    """The env's plant under a law with a native form, stepped and measured natively (module docstring).

    Args:
        model, data: the env's compiled plant (with :func:`add_plant_sensors`) and its data.
        robot: the governor's model of the arm; ``law`` the plant's law.
        points: the constrained points to measure.
        soft_geoms, undeclared_geoms: the env's soft surfaces and the geoms whose contact with the robot is
            undeclared (ids); they must be what the sensors were compiled for.
        capacity: physics steps per env step.

    It has the measurement interface of :class:`~cerg_gym.envs.plant.PlantRecorder` (``q``, ``qd``,
    ``count``, ``positions()``, ``kinetic_energy()``, ``point_index``) plus the step's torques and contacts,
    read by its base :class:`~cerg_gym.envs.native_reading.SensorReading`. Raises :class:`ModelError` when the sensors do not match the scene or the check against Pinocchio fails.
    """

    sensed_pairs = staticmethod(sensed_pairs)  # the names of the contact pairs a model's plant sensors measure

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot: RobotModel, law: GovernedLaw,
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
        self._find_actuation(model, robot, joints)
        self._find_sensor_columns(model, robot)
        root = model.body_rootid[int(joints[0].bodyid[0])]
        self._sum_contacts(model, soft_geoms, undeclared_geoms, root)
        row_of_body = {int(b): i for i, b in enumerate(self._pose_bodies)}  # a posed body's row of _pose_cols
        self._lay_out_points(robot, joints, row_of_body)
        self._lay_out_gravity_torque(model, joints, row_of_body)
        self._allocate_buffers(model, data, robot)
        self._set_law_constants()
        check_native_plant(self)

    # ------------------------------------------------------------------ construction
    def _find_actuation(self, model: mujoco.MjModel, robot: RobotModel, joints: list) -> None:
        """The arm's ``joints`` in the model (coordinates, dofs, torque ranges), the actuator driving each and
        its torque control (:meth:`disable` restores it), and the bodies and masses of the gravity compensation."""
        self._qpos_index = np.array([int(j.qposadr[0]) for j in joints])
        self._dofs = np.array([int(j.dofadr[0]) for j in joints])
        self._tau = model.jnt_actfrcrange[[int(j.id) for j in joints], 1].copy()
        self._actuators = np.array([_joint_actuator(model, int(j.id)) for j in joints])
        try:  # each joint's damper (add_plant_sensors), the clipped damping of a BoundedDampingPD
            self._dampers = np.array([int(model.actuator(f"{DAMPER_PREFIX}{name}").id) for name in robot.joint_names])
        except KeyError as error:
            raise ModelError(f"the plant has no damper actuators (add_plant_sensors): {error}") from error
        self._actuator_columns = as_slice(self._actuators)  # where the step writes v into the controls
        self._motor = (model.actuator_gainprm[self._actuators].copy(), model.actuator_biasprm[self._actuators].copy(),
                       model.actuator_biastype[self._actuators].copy(), model.actuator_ctrllimited[self._actuators].copy())
        self._bodies = arm_bodies(model, robot)
        self._nominal_mass = model.body_mass[self._bodies].copy()
        self._gravcomp = np.empty(self._bodies.size)
        # the model's own arrays (views: a mismatch that scales the masses in place shows in them)
        self._body_mass, self._body_inertia, self._gravity = model.body_mass, model.body_inertia, model.opt.gravity
        self._gravcomp_masses = None  # the plant's masses (their bytes) the gravity compensation was last set for
        self._armature = model.dof_armature[self._dofs].copy()

    def _find_sensor_columns(self, model: mujoco.MjModel, robot: RobotModel) -> None:
        """Sensor columns: poses and velocities per robot body, torque per arm joint, and the robot's two
        contact sensors (``ModelError`` where they are not :func:`add_plant_sensors`')."""
        def start(what: str, body: int) -> int:
            return int(model.sensor(f"{PREFIX}_{what}_{model.body(body).name}").adr[0])

        # each pose is 12 consecutive values (origin, then the rotation's columns); each moving body's
        # velocity 18 (linear, angular, the inertial frame's axes, then its centre of mass)
        self._pose_bodies = np.array([0] + [b for b in range(1, model.nbody)
                                            if has_sensor(model, f"{PREFIX}_pos_{model.body(b).name}")])
        moving = [b for b in self._bodies if has_sensor(model, f"{PREFIX}_linvel_{model.body(int(b)).name}")]
        self._moving = np.array(moving, dtype=np.int64)
        try:
            self._pose_cols = np.array([start("pos", int(b)) + np.arange(12) for b in self._pose_bodies])
            self._pose_cols_of = {int(b): cols for b, cols in zip(self._pose_bodies, self._pose_cols)}
            self._velocity_cols = np.array([start("linvel", int(b)) + np.arange(18) for b in self._moving])
            self._torque = np.array([int(model.sensor(f"{PREFIX}_torque_{name}").adr[0]) for name in robot.joint_names])
            self._all = ContactSensor(model, f"{PREFIX}_contact_all")
            self._self = ContactSensor(model, f"{PREFIX}_contact_self")
        except KeyError as error:
            raise ModelError(f"the plant's sensors are not add_plant_sensors' for this robot: {error}") from error
        laid_out = all(start("zaxis", int(b)) == start("pos", int(b)) + 9 for b in self._pose_bodies) and all(
            start("com", int(b)) == start("linvel", int(b)) + 15 for b in self._moving)
        if not laid_out:
            raise ModelError("the plant's pose and velocity sensors are not laid out as add_plant_sensors adds them")

    def _sum_contacts(self, model: mujoco.MjModel, soft_geoms: np.ndarray, undeclared_geoms: np.ndarray,
                      root: int) -> None:
        """The contacts the env reads (:attr:`contact_names`) as signed sums of the contact sensors' counts and
        forces, and those sensors' columns; ``ModelError`` where the sensors do not watch exactly the undeclared
        geoms the robot (rooted at ``root``) can touch."""
        self._others = [ContactSensor(model, model.sensor(i).name) for i in range(model.nsensor)
                        if model.sensor(i).name.startswith(f"{PREFIX}_contact_other_")]
        self._pairs = {name: ContactSensor(model, f"{PREFIX}_contact_pair_{name}") for name in self.sensed_pairs(model)}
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
        collidable = {int(g) for g in undeclared_geoms if collides_with(model, int(g), root)}
        if sensed != collidable:
            raise ModelError(f"the plant's contact sensors watch geoms {sorted(sensed)} but the robot can touch the "
                             f"undeclared geoms {sorted(collidable)} (soft geoms {sorted(map(int, soft_geoms))})")

    def _lay_out_points(self, robot: RobotModel, joints: list, row_of_body: Mapping[int, int]) -> None:
        """Where each point sits: the pose columns of the body of its joint (``row_of_body``: a posed body's
        row of the pose columns), and its offset in that body."""
        layout = robot.point_layout(self.points)
        joint_bodies = np.array([0, *(int(j.bodyid[0]) for j in joints)])
        try:
            joint_rows = np.array([row_of_body[int(joint_bodies[j])] for j in layout.joints], dtype=np.int64)
        except KeyError as error:
            raise ModelError(f"a point is fixed to body {error} without pose sensors") from error
        self._point_cols = (self._pose_cols[joint_rows[layout.rows]] if layout.joints
                            else np.zeros((0, 12), dtype=np.int64))
        self._offsets = layout.offsets
        self._layout = layout

    def _lay_out_gravity_torque(self, model: mujoco.MjModel, joints: list, row_of_body: Mapping[int, int]) -> None:
        """What the law's gravity torque from the sensors takes (where the plant saturates): each joint's axis
        and anchor in its body's frame, its body's pose columns, and the moving bodies it moves."""
        joint_ids = [int(j.id) for j in joints]
        self._joint_cols = self._pose_cols[[row_of_body[int(model.jnt_bodyid[j])] for j in joint_ids]]
        self._joint_axis = model.jnt_axis[joint_ids].copy()
        self._joint_anchor = model.jnt_pos[joint_ids].copy()
        self._subtree = np.array([[_descends(model, int(b), int(model.jnt_bodyid[j])) for b in self._moving]
                                  for j in joint_ids], dtype=np.bool_).reshape(len(joint_ids), self._moving.size)
        self._moving_nominal_mass = model.body_mass[self._moving].copy()

    def _allocate_buffers(self, model: mujoco.MjModel, data: mujoco.MjData, robot: RobotModel) -> None:
        """The arm's columns in a state, the rollout's buffers and the reading's outputs for up to ``capacity``
        physics steps, and the data's arrays a step reads and writes."""
        nstate = mujoco.mj_stateSize(model, FULL_PHYSICS)
        self._qpos_cols = state_offset(model, mujoco.mjtState.mjSTATE_QPOS) + self._qpos_index
        self._qvel_cols = state_offset(model, mujoco.mjtState.mjSTATE_QVEL) + self._dofs
        self._initial = np.empty((1, nstate))
        self._warmstart = np.empty((1, model.nv))
        self._control = np.empty((1, self.capacity, model.nu))
        self._states = np.empty((1, self.capacity, nstate))
        self._rows = np.empty((1, self.capacity, model.nsensordata))
        self.compiled = COMPILED  # the measurement by the compiled pass (else the readable methods)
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
        self.packed = np.empty((2, 3 * robot.n))  # the last step's extremes of q, qd, u (when reduced)
        self._flags = np.empty(10)
        self.reduced = False
        self._runner = mj_rollout.Rollout(nthread=0)
        self.count = 0
        self.q = np.empty((self.capacity, robot.n))
        self.qd = np.empty((self.capacity, robot.n))
        self.torques = np.empty((self.capacity, robot.n))

    # ------------------------------------------------------------------ modes
    def enable(self) -> None:
        """Make the arm's motors the law's PD actuators and compensate gravity natively (``law`` and
        ``robot`` as they are now: an env's new safety spec sets them first)."""
        model, actuators = self.model, self._actuators
        self._set_law_constants()
        kp, kd, limit = self._kp, self._kd, self._damping_limit
        clipped = limit is not None  # the damping in the joint's damper, its force range the clip (NativeForm)
        model.actuator_gainprm[actuators, 0] = kp
        model.actuator_biasprm[actuators, :3] = np.stack([np.zeros_like(kp), -kp, 0.0 * kd if clipped else -kd], axis=1)
        model.actuator_biastype[actuators] = int(mujoco.mjtBias.mjBIAS_AFFINE)
        model.actuator_ctrllimited[actuators] = 0
        set_dampers(model, self._dampers, kd if clipped else 0.0 * kd, limit if clipped else np.inf)
        self._gravcomp_masses = None  # whatever the model's compensation is now, set it for these masses
        self._set_gravcomp()

    def _set_law_constants(self) -> None:
        """What the compiled reading takes of the law and the governor's model: the stiffness and the limits."""
        robot = self.robot
        form = self.law.native_form(robot)  # the law's form as MuJoCo actuators
        self._kp, self._kd, self._damping_limit = form.kp, form.kd, form.damping_limit
        clip = np.full(robot.n, np.inf) if form.damping_limit is None else form.damping_limit
        self._limits = np.array([robot.qd_max, robot.tau_max, self._tau, clip])

    def disable(self) -> None:
        """Give the motors back their torque control (the Python path) and switch gravity compensation off."""
        model, actuators = self.model, self._actuators
        gain, bias, biastype, limited = self._motor
        model.actuator_gainprm[actuators] = gain
        model.actuator_biasprm[actuators] = bias
        model.actuator_biastype[actuators] = biastype
        model.actuator_ctrllimited[actuators] = limited
        set_dampers(model, self._dampers, np.zeros(self._dampers.size), np.inf)  # idle on the Python path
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

    # ------------------------------------------------------------------ tracked bodies
    def pose_during(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """World position [m] and rotation of a posed ``body`` (a tracked one, the world, a robot body with a
        joint) in each step's own state (the rows before each integration); shapes (count, 3), (count, 3, 3)."""
        cols = self._pose_cols_of.get(body)
        if cols is None:
            raise ModelError(f"body {body} has no pose sensors (add_plant_sensors' tracked bodies)")
        poses = self._during[:, cols]
        return poses[:, :3], np.swapaxes(poses[:, 3:].reshape(-1, 3, 3), 1, 2)


def _descends(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    """Whether ``body`` is ``ancestor`` or below it in ``model``'s tree."""
    while body != ancestor and body != 0:
        body = int(model.body_parentid[body])
    return body == ancestor


def _joint_actuator(model: mujoco.MjModel, joint: int) -> int:
    """The one actuator driving ``joint`` directly but its damper (``ModelError`` if there is none or several)."""
    dampers = np.array([model.actuator(a).name.startswith(DAMPER_PREFIX) for a in range(model.nu)], dtype=bool)
    found = np.flatnonzero((model.actuator_trntype == int(mujoco.mjtTrn.mjTRN_JOINT))
                           & (model.actuator_trnid[:, 0] == joint) & ~dampers)
    if found.size != 1:
        raise ModelError(f"joint {model.joint(joint).name!r} must have exactly one actuator, has {found.size}")
    return int(found[0])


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
