"""The early stop (docs/equations.md, E17b): a prediction stopped where energy decides the margin gives the
whole horizon's ``Delta``, exactly, on the real tasks; staged predictions are the whole prediction's samples."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cerg_gym
import cerg_gym.constraints.base as base_module
import cerg_gym.constraints.box as box_module
import cerg_gym.robot as robot_module
from cerg_gym import GovernorConfig
from cerg_gym.compiled import AVAILABLE as COMPILED
from cerg_gym.constraints import SphereBox, SublevelBound
from cerg_gym.errors import ConfigError, InputError
from cerg_gym.governor import Governor
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.robot import PointRef, place_points
from cerg_gym.wrapper import load_env_plugins

TASKS = ("cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0", "cerg_gym/TwoLinkWall-v0")
# the wipe's and the push's 500 ticks in two wrappers take 11 s of make test's 6 minutes: in test-slow
SLOW_TASKS = ("cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")
RAW = dict(observe_reference=False, normalize_actions=False)


def _spec(env_id):
    load_env_plugins()
    env = gym.make(env_id)
    env.reset(seed=0)
    spec = env.unwrapped.safety_spec
    state = env.unwrapped.measured_state()
    env.close()
    return spec, state


@pytest.fixture(scope="module")
def wall():
    return _spec("cerg_gym/PandaWallSlide-v0")


def _whole(trajectory):
    return (trajectory.q, trajectory.qd, trajectory.u, trajectory.energy, trajectory.point_block)


def test_a_staged_chain_prediction_is_the_whole_prediction_bit_for_bit(wall):
    """Each stage starts from the last sample of the one before; the samples, energies, points and extremes
    are predict()'s, and each yielded stage is a prefix of them."""
    spec, (q0, _) = wall
    governor = Governor(spec.robot, spec.law, spec.hard, spec.soft, spec.governor_config())
    predictor = governor.predictor
    assert predictor.stops_early
    rng = np.random.default_rng(7)
    steps = predictor.steps
    for _ in range(5):
        q, qd, v = q0 + rng.normal(0, 0.2, 7), rng.normal(0, 0.4, 7), q0 + rng.normal(0, 0.2, 7)
        whole = predictor.predict(q, qd, v)
        for ends in ((1, steps), (3, 40, steps), (steps,), (1, 2, 3, steps - 1, steps)):
            stages = list(predictor.stages(q, qd, v, ends))
            assert [len(stage.q) for stage in stages] == [end + 1 for end in ends]
            for stage, end in zip(stages[:-1], ends):
                np.testing.assert_array_equal(stage.q, whole.q[: end + 1])
                np.testing.assert_array_equal(stage.point_block, whole.point_block[: end + 1])
                np.testing.assert_array_equal(stage.extremes.q_max, whole.q[: end + 1].max(axis=0))
            for ours, theirs in zip(_whole(stages[-1]), _whole(whole)):
                np.testing.assert_array_equal(ours, theirs)
            np.testing.assert_array_equal(stages[-1].extremes.packed, whole.extremes.packed)


def test_stage_ends_that_do_not_reach_the_horizon_are_refused(wall):
    spec, (q0, _) = wall
    predictor = Governor(spec.robot, spec.law, spec.hard, spec.soft, spec.governor_config()).predictor
    zeros = np.zeros(7)
    for ends in ((), (10,), (0, predictor.steps), (20, 10, predictor.steps)):
        with pytest.raises(InputError, match="stage ends"):
            next(predictor.stages(q0, zeros, q0, ends))


def test_a_predictor_that_does_not_stage_yields_prefixes_of_its_whole_prediction(wall):
    spec, (q0, _) = wall
    reference = ReferencePredictor(spec.robot, spec.law, 0.002, 20, spec.points)
    assert not reference.stops_early
    qd = np.full(7, 0.1)
    whole = reference.predict(q0, qd, q0 + 0.05)
    first, last = reference.stages(q0, qd, q0 + 0.05, (3, 20))
    np.testing.assert_array_equal(first.q, whole.q[:4])
    np.testing.assert_array_equal(first.extremes.qd_min, whole.qd[:4].min(axis=0))
    np.testing.assert_array_equal(last.q, whole.q)


def test_early_stop_is_a_validated_switch():
    with pytest.raises(ConfigError, match="early_stop"):
        GovernorConfig(early_stop=1)


@pytest.mark.parametrize("env_id", [pytest.param(task, marks=pytest.mark.slow) if task in SLOW_TASKS else task
                                    for task in TASKS])
def test_the_early_stop_filters_every_task_as_the_whole_horizon(env_id):
    """The task's scripted policy through two CERG wrappers, one with the early stop and one predicting every
    horizon whole: the same v, Delta, binding and energy terms at every tick, bit for bit, while the early stop
    saved most whole predictions (on the Panda tasks). Where it stopped, energy set Delta and the prefix's
    margins bound the whole horizon's from above."""
    from cerg_gym.envs.policies import scripted_policy

    load_env_plugins()
    spec, _ = _spec(env_id)
    envs = [cerg_gym.make(env_id, filter="cerg", config=spec.governor_config(early_stop=early), **RAW)
            for early in (True, False)]
    assert [env.governor.config.early_stop for env in envs] == [True, False]
    policy = scripted_policy(envs[0])
    observations = [env.reset(seed=0)[0] for env in envs]
    whole_samples = envs[0].governor.predictor.steps + 1
    stopped = ticks = 0
    for _ in range(500):
        action = np.asarray(policy(observations[0]), dtype=float)
        steps = [env.step(action) for env in envs]
        (early_obs, _, done, cut, early_info), (whole_obs, _, _, _, whole_info) = steps
        ours, theirs = early_info["cerg"], whole_info["cerg"]
        np.testing.assert_array_equal(ours["v"], theirs["v"])
        np.testing.assert_array_equal(early_obs, whole_obs)
        for key in ("delta", "delta_energy", "binding", "energy", "surface_energy", "contact_energy_limit",
                    "contact_energy_binding", "feasible", "held"):
            assert ours[key] == theirs[key], (key, ours[key], theirs[key])
        evaluation = envs[0].governor._last
        ticks += 1
        if len(evaluation.trajectory.q) < whole_samples:
            stopped += 1
            assert ours["delta"] == ours["delta_energy"] and ours["binding"].startswith("energy")
            assert min(ours["delta_hard"], ours["delta_soft"]) < ours["delta_energy"]
            assert ours["delta_hard"] >= theirs["delta_hard"] and ours["delta_soft"] >= theirs["delta_soft"]
        else:
            assert (ours["delta_hard"], ours["delta_soft"]) == (theirs["delta_hard"], theirs["delta_soft"])
        observations = [early_obs, whole_obs]
        if done or cut:
            break
    for env in envs:
        env.close()
    if "Panda" in env_id:
        assert stopped >= 0.3 * ticks, f"the early stop decided {stopped} of {ticks} applied evaluations"
    else:
        assert stopped > 0, "the early stop never decided on the RR arm"


def test_erg_and_surfaceless_governors_never_stop_early(wall):
    """Without a surface in the margin energy decides nothing: the whole horizon is always predicted."""
    spec, (q0, _) = wall
    for mode in ("erg", "erg-strict"):
        governor = Governor(spec.robot, spec.law, spec.hard, spec.soft, spec.governor_config(mode=mode))
        assert governor.evaluate_early(q0, np.zeros(7), q0) is None
        assert len(governor.evaluate(q0, np.zeros(7), q0).trajectory.q) == governor.predictor.steps + 1


# ---------------------------------------------------------------------------------------------- the tick's compiled helpers
@pytest.mark.skipif(not COMPILED, reason="the compiled forms need numba")
def test_the_tick_helpers_compiled_are_their_numpy_expressions_bit_for_bit(monkeypatch):
    """Points placed, energy limits (with and without knees) and a turned box's signed distances: the compiled
    forms against the numpy expressions they replace, on random inputs (NaN where a slope is one)."""
    rng = np.random.default_rng(3)
    compiled = []
    for _ in range(300):
        poses, rows, offsets = rng.normal(size=(5, 4, 4)), rng.integers(0, 5, 30), rng.normal(size=(30, 3))
        m = 9
        offset, slope = rng.normal(size=m), np.abs(rng.normal(size=m)) * rng.integers(0, 2, m)
        knee = np.where(rng.random(m) < 0.5, np.inf, np.abs(rng.normal(size=m)))
        after = np.minimum(slope, np.abs(rng.normal(size=m))) * rng.integers(0, 2, m)
        bounds = (SublevelBound(offset, slope), SublevelBound(offset, slope, knee, after))
        limit = float(rng.normal())
        compiled.append((poses, rows, offsets, bounds, limit, rng.normal(size=(40, 3))))
    box = SphereBox(((PointRef("x"), 0.1),), centre=(0.3, 0.1, 0.2), half_extents=(0.2, 0.05, 0.3),
                    axes=((0.6, 0.8, 0.0), (-0.8, 0.6, 0.0), (0.0, 0.0, 1.0)))

    def evaluate():
        return [(place_points(poses, rows, offsets), [b.energy_limits(limit) for b in bounds],
                 box.signed_distance_of_points(points)) for poses, rows, offsets, bounds, limit, points in compiled]

    fast = evaluate()
    for module in (robot_module, base_module, box_module):
        monkeypatch.setattr(module, "COMPILED", False)
    slow = evaluate()
    for (placed, limits, distances), (placed_np, limits_np, distances_np) in zip(fast, slow):
        np.testing.assert_array_equal(placed, placed_np)
        for ours, theirs in zip(limits, limits_np):
            np.testing.assert_array_equal(ours, theirs)
        np.testing.assert_array_equal(distances, distances_np)


def test_positions_are_kept_per_configuration_and_layout(wall):
    """A kept result is the one a new forward kinematics gives, read-only; another q or layout is placed anew."""
    spec, (q0, _) = wall
    robot = spec.robot
    points = spec.points
    first = robot.positions(q0, points)
    assert robot.positions(q0.copy(), points) is first and not first.flags.writeable
    moved = q0 + 0.1
    fresh = type(robot)(robot.model.copy(), tau_max=robot.tau_max, qd_max=robot.qd_max)
    np.testing.assert_array_equal(robot.positions(moved, points), fresh.positions(moved, points))
    assert robot.positions(moved, points[:3]).shape == (3, 3)


def test_the_sinking_direction_solve_is_the_pseudo_inverse_to_rounding_and_falls_back_to_it():
    """``minimum_norm_solution`` against ``pinv``: equal to rounding on well-conditioned wide Jacobians, and the
    pseudo-inverse itself on a rank-deficient one (where the solve of ``J J'`` would amplify rounding)."""
    from cerg_gym.navigation import minimum_norm_solution

    rng = np.random.default_rng(11)
    for _ in range(200):
        jacobian, target = rng.normal(size=(6, 7)), rng.normal(size=6)
        expected = np.linalg.pinv(jacobian) @ target
        np.testing.assert_allclose(minimum_norm_solution(jacobian, target), expected, rtol=0,
                                   atol=1e-10 * np.linalg.norm(expected))
    rank_five = rng.normal(size=(6, 5)) @ rng.normal(size=(5, 7))
    target = rng.normal(size=6)
    np.testing.assert_array_equal(minimum_norm_solution(rank_five, target), np.linalg.pinv(rank_five) @ target)


def test_no_ask_after_a_free_motion_tick_and_the_info_says_where_it_stopped():
    """After a tick whose whole horizon a hard or soft margin set, the early stop does not ask (energy seldom
    decides in free motion); ``info["cerg"]["stopped_early"]`` says where it did."""
    from cerg_gym.envs.policies import scripted_policy

    load_env_plugins()
    env = cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg", **RAW)
    governor = env.governor
    policy = scripted_policy(env)
    obs, _ = env.reset(seed=0)
    seen = set()
    for _ in range(300):
        last = governor._last
        q, qd = env.unwrapped.measured_state()
        free = not last.stopped_early and not last.binding.startswith("energy")
        if free:
            assert governor.evaluate_early(q, qd, governor.v) is None
        obs, _, _, _, info = env.step(np.asarray(policy(obs), dtype=float))
        assert info["cerg"]["stopped_early"] == governor._last.stopped_early
        seen.add((free, info["cerg"]["stopped_early"]))
    env.close()
    assert (True, False) in seen and (False, True) in seen, seen
