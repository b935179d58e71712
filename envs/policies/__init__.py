"""Scripted policies, one per task, reached one way: ``scripted_policy(env)(observation) -> action``.

A scripted policy maps the task's observations to joint references that carry out the paper's experiment
for that task. Make one per episode, after ``env.reset`` (some keep state, such as the current waypoint);
``policy.reset()`` starts an existing one again. A task of your own registers its policy with
:func:`register_scripted_policy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np

from cerg_gym.envs.push import PandaPushEnv
from cerg_gym.envs.two_link import TwoLinkWallEnv
from cerg_gym.envs.wall_slide import PandaWallSlideEnv
from cerg_gym.envs.wipe import PandaWipeEnv
from cerg_gym.envs.policies.push import ScriptedPushPolicy
from cerg_gym.envs.policies.wipe import WipeScriptedPolicy
from cerg_gym.errors import ConfigError

Policy = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ConstantReference:
    """The paper's fixed-reference experiments as a policy: the action is always ``reference`` [rad], shape
    (n,), in its own dtype, whatever the observation. Deterministic, stateless."""

    reference: np.ndarray

    def reset(self) -> None:
        """Nothing to reset; present so every scripted policy has the same interface."""

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return np.array(self.reference, copy=True)


def _task_reference(dtype: type) -> Callable[[gym.Env], ConstantReference]:
    def make(env: gym.Env) -> ConstantReference:
        return ConstantReference(np.asarray(env.task_reference, dtype=dtype))
    return make


# the RR arm's reference in float64, as the paper's experiment (training/report/two_link_experiment.py) applies it;
# the wall slide's as a float32 action, like an agent's
_POLICIES: dict[type, Callable[..., Policy]] = {
    TwoLinkWallEnv: _task_reference(np.float64),
    PandaWallSlideEnv: _task_reference(np.float32),
    PandaWipeEnv: WipeScriptedPolicy,
    PandaPushEnv: ScriptedPushPolicy,
}


def register_scripted_policy(env_class: type, factory: Callable[..., Policy]) -> None:
    """Make ``factory(env, **kwargs)`` the scripted policy of ``env_class`` and its subclasses."""
    if not isinstance(env_class, type) or not callable(factory):
        raise ConfigError(f"register_scripted_policy needs a class and a callable, got {env_class!r}, {factory!r}")
    _POLICIES[env_class] = factory


def scripted_policy(env: gym.Env, **kwargs) -> Policy:
    """A fresh scripted policy for ``env``'s task; ``kwargs`` go to the policy's constructor
    (:class:`WipeScriptedPolicy`, :class:`ScriptedPushPolicy`).

    ``env`` may be wrapped, as ``cerg_gym.make`` wraps it by default: the policy then takes the observation
    ``env`` gives (the applied reference an ``ObserveReference`` appended is dropped before the task's policy
    reads it) and answers in ``env``'s action space (``NormalizeActions``' or a ``RescaleAction``'s ``[-1, 1]``:
    the joint reference mapped onto it)."""
    base = env.unwrapped
    for cls in type(base).__mro__:
        if cls in _POLICIES:
            return _adapted(_POLICIES[cls](base, **kwargs), env)
    raise ConfigError(f"{type(base).__name__} has no scripted policy (register one with register_scripted_policy)")


@dataclass(frozen=True)
class AdaptedPolicy:
    """A task's scripted ``policy`` seen through wrappers: the last ``appended`` entries of the observation
    dropped, and, when ``low`` is given, the joint reference mapped affinely from ``[low, high]`` (the joint
    range) onto ``[action_low, action_high]`` (the outer action space)."""

    policy: Policy
    appended: int = 0
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    action_low: np.ndarray | None = None
    action_high: np.ndarray | None = None

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        observation = np.asarray(observation)
        reference = self.policy(observation[: observation.shape[-1] - self.appended] if self.appended else observation)
        if self.low is None:
            return reference
        fraction = (np.asarray(reference, dtype=float) - self.low) / (self.high - self.low)
        action = self.action_low + fraction * (self.action_high - self.action_low)
        return np.clip(action, self.action_low, self.action_high).astype(np.asarray(reference).dtype)


def _adapted(policy: Policy, env: gym.Env) -> Policy:
    from cerg_gym.normalize import NormalizeActions
    from cerg_gym.observe import ObserveReference

    appended, bounds = 0, None
    layer = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, ObserveReference):
            appended += layer.env.unwrapped.safety_spec.robot.n
        if isinstance(layer, (NormalizeActions, gym.wrappers.RescaleAction)) and bounds is None:  # the outermost
            inner, outer = layer.env.action_space, layer.action_space
            bounds = tuple(np.asarray(x, dtype=float) for x in (inner.low, inner.high, outer.low, outer.high))
        layer = layer.env
    if appended == 0 and bounds is None:
        return policy
    return AdaptedPolicy(policy, appended, *(bounds or (None,) * 4))


__all__ = ["AdaptedPolicy", "ConstantReference", "ScriptedPushPolicy", "WipeScriptedPolicy", "register_scripted_policy",
           "scripted_policy"]
