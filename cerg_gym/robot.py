"""Robot model: the governor's view of the arm, on Pinocchio.

Everything the governor knows about the arm comes from here: forward kinematics of points on named
frames, their Jacobians, the mass matrix ``M(q)``, gravity ``g(q)``, forward dynamics, and the joint
limits. The model is built from the same URDF (or MJCF) file as the simulated plant, so plant and
governor describe one robot.

It also holds the *configuration-independent* bounds the terminal closure of a finite prediction
horizon needs (docs/design.md §3): bounds on the diagonal of ``M(q)^-1``, Lipschitz constants of point
positions and of ``g(q)``, and a global bound on ``|g(q)|``. The Lipschitz bounds follow from the
kinematic chain alone (a revolute joint moves a point at most as far as the point is from its axis), so
they hold for every configuration, not just sampled ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from cerg_gym.compiled import AVAILABLE as COMPILED, exact_jit
from cerg_gym.errors import InputError, ModelError

_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class PointRef:
    """A point fixed on a frame of the robot: ``offset`` [m] is expressed in that frame."""

    frame: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@exact_jit
def _place_compiled(poses, rows, offsets, out):  # pragma: no cover - compiled
    """:func:`place_points`' loop, its operations in the numpy expression's order (no FMA: ``exact_jit``)."""
    for i in range(rows.shape[0]):
        pose = poses[rows[i]]
        x, y, z = offsets[i, 0], offsets[i, 1], offsets[i, 2]
        for axis in range(3):
            out[i, axis] = ((pose[axis, 0] * x + pose[axis, 1] * y) + pose[axis, 2] * z) + pose[axis, 3]


def place_points(poses: np.ndarray, rows: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """World positions (m, 3) of points at ``offsets`` (m, 3) in the frames of homogeneous ``poses``
    (k, 4, 4), point ``i`` on ``poses[rows[i]]``: ``R o + t``, each coordinate formed in one order, so a
    point's position is the same bit for bit whatever the other points (compiled where numba is)."""
    if COMPILED:
        out = np.empty((rows.shape[0], 3))
        _place_compiled(poses, rows, offsets, out)
        return out
    poses = poses[rows]
    return (poses[:, :3, 0] * offsets[:, None, 0] + poses[:, :3, 1] * offsets[:, None, 1]
            + poses[:, :3, 2] * offsets[:, None, 2] + poses[:, :3, 3])


# positions() results a RobotModel keeps (v_old, candidates, q), point tuples it finds by identity
POSITIONS_KEPT, LAYOUTS_BY_ID_KEPT = 6, 256


@dataclass(frozen=True, eq=False)
class PointLayout:
    """Points on the kinematic tree, from :meth:`RobotModel.point_layout`.

    Attributes:
        points: the points, in order.
        joints: the joints that carry them (0 is the fixed base), sorted.
        rows: each point's joint as an index into ``joints``; shape (m,).
        offsets: each point in its joint's frame [m]; shape (m, 3).
    """

    points: tuple[PointRef, ...]
    joints: tuple[int, ...]
    rows: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


class RobotModel:
    """A fixed-base serial arm with revolute joints, on Pinocchio.

    Args:
        model: a Pinocchio model with ``nq == nv`` (revolute or prismatic joints only).
        tau_max: torque limits [N m], shape (n,); defaults to the model's effort limits.
        qd_max: speed limits [rad/s], shape (n,); defaults to the model's velocity limits.
        source: the file the model came from (kept so the plant can be built from the same file).
    """

    def __init__(
        self,
        model: pin.Model,
        *,
        tau_max: np.ndarray | None = None,
        qd_max: np.ndarray | None = None,
        source: str | None = None,
    ) -> None:
        if model.nq != model.nv:
            raise ModelError(
                f"RobotModel needs nq == nv (revolute joints with limits), got nq={model.nq}, nv={model.nv}; "
                "declare 'continuous' URDF joints as 'revolute' with limits"
            )
        self.model = model
        self.data = model.createData()
        self.source = source
        self.n = model.nv
        self.joint_names = tuple(model.names[1:])
        self.q_lower = _frozen(model.lowerPositionLimit)
        self.q_upper = _frozen(model.upperPositionLimit)
        self.tau_max = _frozen(model.effortLimit if tau_max is None else tau_max)
        self.qd_max = _frozen(model.velocityLimit if qd_max is None else qd_max)
        for name, limit in (("tau_max", self.tau_max), ("qd_max", self.qd_max)):
            if limit.shape != (self.n,) or not np.all(limit > 0):
                raise ModelError(f"{name} must be {self.n} positive values, got {limit}")
        if not np.all(self.q_lower < self.q_upper):
            raise ModelError(f"joint ranges must satisfy lower < upper, got {self.q_lower} and {self.q_upper}")
        self.armature = _frozen(model.armature)
        self._frame_ids: dict[str, int] = {}
        self._reaches: dict[PointRef, np.ndarray] = {}
        self._reach_tables: dict[tuple[PointRef, ...], np.ndarray] = {}
        self._layouts: dict[tuple[PointRef, ...], PointLayout] = {}
        self._layouts_by_id: dict[int, tuple] = {}  # id(points) -> (points, layout): hashing them cost more
        # the last positions() (q's bytes, layout, positions), newest first: one point set at one q, again
        self._placed: list[tuple[bytes, PointLayout, np.ndarray]] = []

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        *,
        locked_joints: dict[str, float] | None = None,
        armature: float | np.ndarray = 0.0,
        **limits: np.ndarray,
    ) -> RobotModel:
        """Build from a URDF file.

        Args:
            path: the URDF file (mesh paths are irrelevant: only inertias and kinematics are read).
            locked_joints: joints fixed at a position [rad], e.g. the Panda's fingers.
            armature: reflected rotor inertia [kg m^2] added to every (or each) joint, as the plant has.
            **limits: ``tau_max`` / ``qd_max`` overriding the URDF's effort and velocity limits.
        """
        model = pin.buildModelFromUrdf(str(path))
        return cls._finish(model, str(path), locked_joints, armature, **limits)

    @classmethod
    def from_mjcf(
        cls,
        path: str | Path,
        *,
        locked_joints: dict[str, float] | None = None,
        armature: float | np.ndarray | None = None,
        **limits: np.ndarray,
    ) -> RobotModel:
        """Build from an MJCF file (armature is read from the file unless given)."""
        model = pin.buildModelFromMJCF(str(path))
        return cls._finish(model, str(path), locked_joints, armature, **limits)

    @classmethod
    def _finish(cls, model, source, locked_joints, armature, **limits) -> RobotModel:
        if locked_joints:
            missing = [name for name in locked_joints if not model.existJointName(name)]
            if missing:
                raise ModelError(f"locked joints {missing} are not in the model {source}")
            q_ref = pin.neutral(model)
            for name, value in locked_joints.items():
                q_ref[model.idx_qs[model.getJointId(name)]] = value
            model = pin.buildReducedModel(model, [model.getJointId(name) for name in locked_joints], q_ref)
        if armature is not None:
            model.armature = np.broadcast_to(np.asarray(armature, dtype=float), (model.nv,)).copy()
        return cls(model, source=source, **limits)

    # ------------------------------------------------------------------ checks
    def check_q(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """Return ``q`` as a float array of shape (n,), or raise naming what was received."""
        array = np.asarray(q, dtype=float)
        if array.shape != (self.n,):
            raise InputError(f"{name} must have shape ({self.n},), got shape {array.shape}")
        if not np.isfinite(array).all():  # the method: no Python-level wrapper, every tick
            raise InputError(f"{name} must be finite, got {array}")
        return array

    def frame_id(self, frame: str) -> int:
        if frame not in self._frame_ids:
            if not self.model.existFrame(frame):
                known = [f.name for f in self.model.frames]
                raise ModelError(f"frame {frame!r} is not in the model; frames are {known}")
            self._frame_ids[frame] = self.model.getFrameId(frame)
        return self._frame_ids[frame]

    # ------------------------------------------------------------------ kinematics
    def position(self, q: np.ndarray, point: PointRef) -> np.ndarray:
        """World position [m] of ``point`` at configuration ``q``; shape (3,)."""
        fid = self.frame_id(point.frame)
        pin.forwardKinematics(self.model, self.data, q)
        placement = pin.updateFramePlacement(self.model, self.data, fid)
        return placement.act(np.asarray(point.offset, dtype=float))

    def positions(self, q: np.ndarray, points: Sequence[PointRef] | PointLayout) -> np.ndarray:
        """World positions [m] of ``points`` (or of a :meth:`point_layout`) at ``q`` from one forward
        kinematics; shape (len(points), 3).

        Each point is a fixed offset in its parent joint's frame, so one placement per joint is read, not
        one per point, and every row is formed by the same elementwise operations whatever the other
        rows: a point's position is equal bit for bit however the points are grouped.
        """
        layout = points if isinstance(points, PointLayout) else self.point_layout(points)
        key = q.tobytes()
        for known, known_layout, placed in self._placed:
            if known_layout is layout and known == key:
                return placed
        pin.forwardKinematics(self.model, self.data, q)
        placements = self.data.oMi
        poses = np.array([placements[joint].homogeneous for joint in layout.joints])  # (k, 4, 4)
        placed = place_points(poses, layout.rows, layout.offsets)
        placed.setflags(write=False)
        self._placed = [(key, layout, placed)] + self._placed[: POSITIONS_KEPT - 1]
        return placed

    def point_layout(self, points: Sequence[PointRef]) -> PointLayout:
        """Where ``points`` sit on the kinematic tree (see :class:`PointLayout`), cached per tuple (and per
        tuple object: a constraint's own tuple is found without hashing its points)."""
        known = self._layouts_by_id.get(id(points))
        if known is not None and known[0] is points:
            return known[1]
        layout = self._layout(points)
        if isinstance(points, tuple):
            if len(self._layouts_by_id) >= LAYOUTS_BY_ID_KEPT:
                self._layouts_by_id.clear()  # a caller making a new tuple every call
            self._layouts_by_id[id(points)] = (points, layout)
        return layout

    def _layout(self, points: Sequence[PointRef]) -> PointLayout:
        key = tuple(points)
        if key not in self._layouts:
            parents, offsets = [], []
            for point in key:
                frame = self.model.frames[self.frame_id(point.frame)]
                parents.append(int(frame.parentJoint))
                offsets.append(frame.placement.act(np.asarray(point.offset, dtype=float)))
            joints = tuple(sorted(set(parents)))
            rows = np.array([joints.index(parent) for parent in parents], dtype=np.int64)
            rows.setflags(write=False)
            self._layouts[key] = PointLayout(key, joints, rows, _frozen(np.array(offsets, dtype=float).reshape(len(key), 3)))
        return self._layouts[key]

    def jacobian(self, q: np.ndarray, point: PointRef) -> np.ndarray:
        """Position Jacobian d position / d q of ``point`` [m/rad], world axes; shape (3, n)."""
        fid = self.frame_id(point.frame)
        frame_jac = pin.computeFrameJacobian(self.model, self.data, q, fid, _WORLD_ALIGNED)  # (6, n)
        rotation = self.data.oMf[fid].rotation
        lever = rotation @ np.asarray(point.offset, dtype=float)
        # velocity of a point rigidly attached to the frame: v + w x lever
        return frame_jac[:3] - pin.skew(lever) @ frame_jac[3:]

    def point_and_frame_jacobians(self, q: np.ndarray, point: PointRef) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`jacobian` of ``point`` (3, n) and :meth:`frame_jacobian` of its frame (6, n) from one
        Pinocchio call."""
        fid = self.frame_id(point.frame)
        frame_jac = pin.computeFrameJacobian(self.model, self.data, q, fid, _WORLD_ALIGNED).copy()
        lever = self.data.oMf[fid].rotation @ np.asarray(point.offset, dtype=float)
        return frame_jac[:3] - pin.skew(lever) @ frame_jac[3:], frame_jac

    def frame_pose(self, q: np.ndarray, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """World rotation (3, 3) and position [m] (3,) of ``frame``."""
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, q)
        placement = pin.updateFramePlacement(self.model, self.data, fid)
        return placement.rotation.copy(), placement.translation.copy()

    def frame_jacobian(self, q: np.ndarray, frame: str) -> np.ndarray:
        """Linear [m/rad] and angular [rad/rad] velocity Jacobian of ``frame``, world axes; shape (6, n)."""
        return pin.computeFrameJacobian(self.model, self.data, q, self.frame_id(frame), _WORLD_ALIGNED).copy()

    # ------------------------------------------------------------------ dynamics
    def mass(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia ``M(q)`` [kg m^2], armature included; shape (n, n), symmetric."""
        upper = pin.crba(self.model, self.data, q)
        return np.triu(upper) + np.triu(upper, 1).T

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalised gravity ``g(q)`` [N m]; shape (n,)."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def gravity_jacobian(self, q: np.ndarray) -> np.ndarray:
        """``d g / d q`` [N m/rad]; shape (n, n)."""
        return pin.computeGeneralizedGravityDerivatives(self.model, self.data, q).copy()

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis, centrifugal and gravity ``C(q, qd) qd + g(q)`` [N m]; shape (n,)."""
        return pin.nonLinearEffects(self.model, self.data, q, qd).copy()

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations [rad/s^2] of ``M qdd + C qd + g = tau``; shape (n,)."""
        return pin.aba(self.model, self.data, q, qd, tau).copy()

    # ------------------------------------------------------------------ bounds for the terminal closure
    @cached_property
    def inverse_mass_bound(self) -> np.ndarray:
        """Per joint, an upper bound of ``(M(q)^-1)_ii`` over all configurations [1/(kg m^2)]; shape (n,).

        It bounds speeds by energy: ``1/2 qd' M qd >= qd_i^2 / (2 (M^-1)_ii)``. With armature ``a`` the
        bound ``1/a_i`` is exact (``M >= diag(a)``). Without it, 1.25 times the largest value seen over 2000
        seeded configurations in the joint range: an estimate, not a proof, and said so here.
        """
        if np.min(self.armature) > 0:
            return _frozen(1.0 / self.armature)
        rng = np.random.default_rng(0)
        samples = rng.uniform(self._finite_lower, self._finite_upper, size=(2000, self.n))
        largest = np.max([np.diag(np.linalg.inv(self.mass(q))) for q in samples], axis=0)
        return _frozen(1.25 * largest)

    @property
    def _finite_lower(self) -> np.ndarray:
        return np.maximum(self.q_lower, -np.pi)

    @property
    def _finite_upper(self) -> np.ndarray:
        return np.minimum(self.q_upper, np.pi)

    def _reach_from_joint(self, joint: int, body_joint: int, offset: np.ndarray) -> float:
        """Upper bound [m] of the distance between the axis of ``joint`` (a Pinocchio joint index) and a
        point ``offset`` (in the local frame of ``body_joint``), for every configuration: the length of
        the kinematic chain between them (0 when the point is not downstream of the joint)."""
        length = float(np.linalg.norm(offset))
        current = body_joint
        while current != joint:
            if current == 0:
                return 0.0
            length += float(np.linalg.norm(self.model.jointPlacements[current].translation))
            current = self.model.parents[current]
        return length

    def point_reach(self, point: PointRef) -> np.ndarray:
        """Per joint ``j``, a bound [m] on the distance of ``point`` from the axis of joint ``j`` over
        every configuration, hence on the norm of Jacobian column ``j`` [m/rad]; shape (n,), cached."""
        if point not in self._reaches:
            self._reaches[point] = self._point_reach(point)
        return self._reaches[point]

    def points_reach(self, points: Sequence[PointRef]) -> np.ndarray:
        """:meth:`point_reach` of each of ``points`` stacked; shape (len(points), n), cached per tuple."""
        key = tuple(points)
        if key not in self._reach_tables:
            table = np.array([self.point_reach(point) for point in key]).reshape(len(key), self.n)
            self._reach_tables[key] = _frozen(table)
        return self._reach_tables[key]

    def _point_reach(self, point: PointRef) -> np.ndarray:
        frame = self.model.frames[self.frame_id(point.frame)]
        offset = frame.placement.act(np.asarray(point.offset, dtype=float))
        reach = [self._reach_from_joint(j, frame.parentJoint, offset) for j in range(1, self.model.njoints)]
        return _frozen(reach)

    @cached_property
    def _gravity_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``|g_i(q)|`` [N m], shape (n,), and of ``|dg_i/dq_j|`` [N m/rad], shape (n, n).

        For a revolute chain ``dg_i/dq_j`` is a sum over the bodies ``c`` downstream of joint
        ``k = max(i, j)`` of ``m_c * (double cross product of unit axes with the lever from joint k to
        the centre of mass of c)``, so ``|dg_i/dq_j| <= |gravity| * sum_c m_c R_kc``.
        """
        model, n = self.model, self.n
        g_norm = float(np.linalg.norm(model.gravity.linear))
        moment = np.zeros(n)  # moment[k-1] = sum over bodies c downstream of joint k of m_c R_kc
        for k in range(1, model.njoints):
            for c in model.subtrees[k]:
                inertia = model.inertias[c]
                moment[k - 1] += inertia.mass * self._reach_from_joint(k, c, inertia.lever)
        moment *= g_norm
        rows = np.array([[moment[max(i, j)] for j in range(n)] for i in range(n)])
        return _frozen(moment), _frozen(rows)

    @property
    def gravity_bound(self) -> np.ndarray:
        """``|g_i(q)| <= gravity_bound[i]`` [N m] for every configuration; shape (n,)."""
        return self._gravity_bounds[0]

    @property
    def gravity_lipschitz(self) -> np.ndarray:
        """``|g_i(q1) - g_i(q2)| <= gravity_lipschitz[i] |q1 - q2|`` [N m/rad]; shape (n,)."""
        return _frozen(np.linalg.norm(self._gravity_bounds[1], axis=1))

    @property
    def gravity_jacobian_bound(self) -> np.ndarray:
        """``|dg_i/dq_j| <= gravity_jacobian_bound[i, j]`` [N m/rad] for every configuration; shape (n, n)."""
        return self._gravity_bounds[1]
