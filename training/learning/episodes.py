"""Run one episode of a task, with or without a filter, and record what happened at every step."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym
import numpy as np

import cerg_gym
from cerg_gym.errors import ConfigError
from cerg_gym.wrapper import FILTERS  # noqa: F401 (re-exported for the CLI)


def make_filtered(env_id: str, filter: str = "cerg", E_max: float | None = None, config=None, **env_kwargs) -> gym.Env:
    """``cerg_gym.make`` for the experiments: the action is the joint reference and the observation the
    task's (no RL wrappers), with the task's ``E_max`` set when given (the filter follows the task's)."""
    if E_max is not None:
        env_kwargs["E_max"] = E_max
    return cerg_gym.make(env_id, filter=filter, config=config, observe_reference=False, normalize_actions=False, **env_kwargs)


@dataclass
class EpisodeRecord:
    """Per-step arrays of one episode (index 0 is the state after reset)."""

    q: list = field(default_factory=list)
    qd: list = field(default_factory=list)
    v: list = field(default_factory=list)
    reward: list = field(default_factory=list)
    safety: list = field(default_factory=list)
    cerg: list = field(default_factory=list)
    success: bool = False
    terminated: bool = False
    truncated: bool = False

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name))

    def safety_series(self, key: str) -> np.ndarray:
        return np.asarray([s[key] for s in self.safety])

    def cerg_series(self, key: str) -> np.ndarray:
        return np.asarray([c[key] for c in self.cerg])


def run_episode(
    env: gym.Env,
    policy: Callable[[np.ndarray], np.ndarray] | None = None,
    *,
    make_policy: Callable[[], Callable[[np.ndarray], np.ndarray]] | None = None,
    seed: int | None = None,
    options: dict | None = None,
    max_steps: int | None = None,
) -> EpisodeRecord:
    """Roll ``policy`` (or ``make_policy()``, built right after the reset) in ``env`` until the episode
    ends (or ``max_steps``), recording the plant's state, the applied reference and the ``safety`` /
    ``cerg`` info of every step."""
    if (policy is None) == (make_policy is None):
        raise ConfigError("give exactly one of policy and make_policy")
    base = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    if make_policy is not None:
        policy = make_policy()
    record = EpisodeRecord()

    def keep(info: dict) -> None:
        q, qd = base.measured_state()
        record.q.append(q)
        record.qd.append(qd)
        record.v.append(base.applied_reference)
        record.safety.append(info["safety"])
        if "cerg" in info:
            record.cerg.append(info["cerg"])

    keep(info)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        record.reward.append(float(reward))
        keep(info)
        record.success = record.success or bool(info.get("is_success", False))
        if terminated or truncated or (max_steps is not None and steps >= max_steps):
            record.terminated, record.truncated = bool(terminated), bool(truncated)
            return record
