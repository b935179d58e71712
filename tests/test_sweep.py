"""``cerg-gym sweep`` on a local Ray with 2 CPUs: a tiny grid end to end, resumed, a trial whose worker dies
retried, a trial that keeps failing recorded as failed."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from cerg_gym.errors import ConfigError
from cerg_gym.training.learning.sweep import Trial, grid, run_sweep

pytestmark = pytest.mark.slow  # training sweeps on a local Ray: `make test-slow`, which CI runs


def test_a_tiny_grid_trains_every_trial_and_resumes(local_ray, tmp_path):
    trials = grid(["cerg_gym/TwoLinkWall-v0"], ["cerg", "ppo-lagrangian"], [0], "ppo", 128)
    lines: list[str] = []
    record = run_sweep(trials, tmp_path, say=lines.append)
    assert [t["status"] for t in record["trials"]] == ["done", "done"]
    written = json.loads((tmp_path / "sweep.json").read_text())
    assert written["trials"] == record["trials"]
    for entry in record["trials"]:
        summary = json.loads((tmp_path / os.path.basename(entry["run_dir"]) / "summary.json").read_text())
        assert summary["timesteps"] >= 128 and "train_seconds" in summary
    assert "lagrangian" in json.loads((tmp_path / "TwoLinkWall-v0-none-ppo-lagrangian-seed0" / "summary.json").read_text())
    assert any(line.startswith("[2/2]") for line in lines)
    again = run_sweep(trials, tmp_path, say=lines.append)  # resumed: nothing left to run
    assert [t["status"] for t in again["trials"]] == ["done (earlier)", "done (earlier)"]
    assert lines[-1].endswith("0 to run on a local Ray")

    from cerg_gym.training.learning.benchmark import write_benchmark

    text = write_benchmark(tmp_path).read_text()  # the sweep's benchmark, from its folder
    table = json.loads((tmp_path / "benchmark.json").read_text())["table"]
    for entry in record["trials"]:
        cell = table[f"{entry['task']}|{entry['method']}"]
        summary = json.loads((tmp_path / os.path.basename(entry["run_dir"]) / "summary.json").read_text())
        assert cell["hard_violation_steps"]["total"] == summary["hard_violation_steps"]
        assert cell["seeds"] == [0] and f"| TwoLinkWall-v0 | {entry['method']} | 1 |" in text
    assert (tmp_path / "TwoLinkWall-v0_learning.png").stat().st_size > 0


def test_a_dead_worker_is_retried_once_and_a_failing_trial_is_recorded(local_ray, tmp_path):
    def dies_once(trial, out, cost_budget, cost_penalty):
        flag = os.path.join(out, f"died-{trial['seed']}")
        if trial["seed"] == 0 and not os.path.exists(flag):
            open(flag, "w").close()
            os._exit(1)  # the worker process dies mid-trial, as a killed or crashed one would
        if trial["seed"] == 1:
            raise RuntimeError("this trial always fails")
        return {"timesteps": trial["steps"], "hard_violation_steps": 0, "contact_steps_over_limit": 0}

    trials = [Trial("cerg_gym/TwoLinkWall-v0", "cerg", 0, "ppo", 64), Trial("cerg_gym/TwoLinkWall-v0", "cerg", 1, "ppo", 64)]
    record = run_sweep(trials, tmp_path, trial_fn=dies_once, say=lambda line: None)
    first, second = record["trials"]
    assert first["status"] == "done" and first["attempts"] == 2
    assert second["status"] == "failed" and second["attempts"] == 2 and "always fails" in second["error"]


def test_a_bad_grid_is_refused():
    with pytest.raises(ConfigError, match="methods must be among"):
        grid(["cerg_gym/TwoLinkWall-v0"], ["cerg", "magic"], [0], "ppo", 10)
    with pytest.raises(ConfigError, match="needs tasks"):
        grid([], ["cerg"], [0], "ppo", 10)


def test_the_iqm_is_rliables_trimmed_mean():
    from cerg_gym.training.learning.benchmark import bootstrap_interval, iqm

    assert iqm([1.0, 2.0, 3.0, 4.0]) == 2.5
    assert iqm([0.0, 0.0, 0.0, 100.0]) == 0.0  # one outlying seed of four is cut
    assert iqm([1.0, 2.0, 30.0]) == 11.0  # three seeds: nothing is cut
    low, high = bootstrap_interval([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0], np.random.default_rng(0))
    assert 1.0 <= low < iqm(range(1, 9)) < high <= 8.0
