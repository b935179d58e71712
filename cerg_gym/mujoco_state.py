"""Where things sit in a MuJoCo state vector: shared by the rollout predictor and an env's native plant."""

from __future__ import annotations

import mujoco

from cerg_gym.errors import ModelError

FULL_PHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS  # the state a mujoco.rollout takes and returns


def state_offset(model: mujoco.MjModel, component: mujoco.mjtState) -> int:
    """Index of ``component`` (one mjtState bit) in a ``mjSTATE_FULLPHYSICS`` state vector of ``model``."""
    offset = 0
    for bit in range(int(mujoco.mjtState.mjNSTATE)):
        flag = 1 << bit
        if flag == int(component):
            return offset
        if flag & int(FULL_PHYSICS):
            offset += mujoco.mj_stateSize(model, flag)
    raise ModelError(f"state component {component!r} is not a single mjtState bit")
