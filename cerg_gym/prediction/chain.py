"""``ChainPredictor``: the JointPD (or EndEffectorPD) closed loop of a revolute chain in a compiled kernel
(:mod:`cerg_gym.prediction.chain_kernel`, numba), with the law's energy and the per-joint extremes recorded
along the trajectory; about 3x faster than MuJoCo's step here, and the default where it applies
(:mod:`cerg_gym.backends`). It is checked against Pinocchio at construction and refuses a model it would
predict wrongly.

Threads and processes: a predictor is not safe to call from two threads at once (use one per thread); it
pickles by its constructor arguments and is rebuilt when unpickled.
"""

from __future__ import annotations

import os
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Iterator, Sequence

import numpy as np
import pinocchio as pin

from cerg_gym import registry
from cerg_gym.prediction import chain_kernel
from cerg_gym.controllers import ControllerLaw, GovernedLaw
from cerg_gym.errors import ConfigError, InputError, ModelError
from cerg_gym.prediction.base import (
    CHECK_POSITION_TOL, CHECK_RTOL, CHECK_STATES, BlockPoints, Extremes, PointIndex, PredictionStream, Predictor,
    RebuiltWhenUnpickled, Trajectory, check_stage_ends, checked_rows,
)
from cerg_gym.robot import PointRef, RobotModel

# Pinocchio joints the kernel integrates: one rotation each about a fixed axis of its frame.
_REVOLUTE_JOINTS = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")


def _rotation_to_axis(axis: np.ndarray) -> np.ndarray:
    """A rotation ``A`` whose third column is the unit ``axis`` (so ``Rot(axis, q) = A Rz(q) A'``)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, axis)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(axis, x), axis])


def chain_parameters(robot: RobotModel, law: GovernedLaw, points: Sequence[PointRef]) -> tuple:
    """The kernel's description of ``robot`` under ``law`` (its terms in the kernel's family,
    ``law.chain_form``) recording ``points`` (see ``chain_kernel``).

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

    def placed(point: PointRef) -> tuple[int, np.ndarray]:  # its joint, and its offset in the turned frame
        frame = model.frames[robot.frame_id(point.frame)]
        joint = frame.parentJoint - 1
        local = frame.placement.act(np.asarray(point.offset, dtype=float))
        return joint, (turns[joint].T @ local if joint >= 0 else local)

    point_joint = np.empty(len(points), dtype=np.int64)
    point_offset = np.empty((len(points), 3))
    for index, point in enumerate(points):
        point_joint[index], point_offset[index] = placed(point)
    form = law.chain_form(robot, placed) if isinstance(law, GovernedLaw) else None
    if form is None:
        raise ModelError(f"the chain kernel has no form of {law!r} (GovernedLaw.chain_form)")
    kp, kd, control = form.kp, form.kd, form.point
    clipped = form.damping_limit is not None  # else at inf: the same numbers
    damping_limit = np.array(form.damping_limit, dtype=float) if clipped else np.full(robot.n, np.inf)
    gravity = np.array(model.gravity.linear, dtype=float)
    params = (parent, rotation, translation, mass, lever, inertia, np.array(robot.armature, dtype=float),
              gravity, kp, kd, damping_limit, control, point_joint, point_offset)
    for array in params:
        if array is not None:
            array.setflags(write=False)
    return params


class ChainPredictor(RebuiltWhenUnpickled, Predictor):
    """The reference predictor's trajectories from a compiled kernel (:mod:`cerg_gym.prediction.chain_kernel`).

    Symplectic Euler of the JointPD (or EndEffectorPD) closed loop on a revolute chain, with the law's energy
    ``V(x_k, v)`` recorded at every sample (``Trajectory.energy``), so the governor needs no Pinocchio call for it.
    Needs ``numba``; works from the Pinocchio model alone (no robot file, no MuJoCo).

    Args:
        robot: the governor's model: a fixed-base tree of 1-DoF revolute joints.
        law: a :class:`JointPD` or an :class:`EndEffectorPD` (others raise ``ModelError``).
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
        computed = registry.chain_law(law)  # the law's own class declares its form in the kernel
        if not computed:
            raise ModelError(f"ChainPredictor cannot compute {law!r}: {computed.reason}; use ReferencePredictor for it")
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
        self._point_index = PointIndex(self.points)
        self._pool: ThreadPoolExecutor | None = None
        self._check_against_pinocchio()

    def _check_against_pinocchio(self) -> None:
        """Raise ``ModelError`` unless one kernel step is the law on Pinocchio at seeded states."""
        robot, law, n = self.robot, self.law, self.robot.n
        rng = np.random.default_rng(0)
        lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
        rows, extremes = np.empty((1, 2, self._columns)), np.empty((1, 2, 3 * n))
        for _ in range(CHECK_STATES):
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
                if not error <= CHECK_RTOL * (1.0 + float(np.max(np.abs(theirs)))):
                    raise ModelError(
                        f"the chain kernel and Pinocchio disagree on the {name} at q={q}, qd={qd}, v={v}: "
                        f"kernel {ours}, Pinocchio {theirs} (max difference {error:.3g})"
                    )
            for point, cols in zip(self.points, self._point_cols):
                ours, theirs = rows[0, 0, cols], robot.position(q, point)
                if not float(np.max(np.abs(ours - theirs))) <= CHECK_POSITION_TOL:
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

    stops_early = True

    def stages(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray, ends: tuple[int, ...]) -> Iterator[Trajectory]:
        """:meth:`Predictor.stages`: each stage integrated from the last sample of the one before, again (the
        kernel carries only ``q``, ``qd`` between samples: :meth:`predict`'s rows bit for bit)."""
        n, check = self.robot.n, self.robot.check_q
        q, qd, v = check(q, "q"), check(qd, "qd"), check(v, "v")
        check_stage_ends(ends, self.steps)
        rows, running = (buffer[0] for buffer in self._buffers(1))
        running[0], running[1] = np.inf, -np.inf  # the extremes so far (a diverged stage's NaN propagates)
        stage_ends, start, start_q, start_qd = np.empty((1, 2, 3 * n)), 0, q[None], qd[None]
        for end in ends:
            chain_kernel.rollout_batch(self._params, start_q, start_qd, v[None], self.dt, rows[None, start : end + 1],
                                       stage_ends)
            np.minimum(running[0], stage_ends[0, 0], out=running[0])
            np.maximum(running[1], stage_ends[0, 1], out=running[1])
            yield self._trajectory(rows[: end + 1], running.copy())
            start, start_q, start_qd = end, rows[None, end, :n].copy(), rows[None, end, n : 2 * n].copy()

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
        qs, qds, vs = (checked_rows(self.robot, x, name) for x, name in ((qs, "qs"), (qds, "qds"), (vs, "vs")))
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


