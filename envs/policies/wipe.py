"""The wipe task's scripted policy: sweep the board, then revisit what the pad missed."""

from __future__ import annotations

import numpy as np

from cerg_gym.envs.kinematics import solve_ik
from cerg_gym.envs.wipe import BOARD_TOP, PRESS_DEPTH, SWEEP_X, SWEEP_Y, TOOL, PandaWipeEnv
from cerg_gym.errors import ConfigError


class WipeScriptedPolicy:
    """Sweeps the eraser back and forth across the dirty patch, then revisits what it missed.

    The sweep: above the start of the first pass, down onto the board, then passes along ``y`` at
    ``x`` = :data:`SWEEP_X` (moving between passes while pressed), and up at the end. Pressed waypoints lie
    ``press_depth`` [m] below the writing surface, so the PD law presses the pad onto the board. When the
    sweep is done and the observation's dirt mask still shows markers (the pad skipped or pressed too
    lightly somewhere), the policy visits the remaining marker nearest to the pad: up, over it, down, a
    short stroke along ``y`` and back; and so on until the board is clean.

    Waypoints are at most ``spacing`` [m] apart, each one's joint reference solved by :func:`solve_ik`
    warm-started from the previous one, with the eraser flat (deterministic: the same observations give the
    same actions). The policy advances to the next waypoint when the felt's face is within ``tolerance``
    [m] of it; for pressed waypoints, once the face is on the board and no more than ``tolerance`` short
    of the waypoint along the direction of travel (the pressed pad lags and drifts sideways).

    Args:
        env: the (unwrapped) :class:`PandaWipeEnv`.
        press_depth: depth [m] >= 0 of the pressed waypoints below the surface.
        spacing: largest distance [m] > 0 between waypoints.
        tolerance: switching distance [m] > 0.
    """

    def __init__(self, env: PandaWipeEnv, press_depth: float = PRESS_DEPTH, spacing: float = 0.03,
                 tolerance: float = 0.015) -> None:
        if not (press_depth >= 0 and spacing > 0 and tolerance > 0):
            raise ConfigError(
                f"need press_depth >= 0, spacing > 0, tolerance > 0 [m], "
                f"got {press_depth!r}, {spacing!r}, {tolerance!r}"
            )
        self.press_depth, self.spacing, self.tolerance = float(press_depth), float(spacing), float(tolerance)
        self._robot, self._rotation, self._start = env.safety_spec.robot, env.tool_rotation, env.start_configuration
        self._markers = env.markers
        pressed_z = BOARD_TOP - self.press_depth
        corners = [np.array([SWEEP_X[0], SWEEP_Y[0], BOARD_TOP + 0.05])]
        y_start, y_end = SWEEP_Y
        for index, x in enumerate(SWEEP_X):
            a, b = (y_start, y_end) if index % 2 == 0 else (y_end, y_start)
            corners += [np.array([x, a, pressed_z]), np.array([x, b, pressed_z])]
        corners.append(corners[-1] + np.array([0.0, 0.0, self.press_depth + 0.05]))
        self._sweep = self._plan(corners, self._start)
        self.reset()

    def _plan(self, corners: list[np.ndarray], q_start: np.ndarray):
        """Waypoints (k, 3) through ``corners`` at most ``spacing`` apart, whether each is pressed (k,),
        the horizontal unit direction of travel into each (``None`` for vertical moves), and the joint
        references (k, 7) from IK warm-started at ``q_start``."""
        points, pressed = [corners[0]], [bool(corners[0][2] < BOARD_TOP)]
        for start, end in zip(corners[:-1], corners[1:]):
            count = max(1, int(np.ceil(np.linalg.norm(end - start) / self.spacing)))
            for k in range(1, count + 1):
                points.append(start + (end - start) * k / count)
                pressed.append(bool(points[-1][2] < BOARD_TOP))
        headings: list[np.ndarray | None] = [None]
        for previous, point in zip(points[:-1], points[1:]):
            step = point[:2] - previous[:2]
            norm = float(np.linalg.norm(step))
            headings.append(step / norm if norm > 1e-9 else None)
        references, q = [], q_start
        for point in points:
            q = solve_ik(self._robot, TOOL, point, rotation=self._rotation, q_start=q, posture=q)
            references.append(q.astype(np.float32))
        return list(points), pressed, headings, references

    def reset(self) -> None:
        """Back to the start of the sweep (call after ``env.reset``)."""
        points, pressed, headings, references = self._sweep
        self.waypoints, self.pressed = list(points), list(pressed)
        self._headings, self.references = list(headings), list(references)
        self.index = 0

    def _reached(self, position: np.ndarray) -> bool:
        target = self.waypoints[self.index]
        if not self.pressed[self.index]:
            return float(np.linalg.norm(position - target)) < self.tolerance
        if position[2] > BOARD_TOP + 0.005:  # not yet (or no longer) on the board
            return False
        heading = self._headings[self.index]
        if heading is None:  # a touch-down waypoint
            return float(np.linalg.norm(position[:2] - target[:2])) < 2 * self.tolerance
        return float(heading @ (position[:2] - target[:2])) > -self.tolerance

    def _revisit(self, position: np.ndarray, dirty: np.ndarray) -> None:
        """Append a visit to the remaining marker nearest to ``position``."""
        remaining = self._markers[dirty]
        marker = remaining[int(np.argmin(np.linalg.norm(remaining[:, :2] - position[:2], axis=1)))]
        above, pressed_z = BOARD_TOP + 0.03, BOARD_TOP - self.press_depth
        stroke = 0.04 if marker[1] < 0 else -0.04  # towards the middle of the patch
        corners = [
            np.array([position[0], position[1], above]),
            np.array([marker[0], marker[1] - stroke, above]),
            np.array([marker[0], marker[1] - stroke, pressed_z]),
            np.array([marker[0], marker[1] + stroke, pressed_z]),
            np.array([marker[0], marker[1] + stroke, above]),
        ]
        points, pressed, headings, references = self._plan(corners, self.references[self.index].astype(float))
        self.waypoints += points
        self.pressed += pressed
        self._headings += headings
        self.references += references

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        observation = np.asarray(observation, dtype=float)
        position, dirty = observation[14:17], observation[20:] > 0.5
        while self.index < len(self.waypoints) - 1 and self._reached(position):
            self.index += 1
        if self.index == len(self.waypoints) - 1 and dirty.any() and self._reached(position):
            self._revisit(position, dirty)
            self.index += 1
        return self.references[self.index].copy()
