"""Fast closed-loop predictors of the joint PD + gravity loop (DESIGN §5), two native backends.

* :class:`ChainPredictor` (the default where it applies): a compiled kernel (``cerg_gym.chain_kernel``,
  numba) integrating a revolute chain from the Pinocchio model's own parameters, recording the law's
  energy and per-joint extremes along with the trajectory; about 3x faster than MuJoCo's step here.
* :class:`RolloutPredictor`: one ``mujoco.rollout`` of a contact-free model compiled from the robot's
  file; needs the file, not numba.

Both are checked against Pinocchio at construction and refuse a model they would predict wrongly.

:class:`RolloutPredictor` predicts exactly what :class:`cerg_gym.prediction.ReferencePredictor` predicts
(symplectic Euler of ``M qdd + C qd + g = u``, ``u = -Kp (q - v) - Kd qd + g(q)``, constant ``v``), but
without Python work per step: one ``mujoco.rollout`` call per prediction, or per *batch* of predictions.

How the closed loop becomes a MuJoCo model, compiled once at construction from the robot's own file
(``robot.source``, the URDF or MJCF the Pinocchio model was built from):

* the prediction is the free, unsaturated closed loop: contacts and every constraint (joint limits,
  equalities, friction loss) are disabled, joints have no damping, stiffness or friction, actuators have
  no control or force limits, and MuJoCo's automatic reset on divergence is off (a diverging prediction
  ends in ``inf``/``nan`` as the reference's does, never in a silently reset state);
* joint armature is copied from the Pinocchio model (``robot.armature``), gravity from its
  ``model.gravity``; for a URDF, inertias come from the ``<inertial>`` tags only (as in Pinocchio) and the
  geometry is dropped;
* the law is native: one ``position`` actuator per joint with ``kp``, ``kv`` from the law's gains and
  ``ctrl = v``, plus gravity compensation ``gravcomp = 1`` on every body routed through the actuators
  (joint ``actuatorgravcomp``), so the generalised actuator force is ``-Kp (q - v) - Kd qd + g(q)``;
* integrator ``Euler`` at ``timestep = dt``: MuJoCo's semi-implicit Euler is ``qd+ = qd + dt qdd``,
  ``q+ = q + dt qd+``, the reference predictor's scheme (with no joint damping nothing is implicit);
* sensors, in this order: ``jointpos`` and ``jointvel`` per joint, ``jointactuatorfrc`` per joint (the
  law's torque, gravity part included), the ``clock``, and ``framepos`` of one site per requested point.
  MuJoCo computes sensors inside ``mj_step`` *before* integrating, so the sensor row of step ``k`` is
  sample ``k`` of the trajectory; ``steps + 1`` MuJoCo steps give samples ``0 .. steps`` (the last
  step's integration is discarded), and a :class:`Trajectory` is a set of views of one sensor buffer.

The construction checks the compiled model against Pinocchio at seeded states (law torque, joint
accelerations, point positions) and raises :class:`ModelError` when they differ, so a model that MuJoCo
and Pinocchio read differently is refused rather than predicted wrongly.

Threads and processes: a predictor owns one ``MjData`` per thread and is not safe to call from two
threads at once (use one predictor per thread). It pickles by its constructor arguments and is rebuilt,
model compiled anew, when unpickled (the robot model pickles; ``robot.source`` must exist there too).
"""

from __future__ import annotations

import os
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import MappingProxyType
from typing import Iterator, Sequence

import mujoco
import numpy as np
import pinocchio as pin
from mujoco import rollout as mj_rollout

from cerg_gym import chain_kernel
from cerg_gym.controllers import ControllerLaw, JointPD
from cerg_gym.errors import ConfigError, InputError, ModelError
from cerg_gym.prediction import BlockPoints, Extremes, PredictionStream, Predictor, Trajectory
from cerg_gym.robot import PointRef, RobotModel

_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS
_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)
_DISABLE = mujoco.mjtDisableBit
# contacts (and collision detection), all constraints (limits, equalities, friction loss), auto-reset
_DISABLED = int(_DISABLE.mjDSBL_CONTACT) | int(_DISABLE.mjDSBL_CONSTRAINT) | int(_DISABLE.mjDSBL_AUTORESET)
_LIMITED_FALSE = mujoco.mjtLimited.mjLIMITED_FALSE
_ONE_DOF_JOINTS = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
_SITE_PREFIX = "cerg_prediction_point_"
# construction check against Pinocchio: seeded states, relative tolerance on torques and accelerations,
# absolute tolerance [m] on point positions
_CHECK_STATES = 3
_CHECK_RTOL = 1e-7
_CHECK_POSITION_TOL = 1e-9


def _state_offset(model: mujoco.MjModel, component: mujoco.mjtState) -> int:
    """Index of ``component`` (one mjtState bit) in a ``mjSTATE_FULLPHYSICS`` state vector."""
    offset = 0
    for bit in range(int(mujoco.mjtState.mjNSTATE)):
        flag = 1 << bit
        if flag == int(component):
            return offset
        if flag & int(_FULLPHYSICS):
            offset += mujoco.mj_stateSize(model, flag)
    raise ModelError(f"state component {component!r} is not a single mjtState bit")


class _RebuiltWhenUnpickled:
    """Native predictors hold MuJoCo objects, compiled kernels and threads: a pickle keeps only the
    constructor's arguments and an unpickled copy is built anew (in a SubprocVecEnv worker, say)."""

    def __getstate__(self) -> dict:
        return {
            "robot": self.robot, "law": self.law, "dt": self.dt, "steps": self.steps,
            "points": self.points, "nthread": self.nthread,
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state)


class RolloutPredictor(_RebuiltWhenUnpickled, Predictor):
    """The reference predictor's trajectories from one native ``mujoco.rollout`` call.

    Args:
        robot: the governor's model; ``robot.source`` must be the URDF or MJCF file it was built from, and
            its joints must be the file's joints (no locked joints), each a hinge or slide.
        law: a :class:`JointPD` (the only law with a native MuJoCo form; others raise ``ModelError``).
        dt: integration step [s] > 0.
        steps: number of steps ``N`` >= 1; trajectories have ``N + 1`` samples.
        points: the points whose world positions [m] are recorded.
        nthread: threads of :meth:`predict_batch` (``None``: one per CPU; 0 or 1: the calling thread).
            :meth:`predict` always runs on the calling thread.

    Attributes:
        mj_model: the compiled contact-free closed-loop model (read it, do not modify it).
    """

    def __init__(
        self,
        robot: RobotModel,
        law: ControllerLaw,
        dt: float,
        steps: int,
        points: Sequence[PointRef] = (),
        *,
        nthread: int | None = None,
    ) -> None:
        super().__init__(robot, law, dt, steps, points)
        if not isinstance(law, JointPD):
            raise ModelError(
                f"RolloutPredictor supports the JointPD law only (its PD + gravity is native to MuJoCo), "
                f"got {law!r}; use cerg_gym.prediction.ReferencePredictor for it"
            )
        law.check_robot(robot)
        if nthread is None:
            nthread = os.cpu_count() or 1
        if not (isinstance(nthread, int) and not isinstance(nthread, bool) and nthread >= 0):
            raise ConfigError(f"nthread must be an integer >= 0 (or None), got {nthread!r}")
        self.nthread = nthread
        for point in self.points:
            robot.frame_id(point.frame)  # ModelError naming the frames if unknown

        self.mj_model = self._compile()
        model, n = self.mj_model, robot.n
        # joint order: Pinocchio's (actuators and sensors are added in it); qpos columns may differ
        qpos = np.array([model.joint(name).qposadr[0] for name in robot.joint_names])
        qvel = np.array([model.joint(name).dofadr[0] for name in robot.joint_names])
        self._dofs = qvel
        self._nstate = mujoco.mj_stateSize(model, _FULLPHYSICS)
        self._qpos_cols = _state_offset(model, mujoco.mjtState.mjSTATE_QPOS) + qpos
        self._qvel_cols = _state_offset(model, mujoco.mjtState.mjSTATE_QVEL) + qvel
        # sensor row: q (n), qd (n), u (n), time (1), then 3 per point, as added in _compile
        self._nsensor = model.nsensordata
        expected = np.concatenate([np.arange(3 * n + 1), 3 * n + 1 + 3 * np.arange(len(self.points))])
        if not np.array_equal(model.sensor_adr, expected) or self._nsensor != 3 * n + 1 + 3 * len(self.points):
            raise ModelError(f"the prediction model's sensors start at {model.sensor_adr}, expected {expected}")
        self._q_cols = slice(0, n)
        self._qd_cols = slice(n, 2 * n)
        self._u_cols = slice(2 * n, 3 * n)
        self._clock_col = 3 * n
        self._point_cols = tuple(slice(3 * n + 1 + 3 * i, 3 * n + 4 + 3 * i) for i in range(len(self.points)))

        data = mujoco.MjData(model)
        self._initial_template = np.empty(self._nstate)
        mujoco.mj_getState(model, data, self._initial_template, _FULLPHYSICS)
        self._serial = mj_rollout.Rollout(nthread=0)
        self._serial_data = [data]
        self._pool: mj_rollout.Rollout | None = None  # started by the first threaded predict_batch
        self._pool_data: list[mujoco.MjData] = []
        self._models = [model]
        # predict()'s inputs, reused: the initial state (1, nstate) and ctrl = v (1, N + 1, n)
        self._initial = self._initial_template[None].copy()
        self._control = np.empty((1, steps + 1, model.nu))
        self._check_against_pinocchio()

    # ------------------------------------------------------------------ the model
    def _compile(self) -> mujoco.MjModel:
        robot, n = self.robot, self.robot.n
        source = robot.source
        if source is None or not Path(source).is_file():
            raise ModelError(
                f"RolloutPredictor compiles MuJoCo from the robot's URDF/MJCF file, but robot.source is {source!r}"
            )
        try:
            spec = mujoco.MjSpec.from_file(str(source))
        except Exception as error:  # MuJoCo raises ValueError with the parser's message
            raise ModelError(f"MuJoCo cannot read the robot file {source}: {error}") from error
        is_urdf = Path(source).suffix.lower() == ".urdf"

        compiler = spec.compiler
        # Static bodies are fused into their parents at compile time (about 20 % fewer bodies to compute on
        # the Panda); sites are added to them by name before that and move with the fusion.
        compiler.fusestatic = True
        compiler.balanceinertia = False  # the file's inertias exactly, as Pinocchio reads them
        compiler.boundmass = 0.0
        compiler.boundinertia = 0.0
        if is_urdf:  # Pinocchio reads <inertial> only; the geometry is irrelevant without contacts
            compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
            for geom in list(spec.geoms):
                spec.delete(geom)
            for mesh in list(spec.meshes):
                spec.delete(mesh)
        for element in (*spec.actuators, *spec.sensors, *spec.keys):  # an MJCF's own, sized for its actuators
            spec.delete(element)

        option = spec.option
        option.timestep = self.dt
        option.integrator = mujoco.mjtIntegrator.mjINT_EULER
        option.gravity = np.array(robot.model.gravity.linear, dtype=float)
        option.disableflags = _DISABLED
        option.enableflags = 0

        joints = {joint.name: joint for joint in spec.joints}
        if sorted(joints) != sorted(robot.joint_names):
            raise ModelError(
                f"the joints of {source} as MuJoCo reads them, {sorted(joints)}, are not the robot model's "
                f"{sorted(robot.joint_names)} (a RolloutPredictor cannot lock joints)"
            )
        for body in spec.bodies[1:]:  # every body but the world: together g(q)
            body.gravcomp = 1.0
        kp, kd = (np.broadcast_to(gain, (n,)) for gain in self.law.gains(robot))
        sensor, obj = mujoco.mjtSensor, mujoco.mjtObj
        for name, armature, stiffness, damping in zip(robot.joint_names, robot.armature, kp, kd):
            joint = joints[name]
            if joint.type not in _ONE_DOF_JOINTS:
                raise ModelError(f"joint {name!r} of {source} has type {joint.type}, expected a hinge or slide")
            joint.armature = float(armature)
            joint.damping = np.zeros_like(joint.damping)
            joint.stiffness = np.zeros_like(joint.stiffness)
            joint.frictionloss = 0.0
            joint.limited = _LIMITED_FALSE
            joint.actfrclimited = _LIMITED_FALSE
            joint.actgravcomp = True  # gravity compensation is an actuator force: in jointactuatorfrc
            actuator = spec.add_actuator(name=f"cerg_pd_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            actuator.set_to_position(kp=float(stiffness), kv=float(damping))
            actuator.ctrllimited = _LIMITED_FALSE
            actuator.forcelimited = _LIMITED_FALSE
        for kind in (sensor.mjSENS_JOINTPOS, sensor.mjSENS_JOINTVEL, sensor.mjSENS_JOINTACTFRC):
            for name in robot.joint_names:
                spec.add_sensor(type=kind, objtype=obj.mjOBJ_JOINT, objname=name)
        spec.add_sensor(type=sensor.mjSENS_CLOCK)  # time [s]: shows where a diverging rollout stopped
        for index, point in enumerate(self.points):
            body, position = self._site_placement(spec, point)
            site = f"{_SITE_PREFIX}{index}"
            body.add_site(name=site, pos=position)
            spec.add_sensor(type=sensor.mjSENS_FRAMEPOS, objtype=obj.mjOBJ_SITE, objname=site)
        try:
            return spec.compile()
        except Exception as error:  # MuJoCo raises ValueError with the compiler's message
            raise ModelError(f"the contact-free prediction model of {source} does not compile: {error}") from error

    def _site_placement(self, spec: mujoco.MjSpec, point: PointRef) -> tuple[mujoco.MjsBody, np.ndarray]:
        """The MuJoCo body carrying ``point`` and the point's position [m] in that body's frame.

        A Pinocchio frame of a URDF link is named like the link, which is a MuJoCo body with the same
        frame: the site is at ``offset`` in it. Any other frame (an operational frame, say) is placed
        from its placement relative to its parent joint, whose frame is the origin of that joint's body.
        """
        model = self.robot.model
        frame = model.frames[self.robot.frame_id(point.frame)]
        offset = np.asarray(point.offset, dtype=float)
        body = spec.body(point.frame)
        if frame.type == pin.FrameType.BODY and body is not None:
            return body, offset
        if frame.parentJoint == 0:
            return spec.worldbody, frame.placement.act(offset)
        joint = spec.joint(model.names[frame.parentJoint])
        if joint is None:
            name = model.names[frame.parentJoint]
            raise ModelError(f"frame {point.frame!r}'s parent joint {name!r} is not a joint of the MuJoCo model")
        return joint.parent, frame.placement.act(offset)

    def _check_against_pinocchio(self) -> None:
        """Raise ``ModelError`` unless MuJoCo's closed loop is the law on Pinocchio at seeded states."""
        robot, law, model = self.robot, self.law, self.mj_model
        data = mujoco.MjData(model)
        rng = np.random.default_rng(0)
        lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
        for _ in range(_CHECK_STATES):
            q, v = rng.uniform(lower, upper), rng.uniform(lower, upper)
            qd = rng.uniform(-1.0, 1.0, robot.n) * np.minimum(robot.qd_max, 1.0)
            state = self._initial_template.copy()
            state[self._qpos_cols], state[self._qvel_cols] = q, qd
            mujoco.mj_setState(model, data, state, _FULLPHYSICS)
            data.ctrl[:] = v
            mujoco.mj_forward(model, data)
            u = law.torque(robot, q, qd, v)
            qdd = robot.forward_dynamics(q, qd, u)
            u_mj = data.sensordata[self._u_cols]
            qdd_mj = data.qacc[self._dofs]
            for name, ours, theirs in (("law torque [N m]", u_mj, u), ("acceleration [rad/s^2]", qdd_mj, qdd)):
                error = float(np.max(np.abs(ours - theirs)))
                if not error <= _CHECK_RTOL * (1.0 + float(np.max(np.abs(theirs)))):
                    raise ModelError(
                        f"MuJoCo's model of {robot.source} and Pinocchio's disagree on the {name} at q={q}, "
                        f"qd={qd}, v={v}: MuJoCo {ours}, Pinocchio {theirs} (max difference {error:.3g})"
                    )
            for point, cols in zip(self.points, self._point_cols):
                ours, theirs = data.sensordata[cols], robot.position(q, point)
                error = float(np.max(np.abs(ours - theirs)))
                if not error <= _CHECK_POSITION_TOL:
                    raise ModelError(
                        f"MuJoCo and Pinocchio place {point} differently at q={q}: {ours} vs {theirs} [m] "
                        f"(difference {error:.3g} m)"
                    )

    # ------------------------------------------------------------------ prediction
    def predict(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> Trajectory:
        """The trajectory from ``(q, qd)`` [rad, rad/s] under the constant reference ``v`` [rad]; shapes (n,).

        Returns a :class:`Trajectory` of ``N + 1`` samples (read-only arrays); raises ``InputError`` on a
        wrong shape or a non-finite value.
        """
        robot = self.robot
        q, qd, v = robot.check_q(q, "q"), robot.check_q(qd, "qd"), robot.check_q(v, "v")
        self._initial[0, self._qpos_cols] = q
        self._initial[0, self._qvel_cols] = qd
        self._control[0] = v
        sensordata = np.empty((1, self.steps + 1, self._nsensor))
        self._serial.rollout(
            self._models, self._serial_data, self._initial, self._control,
            control_spec=_CTRL, skip_checks=True, nstep=self.steps + 1, sensordata=sensordata,
        )
        return self._trajectory(sensordata[0])

    def predict_batch(self, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray) -> list[Trajectory]:
        """One trajectory per row of ``qs``, ``qds`` [rad, rad/s] and ``vs`` [rad], shapes (B, n), B >= 1,
        from one rollout call on ``nthread`` threads. Row ``b`` equals ``predict(qs[b], qds[b], vs[b])``.
        """
        qs, qds, vs = (self._check_batch(x, name) for x, name in ((qs, "qs"), (qds, "qds"), (vs, "vs")))
        if not qs.shape == qds.shape == vs.shape:
            raise InputError(f"qs, qds and vs must have one shape, got {qs.shape}, {qds.shape} and {vs.shape}")
        batch = qs.shape[0]
        initial = np.repeat(self._initial_template[None], batch, axis=0)
        initial[:, self._qpos_cols] = qs
        initial[:, self._qvel_cols] = qds
        control = np.empty((batch, self.steps + 1, self.mj_model.nu))
        control[:] = vs[:, None, :]
        sensordata = np.empty((batch, self.steps + 1, self._nsensor))
        runner, data = self._runner(batch)
        runner.rollout(
            self._models * batch, data, initial, control,
            control_spec=_CTRL, skip_checks=True, nstep=self.steps + 1, sensordata=sensordata,
        )
        return [self._trajectory(rows) for rows in sensordata]

    def _check_batch(self, x: np.ndarray, name: str) -> np.ndarray:
        array = np.asarray(x, dtype=float)
        if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] != self.robot.n:
            raise InputError(f"{name} must have shape (B, {self.robot.n}) with B >= 1, got shape {array.shape}")
        if not np.isfinite(array).all():
            raise InputError(f"{name} must be finite, got {array}")
        return array

    def _runner(self, batch: int) -> tuple[mj_rollout.Rollout, list[mujoco.MjData]]:
        """The thread pool (started on first use) for a batch of several, else the calling thread."""
        if batch < 2 or self.nthread < 2:
            return self._serial, self._serial_data
        if self._pool is None:
            self._pool = mj_rollout.Rollout(nthread=self.nthread)
            self._pool_data = [mujoco.MjData(self.mj_model) for _ in range(self.nthread)]
        return self._pool, self._pool_data

    def _trajectory(self, rows: np.ndarray) -> Trajectory:
        """A trajectory of views of one rollout's sensor rows, shape (N + 1, nsensordata).

        A rollout that diverges (MuJoCo warns of a huge or non-finite acceleration, position or speed)
        stops there and repeats its last row to the end; those repeated samples, recognised by a clock
        that no longer advances, become ``nan``: the reference predictor ends in ``inf``/``nan`` too.
        """
        clock = rows[:, self._clock_col]
        if clock[-1] < clock[0] + (self.steps - 0.5) * self.dt:
            stalled = np.flatnonzero(np.diff(clock) <= 0.0)
            rows[stalled[0] + 1 if stalled.size else 0 :] = np.nan
        rows.setflags(write=False)
        points = {point: rows[:, cols] for point, cols in zip(self.points, self._point_cols)}
        return Trajectory(
            rows[:, self._q_cols], rows[:, self._qd_cols], rows[:, self._u_cols], MappingProxyType(points), self.dt
        )

    def close(self) -> None:
        """Stop the thread pool of :meth:`predict_batch` (it restarts if needed again)."""
        if self._pool is not None:
            self._pool.close()
            self._pool, self._pool_data = None, []


# ====================================================================== the compiled chain kernel
# Pinocchio joints the kernel integrates: one rotation each about a fixed axis of its frame.
_REVOLUTE_JOINTS = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")


def _rotation_to_axis(axis: np.ndarray) -> np.ndarray:
    """A rotation ``A`` whose third column is the unit ``axis`` (so ``Rot(axis, q) = A Rz(q) A'``)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, axis)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(axis, x), axis])


def chain_parameters(robot: RobotModel, law: JointPD, points: Sequence[PointRef]) -> tuple:
    """The kernel's description of ``robot`` under ``law`` recording ``points`` (see ``chain_kernel``).

    Each joint frame is turned by a constant rotation ``A_i`` taking its local ``z`` onto the joint axis,
    so that every joint rotates about its frame's ``z``: placements become ``A_parent' P_i A_i``, centres
    of mass, inertias and point offsets are expressed in the turned frames. World quantities are
    unchanged; for joints about ``z`` (the Panda's) ``A_i = I`` and the parameters are Pinocchio's.
    Raises ``ModelError`` for anything but a fixed-base tree of 1-DoF revolute joints.
    """
    model, n = robot.model, robot.n
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    turns = []
    for index in range(1, model.njoints):
        joint = model.joints[index]
        subspace = np.asarray(data.joints[index].S, dtype=float).reshape(6)  # (linear, angular)
        if (joint.shortname() not in _REVOLUTE_JOINTS or joint.nq != 1 or joint.nv != 1
                or np.max(np.abs(subspace[:3])) > 0 or abs(np.linalg.norm(subspace[3:]) - 1.0) > 1e-12):
            raise ModelError(
                f"the chain kernel integrates 1-DoF revolute joints only; joint {model.names[index]!r} is "
                f"{joint.shortname()} (use RolloutPredictor or ReferencePredictor for this robot)"
            )
        if not 0 <= model.parents[index] < index:
            raise ModelError(f"joint {model.names[index]!r} has parent {model.parents[index]}: not a tree in order")
        axis = subspace[3:]
        turns.append(np.eye(3) if np.array_equal(axis, [0.0, 0.0, 1.0]) else _rotation_to_axis(axis))
    parent = np.array([model.parents[i] - 1 for i in range(1, n + 1)], dtype=np.int64)
    rotation, translation = np.empty((n, 3, 3)), np.empty((n, 3))
    mass, lever, inertia = np.empty(n), np.empty((n, 3)), np.empty((n, 3, 3))
    for i in range(n):
        placement, body = model.jointPlacements[i + 1], model.inertias[i + 1]
        before = turns[parent[i]] if parent[i] >= 0 else np.eye(3)
        rotation[i] = before.T @ placement.rotation @ turns[i]
        translation[i] = before.T @ placement.translation
        mass[i] = body.mass
        lever[i] = turns[i].T @ body.lever
        inertia[i] = turns[i].T @ body.inertia @ turns[i]
    point_joint = np.empty(len(points), dtype=np.int64)
    point_offset = np.empty((len(points), 3))
    for index, point in enumerate(points):
        frame = model.frames[robot.frame_id(point.frame)]
        point_joint[index] = frame.parentJoint - 1
        local = frame.placement.act(np.asarray(point.offset, dtype=float))
        point_offset[index] = turns[point_joint[index]].T @ local if point_joint[index] >= 0 else local
    kp, kd = (np.ascontiguousarray(np.broadcast_to(gain, (n,)), dtype=float) for gain in law.gains(robot))
    gravity = np.array(model.gravity.linear, dtype=float)
    params = (parent, rotation, translation, mass, lever, inertia, np.array(robot.armature, dtype=float),
              gravity, kp, kd, point_joint, point_offset)
    for array in params:
        array.setflags(write=False)
    return params


class ChainPredictor(_RebuiltWhenUnpickled, Predictor):
    """The reference predictor's trajectories from a compiled kernel (:mod:`cerg_gym.chain_kernel`).

    Symplectic Euler of the JointPD closed loop on a revolute chain, with the law's energy ``V(x_k, v)``
    recorded at every sample (``Trajectory.energy``), so the governor needs no Pinocchio call for it.
    Needs ``numba``; works from the Pinocchio model alone (no robot file, no MuJoCo).

    Args:
        robot: the governor's model: a fixed-base tree of 1-DoF revolute joints.
        law: a :class:`JointPD` (others raise ``ModelError``).
        dt: integration step [s] > 0.
        steps: number of steps ``N`` >= 1; trajectories have ``N + 1`` samples.
        points: the points whose world positions [m] are recorded.
        nthread: threads of :meth:`predict_batch` (``None``: one per CPU; 0 or 1: the calling thread).
            :meth:`predict` always runs on the calling thread.

    The construction checks the kernel against Pinocchio at seeded states (torque, acceleration,
    energy, point positions) and raises ``ModelError`` when they differ. Not safe to call from two
    threads at once; pickles by its arguments.
    """

    def __init__(
        self,
        robot: RobotModel,
        law: ControllerLaw,
        dt: float,
        steps: int,
        points: Sequence[PointRef] = (),
        *,
        nthread: int | None = None,
    ) -> None:
        super().__init__(robot, law, dt, steps, points)
        if not chain_kernel.AVAILABLE:
            raise ModelError("ChainPredictor needs the numba package (pip install numba)")
        if not isinstance(law, JointPD):
            raise ModelError(
                f"ChainPredictor supports the JointPD law only, got {law!r}; use ReferencePredictor for it"
            )
        law.check_robot(robot)
        if nthread is None:
            nthread = os.cpu_count() or 1
        if not (isinstance(nthread, int) and not isinstance(nthread, bool) and nthread >= 0):
            raise ConfigError(f"nthread must be an integer >= 0 (or None), got {nthread!r}")
        self.nthread = nthread
        self._params = chain_parameters(robot, law, self.points)
        n = robot.n
        self._columns = 3 * n + 1 + 3 * len(self.points)
        self._point_cols = tuple(slice(3 * n + 1 + 3 * i, 3 * n + 4 + 3 * i) for i in range(len(self.points)))
        self._point_index = MappingProxyType({point: i for i, point in enumerate(self.points)})
        self._pool: ThreadPoolExecutor | None = None
        self._check_against_pinocchio()

    def _check_against_pinocchio(self) -> None:
        """Raise ``ModelError`` unless one kernel step is the law on Pinocchio at seeded states."""
        robot, law, n = self.robot, self.law, self.robot.n
        rng = np.random.default_rng(0)
        lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
        rows, extremes = np.empty((1, 2, self._columns)), np.empty((1, 2, 3 * n))
        for _ in range(_CHECK_STATES):
            q, v = rng.uniform(lower, upper), rng.uniform(lower, upper)
            qd = rng.uniform(-1.0, 1.0, n) * np.minimum(robot.qd_max, 1.0)
            chain_kernel.rollout_batch(self._params, q[None], qd[None], v[None], 1.0, rows, extremes)  # qd+ - qd = qdd
            u = law.torque(robot, q, qd, v)
            checks = (
                ("law torque [N m]", rows[0, 0, 2 * n : 3 * n], u),
                ("acceleration [rad/s^2]", rows[0, 1, n : 2 * n] - qd, robot.forward_dynamics(q, qd, u)),
                ("energy [J]", rows[0, 0, 3 * n : 3 * n + 1], np.array([law.energy(robot, q, qd, v)])),
            )
            for name, ours, theirs in checks:
                error = float(np.max(np.abs(ours - theirs)))
                if not error <= _CHECK_RTOL * (1.0 + float(np.max(np.abs(theirs)))):
                    raise ModelError(
                        f"the chain kernel and Pinocchio disagree on the {name} at q={q}, qd={qd}, v={v}: "
                        f"kernel {ours}, Pinocchio {theirs} (max difference {error:.3g})"
                    )
            for point, cols in zip(self.points, self._point_cols):
                ours, theirs = rows[0, 0, cols], robot.position(q, point)
                if not float(np.max(np.abs(ours - theirs))) <= _CHECK_POSITION_TOL:
                    raise ModelError(f"the chain kernel places {point} at {ours}, Pinocchio at {theirs} (q={q})")

    # ------------------------------------------------------------------ prediction
    def predict(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> Trajectory:
        """The trajectory from ``(q, qd)`` [rad, rad/s] under the constant reference ``v`` [rad]; shapes (n,).

        Returns a :class:`Trajectory` of ``N + 1`` samples (read-only arrays, ``energy`` included); raises
        ``InputError`` on a wrong shape or a non-finite value.
        """
        robot = self.robot
        q, qd, v = robot.check_q(q, "q"), robot.check_q(qd, "qd"), robot.check_q(v, "v")
        rows, extremes = self._buffers(1)
        chain_kernel.rollout_batch(self._params, q[None], qd[None], v[None], self.dt, rows, extremes)
        return self._trajectory(rows[0], extremes[0])

    def predict_batch(self, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray) -> list[Trajectory]:
        """One trajectory per row of ``qs``, ``qds`` [rad, rad/s] and ``vs`` [rad], shapes (B, n), B >= 1,
        split over ``nthread`` threads, the calling one and ``nthread - 1`` pool threads (the kernel
        releases the GIL). Row ``b`` equals ``predict(qs[b], qds[b], vs[b])`` bit for bit.
        """
        qs, qds, vs = self._checked_batch(qs, qds, vs)
        batch = qs.shape[0]
        if min(self.nthread, batch) < 2:
            rows, extremes = self._buffers(batch)
            chain_kernel.rollout_batch(self._params, qs, qds, vs, self.dt, rows, extremes)
            return [self._trajectory(block, ends) for block, ends in zip(rows, extremes)]
        # on threads: the stream's blocks (the pool takes half of the waiting rows at once, the calling
        # thread one at a time), so that few hand-overs between threads are paid
        trajectories: list[Trajectory | None] = [None] * batch
        with ChainStream(self, batch) as stream:
            stream.submit_rows(qs, qds, vs)
            for b, trajectory in stream.results():
                trajectories[b] = trajectory
        return trajectories  # type: ignore[return-value]  (every row was filled above)

    def stream(self, capacity: int) -> PredictionStream:
        """A stream of up to ``capacity`` rows on ``nthread`` threads (:class:`ChainStream`); with fewer than
        two threads, the rows are integrated in one call on the calling thread when results are asked for."""
        if min(self.nthread, capacity) < 2:
            return PredictionStream(self, capacity)
        return ChainStream(self, capacity)

    def _checked_batch(self, qs, qds, vs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        qs, qds, vs = (_checked_rows(self.robot, x, name) for x, name in ((qs, "qs"), (qds, "qds"), (vs, "vs")))
        if not qs.shape == qds.shape == vs.shape:
            raise InputError(f"qs, qds and vs must have one shape, got {qs.shape}, {qds.shape} and {vs.shape}")
        return qs, qds, vs

    def _threads(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.nthread - 1, thread_name_prefix="cerg-chain")
        return self._pool

    def _buffers(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """Fresh output arrays: rows (B, N + 1, columns) and extremes (B, 2, 3n)."""
        return np.empty((batch, self.steps + 1, self._columns)), np.empty((batch, 2, 3 * self.robot.n))

    def _trajectory(self, rows: np.ndarray, ends: np.ndarray) -> Trajectory:
        """A trajectory of views of the kernel's rows (N + 1, columns) and extremes (2, 3n). The kernel
        fills every row after a non-finite one with ``nan``, so the last row tells whether all is finite."""
        rows.setflags(write=False)
        ends.setflags(write=False)
        n = self.robot.n
        extremes = Extremes(
            bool(np.isfinite(rows[-1]).all()),
            ends[0, :n], ends[1, :n], ends[0, n : 2 * n], ends[1, n : 2 * n], ends[0, 2 * n :], ends[1, 2 * n :],
            packed=ends,
        )
        block = rows[:, 3 * n + 1 :].reshape(rows.shape[0], len(self.points), 3)  # a view: rows are contiguous
        return Trajectory(
            rows[:, :n], rows[:, n : 2 * n], rows[:, 2 * n : 3 * n], BlockPoints(block, self._point_index), self.dt,
            energy=rows[:, 3 * n], known_extremes=extremes, point_block=block,
        )

    def close(self) -> None:
        """Stop the threads of :meth:`predict_batch` (they restart if needed again)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


class ChainStream(PredictionStream):
    """A :class:`ChainPredictor`'s rows integrated while the caller submits more and uses those done.

    ``nthread - 1`` pool threads wait for submitted rows; each takes half of the rows waiting (at least
    one) and integrates them in one compiled call. The calling thread hands out finished rows and, while
    none is ready, integrates one waiting row itself (and one when half the rows are submitted, so that
    the pool can start: it needs the interpreter lock, which the caller holds while preparing rows).
    So the caller's Python work between rows (a governor's field before a submission, its margins after
    a result) runs while the pool integrates.
    Rows are taken in blocks rather than one by one because each hand-over between threads costs a
    wake-up (measured here: a queue round trip between two threads about 80 µs, a third of a Panda
    prediction). Row ``b`` equals ``predict`` of its inputs bit for bit. Only the calling thread touches
    the robot model (Pinocchio's data are not shared with the pool).
    """

    def __init__(self, predictor: ChainPredictor, capacity: int) -> None:
        super().__init__(predictor, capacity)
        n = predictor.robot.n
        self._inputs = np.empty((3, capacity, n))  # q, qd, v of each row
        self._rows, self._extremes = predictor._buffers(capacity)
        self._count = 0  # rows submitted; rows [0, _taken) are taken by a thread
        self._taken = 0
        self._ready: list[int] = []  # rows done and not yet handed out
        self._closed = False
        self._state = threading.Condition()
        self._finished: queue.SimpleQueue = queue.SimpleQueue()  # (first, end) blocks done, or a pool error
        pool = predictor._threads()
        self._jobs = [pool.submit(self._serve) for _ in range(min(predictor.nthread, capacity) - 1)]

    def _integrate(self, first: int, end: int) -> None:
        q, qd, v = self._inputs[:, first:end]
        chain_kernel.rollout_batch(self.predictor._params, q, qd, v, self.predictor.dt,
                                   self._rows[first:end], self._extremes[first:end])

    def _take(self, share: bool) -> tuple[int, int] | None:
        """Take waiting rows (half of them with ``share``, else one), or ``None``; under ``_state``."""
        waiting = self._count - self._taken
        if waiting <= 0:
            return None
        first = self._taken
        self._taken += (waiting + 1) // 2 if share else 1
        return first, self._taken

    def _serve(self) -> None:
        try:
            while True:
                with self._state:  # waits without the GIL; a closed stream's rows are no one's any more
                    while self._closed or (block := self._take(share=True)) is None:
                        if self._closed:
                            return
                        self._state.wait()
                self._integrate(*block)
                self._finished.put(block)
        except BaseException as error:  # handed to the caller, which would otherwise wait for the rows
            self._finished.put(error)

    def submit(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> int:
        robot = self.predictor.robot
        if self._count >= self.capacity:
            raise InputError(f"this prediction stream holds {self.capacity} rows; submit no more")
        b = self._count
        self._inputs[0, b], self._inputs[1, b], self._inputs[2, b] = (
            robot.check_q(q, "q"), robot.check_q(qd, "qd"), robot.check_q(v, "v"))
        with self._state:
            self._count += 1
            self._state.notify()
            # The pool's threads need the interpreter lock to start, and the caller holds it while it
            # prepares rows: once half the rows are in and none is taken, integrate one here, which
            # releases the lock while the pool takes its share.
            start = self._taken == 0 and self._count >= max(2, self.capacity // 2)
            block = self._take(share=False) if start else None
        if block is not None:
            self._integrate(*block)
            self._ready.extend(range(*block))
        return b

    def submit_rows(self, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray) -> None:
        """Submit every row of checked (B, n) arrays at once (``predict_batch``): one hand-over, not B."""
        first, end = self._count, self._count + qs.shape[0]
        if end > self.capacity:
            raise InputError(f"this prediction stream holds {self.capacity} rows; submit no more")
        self._inputs[0, first:end], self._inputs[1, first:end], self._inputs[2, first:end] = qs, qds, vs
        with self._state:
            self._count = end
            self._state.notify_all()

    def results(self) -> Iterator[tuple[int, Trajectory]]:
        ready = self._ready  # rows integrated here during submit, then blocks as they finish
        for _ in range(self._count):
            if not ready:
                try:
                    block = self._finished.get_nowait()
                except queue.Empty:
                    with self._state:
                        block = self._take(share=False)
                    if block is not None:  # nothing finished: integrate a waiting row here
                        self._integrate(*block)
                    else:  # every row is taken: wait for the pool's
                        block = self._finished.get()
                if isinstance(block, BaseException):
                    raise block
                ready.extend(range(*block))
            b = ready.pop(0)
            yield b, self.predictor._trajectory(self._rows[b], self._extremes[b])

    def close(self) -> None:
        """Stop the pool's loops on this stream and wait for them (their rows are in its buffers)."""
        with self._state:
            self._closed = True
            self._state.notify_all()
        for job in self._jobs:  # a job not started yet (its thread busy elsewhere) has nothing to do
            if not job.cancel():
                job.result()
        self._jobs = []


def _checked_rows(robot: RobotModel, x: np.ndarray, name: str) -> np.ndarray:
    array = np.ascontiguousarray(x, dtype=float)
    if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] != robot.n:
        raise InputError(f"{name} must have shape (B, {robot.n}) with B >= 1, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise InputError(f"{name} must be finite, got {array}")
    return array
