"""``NormalizeActions``: actions in ``[-1, 1]`` per joint, mapped affinely onto the joint range.

SB3's convention (PPO clips to the action space, SAC squashes into ``[-1, 1]``). Unlike Gymnasium's
``RescaleAction`` it checks the action first (:func:`cerg_gym.checks.check_action`: an action of the wrong
shape or dtype is an :class:`~cerg_gym.errors.InputError` naming it, where numpy would broadcast it), and it
does not clip: a reference beyond the range reaches the filter, which clips it and says so
(``info["cerg"]["clipped"]``); NaN and inf pass to the filter's ``nonfinite`` policy.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from cerg_gym.checks import check_action
from cerg_gym.errors import ConfigError


class NormalizeActions(gym.ActionWrapper):
    """``a`` in ``[-1, 1]^n`` becomes the reference ``low + (a + 1) (high - low) / 2`` of ``env``'s ``Box``
    action space (finite bounds: the joint range)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        inner = env.action_space
        if not isinstance(inner, gym.spaces.Box) or len(inner.shape) != 1 or not (
                np.all(np.isfinite(inner.low)) and np.all(np.isfinite(inner.high))):
            raise ConfigError(f"normalising actions needs a flat Box action space with finite bounds, got {inner}")
        self.low, self.high = np.asarray(inner.low, dtype=float), np.asarray(inner.high, dtype=float)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=inner.shape, dtype=inner.dtype)

    def action(self, action):
        normalised = check_action(action, self.action_space.shape, require_finite=False)
        return self.low + (normalised + 1.0) * (self.high - self.low) / 2.0
