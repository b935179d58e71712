"""BatchGovernor: one call filters many envs' states, with exactly the results of independent governors."""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest

from cerg_gym import GovernorConfig
from cerg_gym.batch import BatchGovernor
from cerg_gym.errors import ConfigError, InputError
from cerg_gym.governor import Governor
from cerg_gym.wrapper import load_env_plugins

MEMBERS = 5


@pytest.fixture(scope="module")
def wall_spec():
    load_env_plugins()
    env = gym.make("cerg_gym/PandaWallSlide-v0")
    env.reset(seed=0)
    yield env.unwrapped.safety_spec, env.unwrapped.measured_state()
    env.close()


def _assert_same(batch_result, single_result):
    np.testing.assert_array_equal(batch_result.v, single_result.v)
    assert batch_result.feasible == single_result.feasible and batch_result.held == single_result.held
    assert batch_result.correction == single_result.correction and batch_result.clipped == single_result.clipped
    a, b = batch_result.evaluation, single_result.evaluation
    assert (a.delta, a.delta_hard, a.delta_soft, a.delta_energy, a.binding, a.energy) == (
        b.delta, b.delta_hard, b.delta_soft, b.delta_energy, b.binding, b.energy
    )


@pytest.mark.parametrize("nthread", [2, 0])
def test_a_batch_filters_exactly_as_independent_governors(wall_spec, nthread):
    """Five arms from different states towards different references, each 'plant' following its own
    certified prediction with speed kicks that make some candidates fail, so that halvings and holds
    (the second batch) occur. Every result is bit for bit the independent governor's."""
    spec, (q0, _) = wall_spec
    config = spec.governor_config(E_max=0.2)
    robot = spec.robot
    batch = BatchGovernor.from_spec(spec, MEMBERS, E_max=0.2, nthread=nthread)
    singles = [Governor(robot, spec.law, spec.hard, spec.soft, config) for _ in range(MEMBERS)]
    rng = np.random.default_rng(7)
    qs = q0 + rng.uniform(-0.2, 0.2, (MEMBERS, robot.n))
    qds = np.zeros_like(qs)
    targets = np.clip(qs + rng.uniform(-1.0, 1.0, qs.shape), robot.q_lower, robot.q_upper)
    for evaluation, single, q in zip(batch.reset(qs, qds), singles, qs):
        assert evaluation.delta == single.reset(q, np.zeros(robot.n)).delta
    ticks = round(config.dt / config.prediction_dt)
    seen_held = 0
    for tick in range(30):
        results = batch.step(qs, qds, targets)
        for i, (result, single) in enumerate(zip(results, singles)):
            expected = single.step(qs[i], qds[i], targets[i])
            _assert_same(result, expected)
            seen_held += result.held
            # the plant follows the whole prediction under the applied v (the evaluation's may have stopped early)
            trajectory = batch.predictor.predict(qs[i], qds[i], result.v)
            qs[i], qds[i] = trajectory.q[ticks], trajectory.qd[ticks]
        if tick % 3 == 2:  # an unmodelled push: the next first candidates are certified from a new state
            qds += rng.normal(0.0, 0.6, qds.shape) * robot.qd_max
    np.testing.assert_array_equal(batch.v, np.array([single.v for single in singles]))
    assert seen_held > 0, "no member ever held: the second batch was not exercised"
    batch.close()


def test_every_second_batch_candidate_is_predicted_in_one_call(wall_spec, monkeypatch):
    """A failing member's halvings and its held v are predicted together: at most two batch calls a tick."""
    spec, (q0, _) = wall_spec
    batch = BatchGovernor.from_spec(spec, 2, nthread=0)
    calls = []
    real_batch, real_stream = batch.predictor.predict_batch, batch.predictor.stream

    def from_the_batch() -> bool:  # a call BatchGovernor makes (not one a stream makes inside)
        return sys._getframe(2).f_globals["__name__"] == "cerg_gym.batch"

    monkeypatch.setattr(batch.predictor, "predict_batch",
                        lambda qs, qds, vs: (from_the_batch() and calls.append(len(qs))) or real_batch(qs, qds, vs))
    monkeypatch.setattr(batch.predictor, "stream",
                        lambda capacity: (from_the_batch() and calls.append(capacity)) or real_stream(capacity))
    batch.reset(np.array([q0, q0]))
    calls.clear()
    qd_fast = 0.9 * spec.robot.qd_max  # near the speed limit: every candidate fails, both members hold
    results = batch.step(np.array([q0, q0]), np.array([qd_fast, -qd_fast]), np.array([q0 + 0.3, q0 - 0.3]))
    assert len(calls) <= 2 and calls[0] == 2
    if len(calls) == 2:
        assert calls[1] % (batch.config.max_backtracks + 1) == 0
    for result in results:
        assert result.v.shape == (spec.robot.n,)


def test_bad_batches_are_refused_by_name(wall_spec):
    spec, (q0, _) = wall_spec
    with pytest.raises(ConfigError, match="count"):
        BatchGovernor.from_spec(spec, 0)
    batch = BatchGovernor.from_spec(spec, 2, nthread=0)
    with pytest.raises(InputError, match="qs must have shape"):
        batch.reset(np.zeros((3, spec.robot.n)))
    batch.reset(np.array([q0, q0]))
    with pytest.raises(InputError, match="rs must have shape"):
        batch.step(np.array([q0, q0]), np.zeros((2, spec.robot.n)), np.zeros((2, 3)))
    bad = np.array([q0, q0])
    bad[1, 2] = np.nan
    with pytest.raises(InputError, match="finite"):
        batch.step(bad, np.zeros((2, spec.robot.n)), np.array([q0, q0]))


def test_reset_one_restarts_a_single_member(wall_spec):
    spec, (q0, _) = wall_spec
    batch = BatchGovernor(spec.robot, spec.law, spec.hard, spec.soft, GovernorConfig(dt=spec.control_dt), 2, nthread=0)
    batch.reset(np.array([q0, q0]))
    batch.step(np.array([q0, q0]), np.zeros((2, 7)), np.array([q0 + 0.2, q0 + 0.2]))
    moved = batch.governors[1].v
    batch.reset_one(0, q0 - 0.1)
    np.testing.assert_array_equal(batch.governors[0].v, q0 - 0.1)
    np.testing.assert_array_equal(batch.governors[1].v, moved)


def _streamed(predictor, qs, qds, vs):
    """Every row through ``predictor.stream``, submitted one by one as BatchGovernor does: (row, trajectory)."""
    with predictor.stream(len(qs)) as stream:
        for q, qd, v in zip(qs, qds, vs):
            stream.submit(q, qd, v)
        yield from stream.results()


@pytest.mark.parametrize("nthread", [0, 2])
@pytest.mark.parametrize("rows", [1, 7])
def test_a_stream_yields_every_row_once_as_predict_does(wall_spec, nthread, rows):
    """The rows come in the order they finish, each once, each the single prediction bit for bit."""
    spec, (q0, _) = wall_spec
    batch = BatchGovernor.from_spec(spec, 1, nthread=nthread)
    predictor = batch.predictor
    rng = np.random.default_rng(rows)
    qs = q0 + rng.uniform(-0.3, 0.3, (rows, spec.robot.n))
    qds = rng.uniform(-0.5, 0.5, qs.shape)
    vs = qs + rng.uniform(-0.1, 0.1, qs.shape)
    seen = []
    for row, trajectory in _streamed(predictor, qs, qds, vs):
        seen.append(row)
        alone = predictor.predict(qs[row], qds[row], vs[row])
        np.testing.assert_array_equal(trajectory.q, alone.q)
        np.testing.assert_array_equal(trajectory.point_block, alone.point_block)
    assert sorted(seen) == list(range(rows))
    batch.close()


def test_a_stream_raises_a_thread_s_error_instead_of_waiting(wall_spec, monkeypatch):
    from cerg_gym.prediction import chain_kernel

    spec, (q0, _) = wall_spec
    batch = BatchGovernor.from_spec(spec, 1, nthread=2)
    real = chain_kernel.rollout_batch

    def failing(params, qs, *rest):
        if np.any(qs[:, 0] == 1.0):  # the marked row fails, whichever thread integrates it
            raise FloatingPointError("row 3 failed")
        return real(params, qs, *rest)

    monkeypatch.setattr(chain_kernel, "rollout_batch", failing)
    qs = np.tile(q0, (6, 1))
    qs[3, 0] = 1.0
    with pytest.raises(FloatingPointError, match="row 3"):
        list(_streamed(batch.predictor, qs, np.zeros_like(qs), qs))
    batch.close()
