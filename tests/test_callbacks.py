"""The SB3 safety callback, by name: it counts every step's info["safety"] and writes one CSV row per
finished episode, on a real (short) PPO run."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np

import cerg_gym
from cerg_gym.info import EpisodeSafetyInfo
from cerg_gym.training.learning.callbacks import EPISODE_FIELDS, SafetyCallback
from cerg_gym.training.learning.train import EpisodeSafety

EPISODE_STEPS = 40


def _env():
    from stable_baselines3.common.monitor import Monitor

    env = cerg_gym.make("cerg_gym/TwoLinkWall-v0", max_episode_steps=EPISODE_STEPS)  # the RL recipe
    return Monitor(EpisodeSafety(env))


def test_the_safety_callback_counts_steps_and_logs_each_episode(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = PPO("MlpPolicy", DummyVecEnv([_env]), n_steps=64, batch_size=32, n_epochs=1, seed=0, verbose=0)
    callback = SafetyCallback(tmp_path)
    model.learn(128, callback=callback)
    assert callback.totals["steps"] == 128
    assert callback.totals["episodes"] == 128 // EPISODE_STEPS
    assert callback.totals["hard_violation_steps"] == 0
    with (tmp_path / "episodes.csv").open(newline="") as handle:
        reader = csv.DictReader(handle)
        rows = list(reader)
    assert tuple(reader.fieldnames) == EPISODE_FIELDS
    assert set(EpisodeSafetyInfo.__annotations__) <= set(reader.fieldnames)
    assert [int(row["length"]) for row in rows] == [EPISODE_STEPS] * (128 // EPISODE_STEPS)
    assert all(int(row["steps"]) == EPISODE_STEPS and float(row["max_hard_violation"]) == 0.0 for row in rows)
    assert np.all(np.diff([int(row["timesteps"]) for row in rows]) == EPISODE_STEPS)
