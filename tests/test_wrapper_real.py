"""The wrapper on real tasks: random references stay safe, and it runs in both kinds of vector env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cerg_gym
from cerg_gym.training.learning.train import EnvFactory

ENERGY_TOLERANCE = 1e-6  # relative; see tests/test_two_link_experiment.py


def random_reference_episode(env, rng, steps, hold):
    """Uniform random references over the joint range, each held for ``hold`` steps."""
    env.reset(seed=int(rng.integers(1 << 30)))
    worst_hard, worst_ratio, contact = 0.0, 0.0, 0
    for k in range(steps):
        if k % hold == 0:
            reference = rng.uniform(env.action_space.low, env.action_space.high)
        _, _, terminated, truncated, info = env.step(reference)
        safety = info["safety"]
        worst_hard = max(worst_hard, safety["hard_violation"])
        if safety["in_contact"]:
            contact += 1
            worst_ratio = max(worst_ratio, safety["energy_in_contact"] / safety["energy_limit"])
        if terminated or truncated:
            break
    return worst_hard, worst_ratio, contact


@pytest.mark.parametrize("controller", ["joint"])
def test_random_references_keep_the_two_link_arm_safe(controller):
    rng = np.random.default_rng(7)
    env = cerg_gym.make("cerg_gym/TwoLinkWall-v0", filter="cerg", observe_reference=False, normalize_actions=False, controller=controller)
    # references uniform over [-pi, pi]^2 put the tool beyond the wall about a third of the time
    results = [random_reference_episode(env, rng, steps=200, hold=50) for _ in range(3)]
    assert max(r[0] for r in results) == 0.0
    assert max(r[1] for r in results) <= 1.0 + ENERGY_TOLERANCE
    unfiltered = gym.make("cerg_gym/TwoLinkWall-v0", controller=controller)
    rng = np.random.default_rng(7)
    worst = max(_unfiltered(unfiltered, rng) for _ in range(3))
    assert worst > 0.0  # the same references without the filter do break a limit: the test can fail


def _unfiltered(env, rng):
    env.reset(seed=int(rng.integers(1 << 30)))
    worst = 0.0
    for k in range(200):
        if k % 50 == 0:
            reference = rng.uniform(env.action_space.low, env.action_space.high)
        _, _, _, _, info = env.step(reference)
        worst = max(worst, info["safety"]["hard_violation"])
    return worst


def _check_vector_infos(infos, n):
    assert infos["safety"]["hard_violation"].shape == (n,)
    assert np.all(infos["safety"]["hard_violation"] == 0.0)
    assert infos["cerg"]["v"].shape == (n, 2)


@pytest.mark.parametrize("kind", ["sync", "async"])
def test_gymnasium_vector_envs_with_two_workers(kind):
    factories = [EnvFactory("cerg_gym/TwoLinkWall-v0", "cerg", seed=i, observe_reference=True) for i in range(2)]
    vector = (gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv)(factories)
    obs, infos = vector.reset(seed=3)
    assert obs.shape == (2, 10)  # 8 task observations + v
    for _ in range(5):
        obs, rewards, terminated, truncated, infos = vector.step(np.zeros((2, 2)))
    assert np.all(np.isfinite(obs)) and rewards.shape == (2,)
    _check_vector_infos(infos, 2)
    vector.close()


@pytest.mark.parametrize("kind", ["dummy", pytest.param("subproc", marks=pytest.mark.slow)])  # 2 processes: make test-slow
def test_sb3_vector_envs_with_two_workers(kind):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    factories = [EnvFactory("cerg_gym/TwoLinkWall-v0", "cerg", seed=i) for i in range(2)]
    vector = (DummyVecEnv if kind == "dummy" else SubprocVecEnv)(factories)
    obs = vector.reset()
    for _ in range(5):
        obs, rewards, dones, infos = vector.step(np.zeros((2, 2)))
    assert obs.shape == (2, 10) and np.all(np.isfinite(obs))
    assert all(info["safety"]["hard_violation"] == 0.0 for info in infos)
    assert all(info["cerg"]["feasible"] for info in infos)
    vector.close()


def test_an_e_max_given_to_the_wrapper_is_the_one_the_env_measures_against():
    """E_max has one owner, the env's spec: the wrapper's own limit becomes the env's (and stays), so
    info["safety"] (and the cost) measure against the limit the governor enforces; the plant is untouched (a
    native plant switched off stays off), and a wrapper without a limit of its own takes the env's."""
    env = gym.make("cerg_gym/PandaWallSlide-v0")
    base = env.unwrapped
    task_limit = base.safety_spec.E_max
    base.native_plant = False
    wrapped = cerg_gym.CERGWrapper(env, E_max=0.25 * task_limit)
    assert wrapped.governor.config.E_max == base.safety_spec.E_max == 0.25 * task_limit
    assert not base.native_plant
    _, info = wrapped.reset(seed=0)
    _, _, _, _, info = wrapped.step(info["cerg"]["v"])
    assert info["safety"]["energy_limit"] == 0.25 * task_limit
    assert cerg_gym.CERGWrapper(env).governor.config.E_max == 0.25 * task_limit  # the env's limit now
    fresh = gym.make("cerg_gym/PandaWallSlide-v0")
    assert cerg_gym.CERGWrapper(fresh).governor.config.E_max == fresh.unwrapped.safety_spec.E_max == task_limit


def test_the_mismatch_campaigns_energy_margin_is_the_governors_alone():
    """The campaign's "E" margin keeps a reserve in the governor while the env still measures against the
    task's own limit (its docstring's promise), not the reduced one."""
    from cerg_gym.training.campaigns.mismatch import Margin, governed

    env = gym.make("cerg_gym/TwoLinkWall-v0")
    task_limit = env.unwrapped.safety_spec.E_max
    wrapped = governed(env, Margin("E10%", energy=0.10))
    assert wrapped.governor.config.E_max == task_limit * 0.9
    assert env.unwrapped.safety_spec.E_max == task_limit
