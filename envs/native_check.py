"""The native plant's check when built: its law, points and kinetic energy against the governor's model
(Pinocchio) and MuJoCo's mass matrix, and its compiled reading against the readable one, at seeded states in
the joint range; a difference beyond :data:`CHECK_RTOL` is a :class:`ModelError`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from cerg_gym.errors import ModelError
from cerg_gym.mujoco_state import FULL_PHYSICS

if TYPE_CHECKING:
    from cerg_gym.envs.native import NativePlant

# Relative agreement of the native law and kinetic energy with Pinocchio's law and MuJoCo's mass matrix
# at the construction check: both compute the same sums in another order (rounding ~1e-15).
CHECK_RTOL = 1e-9
_CHECK_STATES = 3


def check_native_plant(plant: NativePlant) -> None:
    """The native torque, points and kinetic energy against the law on Pinocchio, the governor's points
    and ``1/2 qd' M qd`` with MuJoCo's own ``M``, at seeded states in the joint range (``ModelError``)."""
    model, robot = plant.model, plant.robot
    data = mujoco.MjData(model)
    gains = (model.actuator_gainprm.copy(), model.actuator_biasprm.copy(), model.actuator_biastype.copy(),
             model.actuator_ctrllimited.copy(), model.body_gravcomp.copy(), model.actuator_forcelimited.copy(),
             model.actuator_forcerange.copy())
    saved_data, plant.data = plant.data, data
    flags = model.opt.disableflags  # the check reads the sensors, which an env switches off while not native
    model.opt.disableflags = flags & ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    rng = np.random.default_rng(0)
    lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    try:
        plant.enable()
        for _ in range(_CHECK_STATES):
            q, v = rng.uniform(lower, upper), rng.uniform(lower, upper)
            qd = rng.uniform(-1.0, 1.0, robot.n) * np.minimum(robot.qd_max, 1.0)
            data.qpos[plant._qpos_index], data.qvel[plant._dofs] = q, qd
            data.ctrl[plant._actuators] = v
            mujoco.mj_forward(model, data)
            # both saturate at the joint's range: MuJoCo the total, the Python path the law's torque
            law = np.clip(plant.law.torque(robot, q, qd, v), -plant._tau, plant._tau)
            _compare("torque [N m]", data.qfrc_actuator[plant._dofs], law, q)
            plant._during, plant._final = data.sensordata[None].copy(), data.sensordata.copy()
            plant.qd[0], plant.count = qd, 1
            mass = np.zeros((model.nv, model.nv))
            mujoco.mj_fullM(model, data, mass)
            dofs = plant._dofs
            kinetic, positions = plant.readable_kinetic_energy(), plant.readable_positions()
            _compare("kinetic energy [J]", kinetic, 0.5 * qd @ mass[np.ix_(dofs, dofs)] @ qd, q)
            if plant.points:
                error = np.abs(positions[0] - robot.positions(q, plant._layout)).max()
                if not error <= 1e-9:
                    raise ModelError(f"the plant's sensors place the points {error:.3g} m from the governor's "
                                     f"model at q = {np.round(q, 4).tolist()}")
            if plant.compiled:  # the compiled reading against the readable one
                state = np.empty((1, plant._initial.shape[1]))
                mujoco.mj_getState(model, data, state[0], FULL_PHYSICS)
                plant._final = data.sensordata
                plant._initial[0] = state[0]  # the state "before the step" too: its sensors are the row
                plant._read(state, v)
                _compare("compiled kinetic energy [J]", plant._kinetic_out[:1], kinetic, q)
                _compare("compiled point positions [m]", plant._positions_out[:1].ravel(), positions.ravel(), q)
                # the commanded torque: the sensor's where unsaturated, else the law's from the sensors
                _compare("compiled commanded torque [N m]", plant.torques[0], plant.law.torque(robot, q, qd, v), q)
    finally:
        (model.actuator_gainprm[:], model.actuator_biasprm[:], model.actuator_biastype[:],
         model.actuator_ctrllimited[:], model.body_gravcomp[:], model.actuator_forcelimited[:],
         model.actuator_forcerange[:]) = gains
        plant._gravcomp_masses = None  # the compensation restored is not the one enable() set
        plant.data, plant.count = saved_data, 0
        model.opt.disableflags = flags


def _compare(what: str, native, reference, q) -> None:
    """``ModelError`` naming ``what`` and the state ``q`` where ``native`` and ``reference`` differ beyond
    :data:`CHECK_RTOL` (relative to the reference's largest magnitude, plus 1)."""
    native, reference = np.atleast_1d(native), np.atleast_1d(reference)
    error = float(np.max(np.abs(native - reference)))
    if not error <= CHECK_RTOL * (1.0 + float(np.max(np.abs(reference)))):
        raise ModelError(f"the native plant's {what} differs from the reference by {error:.3g} at "
                         f"q = {np.round(q, 4).tolist()}: {native} vs {reference}")
