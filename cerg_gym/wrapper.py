"""``CERGWrapper``: the governor as a Gymnasium safety filter.

The agent's action is the desired joint reference ``r``; the wrapper steps the env with the certified
reference ``v`` the governor makes of it and reports the governor's view under ``info["cerg"]``. It
knows nothing of the task: everything comes from the env's ``safety_spec`` (DESIGN §4).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from cerg_gym.config import GovernorConfig
from cerg_gym.errors import ConfigError
from cerg_gym.governor import Governor, GovernorResult


class CERGWrapper(gym.Wrapper):
    """Filter every action of ``env`` through a (compliant) explicit reference governor.

    Args:
        env: a task whose unwrapped env has ``safety_spec`` and ``measured_state()``.
        mode: ``"cerg"``, ``"erg"`` or ``"erg-strict"``.
        E_max: contact energy limit [J]; ``None`` takes the task's.
        config: governor parameters; the task's ``governor_defaults`` fill what it leaves at default.
    """

    def __init__(self, env: gym.Env, mode: str = "cerg", E_max: float | None = None, config: GovernorConfig | None = None):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "safety_spec") or not hasattr(base, "measured_state"):
            raise ConfigError(f"{base!r} publishes no safety_spec / measured_state(): it cannot be filtered")
        spec = base.safety_spec
        self.governor = Governor(spec.robot, spec.law, spec.hard, spec.soft, spec.governor_config(config, mode=mode, E_max=E_max))

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        q, qd = self.env.unwrapped.measured_state()
        evaluation = self.governor.reset(q, qd)
        start = GovernorResult(self.governor.v, evaluation.delta >= 0, False, 0.0, False, evaluation)
        info["cerg"] = start.as_info()
        return obs, info

    def step(self, action):
        q, qd = self.env.unwrapped.measured_state()
        result = self.governor.step(q, qd, np.asarray(action, dtype=float))
        obs, reward, terminated, truncated, info = self.env.step(np.array(result.v))
        info["cerg"] = result.as_info()
        return obs, reward, terminated, truncated, info
