"""The push task's scripted policy: approach the tower's face, push through it, back off."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.kinematics import solve_ik
from cerg_gym.envs.push import PUSHER, PUSHER_RADIUS, TOWER_XY, PandaPushEnv, push_axis
from cerg_gym.errors import ConfigError, InputError


class ScriptedPushPolicy:
    """Approach the tower's face, push through it, back off: joint references from Cartesian waypoints.

    The waypoints, for the pusher sphere's centre with the rod pointing :func:`push_axis`:

    1. ``via``: ``via_height`` [m] above the standoff point (clears the tower from any start);
    2. ``standoff``: ``standoff`` [m] in front of the face at the push height;
    3. ``push``: ``overshoot`` [m] beyond where the tower would be after the push distance, i.e. *through*
       the face, so the PD pushes;
    4. ``retract``: back to ``via``, once the tower has moved the push distance.

    Each is solved once by :func:`solve_ik` at construction (deterministic). The policy switches phase
    when the pusher is within ``tolerance`` of the waypoint (``via``, ``standoff``), when the tower has
    moved the push distance (``push``), or after ``max_phase_steps`` calls in a phase. It returns the
    waypoint's joint reference unchanged: without a filter the PD jumps to it; with the CERG the
    governor shapes the approach.

    Args:
        env: a :class:`PandaPushEnv` (wrappers are looked through).
        standoff, overshoot: distances [m] >= 0.
        via_height: height [m] > 0 of the via point above the standoff point.
        tolerance: arrival distance [m] > 0.
        max_phase_steps: calls after which a phase ends anyway, >= 1.
    """

    PHASES = ("via", "standoff", "push", "retract")

    def __init__(
        self,
        env: gym.Env,
        *,
        standoff: float = 0.02,
        overshoot: float = 0.03,
        via_height: float = 0.10,
        tolerance: float = 0.01,
        max_phase_steps: int = 300,
    ) -> None:
        base = env.unwrapped
        if not isinstance(base, PandaPushEnv):
            raise ConfigError(f"ScriptedPushPolicy needs a PandaPushEnv, got {type(base).__name__}")
        if not (standoff >= 0 and overshoot >= 0 and via_height > 0 and tolerance > 0 and max_phase_steps >= 1):
            raise ConfigError(
                f"need standoff >= 0, overshoot >= 0, via_height > 0, tolerance > 0, max_phase_steps >= 1; got "
                f"{standoff!r}, {overshoot!r}, {via_height!r}, {tolerance!r}, {max_phase_steps!r}"
            )
        self.env = base
        self.tolerance, self.max_phase_steps = float(tolerance), int(max_phase_steps)
        robot = base.safety_spec.robot
        contact = np.array([base.face_x - PUSHER_RADIUS, TOWER_XY[1], base.push_height])
        self.targets = {
            "via": contact + np.array([-standoff, 0.0, via_height]),
            "standoff": contact - np.array([standoff, 0.0, 0.0]),
            "push": contact + np.array([base.push_distance + overshoot, 0.0, 0.0]),
        }
        self.targets["retract"] = self.targets["via"]
        axis = push_axis()
        self.references: dict[str, np.ndarray] = {}
        seed = pm.Q_HOME
        for phase in ("standoff", "push", "via"):
            seed = solve_ik(robot, PUSHER, self.targets[phase], seed, axis=axis, posture=pm.Q_HOME)
            self.references[phase] = seed
        self.references["retract"] = self.references["via"]
        self.reset()

    def reset(self) -> None:
        """Start again from the first phase."""
        self.phase = "via"
        self._steps_in_phase = 0

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        """The joint reference [rad] for this observation (the env's layout); shape (7,), float32."""
        observation = np.asarray(observation, dtype=float)
        if observation.shape != (23,):
            raise InputError(f"observation must have shape (23,), got {observation.shape}")
        pusher, displacement = observation[14:17], observation[17:20]
        self._steps_in_phase += 1
        timed_out = self._steps_in_phase > self.max_phase_steps
        if self.phase in ("via", "standoff"):
            if np.linalg.norm(pusher - self.targets[self.phase]) < self.tolerance or timed_out:
                self._advance()
        elif self.phase == "push" and displacement[0] >= self.env.push_distance:
            self._advance()
        return self.references[self.phase].astype(np.float32)

    def _advance(self) -> None:
        index = self.PHASES.index(self.phase)
        self.phase = self.PHASES[min(index + 1, len(self.PHASES) - 1)]
        self._steps_in_phase = 0
