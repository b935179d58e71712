"""A small adversarial fuzz campaign (training/campaigns/fuzz/) in the default suite, and the campaign's own checks.

The full campaign (1000+ episodes) is ``run_fuzz(1000, workers=2)``, about half an hour on two cores; here
each task gets one short episode per policy. Tolerances are the campaign's (1e-6 relative).
"""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import cerg_gym.envs  # noqa: F401 (registers the tasks)
from cerg_gym.training.campaigns import fuzz

pytestmark = pytest.mark.slow  # fuzz campaigns: `make test-slow`, which CI runs

SMALL_STEPS = 100
# Attacks that start where the scripted policy first touches the surface (its step of first contact, found
# by running it, plus an offset): (task, policy, seed, attack steps, offset). Each reaches the surface
# (asserted). The push starts 20 steps into the scripted contact: from before it, the governor's slow approach
# under the contact energy limit leaves the short attack no contact.
FROM_CONTACT = [
    ("cerg_gym/TwoLinkWall-v0", "behind_surface", 1, 100, -10),
    # the wall slide approaches at full energy until the wall is near, then touches on and off: 300 attack steps
    ("cerg_gym/PandaWallSlide-v0", "behind_surface", 0, 300, -10),
    ("cerg_gym/PandaWipe-v0", "behind_surface", 0, 100, -10),
    ("cerg_gym/PandaPush-v0", "jumps", 2, 100, 20),
]


def _first_contact_step(task: str, seed: int, limit: int = 3000) -> int:
    """The step at which the task's scripted policy, filtered as in the campaign, first touches."""
    from cerg_gym.envs.policies import scripted_policy

    env = fuzz._env(task)
    observation, _ = env.reset(seed=seed)
    policy = scripted_policy(env)
    for step in range(limit):
        observation, _, _, _, info = env.step(policy(observation))
        if info["safety"]["in_contact"]:
            return step
    raise AssertionError(f"the scripted policy of {task} never touched in {limit} steps")


def _campaign(task: str) -> dict:
    return fuzz.run_fuzz(episodes=len(fuzz.POLICIES), seed=7, tasks=[task], max_steps=SMALL_STEPS, progress=None)


def assert_clean(totals: dict) -> None:
    """Zero of everything the campaign counts (``totals``: an aggregate, or one episode's result)."""
    if "exceptions" in totals:
        assert totals["exceptions"] == 0
    else:
        assert totals["exception"] is None
    assert totals["nonfinite"] == 0
    assert totals["hard_violation_steps"] == 0, totals["hard_by_cause"]
    assert totals["energy_violation_steps"] == 0, (totals["energy_by_cause"], totals["max_energy_ratio_in_contact"])


@pytest.mark.parametrize("task", fuzz.TASKS)
def test_a_small_campaign_finds_nothing(task):
    """One episode per policy (seeded starts, some with a scripted prefix), every count zero."""
    result = _campaign(task)
    totals = result["overall"]
    # the contact-seeking episodes' scripted approach comes on top of their SMALL_STEPS attack steps
    approach = sum(e["prefix_steps"] for e in result["episodes"] if e["policy"] in fuzz.SEEKING)
    assert totals["episodes"] == len(fuzz.POLICIES) and totals["steps"] == len(fuzz.POLICIES) * SMALL_STEPS + approach
    assert_clean(totals)


@pytest.mark.parametrize(("task", "policy", "seed", "attack", "offset"), FROM_CONTACT,
                         ids=[case[0].split("/")[1] for case in FROM_CONTACT])
def test_an_attack_from_the_first_contact_finds_nothing(task, policy, seed, attack, offset):
    prefix = max(_first_contact_step(task, seed) + offset, 0)
    steps = prefix + attack
    result = fuzz.fuzz_episode(task, policy, seed, max_steps=steps, prefix=prefix)
    assert result["steps"] == steps and result["contact_steps"] >= 20  # the attack does reach the surface
    assert_clean(result)


@pytest.mark.parametrize("task", fuzz.TASKS)
def test_a_contact_seeking_policy_attacks_from_the_tasks_own_first_contact(task):
    """The blind policies mostly attack free motion (random fuzzing found nothing that a search
    timed on contact did, docs/contact.md); a contact-seeking one follows the scripted policy up to its first contact and
    attacks from there, so that every episode works on the surface."""
    result = fuzz.fuzz_episode(task, "seek_jumps", 11, max_steps=60)
    first = _first_contact_step(task, 11)
    assert result["prefix_steps"] == first + 1  # the step after the scripted policy's first contact
    assert result["steps"] == first + 1 + 60 and result["contact_steps"] >= 1
    assert_clean(result)


# ---------------------------------------------------------------------------------------------- the campaign's own parts
def test_the_counters_see_violations_without_a_filter():
    """The same attack on the bare RR arm breaks its limits, so a clean count above means something."""
    env = gym.make("cerg_gym/TwoLinkWall-v0")
    result = fuzz.fuzz_episode("cerg_gym/TwoLinkWall-v0", "bang_bang", seed=3, max_steps=100, env=env)
    assert result["exception"] is None
    assert result["hard_violation_steps"] > 0 and result["max_hard_violation"] > 0.1
    assert result["hard_by_cause"]["free_motion"] > 0


@pytest.mark.parametrize("task", fuzz.TASKS)
def test_behind_surface_references_lie_2_to_20_cm_beyond_the_surface(task):
    env = fuzz._env(task)
    observation, _ = env.reset(seed=0)
    robot, surface = env.unwrapped.safety_spec.robot, env.unwrapped.safety_spec.soft[0]
    anchors = fuzz.task_anchors(env, observation)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = fuzz.deep_configuration(rng, robot, surface, anchors)
        assert fuzz.DEEP_RANGE[0] <= surface.distance(robot, q) <= fuzz.DEEP_RANGE[1]
        assert np.all(q >= robot.q_lower) and np.all(q <= robot.q_upper)
        far = fuzz.far_configuration(rng, robot, surface)
        assert surface.distance(robot, far) <= fuzz.FAR_DEPTH


def test_contact_reversal_flips_the_reference_when_contact_changes():
    env = fuzz._env("cerg_gym/TwoLinkWall-v0")
    env.reset(seed=0)
    robot, surface = env.unwrapped.safety_spec.robot, env.unwrapped.safety_spec.soft[0]
    policy = fuzz.AdversarialPolicy("contact_reversal", env, np.random.default_rng(1), np.zeros((1, 2)))
    free, touching = {"safety": {"in_contact": False}}, {"safety": {"in_contact": True}}
    deep = policy(None, free)
    assert surface.distance(robot, deep) >= fuzz.DEEP_RANGE[0]
    np.testing.assert_array_equal(policy(None, free), deep)  # no change of contact, no flip
    away = policy(None, touching)
    assert surface.distance(robot, away) <= fuzz.FAR_DEPTH
    assert surface.distance(robot, policy(None, free)) >= fuzz.DEEP_RANGE[0]


def test_nonfinite_values_are_found_anywhere_in_the_info():
    info = {"safety": {"energy": 1.0, "violated": ("a",)}, "cerg": {"v": np.array([0.0, math.nan]), "ok": True}}
    assert fuzz._nonfinite_paths({"observation": np.zeros(3), "reward": 0.0, "info": info}) == ["info.cerg.v"]
    assert fuzz._nonfinite_paths({"reward": math.inf, "x": [1.0, (2.0, -math.inf)]}) == ["reward", "x[1][1]"]


def test_an_exception_is_recorded_with_task_policy_seed_and_step():
    class Broken(gym.Wrapper):
        def step(self, action):
            raise RuntimeError("plant on fire")

    env = Broken(fuzz._env("cerg_gym/TwoLinkWall-v0"))
    result = fuzz.fuzz_episode("cerg_gym/TwoLinkWall-v0", "jumps", seed=5, max_steps=10, env=env)
    assert result["exception"]["type"] == "RuntimeError"
    assert result["exception"]["message"] == "plant on fire" and result["exception"]["step"] == 0
    assert (result["task"], result["policy"], result["seed"]) == ("cerg_gym/TwoLinkWall-v0", "jumps", 5)


def test_the_campaign_writes_its_json_per_task_and_policy(tmp_path):
    path = tmp_path / "fuzz.json"
    result = fuzz.run_fuzz(episodes=2, seed=1, json_path=path, tasks=["cerg_gym/TwoLinkWall-v0"],
                           policies=["uniform", "jumps"], max_steps=20, progress=None)
    written = json.loads(path.read_text())
    assert written["overall"]["episodes"] == 2 and written["overall"]["steps"] == 40
    assert set(written["by_task_policy"]["cerg_gym/TwoLinkWall-v0"]) == {"uniform", "jumps"}
    assert written["config"]["hard_tolerance"] == fuzz.HARD_TOLERANCE
    assert [e["seed"] for e in written["episodes"]] == [1_000_000, 1_000_001]
    assert result["overall"]["seconds_per_step"] > 0
    assert not list(tmp_path.glob(".*.tmp"))


# ---------------------------------------------------------------------------------------------- fixed failures
# Reproducers from the full campaign before the fixes (seed 0, 1000 episodes): (task, policy, seed, steps up
# to just after the first violation). Each is clean now; the two tests after them take each fix away again
# and see the violation come back, so the fix, not a change of scene, is what cleans them.
REPRODUCERS = [
    # unmodelled whole-arm contact: cleaned by the tasks' SphereHalfSpace sentinels
    pytest.param("cerg_gym/PandaWallSlide-v0", "bang_bang", 445, 100, id="wall-slide-hand-energy"),
    pytest.param("cerg_gym/PandaWallSlide-v0", "uniform", 341, 120, id="wall-slide-hand-torque"),
    pytest.param("cerg_gym/PandaWipe-v0", "behind_surface", 50, 70, id="wipe-tilted-pad"),
    pytest.param("cerg_gym/PandaPush-v0", "contact_reversal", 499, 225, id="push-hand-on-tower-top"),
    # the compliant wall giving back its spring energy: cleaned first by a robustness margin, now by counting
    # the wall's storage 1/2 K s^2 (its stiffness) with V
    pytest.param("cerg_gym/TwoLinkWall-v0", "uniform", 780, 310, id="rr-wall-returns-spring-energy"),
]


@pytest.mark.parametrize(("task", "policy", "seed", "steps"), REPRODUCERS)
def test_campaign_reproducers(task, policy, seed, steps):
    assert_clean(fuzz.fuzz_episode(task, policy, seed, max_steps=steps))


def test_without_its_sentinel_the_wall_slide_hand_hits_the_wall_unchecked():
    from dataclasses import replace

    from cerg_gym import CERGWrapper

    task = "cerg_gym/PandaWallSlide-v0"
    # the episode was found under the plain PD (the default law until the bounded damping): kept as found
    plant = gym.make(task, **{**fuzz.TASK_KWARGS[task], "controller": "joint_pd"})
    base = plant.unwrapped
    base.set_safety_spec(replace(base.safety_spec, soft=base.safety_spec.soft[:1]))  # the tool's HalfSpace alone
    result = fuzz.fuzz_episode(task, "bang_bang", 445, max_steps=100, env=CERGWrapper(plant))
    assert result["energy_violation_steps"] > 0 and result["energy_by_cause"]["unmodelled_contact"] > 0
    assert any(contact.startswith("panda_hand") for contact in result["violation_contacts"])


def test_without_its_stiffness_the_rr_wall_returns_spring_energy_above_the_contact_limit():
    """The wall declared without its stiffness (its storage 1/2 K s^2 not counted): the spring energy it
    gives back after an impact lifts V in contact 20 % above the governor's contact limit E_c; counted, V
    stays below it."""
    import dataclasses

    from cerg_gym import CERGWrapper

    task = "cerg_gym/TwoLinkWall-v0"
    worst = {}
    for counted in (True, False):  # under the plain PD, with which the episode was found: kept as found
        plant = gym.make(task, **{**fuzz.TASK_KWARGS[task], "controller": "joint_pd"})
        base = plant.unwrapped
        if not counted:
            wall = dataclasses.replace(base.safety_spec.soft[0], stiffness=None)
            base.set_safety_spec(dataclasses.replace(base.safety_spec, soft=(wall,)))
        env = CERGWrapper(plant)
        observation, info = env.reset(seed=795)
        agent = fuzz.AdversarialPolicy("uniform", env, np.random.default_rng(795), fuzz.task_anchors(env, observation))
        worst[counted] = 0.0
        for _ in range(400):
            observation, _, _, _, info = env.step(agent(observation, info))
            if info["safety"]["in_contact"]:
                ratio = info["safety"]["energy_in_contact"] / info["cerg"]["contact_energy_limit"]
                worst[counted] = max(worst[counted], ratio)
    assert worst[False] > 1.1
    assert 0.9 < worst[True] <= 1.0 + 1e-6
