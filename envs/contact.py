"""Which MuJoCo geoms are the robot's, and the contact force between them and a surface."""

from __future__ import annotations

import mujoco
import numpy as np

from cerg_gym.envs.base import Contact

def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of every geom on the arm and on the bodies fixed to it (tools); shape (k,)."""
    root = model.body("panda_link0").id
    return np.flatnonzero(model.body_rootid[model.geom_bodyid] == root)


def surface_contact(model: mujoco.MjModel, data: mujoco.MjData, surface: np.ndarray, robot: np.ndarray) -> Contact:
    """Contact between the geoms ``robot`` (ids, (k,)) and the geoms ``surface`` (ids, (m,)) in ``data``:
    touching when MuJoCo has such a contact, and the sum of their normal forces [N] (``mj_contactForce``,
    the normal component in the contact frame)."""
    count = data.ncon
    if count == 0:
        return Contact(touching=False, force=0.0)
    geom1, geom2 = data.contact.geom1[:count], data.contact.geom2[:count]
    pairs = (np.isin(geom1, surface) & np.isin(geom2, robot)) | (np.isin(geom2, surface) & np.isin(geom1, robot))
    indices = np.flatnonzero(pairs)
    if indices.size == 0:
        return Contact(touching=False, force=0.0)
    wrench, force = np.zeros(6), 0.0
    for index in indices:
        mujoco.mj_contactForce(model, data, int(index), wrench)
        force += wrench[0]
    return Contact(touching=True, force=float(force))
