"""The physics and the measurement of an env step, for :class:`~cerg_gym.envs.base.ArmContactEnv`: the
step's physics steps on the Python path (the law's torque, ``mj_step2``, the contacts, ``mj_step1``) or as
one rollout of the native plant (:mod:`cerg_gym.envs.native`), and ``info["safety"]`` measured on the
states, torques and contacts of either (docs/design.md §5, §6).
"""

from __future__ import annotations

import mujoco
import numpy as np

from cerg_gym.info import SafetyInfo, safety_info
from cerg_gym.envs.contact import Contact
from cerg_gym.envs.native import NativeSteps
from cerg_gym.metrics import HardConstraintMeter

_NOT_STEPPED = np.zeros(0)  # no state: the Python path's next step runs mj_step1 first


class PlantStep:
    """An env step's physics on either path and its measurement: a base of
    :class:`~cerg_gym.envs.base.ArmContactEnv`, whose construction sets what these read (the plant, its
    recorder and native plant, the contact measures, the tracked steps) and whose task hooks they call
    (``_apply_external``, ``_contact``, ``_physics_steps``)."""

    # ------------------------------------------------------------------ physics
    def _advance_python(self, v: np.ndarray):
        """One env step on the Python path: the law's torque, then ``mj_step2`` and ``mj_step1``, per physics
        step; returns the step's torques, soft and undeclared contacts (arrays over its physics steps)."""
        spec = self.safety_spec
        robot, law = spec.robot, spec.law
        model, data, recorder = self.model, self.data, self._recorder
        n, steps = robot.n, self.frame_skip
        us, forces, touching = np.empty((steps, n)), np.empty(steps), np.zeros(steps, dtype=bool)
        undeclared, undeclared_force = np.zeros(steps, dtype=bool), np.zeros(steps)
        tracked = self._tracked.begin(steps)
        if not (np.array_equal(data.qpos, self._stepped_qpos) and np.array_equal(data.qvel, self._stepped_qvel)):
            mujoco.mj_step1(model, data)
        recorder.clear()
        self._samples = recorder
        q, qd = self.measured_state()
        for k in range(steps):
            u = law.torque(robot, q, qd, v)
            data.ctrl[:n] = u  # the actuators' ctrlrange saturates at the torque limits
            self._apply_external()
            tracked.record(k, data)  # poses of the state being stepped
            mujoco.mj_step2(model, data)  # forces and contacts of the current state, then integration
            contact = self._contact()
            strike = self.undeclared_contact()
            tracked.record_pairs(k, data)
            mujoco.mj_step1(model, data)  # kinematics and mass matrix of the new state
            recorder.record(data)
            q, qd = recorder.q[k], recorder.qd[k]
            us[k] = u
            forces[k], touching[k] = contact.force, contact.touching
            undeclared[k], undeclared_force[k] = strike.touching, strike.force
        self._stepped_qpos, self._stepped_qvel = data.qpos.copy(), data.qvel.copy()
        self.last_contact = Contact(bool(touching[-1]), float(forces[-1]))
        self._physics_steps(tracked)
        return us, forces, touching, undeclared, undeclared_force

    def _advance_native(self, v: np.ndarray):
        """One env step on the native plant (:mod:`cerg_gym.envs.native`): one rollout, its sensors read."""
        native, steps = self._native, self.frame_skip
        native.step(v, steps)
        self._samples = native
        contacts = native.contacts()
        touching, forces = contacts["soft"]
        undeclared, undeclared_force = contacts["undeclared"]
        self.last_contact = Contact(bool(touching[-1]), float(forces[-1]))
        self._stepped_qpos = self._stepped_qvel = _NOT_STEPPED  # mj_step1's stages are not current
        self._physics_steps(NativeSteps(native, contacts, self._tracked.bodies))
        return native.torques[:steps], forces, touching, undeclared, undeclared_force

    # ------------------------------------------------------------------ measurement
    def undeclared_contact(self) -> Contact:
        """Contact of the robot (``self._robot_geoms``) with any geom that is not one of the task's soft
        surfaces (``self._soft_geoms``) in the current ``self.data``: touching, and the sum of the normal
        forces [N]."""
        return self._undeclared(self.data)

    def _measure(self, us, forces, touching, undeclared, undeclared_force) -> SafetyInfo:
        """``info["safety"]`` of the states the recorder holds (one per physics step), the torques commanded
        before each, and the contacts during each."""
        spec, recorder = self.safety_spec, self._samples
        robot = spec.robot
        qs, qds = recorder.q[: recorder.count], recorder.qd[: recorder.count]
        positions = recorder.positions()  # (k, m, 3)
        reduced = recorder.reduced
        if reduced:  # the native plant's compiled pass reduced them already
            packed, finite = recorder.packed, recorder.finite
            speed_ratio, torque_ratio = recorder.ratios
        else:
            joints = np.concatenate([qs, qds, us], axis=1)
            # the samples' extremes in one reduction each (the Trajectory would reduce point by point)
            packed = np.stack([joints.min(axis=0), joints.max(axis=0)])
            finite = bool(np.isfinite(joints).all() and np.isfinite(positions).all())
            speed_ratio = float((np.abs(qds) / robot.qd_max).max())
            torque_ratio = float((np.abs(us) / robot.tau_max).max())
        worst, names = self._hard_violations(qs, qds, us, positions, packed, finite)
        if reduced:
            energy, energy_in_contact, in_contact, contact_force, undeclared_contact, largest_undeclared = (
                recorder.reductions)
        else:
            energies = recorder.kinetic_energy() + spec.law.potentials(robot, qs, self._v)
            in_contact = bool(touching.any())
            energy, contact_force = float(energies.max()), float(forces.max())
            energy_in_contact = float(energies[touching].max()) if in_contact else 0.0
            undeclared_contact, largest_undeclared = bool(undeclared.any()), float(undeclared_force.max())
        return safety_info(
            energy=energy,
            energy_limit=spec.E_max,
            in_contact=in_contact,
            contact_force=contact_force,
            energy_in_contact=energy_in_contact,
            hard_violation=worst,
            violated=names,
            speed_ratio=speed_ratio,
            torque_ratio=torque_ratio,
            undeclared_contact=undeclared_contact,
            undeclared_force=largest_undeclared,
        )

    def _hard_violations(self, qs, qds, us, positions, packed, finite) -> tuple[float, tuple[str, ...]]:
        """The hard constraints' worst violation over the step's samples (the states, torques and point
        positions (k, m, 3), with their extremes ``packed`` and whether all are ``finite``), by the core's
        :class:`~cerg_gym.metrics.HardConstraintMeter` (compiled where the constraints allow: most of a
        measurement's cost otherwise), built once per spec; equal to ``hard_violations``
        (tests/test_plant_measurement.py)."""
        spec = self.safety_spec
        if self._hard_meter is None or self._hard_meter[0] is not spec:  # built once per spec
            self._hard_meter = (spec, HardConstraintMeter(spec.robot, spec.hard, self._samples.point_index))
        return self._hard_meter[1](qs, qds, us, positions, packed, finite, spec.physics_dt)

    def _measure_still(self) -> SafetyInfo:
        """``info["safety"]`` of the current state alone (after ``reset``): its torque, contacts and energy."""
        self._recorder.clear()
        self._recorder.record(self.data)
        self._samples = self._recorder
        q, qd = self.measured_state()
        u = self.safety_spec.law.torque(self.safety_spec.robot, q, qd, self._v)
        contact = self.last_contact = self._contact()
        strike = self.undeclared_contact()
        return self._measure(u[None], np.array([contact.force]), np.array([contact.touching]),
                             np.array([strike.touching]), np.array([strike.force]))
