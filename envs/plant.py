"""What ``info["safety"]`` is computed from, read off MuJoCo's own state after each physics step.

The env measures the plant, not the governor's model of it: joint positions and speeds from ``qpos`` and
``qvel``, the constrained points from the poses MuJoCo computed for the bodies that carry them, and the
kinetic energy from MuJoCo's mass matrix (armature included). On the nominal plant these agree with
Pinocchio's to rounding (checked at construction for the points, by the tests for the energy); under a
model mismatch (``cerg_gym.training.campaigns.mismatch`` scales the plant's masses) the energy is the plant's.

:class:`PlantRecorder` copies those arrays once per physics step (a handful of small ``numpy.take`` calls,
no kinematics in Python) and forms the positions and the kinetic energies of all the recorded steps at
once, vectorised. It reads ``data`` as left by ``mj_step1`` (or ``mj_forward``): the position and velocity
stages of the state being recorded must be current (docs/design.md §5).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Callable, Mapping, Sequence

import mujoco
import numpy as np

from cerg_gym.errors import ModelError
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.envs.contact import Contact

# How far [m] a point may sit from where the governor's model puts it before plant and model are called
# different arms: rounding of the same kinematic chain is ~1e-15 m.
POINT_TOLERANCE = 1e-9
_CHECK_CONFIGURATIONS = 3


def as_slice(index: np.ndarray) -> slice | np.ndarray:
    """An index array as the slice it equals when it counts up by one (reading or writing through a slice
    costs less than through the array), else the array itself."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


class PlantRecorder:
    """Records the arm's state on the plant, physics step by physics step, for one env step at a time.

    Args:
        model: the compiled plant.
        robot: the governor's model of the arm; its joints name MuJoCo's joints, its frames MuJoCo's bodies
            (every point is a fixed offset in the body of the joint that carries it).
        points: the constrained points to measure.
        capacity: the most physics steps recorded between two :meth:`clear` calls (the env's ``frame_skip``).

    Raises:
        ModelError: a joint of ``robot`` is missing from ``model``, or a point's position on the plant differs
            from the model's by more than :data:`POINT_TOLERANCE` at one of three seeded configurations.
    """

    # nothing reduced ahead (the native plant's compiled pass is): the env's measurement reduces the arrays
    reduced = False

    def __init__(self, model: mujoco.MjModel, robot: RobotModel, points: Sequence[PointRef], capacity: int) -> None:
        self.points = tuple(points)
        self.point_index = MappingProxyType({point: i for i, point in enumerate(self.points)})
        self._robot = robot
        try:
            joints = [model.joint(name) for name in robot.joint_names]
        except KeyError as error:
            raise ModelError(f"the plant lacks a joint of the governor's model {robot.joint_names}: {error}") from error
        self.qpos_index = np.array([int(j.qposadr[0]) for j in joints], dtype=np.int64)
        self.dof_index = np.array([int(j.dofadr[0]) for j in joints], dtype=np.int64)
        # Pinocchio joint k (1-based) moves MuJoCo body jnt_bodyid; joint 0 (the fixed base) is the world body
        joint_bodies = np.array([0, *(int(j.bodyid[0]) for j in joints)], dtype=np.int64)
        layout = robot.point_layout(self.points)
        self._layout = layout
        self.body_index = joint_bodies[list(layout.joints)] if layout.joints else np.zeros(0, dtype=np.int64)
        self._rows, self._offsets = layout.rows, layout.offsets
        self._mass_rows, self._mass_cols, self._mass_index, self._mass_weight = _arm_mass_entries(model, self.dof_index)
        n, bodies, entries = robot.n, self.body_index.size, self._mass_index.size
        self.capacity = int(capacity)
        self.q = np.empty((self.capacity, n))
        self.qd = np.empty((self.capacity, n))
        self._xpos = np.empty((self.capacity, bodies, 3))
        self._xmat = np.empty((self.capacity, bodies, 9))
        self._mass = np.empty((self.capacity, entries))
        self.count = 0
        self._check_points(model)

    def clear(self) -> None:
        """Forget the recorded steps."""
        self.count = 0

    def record(self, data: mujoco.MjData) -> None:
        """Copy the current state's arm joints, carrying bodies' poses and arm mass-matrix entries."""
        k = self.count
        data.qpos.take(self.qpos_index, out=self.q[k])
        data.qvel.take(self.dof_index, out=self.qd[k])
        data.xpos.take(self.body_index, axis=0, out=self._xpos[k])
        data.xmat.take(self.body_index, axis=0, out=self._xmat[k])
        data.M.take(self._mass_index, out=self._mass[k])
        self.count = k + 1

    def positions(self) -> np.ndarray:
        """World positions [m] of the points at each recorded step; shape (count, m, 3)."""
        k = self.count
        rotations = self._xmat[:k, self._rows].reshape(k, len(self._rows), 3, 3)
        return self._xpos[:k, self._rows] + np.einsum("kmij,mj->kmi", rotations, self._offsets)

    def kinetic_energy(self) -> np.ndarray:
        """``1/2 qd' M(q) qd`` [J] of the arm at each recorded step, with the plant's ``M``; shape (count,).

        The arm's dofs have no inertial coupling with anything else in a scene (free objects are their own
        kinematic trees), so the arm's block of ``M`` is its kinetic energy's whole matrix."""
        k = self.count
        qd = self.qd[:k]
        products = qd[:, self._mass_rows] * qd[:, self._mass_cols]
        return 0.5 * np.einsum("ke,ke->k", self._mass[:k] * self._mass_weight, products)

    def _check_points(self, model: mujoco.MjModel) -> None:
        """The points on the plant against the governor's model at seeded configurations in the joint range."""
        if not self.points:
            return
        data = mujoco.MjData(model)
        robot = self._robot
        lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
        rng = np.random.default_rng(0)
        for q in rng.uniform(lower, upper, size=(_CHECK_CONFIGURATIONS, robot.n)):
            data.qpos[self.qpos_index] = q
            mujoco.mj_kinematics(model, data)
            self.clear()
            self.record(data)
            plant = self.positions()[0]
            governor = robot.positions(q, self._layout)
            error = np.linalg.norm(plant - governor, axis=1)
            worst = int(np.argmax(error))
            if error[worst] > POINT_TOLERANCE:
                raise ModelError(
                    f"point {self.points[worst]} is {error[worst]:.3g} m from where the governor's model puts it "
                    f"at q = {np.round(q, 4).tolist()}: the plant's body for its frame is not the model's frame "
                    f"(MuJoCo bodies must keep the URDF's link frames, e.g. compiler fusestatic off)")
        self.clear()


def _arm_mass_entries(model: mujoco.MjModel, dofs: np.ndarray) -> tuple[np.ndarray, ...]:
    """The entries of MuJoCo's sparse lower-triangular mass matrix ``data.M`` (CSR: ``M_rowadr``,
    ``M_rownnz``, ``M_colind``) within the arm's dofs: their row and column (arm order), address, and weight
    (1 on the diagonal, 2 below it, for ``qd' M qd``)."""
    position = {int(dof): i for i, dof in enumerate(dofs)}
    rows, cols, index = [], [], []
    for dof in dofs:
        start = int(model.M_rowadr[dof])
        for address in range(start, start + int(model.M_rownnz[dof])):
            column = int(model.M_colind[address])
            if column in position:
                rows.append(position[int(dof)])
                cols.append(position[column])
                index.append(address)
    rows_, cols_ = np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)
    weight = np.where(rows_ == cols_, 1.0, 2.0)
    return rows_, cols_, np.array(index, dtype=np.int64), weight


class TrackedSteps:
    """What a task reads of each physics step of one env step on the Python path: the poses of its tracked
    bodies in the state being stepped, and the contacts of its named geom pairs during the step.

    :class:`cerg_gym.envs.native.NativeSteps` is the same from the native plant's sensors; a task's
    ``_physics_steps`` hook reads either through :meth:`pose` and :meth:`pair`."""

    def __init__(self, bodies: Sequence[int], pairs: Mapping[str, Callable[[mujoco.MjData], Contact]],
                 capacity: int) -> None:
        self.bodies = tuple(int(b) for b in bodies)
        self._body_row = {body: i for i, body in enumerate(self.bodies)}
        self._index = np.array(self.bodies, dtype=np.int64)
        self._pairs = dict(pairs)
        self._positions = np.empty((capacity, len(self.bodies), 3))
        self._rotations = np.empty((capacity, len(self.bodies), 9))
        self._touching = {name: np.zeros(capacity, dtype=bool) for name in self._pairs}
        self._force = {name: np.zeros(capacity) for name in self._pairs}
        self.count = 0

    def begin(self, steps: int) -> "TrackedSteps":
        """Start recording an env step of ``steps`` physics steps."""
        self.count = int(steps)
        return self

    def record(self, k: int, data: mujoco.MjData) -> None:
        """The tracked bodies' poses in ``data`` (its position stage current), as physics step ``k``'s."""
        if self.bodies:
            data.xpos.take(self._index, axis=0, out=self._positions[k])
            data.xmat.take(self._index, axis=0, out=self._rotations[k])

    def record_pairs(self, k: int, data: mujoco.MjData) -> None:
        """The named pairs' contacts in ``data`` after ``mj_step2``, as physics step ``k``'s."""
        for name, measure in self._pairs.items():
            contact = measure(data)
            self._touching[name][k], self._force[name][k] = contact.touching, contact.force

    def pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """World position [m] and rotation of ``body`` in each step's state; shapes (count, 3), (count, 3, 3)."""
        row = self._body_row[int(body)]
        return self._positions[: self.count, row], self._rotations[: self.count, row].reshape(-1, 3, 3)

    def pair(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Whether the pair ``name`` touched in each step, and its normal force [N]; shapes (count,)."""
        return self._touching[name][: self.count], self._force[name][: self.count]
