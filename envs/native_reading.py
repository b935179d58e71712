"""The native plant's measurement of an env step from its sensor rows, in two forms: one compiled pass
(:func:`_read_rows`) and the readable numpy methods of :class:`SensorReading`, which
:class:`~cerg_gym.envs.native.NativePlant` takes them from.

The compiled pass is the measurement where numba is importable (:data:`cerg_gym.compiled.AVAILABLE`), the
readable methods elsewhere; the two agree to rounding (tests/test_plant_measurement.py) and the plant checks
them against each other when built (:mod:`cerg_gym.envs.native_check`).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

import numpy as np

from cerg_gym.compiled import exact_jit


@exact_jit
def _read_rows(during, final, states, qpos_cols, qvel_cols, torque_cols, point_cols, offsets, velocity_cols,
               body_mass, body_inertia, moving, armature, found_cols, found_weights, sums, slots, limits,
               kp, kd, v, initial, joint_cols, joint_axis, joint_anchor, subtree, nominal_mass,
               gravity, q, qd, torques, positions, kinetic, potential, touching, forces, packed,
               flags):  # pragma: no cover - compiled
    """:class:`SensorReading`'s readable measurement (``readable_positions``, ``readable_kinetic_energy``,
    ``readable_contacts``) in one compiled pass over the step's sensor rows, into the arrays given (the same
    sums in loop order), with what the env's measurement reduces: ``packed`` the extremes of ``q``, ``qd``,
    ``u`` (2, 3n) as a :class:`~cerg_gym.prediction.base.Extremes` packs them, and ``flags``: every value
    finite (1 or 0), the largest ``|qd| / qd_max`` and ``|u| / u_max`` (``limits`` (4, n): the governor's
    speed and torque limits, the plant's torque range, then the law's damping limit, ``inf`` where none) and the largest excess of a contact sensor's count
    over its ``slots``; then the step's largest ``V`` (kinetic plus potential), its largest in soft contact (0
    without), soft contact (1 or 0), the largest soft normal force, undeclared contact (1 or 0) and the largest
    undeclared force. The sensors of the state after step ``k``
    are row ``k + 1`` of ``during``, or ``final`` after the last; ``potential`` is the law's
    ``1/2 (q - v)' Kp (q - v)`` there. Where a step's torque sits at the plant's range (the sensor reads the
    saturated total), the commanded torque is the law's, ``-Kp (q - v) - sat(Kd qd) + g(q)`` at the state before
    the step, with ``g_i = -sum_b m_b gravity . (axis_i x (c_b - anchor_i))`` over the bodies ``b`` the joint
    moves (``subtree``), at their centres of mass ``c_b`` and with their nominal masses. ``body_mass`` and
    ``body_inertia`` are the model's own arrays (the plant's masses, whatever a mismatch made them), read at
    the ``moving`` bodies; ``initial`` is the full physics state before the first step.

    Over 120 lines, as one function on purpose: split into compiled helpers (per quantity, per pass over the
    rows, or only the saturated steps' torque) the pass took 6-15 % longer, numba calling them with their
    arrays, not inlining."""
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
                damping = min(max(kd[j] * before_qd, -limits[3, j]), limits[3, j])  # the law's clip (inf: none)
                torques[k, j] = -kp[j] * (before_q - v[j]) - damping + weight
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


class SensorReading:
    """The measurement interface of :class:`~cerg_gym.envs.native.NativePlant` (the outputs a
    :class:`~cerg_gym.envs.plant.PlantRecorder` has, the step's contacts and the compiled pass's reductions),
    read from the last env step's sensor rows: compiled (``_read``, in the plant's step) where
    ``self.compiled``, else by the readable methods; the two agree to rounding
    (tests/test_plant_measurement.py).

    A base of the plant, which sets what it reads: the rows (``_during``, ``_final``), the sensor columns and
    weights, the law's constants and the output buffers."""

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

    def positions(self) -> np.ndarray:
        """World positions [m] of the points after each recorded step; shape (count, m, 3)."""
        return self._positions_out[: self.count] if self.compiled else self.readable_positions()

    def kinetic_energy(self) -> np.ndarray:
        """``1/2 qd' M qd`` [J] of the arm after each recorded step; shape (count,)."""
        return self._kinetic_out[: self.count] if self.compiled else self.readable_kinetic_energy()

    @property
    def potentials(self) -> np.ndarray:
        """The law's potential ``1/2 (q - v)' Kp (q - v)`` [J] after each step (valid when :attr:`reduced`)."""
        return self._potential_out[: self.count]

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

    @property
    def _after(self) -> np.ndarray:
        """Sensor rows of the states after each step (the readable methods' input)."""
        return np.concatenate([self._during[1:], self._final[None]])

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
