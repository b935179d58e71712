"""``--ray``: the fuzz campaign, the adversary and the report's runs as Ray tasks on a local Ray with 2 CPUs
compute what they compute in one process."""

from __future__ import annotations

import pytest

from cerg_gym.training.campaigns.attack.campaign import run_attack
from cerg_gym.training.campaigns.attack.settings import AttackConfig
from cerg_gym.training.distributed import RayPool
from cerg_gym.training.campaigns.fuzz.campaign import run_fuzz
from cerg_gym.training.report.suite import Run, run_suite

pytestmark = pytest.mark.slow  # campaigns and the report on a local Ray: `make test-slow`, which CI runs

RR = "cerg_gym/TwoLinkWall-v0"


def _timeless(rows: list[dict]) -> list[dict]:
    return [{key: value for key, value in row.items() if "second" not in key} for row in rows]


def test_the_fuzz_campaign_on_ray_is_the_campaign(local_ray):
    kwargs = dict(episodes=4, seed=3, tasks=[RR], max_steps=60, progress=None)
    here, on_ray = run_fuzz(**kwargs), run_fuzz(**kwargs, use_ray=True)
    assert on_ray["config"]["ray"] is True and len(on_ray["episodes"]) == 4
    assert _timeless(on_ray["episodes"]) == _timeless(here["episodes"])


def test_the_adversary_on_ray_is_the_adversary(local_ray):
    kwargs = dict(tasks=[RR], budget=12, seed=2, objectives=["hard"], kinds=["switch"], progress=None,
                  config=AttackConfig(steps=60, max_prefix=30, max_delay=10))
    here, on_ray = run_attack(**kwargs), run_attack(**kwargs, use_ray=True)
    assert len(on_ray["episodes"]) == 12
    assert _timeless(on_ray["episodes"]) == _timeless(here["episodes"])


def test_the_report_runs_on_ray_as_in_one_process(local_ray):
    runs = [Run("push_erg", "Pushing", "ERG", "cerg_gym/PandaPush-v0", "erg", starts=("nominal",))]
    here = run_suite(runs, 1, lambda message: None)
    with RayPool() as pool:  # Ray is running: the pool joins it and leaves it running
        on_ray = run_suite(runs, 1, lambda message: None, pool)
    assert on_ray["push_erg"]["nominal"]["episodes"] == here["push_erg"]["nominal"]["episodes"]
    assert local_ray.is_initialized()
