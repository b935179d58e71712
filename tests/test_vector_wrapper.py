"""The batched vector wrapper filters exactly like one CERGWrapper per sub-env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cerg_gym
from cerg_gym.vector import CERGVectorWrapper


def _bare():
    return gym.make("cerg_gym/PandaWallSlide-v0")


@pytest.mark.parametrize("kind", ["sync", "async"])
def test_batched_vector_filtering_matches_one_wrapper_per_env(kind):
    rng = np.random.default_rng(3)
    vector_class = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    vector = CERGVectorWrapper(vector_class([_bare, _bare]), nthread=2)
    singles = [cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg", observe_reference=False, normalize_actions=False) for _ in range(2)]
    vector.reset(seed=[5, 6])
    for env, seed in zip(singles, (5, 6)):
        env.reset(seed=seed)
    low, high = singles[0].action_space.low, singles[0].action_space.high
    for _ in range(15):
        actions = rng.uniform(low, high, size=(2, 7))
        _, _, _, _, info = vector.step(actions)
        for i, env in enumerate(singles):
            _, _, _, _, single = env.step(actions[i])
            np.testing.assert_array_equal(info["cerg"]["v"][i], single["cerg"]["v"])
            assert single["safety"]["hard_violation"] == 0.0
            # the same info["cerg"] record as the single wrapper's, row by row
            assert set(info["cerg"]) == set(single["cerg"])
            for key in ("delta", "binding", "contact_energy_limit", "recovering"):
                assert info["cerg"][key][i] == single["cerg"][key]
        assert np.all(info["safety"]["hard_violation"] == 0.0)
    vector.close()


@pytest.mark.slow  # 5 s: make test-slow
def test_the_vector_wrapper_observes_the_reference_and_holds_a_nonfinite_row():
    from cerg_gym.errors import InputError

    vector = CERGVectorWrapper(gym.vector.SyncVectorEnv([_bare, _bare]), nthread=1, nonfinite="hold",
                               observe_reference=True)
    single = cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg", normalize_actions=False)
    assert vector.single_observation_space == single.observation_space
    assert vector.observation_space.shape == (2, *single.observation_space.shape)
    obs, _ = vector.reset(seed=[1, 2])
    assert obs.shape == vector.observation_space.shape and vector.observation_space.contains(obs)
    references = np.array(vector.env.get_attr("applied_reference"))
    np.testing.assert_array_equal(obs[:, -7:], references)
    target = np.array(vector.env.get_attr("task_reference"))
    obs, _, _, _, info = vector.step(target)
    before = info["cerg"]["v"].copy()
    np.testing.assert_array_equal(obs[:, -7:], before)  # the v the plants tracked this step
    actions = target.copy()
    actions[1, 3] = np.nan
    obs, _, _, _, info = vector.step(actions)
    assert info["cerg"]["nonfinite_action"].tolist() == [False, True]
    np.testing.assert_array_equal(info["cerg"]["v"][1], before[1])  # the held row keeps its certified v
    assert not np.array_equal(info["cerg"]["v"][0], before[0])  # the other moves on
    vector.close()

    strict = CERGVectorWrapper(gym.vector.SyncVectorEnv([_bare, _bare]), nthread=1)
    strict.reset(seed=[1, 2])
    with pytest.raises(InputError, match=r"sub-envs \[1\]"):
        strict.step(actions)
    strict.close()


@pytest.mark.slow  # 6 s: make test-slow
def test_the_vector_wrapper_takes_e_max_and_a_sensor_as_the_single_one_does():
    from cerg_gym.errors import ConfigError
    from cerg_gym.sensing import NoisyDelayedSensor

    sensor = NoisyDelayedSensor(noise_q=0.002, noise_qd=0.02, delay_ticks=1, seed=4)
    vector = CERGVectorWrapper(gym.vector.SyncVectorEnv([_bare, _bare]), nthread=1, E_max=0.4, sensor=sensor)
    singles = [cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg", observe_reference=False,
                             normalize_actions=False, wrapper_kwargs={"sensor": NoisyDelayedSensor(0.002, 0.02, 1, 4)},
                             E_max=0.4) for _ in range(2)]
    assert vector.governor.config.E_max == singles[0].governor.config.E_max == 0.4
    vector.reset(seed=[5, 6])
    for env, seed in zip(singles, (5, 6)):
        env.reset(seed=seed)
    target = np.array(vector.env.get_attr("task_reference"))
    for _ in range(10):
        _, _, _, _, info = vector.step(target)
        for i, env in enumerate(singles):
            _, _, _, _, single = env.step(target[i])
            np.testing.assert_array_equal(info["cerg"]["v"][i], single["cerg"]["v"])
            assert info["safety"]["energy_limit"][i] == single["safety"]["energy_limit"] == 0.4  # measured alike
    vector.close()
    with pytest.raises(ConfigError, match="one per sub-env"):
        CERGVectorWrapper(gym.vector.SyncVectorEnv([_bare, _bare]), sensor=[sensor])
