"""``ObserveReference``: the applied reference ``v`` appended to the observation.

``v`` is part of the closed loop's state (the controller tracks it), so an agent that does not see it
faces a non-Markov problem. One wrapper serves every case, filtered or not: it reads the reference the
plant's controller tracked during the last step (``env.unwrapped.applied_reference``), which under a
filter is the governor's certified ``v`` and without one the last action.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from cerg_gym.errors import ConfigError


def reference_observation_space(inner: gym.Space, robot) -> gym.spaces.Box:
    """The flat ``Box`` ``inner`` with the joint range of ``robot`` appended: an observation followed by the
    applied reference. Raises :class:`ConfigError` when ``inner`` is not a flat ``Box``."""
    if not isinstance(inner, gym.spaces.Box) or len(inner.shape) != 1:
        raise ConfigError(f"observing the reference needs a flat Box observation space, got {inner}")
    return gym.spaces.Box(
        np.concatenate([inner.low, robot.q_lower]).astype(inner.dtype),
        np.concatenate([inner.high, robot.q_upper]).astype(inner.dtype),
        dtype=inner.dtype,
    )


class ObserveReference(gym.ObservationWrapper):
    """Append ``env.unwrapped.applied_reference`` [rad] to a flat ``Box`` observation; its bounds are
    the joint range of the env's ``safety_spec.robot``."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "applied_reference") or not hasattr(base, "safety_spec"):
            raise ConfigError(f"{base!r} publishes no applied_reference / safety_spec: there is no v to observe")
        self.observation_space = reference_observation_space(env.observation_space, base.safety_spec.robot)

    def observation(self, observation):
        reference = self.env.unwrapped.applied_reference
        return np.concatenate([observation, reference]).astype(self.observation_space.dtype)
