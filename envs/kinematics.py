"""Inverse kinematics for placing the Panda's tools: damped least squares for a point's position, optionally
with a tool-axis direction or a full orientation, and a null-space posture term."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin

from cerg_gym.envs import panda_model as pm
from cerg_gym.errors import ConfigError, InputError, ModelError
from cerg_gym.robot import PointRef, RobotModel

START_MARGIN = 0.05  # [rad] kept from the joint limits by the starts and by IK solutions


def frame_rotation(robot: RobotModel, q: np.ndarray, frame: str) -> np.ndarray:
    """World orientation of ``frame`` at ``q``; shape (3, 3)."""
    return robot.frame_pose(q, frame)[0]


def home_rotation(robot: RobotModel) -> np.ndarray:
    """The hand's world orientation at ``Q_HOME`` (tool axis straight down, hand x along world x)."""
    return frame_rotation(robot, pm.Q_HOME, pm.HAND_FRAME)


def _dls_step(jacobian, error, q, posture, posture_gain, damping, lower, upper) -> np.ndarray:
    """One damped-least-squares step [rad], shape (n,): ``J' (J J' + damping^2 I)^-1 e`` plus the
    null-space pull ``(I - J^+ J) posture_gain (posture - q)``, over the joints not at a bound that the
    step would push out (those are locked and the step recomputed)."""
    n, rows = q.size, error.size
    free = np.ones(n, dtype=bool)
    at_lower, at_upper = q <= lower + 1e-9, q >= upper - 1e-9
    for _ in range(n):
        masked = jacobian * free
        step = masked.T @ np.linalg.solve(masked @ masked.T + damping**2 * np.eye(rows), error)
        null = np.eye(n) - np.linalg.pinv(masked, rcond=1e-6) @ masked
        step += free * (null @ (posture_gain * (posture - q)))
        blocked = free & ((at_lower & (step < 0)) | (at_upper & (step > 0)))
        if not np.any(blocked):
            return step
        free &= ~blocked
    return np.zeros(n)


def solve_ik(
    robot: RobotModel,
    point: PointRef,
    position: Sequence[float] | np.ndarray,
    q_start: np.ndarray | None = None,
    *,
    rotation: np.ndarray | None = None,
    axis: Sequence[float] | np.ndarray | None = None,
    posture: np.ndarray | None = None,
    posture_gain: float = 0.1,
    damping: float = 1e-3,
    tolerance: float = 1e-7,
    max_iterations: int = 500,
    max_step: float = 0.2,
    limit_margin: float = START_MARGIN,
) -> np.ndarray:
    """Joint configuration [rad], shape (n,), putting ``point`` at ``position`` [m] (3,) and, when given,
    the point's frame at the world ``rotation`` (3, 3), or the frame's ``z`` axis (the tool axis of the
    Panda's hand and flange) along the world direction ``axis`` (3,), normalised here. Deterministic.

    Damped least squares on the stacked task error: position [m]; then the orientation error
    ``log3(R_des R')`` [rad] (world axes), or the axis error ``-(z x a)`` with Jacobian
    ``skew(a) skew(z) J_w`` (``d(z x a)/dt = (w x z) x a``). Each iteration is
    ``dq = J' (J J' + damping^2 I)^-1 e + (I - J^+ J) posture_gain (posture - q)`` over the joints not
    pressed against a bound that the step would push out (those are locked for the iteration),
    shortened to at most ``max_step`` [rad], and ``q`` is clipped to the joint range shrunk by
    ``limit_margin`` [rad] (references off the limits, where the governor's joint-range field would fight
    them).

    Args:
        robot, point: the arm model and the point to place.
        position: the point's world position [m], shape (3,).
        q_start: start of the iteration [rad], shape (n,); default ``Q_HOME``. Warm-start a path here.
        rotation, axis: the orientation task, at most one of them (``None``: position only).
        posture: configuration [rad] favoured in the null space, shape (n,); default ``q_start``.
        posture_gain: null-space step towards ``posture`` per iteration, in [0, 1].
        damping: the least squares' damping ``lambda`` [m] > 0.
        tolerance: task-error norm ([m] and [rad] stacked) at which to stop, > 0.
        max_iterations: the iteration budget, >= 1.
        max_step: the largest step [rad] per iteration, > 0.
        limit_margin: distance [rad] >= 0 kept from the joint limits.

    Raises:
        InputError: a malformed target, rotation, axis or configuration (the message names it).
        ConfigError: a parameter out of range.
        ModelError: the error is still above ``tolerance`` after ``max_iterations`` (the message gives
            the target and the residual).
    """
    target = np.asarray(position, dtype=float)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise InputError(f"IK target position must be a finite 3-vector [m], got {position!r}")
    if rotation is not None and axis is not None:
        raise InputError("IK takes a target rotation or a target axis, not both")
    if rotation is not None:
        rotation = np.asarray(rotation, dtype=float)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise InputError(f"IK target rotation must be a 3x3 rotation matrix, got {rotation!r}")
    if axis is not None:
        axis = np.asarray(axis, dtype=float)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
            raise InputError(f"IK target axis must be a non-zero finite 3-vector, got {axis!r}")
        axis = axis / np.linalg.norm(axis)
    if not (damping > 0 and 0 <= posture_gain <= 1 and tolerance > 0 and int(max_iterations) >= 1
            and max_step > 0 and limit_margin >= 0):
        raise ConfigError(
            f"IK needs damping > 0, 0 <= posture_gain <= 1, tolerance > 0, max_iterations >= 1, max_step > 0, "
            f"limit_margin >= 0; got damping={damping!r}, posture_gain={posture_gain!r}, tolerance={tolerance!r}, "
            f"max_iterations={max_iterations!r}, max_step={max_step!r}, limit_margin={limit_margin!r}"
        )
    lower, upper = robot.q_lower + limit_margin, robot.q_upper - limit_margin
    if not np.all(lower < upper):
        raise ConfigError(f"limit_margin {limit_margin!r} rad leaves no joint range")
    q = np.clip(robot.check_q(pm.Q_HOME if q_start is None else q_start, "q_start"), lower, upper)
    rest = q.copy() if posture is None else robot.check_q(posture, "posture")
    frame = robot.frame_id(point.frame)
    error_norm = np.inf
    for _ in range(int(max_iterations)):
        error = target - robot.position(q, point)
        jacobian = robot.jacobian(q, point)  # leaves the frame's placement at q in robot.data
        if rotation is not None or axis is not None:
            current = robot.data.oMf[frame].rotation.copy()
            angular = robot.frame_jacobian(q, point.frame)[3:]
            if rotation is not None:
                error = np.concatenate([error, pin.log3(rotation @ current.T)])
                jacobian = np.vstack([jacobian, angular])
            else:
                z_axis = current[:, 2]
                error = np.concatenate([error, -np.cross(z_axis, axis)])
                jacobian = np.vstack([jacobian, pin.skew(axis) @ pin.skew(z_axis) @ angular])
        error_norm = float(np.linalg.norm(error))
        if error_norm < tolerance:
            return q
        step = _dls_step(jacobian, error, q, rest, posture_gain, damping, lower, upper)
        norm = float(np.linalg.norm(step))
        if norm > max_step:
            step *= max_step / norm
        q = np.clip(q + step, lower, upper)
    task = "" if rotation is None and axis is None else (" with the requested orientation" if axis is None
                                                         else f" with the tool axis along {axis.tolist()}")
    raise ModelError(
        f"IK did not reach position {target.tolist()} m of {point}{task}: error {error_norm:.2e} after "
        f"{max_iterations} iterations (unreachable, or blocked by the joint range less {limit_margin} rad)"
    )
