"""Scripted policies, one per task, from one place: ``scripted_policy(env)(obs) -> action``.

Each task class provides ``scripted_policy()``: a callable from observations to joint references that
reaches the paper's references for that task. The policy is made fresh per episode (some keep state,
such as the current sweep waypoint), after ``env.reset``.
"""

from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np

from cerg_gym.errors import ConfigError


def scripted_policy(env: gym.Env) -> Callable[[np.ndarray], np.ndarray]:
    """The scripted policy of ``env``'s task (``env`` may be wrapped)."""
    base = env.unwrapped
    if not hasattr(base, "scripted_policy"):
        raise ConfigError(f"{type(base).__name__} has no scripted policy")
    return base.scripted_policy()
