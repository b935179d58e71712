"""Which MuJoCo geoms are the robot's, and the contacts and normal forces between sets of geoms."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class Contact:
    """Contact with the task's soft surfaces during one physics step: ``force`` [N] is the normal
    force the surface exerts on the robot (0 when not touching)."""

    touching: bool
    force: float


NO_CONTACT = Contact(False, 0.0)


def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of every geom on the arm and on the bodies fixed to it (tools); shape (k,)."""
    root = model.body("panda_link0").id
    return np.flatnonzero(model.body_rootid[model.geom_bodyid] == root)


def geom_mask(model: mujoco.MjModel, ids: np.ndarray) -> np.ndarray:
    """``True`` at the geoms ``ids``; shape (ngeom,): one lookup per contact instead of a set test."""
    mask = np.zeros(model.ngeom, dtype=bool)
    mask[np.asarray(ids, dtype=np.int64)] = True
    mask.setflags(write=False)
    return mask


# Up to this many contacts a step's pairs are classified in Python lists (about 0.2 us a contact), beyond it
# with numpy (about 12 us whatever the count): most steps have a handful of contacts, a tower's dozens.
_LIST_CONTACTS = 32


class ContactPairs:
    """Which of a step's contacts are between a geom of ``first`` and a geom of ``second`` (ids) of ``model``,
    in either order: :meth:`indices`."""

    def __init__(self, model: mujoco.MjModel, first: np.ndarray, second: np.ndarray) -> None:
        self._first, self._second = geom_mask(model, first), geom_mask(model, second)
        self._first_list, self._second_list = self._first.tolist(), self._second.tolist()
        table = np.outer(self._first, self._second)
        self._table = table | table.T  # (ngeom, ngeom): one lookup per contact on the numpy path

    def indices(self, data: mujoco.MjData) -> list[int]:
        """Indices of ``data``'s contacts between the two sets."""
        count = data.ncon
        if count == 0:
            return []
        contacts = data.contact
        if count <= _LIST_CONTACTS:
            geom1, geom2 = contacts.geom1.tolist(), contacts.geom2.tolist()
            first, second = self._first_list, self._second_list
            return [i for i in range(count) if (first[geom1[i]] and second[geom2[i]])
                    or (first[geom2[i]] and second[geom1[i]])]
        return np.flatnonzero(self._table[contacts.geom1[:count], contacts.geom2[:count]]).tolist()


class SurfaceContact:
    """Contact between the geoms ``robot`` and the geoms ``surface`` (ids, shapes (k,) and (m,)) of ``model``,
    read from a ``data`` after ``mj_step2`` (MuJoCo's contacts of the step and their solved forces).

    Calling it returns whether MuJoCo has such a contact and the sum of their normal forces [N]."""

    def __init__(self, model: mujoco.MjModel, surface: np.ndarray, robot: np.ndarray) -> None:
        self._model = model
        self._pairs = ContactPairs(model, surface, robot)
        self._wrench = np.zeros(6)

    def __call__(self, data: mujoco.MjData) -> Contact:
        indices = self._pairs.indices(data)
        if not indices:
            return NO_CONTACT
        force, wrench = 0.0, self._wrench  # mj_contactForce's normal component, in each contact's frame
        for index in indices:
            mujoco.mj_contactForce(self._model, data, index, wrench)
            force += wrench[0]
        return Contact(True, float(force))
