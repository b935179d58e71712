"""``RolloutPredictor``: the closed loop as one native ``mujoco.rollout`` call (a backend of
:mod:`cerg_gym.backends`).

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
* the law is native (``GovernedLaw.native_form``): one ``position`` actuator per joint with ``kp``, ``kv``
  from the law's gains and ``ctrl = v`` (a clipped damping: ``kv = 0`` there and a ``velocity`` actuator per
  joint after them, ``ctrl = 0``, whose force range is the clip), plus gravity compensation ``gravcomp = 1``
  on every body routed through the actuators (joint ``actuatorgravcomp``), so the generalised actuator force
  is ``-Kp (q - v) - sat(Kd qd) + g(q)``;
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
from pathlib import Path
from types import MappingProxyType
from typing import Sequence

import mujoco
import numpy as np
import pinocchio as pin
from mujoco import rollout as mj_rollout

from cerg_gym.controllers import ControllerLaw, GovernedLaw
from cerg_gym.errors import ConfigError, InputError, ModelError
from cerg_gym.prediction.base import (
    CHECK_POSITION_TOL, CHECK_RTOL, CHECK_STATES,
    Predictor, RebuiltWhenUnpickled, Trajectory,
)
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.mujoco_state import FULL_PHYSICS, state_offset

_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)
_DISABLE = mujoco.mjtDisableBit
# contacts (and collision detection), all constraints (limits, equalities, friction loss), auto-reset
_DISABLED = int(_DISABLE.mjDSBL_CONTACT) | int(_DISABLE.mjDSBL_CONSTRAINT) | int(_DISABLE.mjDSBL_AUTORESET)
_LIMITED_FALSE = mujoco.mjtLimited.mjLIMITED_FALSE
_LIMITED_TRUE = mujoco.mjtLimited.mjLIMITED_TRUE
_ONE_DOF_JOINTS = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
_SITE_PREFIX = "cerg_prediction_point_"


class RolloutPredictor(RebuiltWhenUnpickled, Predictor):
    """The reference predictor's trajectories from one native ``mujoco.rollout`` call.

    Args:
        robot: the governor's model; ``robot.source`` must be the URDF or MJCF file it was built from, and
            its joints must be the file's joints (no locked joints), each a hinge or slide.
        law: a law with a native MuJoCo form (``GovernedLaw.native_form``: :class:`JointPD`,
            ``BoundedDampingPD``); others raise ``ModelError``.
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
        if not isinstance(law, GovernedLaw) or law.native_form(robot) is None:
            raise ModelError(
                f"RolloutPredictor computes the laws with a native MuJoCo form (GovernedLaw.native_form: the "
                f"PD + gravity of JointPD and BoundedDampingPD), got {law!r}; use cerg_gym.prediction.ReferencePredictor for it"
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
        self._nstate = mujoco.mj_stateSize(model, FULL_PHYSICS)
        self._qpos_cols = state_offset(model, mujoco.mjtState.mjSTATE_QPOS) + qpos
        self._qvel_cols = state_offset(model, mujoco.mjtState.mjSTATE_QVEL) + qvel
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
        mujoco.mj_getState(model, data, self._initial_template, FULL_PHYSICS)
        self._serial = mj_rollout.Rollout(nthread=0)
        self._serial_data = [data]
        self._pool: mj_rollout.Rollout | None = None  # started by the first threaded predict_batch
        self._pool_data: list[mujoco.MjData] = []
        self._models = [model]
        # predict()'s inputs, reused: the initial state (1, nstate) and ctrl = v (1, N + 1, n)
        self._initial = self._initial_template[None].copy()
        self._control = np.zeros((1, steps + 1, model.nu))  # the law's dampers' (columns n..) stay 0
        self._check_against_pinocchio()

    # ------------------------------------------------------------------ the model
    def _compile(self) -> mujoco.MjModel:
        robot = self.robot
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
        form = self.law.native_form(robot)
        clipped = form.damping_limit is not None
        limits = form.damping_limit if clipped else np.full(robot.n, np.inf)
        sensor, obj = mujoco.mjtSensor, mujoco.mjtObj
        for name, armature, stiffness, damping in zip(robot.joint_names, robot.armature, form.kp, form.kd):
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
            actuator.set_to_position(kp=float(stiffness), kv=0.0 if clipped else float(damping))
            actuator.ctrllimited = _LIMITED_FALSE
            actuator.forcelimited = _LIMITED_FALSE
        # a clipped damping in a velocity actuator of its own per joint (controls n.., held at 0), its force
        # range the clip (NativeForm)
        for name, damping, limit in zip(robot.joint_names, form.kd, limits) if clipped else ():
            damper = spec.add_actuator(name=f"cerg_damping_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            damper.set_to_velocity(kv=float(damping))
            damper.ctrllimited = _LIMITED_FALSE
            damper.forcelimited = _LIMITED_TRUE if np.isfinite(limit) else _LIMITED_FALSE
            damper.forcerange = np.array([-limit, limit]) if np.isfinite(limit) else np.zeros(2)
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
        for _ in range(CHECK_STATES):
            q, v = rng.uniform(lower, upper), rng.uniform(lower, upper)
            qd = rng.uniform(-1.0, 1.0, robot.n) * np.minimum(robot.qd_max, 1.0)
            state = self._initial_template.copy()
            state[self._qpos_cols], state[self._qvel_cols] = q, qd
            mujoco.mj_setState(model, data, state, FULL_PHYSICS)
            data.ctrl[:robot.n] = v
            mujoco.mj_forward(model, data)
            u = law.torque(robot, q, qd, v)
            qdd = robot.forward_dynamics(q, qd, u)
            u_mj = data.sensordata[self._u_cols]
            qdd_mj = data.qacc[self._dofs]
            for name, ours, theirs in (("law torque [N m]", u_mj, u), ("acceleration [rad/s^2]", qdd_mj, qdd)):
                error = float(np.max(np.abs(ours - theirs)))
                if not error <= CHECK_RTOL * (1.0 + float(np.max(np.abs(theirs)))):
                    raise ModelError(
                        f"MuJoCo's model of {robot.source} and Pinocchio's disagree on the {name} at q={q}, "
                        f"qd={qd}, v={v}: MuJoCo {ours}, Pinocchio {theirs} (max difference {error:.3g})"
                    )
            for point, cols in zip(self.points, self._point_cols):
                ours, theirs = data.sensordata[cols], robot.position(q, point)
                error = float(np.max(np.abs(ours - theirs)))
                if not error <= CHECK_POSITION_TOL:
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
        self._control[0, :, :robot.n] = v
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
        control = np.zeros((batch, self.steps + 1, self.mj_model.nu))
        control[:, :, :self.robot.n] = vs[:, None, :]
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
