"""What every predictor shares: the ``Predictor`` interface, the ``Trajectory`` it returns, batches and
streams of predictions (paper eq. 11: the closed loop from ``(x, v)`` under a constant ``v``)."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

from cerg_gym.controllers import ControllerLaw
from cerg_gym.errors import ConfigError, InputError
from cerg_gym.robot import PointRef, RobotModel


# The native predictors' construction check against Pinocchio: seeded states, relative tolerance on torques
# and accelerations, absolute tolerance [m] on point positions.
CHECK_STATES = 3
CHECK_RTOL = 1e-7
CHECK_POSITION_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Extremes:
    """Per-joint extremes over a trajectory's samples, for constraints evaluated in one reduction.

    Attributes:
        finite: every recorded value (q, qd, u, points) is finite; when not, the extremes are undefined
            and a diverged prediction must certify nothing.
        q_min, q_max [rad], qd_min, qd_max [rad/s], u_min, u_max [N m]: shapes (n,).
        packed: the same numbers as one array (2, 3n), row 0 the minima and row 1 the maxima of
            ``q``, ``qd``, ``u`` (the layout the chain kernel fills), when the predictor has it; ``None``
            otherwise.
    """

    finite: bool
    q_min: np.ndarray
    q_max: np.ndarray
    qd_min: np.ndarray
    qd_max: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    packed: np.ndarray | None = None


class PointIndex(Mapping):
    """Each recorded point's column in a block of positions (a read-only mapping), and the columns of a
    constraint's points, cached here: it lives as long as the predictor that lays out its blocks.

    Args:
        points: the recorded points, in recording order (column ``i`` is ``points[i]``).
    """

    __slots__ = ("_column", "_cache")

    def __init__(self, points) -> None:
        self._column = {point: i for i, point in enumerate(points)}
        # id(points) -> (points, columns): a constraint asks for its points' columns on every trajectory; the
        # tuple is kept so that its id stays its own while it is cached
        self._cache: dict[int, tuple] = {}

    def __getitem__(self, point: PointRef) -> int:
        return self._column[point]

    def __iter__(self):
        return iter(self._column)

    def __len__(self) -> int:
        return len(self._column)

    def columns(self, points: tuple[PointRef, ...]) -> np.ndarray:
        """The columns of ``points`` (a read-only index array), cached per ``points`` tuple."""
        cached = self._cache.get(id(points))
        if cached is None or cached[0] is not points:
            cached = self._cache[id(points)] = (points, _columns(self._column, points))
        return cached[1]


def _columns(index: Mapping[PointRef, int], points) -> np.ndarray:
    columns = np.array([index[point] for point in points], dtype=np.int64)
    columns.setflags(write=False)
    return columns


class BlockPoints(Mapping):
    """A trajectory's read-only ``points`` mapping over one block (N + 1, P, 3) of recorded positions:
    each value is the view ``block[:, i]``, made when asked for, so a prediction that no constraint reads
    point by point (the compiled margins read the block) costs no per-point work.

    Args:
        block: the recorded positions, shape (N + 1, P, 3).
        index: each point's column in ``block``, in recording order (shared by a predictor's trajectories).
    """

    __slots__ = ("_block", "_index")

    def __init__(self, block: np.ndarray, index: Mapping[PointRef, int]) -> None:
        self._block, self._index = block, index

    def __getitem__(self, point: PointRef) -> np.ndarray:
        return self._block[:, self._index[point]]

    def columns(self, points: tuple[PointRef, ...]) -> np.ndarray:
        """The columns of ``points`` in the block (a read-only index array): cached by a :class:`PointIndex`
        (a predictor's), made anew from any other mapping (a measurement's)."""
        if isinstance(self._index, PointIndex):
            return self._index.columns(points)
        return _columns(self._index, points)

    @property
    def block(self) -> np.ndarray:
        """The recorded positions the mapping's arrays are views of, shape (N + 1, P, 3)."""
        return self._block

    def rows(self, rows: slice) -> BlockPoints:
        """The same points at the samples ``rows`` alone (views)."""
        return BlockPoints(self._block[rows], self._index)

    def __iter__(self):
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)


def stacked_points(trajectory: "Trajectory", points: tuple[PointRef, ...]) -> np.ndarray:
    """The positions of ``points`` in ``trajectory``, shape (N + 1, m, 3): columns of the block where its
    ``points`` mapping is a :class:`BlockPoints`, else the mapping's arrays stacked. Equal either way, bit for bit."""
    mapping = trajectory.points
    if isinstance(mapping, BlockPoints):
        return mapping.block[:, mapping.columns(points)]
    return np.stack([mapping[point] for point in points], axis=1)


@dataclass(frozen=True)
class Trajectory:
    """A predicted trajectory: ``N + 1`` samples, the first one the initial state.

    Attributes:
        q: joint positions [rad], shape (N + 1, n).
        qd: joint speeds [rad/s], shape (N + 1, n).
        u: commanded torques [N m] of the law at each sample, shape (N + 1, n).
        points: world positions [m] of the requested points, each shape (N + 1, 3).
        dt: time between samples [s].
        energy: the law's Lyapunov function ``V(x_k, v)`` [J] at each sample, shape (N + 1,), where the
            predictor computes it alongside the dynamics (``None`` otherwise: ask the law).
        known_extremes: :class:`Extremes` the predictor computed alongside (``None``: computed on first
            use of :attr:`extremes`).
        point_block: every point's positions in one array (N + 1, P, 3), in the order of ``points``, of
            which the mapping's arrays are views, where the predictor records them so (``None``
            otherwise); lets compiled margins read all points without stacking them.
    """

    q: np.ndarray
    qd: np.ndarray
    u: np.ndarray
    points: Mapping[PointRef, np.ndarray]
    dt: float
    energy: np.ndarray | None = None
    known_extremes: Extremes | None = field(default=None, repr=False, compare=False)
    point_block: np.ndarray | None = field(default=None, repr=False, compare=False)

    def prefix(self, end: int) -> Trajectory:
        """The samples ``0 .. end`` alone (views, no copy); their extremes are computed when asked for."""
        rows = slice(0, end + 1)
        block = None if self.point_block is None else self.point_block[rows]
        if isinstance(self.points, BlockPoints):
            points: Mapping[PointRef, np.ndarray] = self.points.rows(rows)
        else:
            points = {point: positions[rows] for point, positions in self.points.items()}
        return Trajectory(self.q[rows], self.qd[rows], self.u[rows], points, self.dt,
                          None if self.energy is None else self.energy[rows], point_block=block)

    @property
    def extremes(self) -> Extremes:
        """Per-joint extremes of ``q``, ``qd``, ``u`` over the samples and whether all is finite."""
        if self.known_extremes is None:
            arrays = (self.q, self.qd, self.u, *self.points.values())
            # a sum is finite only if every term is (an overflowing finite sum reads as not finite: the
            # caller then takes its exact per-sample path)
            finite = all(math.isfinite(float(np.sum(array))) for array in arrays)
            extremes = Extremes(
                finite, self.q.min(axis=0), self.q.max(axis=0), self.qd.min(axis=0), self.qd.max(axis=0),
                self.u.min(axis=0), self.u.max(axis=0),
            )
            object.__setattr__(self, "known_extremes", extremes)  # a cache: the trajectory is read-only
        return self.known_extremes


def check_stage_ends(ends: tuple[int, ...], steps: int) -> None:
    """Raise ``InputError`` unless ``ends`` increase from above 0 to ``steps`` (``Predictor.stages``)."""
    if not (ends and ends[-1] == steps and all(a < b for a, b in zip((0,) + tuple(ends), ends))):
        raise InputError(f"stage ends must increase from above 0 to the steps ({steps}), got {ends!r}")


class Predictor(ABC):
    """Predicts the closed loop of ``law`` on ``robot`` for ``steps`` steps of ``dt``, recording the
    positions of ``points``."""

    def __init__(self, robot: RobotModel, law: ControllerLaw, dt: float, steps: int, points=()) -> None:
        if not dt > 0:
            raise ConfigError(f"prediction dt must be > 0 [s], got {dt!r}")
        if not (isinstance(steps, int) and steps >= 1):
            raise ConfigError(f"prediction steps must be an integer >= 1, got {steps!r}")
        self.robot, self.law, self.dt, self.steps = robot, law, float(dt), steps
        self.points = tuple(dict.fromkeys(points))

    @abstractmethod
    def predict(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> Trajectory:
        """The trajectory from ``(q, qd)`` under the constant reference ``v``; shapes (n,)."""

    def predict_batch(self, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray) -> list[Trajectory]:
        """One trajectory per row of ``qs``, ``qds`` [rad, rad/s] and ``vs`` [rad], shapes (B, n); row ``b``
        equals ``predict(qs[b], qds[b], vs[b])``. This default predicts one by one; native predictors run
        the batch in one call (and on threads)."""
        qs, qds, vs = (np.asarray(x, dtype=float) for x in (qs, qds, vs))
        if qs.ndim != 2 or not qs.shape == qds.shape == vs.shape:
            raise InputError(f"qs, qds and vs must have one shape (B, n), got {qs.shape}, {qds.shape} and {vs.shape}")
        return [self.predict(q, qd, v) for q, qd, v in zip(qs, qds, vs)]

    # whether stages() computes each stage only when asked for (so that stopping after one saves the rest)
    stops_early = False

    def stages(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray, ends: tuple[int, ...]) -> Iterator[Trajectory]:
        """The prediction from ``(q, qd)`` under ``v`` in stages: for each ``end`` of ``ends`` (increasing,
        the last ``steps``), the trajectory of samples ``0 .. end``, a prefix of :meth:`predict`'s bit for
        bit, so that a caller who has its answer from a prefix stops there (``Governor.evaluate_early``).
        This default predicts the whole horizon at once and yields its prefixes (:attr:`stops_early` is
        ``False``); a predictor that integrates stage by stage says so."""
        check_stage_ends(ends, self.steps)
        whole = self.predict(q, qd, v)
        for end in ends:
            yield whole if end == self.steps else whole.prefix(end)

    def stream(self, capacity: int) -> PredictionStream:
        """A :class:`PredictionStream` of up to ``capacity`` rows: rows are submitted one by one and
        predicted while the caller prepares the next (on the predictor's threads, where it has them).
        This default predicts the rows in one :meth:`predict_batch` when their results are asked for."""
        return PredictionStream(self, capacity)


class PredictionStream:
    """Rows predicted as they are submitted, handed back as they finish (:meth:`Predictor.stream`).

    ``submit`` each row (it returns the row's index), then iterate ``results()`` once for every submitted
    row's ``(row, trajectory)``; use it as a context manager so that its threads stop however the
    caller leaves. This base class predicts the submitted rows in one ``predictor.predict_batch`` when
    its results are asked for, and yields them in order; a threaded predictor's stream starts rows as
    they are submitted.
    """

    def __init__(self, predictor: Predictor, capacity: int) -> None:
        if not (isinstance(capacity, int) and not isinstance(capacity, bool) and capacity >= 1):
            raise ConfigError(f"a prediction stream needs a capacity >= 1, got {capacity!r}")
        self.predictor, self.capacity = predictor, capacity
        self._submitted: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def submit(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> int:
        """Queue the prediction from ``(q, qd)`` under ``v``; returns its row index."""
        if len(self._submitted) >= self.capacity:
            raise InputError(f"this prediction stream holds {self.capacity} rows; submit no more")
        self._submitted.append((q, qd, v))
        return len(self._submitted) - 1

    def results(self) -> Iterator[tuple[int, Trajectory]]:
        """``(row, trajectory)`` of every submitted row, each once."""
        if self._submitted:
            qs, qds, vs = (np.array(rows) for rows in zip(*self._submitted))
            yield from enumerate(self.predictor.predict_batch(qs, qds, vs))

    def close(self) -> None:
        """Release what the stream holds (threads, in a threaded one)."""

    def __enter__(self) -> PredictionStream:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class RebuiltWhenUnpickled:
    """Native predictors hold MuJoCo objects, compiled kernels and threads: a pickle keeps only the
    constructor's arguments and an unpickled copy is built anew (in a SubprocVecEnv worker, say)."""

    def __getstate__(self) -> dict:
        return {
            "robot": self.robot, "law": self.law, "dt": self.dt, "steps": self.steps,
            "points": self.points, "nthread": self.nthread,
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state)


def checked_rows(robot: RobotModel, x: np.ndarray, name: str) -> np.ndarray:
    """``x`` as a contiguous float array of shape (B, n), B >= 1, or ``InputError`` naming ``name``."""
    array = np.ascontiguousarray(x, dtype=float)
    if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] != robot.n:
        raise InputError(f"{name} must have shape (B, {robot.n}) with B >= 1, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise InputError(f"{name} must be finite, got {array}")
    return array
