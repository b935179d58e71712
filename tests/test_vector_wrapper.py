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
    singles = [cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg") for _ in range(2)]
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
