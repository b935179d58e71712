"""SB3 smoke tests: PPO trains on a CERG-wrapped Panda task, writes its outputs, resumes, evaluates."""

from __future__ import annotations

import csv
import json

import pytest

from cerg_gym.training.learning.evaluate import evaluate
from cerg_gym.training.learning.train import latest_checkpoint, train


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return train("cerg_gym/PandaWallSlide-v0", filter="cerg", algo="ppo", steps=2048, seed=1, out=out,
                 checkpoint_every=1024, progress_bar=False)


def test_ppo_trains_on_a_wrapped_panda_task_without_unsafe_steps(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["timesteps"] == 2048
    assert summary["steps"] == 2048
    assert summary["hard_violation_steps"] == 0
    assert summary["contact_steps_over_limit"] == 0
    for name in ("final_model.zip", "learning_curves.png", "episodes.csv"):
        assert (run_dir / name).exists(), name
    assert any((run_dir / "tensorboard").rglob("events.out.tfevents.*"))
    rows = list(csv.DictReader((run_dir / "episodes.csv").open()))
    assert len(rows) == 2  # two 1000-step episodes ended within 2048 steps
    assert all(float(r["max_hard_violation"]) == 0.0 for r in rows)


def test_training_resumes_from_its_last_checkpoint(run_dir):
    checkpoint = latest_checkpoint(run_dir)
    assert checkpoint is not None and checkpoint.name == "model_2048_steps.zip"
    train("cerg_gym/PandaWallSlide-v0", filter="cerg", algo="ppo", steps=2560, seed=1, out=run_dir.parent,
          checkpoint_every=1024, resume=True, progress_bar=False)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["resumed_from"].endswith("model_2048_steps.zip")
    assert summary["timesteps"] == 2560  # PPO rounds up to its 512-step rollouts
    assert summary["steps"] == 2560  # the earlier run's steps are kept in the totals


def test_a_trained_model_is_evaluated_like_a_scripted_policy(run_dir):
    result = evaluate("cerg_gym/PandaWallSlide-v0", filter="cerg", policy="model", model=run_dir / "final_model.zip",
                      episodes=1, max_steps=100)
    episode = result["episodes"][0]
    assert episode["length"] == 100
    assert episode["max_hard_violation"] == 0.0
    assert result["summary"]["episodes"] == 1


def test_training_runs_torch_on_one_thread_unless_told_and_says_so():
    import torch

    from cerg_gym.errors import ConfigError
    from cerg_gym.training.learning.train import set_torch_threads

    before = torch.get_num_threads()
    try:
        chosen, note = set_torch_threads(None)
        assert chosen == 1 and torch.get_num_threads() == 1 and "torch threads: 1" in note
        chosen, note = set_torch_threads(2)
        assert chosen == 2 and torch.get_num_threads() == 2 and "--torch-threads" in note
        for bad in (0, -1, 1.5, True):
            with pytest.raises(ConfigError, match="torch threads"):
                set_torch_threads(bad)
    finally:
        torch.set_num_threads(before)


@pytest.mark.slow  # a PPO run and the CLI: make test-slow
def test_a_model_trained_from_python_is_evaluated_by_the_command_line(tmp_path):
    """cerg_gym.make's defaults are the env cerg-gym train and evaluate build: a model moves between them."""
    from stable_baselines3 import PPO

    import cerg_gym
    from cerg_gym.training import cli

    env = cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg")  # the one recipe, its RL defaults
    assert env.action_space.low.min() == -1.0 and env.action_space.high.max() == 1.0
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, verbose=0)
    model.learn(64)
    path = tmp_path / "from_python.zip"
    model.save(path)
    out = tmp_path / "evaluation.json"
    code = cli.main(["evaluate", "--model", str(path), "--env", "cerg_gym/PandaWallSlide-v0", "--episodes", "1",
                     "--out", str(out)])
    assert code == 0
    result = json.loads(out.read_text())
    assert result["summary"]["episodes"] == 1 and result["episodes"][0]["length"] == 1000
    assert result["episodes"][0]["max_hard_violation"] == 0.0


@pytest.mark.slow  # 8 s (a video): make test-slow
def test_evaluate_films_its_first_episode(tmp_path):
    import imageio.v2 as imageio

    video = tmp_path / "push.mp4"
    result = evaluate("cerg_gym/PandaPush-v0", filter="cerg", policy="scripted", episodes=2, max_steps=40,
                      video=video)
    assert result["config"]["video"] == str(video) and len(result["episodes"]) == 2
    frames = imageio.mimread(video, memtest=False)
    assert len(frames) == 41  # the reset and every step of the first episode
    assert frames[0].ndim == 3 and frames[0].shape[2] == 3 and frames[0].std() > 0  # a picture, not a blank
