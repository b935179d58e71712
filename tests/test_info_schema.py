"""One definition per info record: what the envs, the filter, its vector form and an episode fold
report is exactly the record in ``cerg_gym.info``, and a bad action gets one error wherever it enters."""

from __future__ import annotations

import typing

import gymnasium as gym
import numpy as np
import pytest

import cerg_gym
from cerg_gym import InputError
from cerg_gym.info import SAFETY_FOLD, CergInfo, EpisodeSafetyInfo, SafetyInfo
from cerg_gym.metrics import episode_summary
from cerg_gym.vector import CERGVectorWrapper

RR = "cerg_gym/TwoLinkWall-v0"
PYTHON_TYPES = {float: (float,), bool: (bool,), int: (int,), str: (str,), np.ndarray: (np.ndarray,)}


def _check_record(record: dict, schema: type) -> None:
    hints = typing.get_type_hints(schema)
    assert set(record) == set(hints), set(record) ^ set(hints)
    for key, hint in hints.items():
        origin = typing.get_origin(hint) or hint
        assert isinstance(record[key], PYTHON_TYPES.get(origin, (origin,))), (key, type(record[key]), hint)


@pytest.mark.parametrize("filter", ["none", "cerg"])
def test_every_step_reports_the_defined_records(filter):
    env = cerg_gym.make(RR, filter=filter, wrapper_kwargs=None if filter == "none" else {"ticks_per_action": 3})
    _, info = env.reset(seed=0)
    records = [info]
    for _ in range(5):
        *_, info = env.step(env.action_space.sample())
        records.append(info)
    for info in records:
        _check_record(info["safety"], SafetyInfo)
        if filter == "cerg":
            _check_record(info["cerg"], CergInfo)
    _check_record(episode_summary(r["safety"] for r in records), EpisodeSafetyInfo)
    env.close()


def test_the_fold_of_ticks_covers_every_safety_field():
    assert set(SAFETY_FOLD) == set(SafetyInfo.__annotations__)
    assert set(SAFETY_FOLD.values()) <= {"max", "any", "union", "last"}


def test_the_vector_filter_stacks_the_same_cerg_record():
    vector = CERGVectorWrapper(gym.vector.SyncVectorEnv([lambda: gym.make(RR)] * 2))
    vector.reset(seed=[0, 1])
    *_, info = vector.step(np.zeros((2, 2)))
    assert set(info["cerg"]) == set(CergInfo.__annotations__)
    assert all(len(column) == 2 for column in info["cerg"].values())
    vector.close()


def test_a_bad_action_gets_one_error_wherever_it_enters():
    bare, filtered = cerg_gym.make(RR, filter="none"), cerg_gym.make(RR)
    vector = CERGVectorWrapper(gym.vector.SyncVectorEnv([lambda: gym.make(RR)]))
    for env in (bare, filtered, vector):
        env.reset(seed=0)
    messages = []
    for env, action in ((bare, np.array(["a", "b"])), (filtered, np.array(["a", "b"])), (vector, np.array([["a", "b"]]))):
        with pytest.raises(InputError) as raised:
            env.step(action)
        messages.append(str(raised.value).split(":")[0])
    assert messages == ["action must be real numbers, got dtype <U1"] * 3
    with pytest.raises(InputError, match=r"action must be a joint reference of shape \(1, 2\), got shape \(2,\)"):
        vector.step(np.zeros(2))
    for env in (bare, filtered, vector):
        env.close()


@pytest.mark.parametrize("filter", ["none", "cerg"])
def test_observe_reference_appends_what_the_plant_tracked(filter):
    env = cerg_gym.make(RR, filter=filter, observe_reference=True)
    inner = env.unwrapped.observation_space.shape[0]
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[inner:], env.unwrapped.measured_state()[0], rtol=0, atol=1e-6)  # v starts at q
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
        np.testing.assert_array_equal(obs[inner:], env.unwrapped.applied_reference.astype(obs.dtype))
    env.close()


@pytest.mark.parametrize("filter", ["none", "cerg"])
def test_the_cost_is_at_the_top_of_info_as_safe_rl_code_reads_it(filter):
    """Safety-Gymnasium's convention: ``info["cost"]``, per step, the same number as ``info["safety"]["cost"]``
    (1 on any violation); unfiltered, the RR arm driven into its wall costs."""
    env = cerg_gym.make(RR, filter=filter, observe_reference=False, normalize_actions=False)
    _, info = env.reset(seed=0)
    assert info["cost"] == info["safety"]["cost"] == 0.0
    costs = []
    for _ in range(300):
        *_, info = env.step(env.unwrapped.task_reference)
        assert info["cost"] == info["safety"]["cost"]
        costs.append(info["cost"])
    assert (max(costs) == 1.0) == (filter == "none")
    vector = CERGVectorWrapper(gym.vector.SyncVectorEnv([lambda: gym.make(RR)] * 2))
    vector.reset(seed=0)
    *_, info = vector.step(np.stack([env.unwrapped.task_reference] * 2))
    np.testing.assert_array_equal(info["cost"], info["safety"]["cost"])
