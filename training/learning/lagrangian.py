"""Cost-constrained baselines on stable-baselines3: PPO-Lagrangian and PPO with a fixed cost penalty.

No maintained library provides them for Gymnasium 1.x and SB3 2.x here: OmniSafe 0.5 requires
safety-gymnasium 1.0, which pins gymnasium 0.28; sb3-contrib has no Lagrangian method. So both are built
from SB3's PPO and two small parts:

* :class:`CostPenalty`, an env wrapper: the reward the agent learns from is ``reward - multiplier *
  info["cost"]`` (the raw reward stays in ``info["reward"]``); ``set_multiplier`` changes the multiplier,
  also through a vector env's ``env_method`` (SB3's ``SubprocVecEnv`` too);
* :class:`LagrangianMultiplier`, an SB3 callback: after every rollout, gradient ascent on the multiplier of
  the constraint ``E[episode cost] <= budget`` (Ray, Achiam and Amodei 2019, "Benchmarking Safe
  Exploration"), ``multiplier <- max(0, multiplier + rate * (mean episode cost - budget))`` over the episodes
  the rollout finished, then the new multiplier to every env.

PPO with a fixed penalty is the wrapper alone. The Lagrangian here shapes the reward rather than keeping a
separate cost critic: one value function learns the penalised return, the simplest variant, said so.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from cerg_gym.errors import ConfigError


def _non_negative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not (
            np.isfinite(value) and value >= 0):
        raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def checked_multiplier(value) -> float:
    """``value`` as a cost multiplier (a finite number >= 0), or a :class:`ConfigError` naming it."""
    return _non_negative("cost multiplier", value)


class CostPenalty(gym.Wrapper):
    """``reward - multiplier * info["cost"]``; ``info["reward"]`` keeps the task's reward.

    Args:
        env: an env whose ``info`` carries ``cost`` at every step (every task here does).
        multiplier: the penalty per unit of cost, >= 0.
    """

    def __init__(self, env: gym.Env, multiplier: float = 0.0):
        super().__init__(env)
        self.multiplier = _non_negative("multiplier", multiplier)

    def set_multiplier(self, multiplier: float) -> None:
        """Set the penalty per unit of cost (>= 0) for the steps to come."""
        self.multiplier = _non_negative("multiplier", multiplier)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["reward"] = float(reward)
        return obs, float(reward) - self.multiplier * float(info["cost"]), terminated, truncated, info


class LagrangianMultiplier(BaseCallback):
    """Learns :class:`CostPenalty`'s multiplier from the episodes' costs against ``budget``.

    Args:
        budget: the allowed expected cost per episode (cost units: steps with a violation), >= 0.
        rate: the multiplier's step per unit of excess episode cost, > 0.
        initial: the starting multiplier, >= 0.

    Attributes:
        multiplier: the current multiplier; ``history``: ``(timesteps, mean episode cost, multiplier)`` after
            each rollout that finished an episode. Logged as ``lagrangian/*``.
    """

    def __init__(self, budget: float = 0.0, rate: float = 0.05, initial: float = 0.0):
        super().__init__()
        self.budget = _non_negative("budget", budget)
        if isinstance(rate, bool) or not (np.isfinite(rate) and rate > 0):
            raise ConfigError(f"rate must be a finite number > 0, got {rate!r}")
        self.rate = float(rate)
        self.multiplier = _non_negative("initial", initial)
        self.history: list[tuple[int, float, float]] = []
        self._running: np.ndarray | None = None
        self._finished: list[float] = []

    def _on_training_start(self) -> None:
        self._running = np.zeros(self.training_env.num_envs)
        self.training_env.env_method("set_multiplier", self.multiplier)

    def _on_step(self) -> bool:
        for index, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"])):
            self._running[index] += float(info["cost"])
            if done:
                self._finished.append(float(self._running[index]))
                self._running[index] = 0.0
        return True

    def _on_rollout_end(self) -> None:
        if not self._finished:
            return  # no episode ended in this rollout: nothing to estimate the constraint with
        mean_cost = float(np.mean(self._finished))
        self._finished = []
        self.multiplier = max(0.0, self.multiplier + self.rate * (mean_cost - self.budget))
        self.training_env.env_method("set_multiplier", self.multiplier)
        self.history.append((int(self.num_timesteps), mean_cost, self.multiplier))
        self.logger.record("lagrangian/episode_cost", mean_cost)
        self.logger.record("lagrangian/multiplier", self.multiplier)
