"""The cost-constrained baselines: a fixed cost penalty, and PPO-Lagrangian's multiplier learned from the
episodes' costs against a budget, on the real (unfiltered) task."""

from __future__ import annotations

import json

import pytest

import cerg_gym
from cerg_gym.errors import ConfigError
from cerg_gym.training.learning.lagrangian import CostPenalty, LagrangianMultiplier
from cerg_gym.training.learning.train import train


def test_the_penalty_takes_the_cost_off_the_reward_and_keeps_the_task_reward():
    env = CostPenalty(cerg_gym.make("cerg_gym/TwoLinkWall-v0", filter="none", observe_reference=False,
                                    normalize_actions=False), multiplier=2.5)
    env.reset(seed=0)
    costs = 0.0
    for _ in range(300):  # unfiltered into the wall: steps with a cost
        _, reward, _, _, info = env.step(env.unwrapped.task_reference)
        assert reward == pytest.approx(info["reward"] - 2.5 * info["cost"], abs=1e-12)
        costs += info["cost"]
    assert costs > 0
    env.set_multiplier(0.0)
    _, reward, _, _, info = env.step(env.unwrapped.task_reference)
    assert reward == info["reward"]
    for bad in (-1.0, float("nan"), True):
        with pytest.raises(ConfigError, match="multiplier"):
            env.set_multiplier(bad)
    with pytest.raises(ConfigError, match="rate"):
        LagrangianMultiplier(budget=1.0, rate=0.0)


@pytest.fixture(scope="module")
def lagrangian_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lagrangian")
    run = train("cerg_gym/PandaWallSlide-v0", filter="none", algo="ppo", steps=2048, seed=0, out=out,
                checkpoint_every=4096, progress_bar=False, cost_budget=5.0, lagrangian_rate=0.01,
                algo_kwargs={"n_steps": 1024, "batch_size": 64, "n_epochs": 1})
    return run, json.loads((run / "summary.json").read_text())


@pytest.mark.slow  # a PPO run: make test-slow
def test_ppo_lagrangian_raises_its_multiplier_while_episodes_cost_more_than_the_budget(lagrangian_run):
    run, summary = lagrangian_run
    assert run.name == "PandaWallSlide-v0-none-ppo-lagrangian-seed0"
    history = summary["lagrangian"]["history"]
    assert len(history) == 2  # two rollouts of 1024 steps, each finishing one 1000-step episode
    previous = 0.0
    for _, mean_cost, multiplier in history:  # the update rule, rollout by rollout
        assert multiplier == pytest.approx(max(0.0, previous + 0.01 * (mean_cost - 5.0)), abs=1e-12)
        previous = multiplier
    assert history[0][1] > 5.0 and summary["lagrangian"]["multiplier"] > 0  # random references cost
    assert summary["lagrangian"]["multiplier"] == history[-1][2]

