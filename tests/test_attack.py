"""The optimizing adversary (training/campaigns/attack/): its programs, recipes, measurements and search.

The default suite keeps to short episodes; the campaign itself is ``cerg-gym attack --budget 2000`` (its
last run: docs/attack_last.json), and its counterexamples are regression tests in test_counterexamples.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cerg_gym.errors import CERGError
from cerg_gym.training.campaigns import attack
from cerg_gym.training.cli import _parser
from cerg_gym.training.cli import main as cli_main

pytestmark = pytest.mark.slow  # an adversary campaign: `make test-slow`, which CI runs

TWO_LINK, WALL, PUSH = "cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaPush-v0"
COUNTEREXAMPLES = Path(__file__).parent / "attack_counterexamples.json"
LOWER = np.array([-2.0, -1.0, 0.5])
UPPER = np.array([2.0, 3.0, 1.5])


def _space(**changes) -> attack.Space:
    return attack.Space(LOWER, UPPER, attack.AttackConfig(**changes))


def _drive(program, contacts):
    """The references a program gives for a sequence of contact flags (a stub of the env's contact)."""
    run = program.start()
    return [run(step, touching) for step, touching in enumerate(contacts)]


# ---------------------------------------------------------------------------------------------- programs
@pytest.mark.parametrize("kind", attack.KINDS)
def test_parameters_map_into_the_joint_range_and_the_step_ranges(kind):
    space, rng = _space(), np.random.default_rng(0)
    config = space.config
    for x in [np.zeros(attack.dimension(kind, 3)), np.ones(attack.dimension(kind, 3))] + [
            rng.uniform(size=attack.dimension(kind, 3)) for _ in range(50)]:
        program, prefix = attack.program_from_vector(kind, x, space)
        assert program.kind == kind and 0 <= prefix <= config.max_prefix
        for reference in program.references():
            reference = np.array(reference)
            if kind == "limit_push":  # a corner pushed beyond by `beyond`, or inside the range
                low, high = np.isclose(reference, LOWER - config.beyond), np.isclose(reference, UPPER + config.beyond)
                inside = (reference >= LOWER) & (reference <= UPPER)
                assert np.all(low | high | inside)
            else:
                assert np.all(reference >= LOWER) and np.all(reference <= UPPER)
        if kind in ("switch", "three_phase", "limit_push"):
            assert 0 <= program.delay <= config.max_delay
        if kind == "three_phase":
            assert 1 <= program.release <= config.max_release
        if kind == "sweep":
            assert 0 <= program.t0 <= config.max_t0 and 1 <= program.duration <= config.max_duration
        if kind == "jump":
            assert 1 <= program.hold <= config.max_hold and 1 <= program.repeats <= config.max_repeats


def test_the_unit_box_ends_map_onto_the_range_ends():
    space = _space()
    program, prefix = attack.program_from_vector("switch", np.r_[0.0, np.zeros(3), np.ones(3), 1.0], space)
    np.testing.assert_array_equal(program.r1, LOWER)
    np.testing.assert_array_equal(program.r2, UPPER)
    assert prefix == 0 and program.delay == space.config.max_delay
    push, _ = attack.program_from_vector("limit_push", np.r_[1.0, [0.0, 0.5, 1.0], [0.05, 0.95, 0.5], 0.0], space)
    np.testing.assert_allclose(push.r1, [LOWER[0] - 0.1, 0.5 * (LOWER[1] + UPPER[1]), UPPER[2] + 0.1])
    np.testing.assert_allclose(push.r2, [LOWER[0] - 0.1, UPPER[1] + 0.1, 0.5 * (LOWER[2] + UPPER[2])])


def test_a_switch_waits_for_the_first_contact_and_its_delay():
    program = attack.SwitchProgram([0.0], [1.0], delay=2)
    refs = _drive(program, [False, False, True, False, False, False, True])
    # contact first seen at step 2: r2 from step 2 + 2 on, whatever the contact does afterwards
    assert [float(r[0]) for r in refs] == [0, 0, 0, 0, 1, 1, 1]
    assert [float(r[0]) for r in _drive(attack.SwitchProgram([0.0], [1.0]), [False, True, False])] == [0, 1, 1]


def test_a_three_phase_program_releases_when_contact_ends_or_after_its_contact_steps():
    ends = attack.SwitchProgram([0.0], [1.0], r3=[2.0], release=50)
    assert [float(r[0]) for r in _drive(ends, [False, True, True, True, False, True])] == [0, 1, 1, 1, 2, 2]
    counted = attack.SwitchProgram([0.0], [1.0], r3=[2.0], release=3)
    assert [float(r[0]) for r in _drive(counted, [True] * 6)] == [1, 1, 2, 2, 2, 2]
    # r2 is commanded at least once, even if contact is already gone when the delay ends
    late = attack.SwitchProgram([0.0], [1.0], delay=2, r3=[2.0], release=50)
    assert [float(r[0]) for r in _drive(late, [True, False, False, False])] == [0, 0, 1, 2]


def test_a_sweep_goes_linearly_from_r1_to_r2():
    program = attack.SweepProgram([0.0, 10.0], [4.0, 2.0], t0=2, duration=4)
    refs = np.array(_drive(program, [False] * 8))
    np.testing.assert_allclose(refs[:, 0], [0, 0, 0, 1, 2, 3, 4, 4])
    np.testing.assert_allclose(refs[:, 1], [10, 10, 10, 8, 6, 4, 2, 2])


def test_a_jump_at_contact_is_held_then_rests_and_repeats():
    program = attack.JumpProgram([0.0], [1.0], hold=2, repeats=2)
    contacts = [False, True, True, True, True, True, True, True, True, True]
    # jump at 1 (held 1-2), r1 at least until 5, jump again at 5 (5-6), then no more jumps
    assert [float(r[0]) for r in _drive(program, contacts)] == [0, 1, 1, 0, 0, 1, 1, 0, 0, 0]


@pytest.mark.parametrize("bad", [
    dict(r1=[0.0], r2=[0.0, 1.0]),
    dict(r1=[0.0], r2=[1.0], delay=-1),
    dict(r1=[0.0], r2=[float("nan")]),
    dict(r1=[0.0], r2=[1.0], r3=[2.0]),  # r3 without release
])
def test_bad_programs_are_refused_with_a_cerg_error(bad):
    with pytest.raises(CERGError):
        attack.SwitchProgram(**bad)


def test_recipes_round_trip_through_json_and_refuse_unknown_keys():
    program = attack.JumpProgram([0.1, 0.2], [0.3, 0.4], hold=3, repeats=2)
    recipe = attack.Recipe(TWO_LINK, program, prefix=5, seed=3, steps=50, noise_q=0.01, delay_ticks=1,
                           governor={"margin": 0.0})
    again = attack.Recipe.from_dict(json.loads(json.dumps(recipe.to_dict())))
    assert again == recipe
    with pytest.raises(CERGError):
        attack.Recipe.from_dict({**recipe.to_dict(), "colour": "red"})
    with pytest.raises(CERGError):
        attack.Recipe.from_dict({**recipe.to_dict(), "program": {"kind": "switch", "r1": [0.0], "r2": [1.0], "r3": [2.0],
                                                                  "release": 3}})
    with pytest.raises(CERGError):
        attack.Recipe(TWO_LINK, program, noise_q=-0.1)


def test_the_config_checks_its_bounds():
    for bad in (dict(steps=5), dict(sigma0=1.5), dict(max_prefix=500), dict(beyond=-0.1), dict(corner_band=0.6),
                dict(popsize=1), dict(max_hold=0)):
        with pytest.raises(CERGError):
            attack.AttackConfig(**bad)


# ---------------------------------------------------------------------------------------------- episodes
# the plain PD, whose contact energy limit (joint 2's torque, about E_max / 5) is well below E_max; under the
# bounded damping it is 0.35 J and the first contact comes at step 239
PLAIN = {"controller": "joint_pd"}


def _contact_recipe(**changes) -> attack.Recipe:
    """The RR arm's scripted approach under the plain PD (its first contact comes at step 297), then a
    reference deeper behind the wall two steps after contact."""
    env = attack._cached_env(attack.Recipe(TWO_LINK, attack.SwitchProgram([0.0] * 2, [0.0] * 2), env_kwargs=PLAIN))
    r = np.array(env.unwrapped.task_reference)
    deeper = r + np.array([-0.2, 0.1])
    return attack.Recipe(TWO_LINK, attack.SwitchProgram(r, deeper, delay=2),
                         **{"prefix": 290, "steps": 340, "env_kwargs": PLAIN, **changes})


def test_replay_is_deterministic_and_measures_the_contact():
    recipe = _contact_recipe()
    first, second = attack.replay(recipe), attack.replay(recipe.to_dict())
    fresh = attack.replay(recipe, attack.make_env(TWO_LINK, env_kwargs=PLAIN))  # a new env, as a new process builds it
    assert first["exception"] is None and first["steps"] == 340
    assert first["contact_steps"] > 0 and first["first_contact_step"] >= 290
    assert set(first["scores"]) == {"hard", "hard_contact", "energy", "certificate"}  # no MuJoCo contact on the RR arm
    for other in (second, fresh):
        assert {k: v for k, v in first.items() if k != "seconds"} == {k: v for k, v in other.items() if k != "seconds"}


def test_the_certificate_objective_measures_v_against_the_contact_limit_that_certified_v():
    measured = attack.replay(_contact_recipe())
    energy, certificate = measured["scores"]["energy"], measured["scores"]["certificate"]
    # V / E_c >= V / E_max as E_c <= E_max (the RR arm's E_c is set by joint 2's torque, about E_max / 5)
    assert 0.0 < energy < certificate <= 1.0 + 1e-6 and measured["certificate_exceeded_steps"] == 0
    assert certificate > 2.0 * energy
    filtered = attack.task_context(TWO_LINK, attack.AttackConfig(), np.random.default_rng(0))["objectives"]
    bare = attack.task_context(TWO_LINK, attack.AttackConfig(), np.random.default_rng(0), filter="none")["objectives"]
    assert "certificate" in filtered and "certificate" not in bare  # without a filter there is no E_c


def test_sensor_noise_and_delay_reach_the_governor_only():
    recipe = _contact_recipe(noise_q=0.002, noise_qd=0.02, delay_ticks=1)
    env = attack._cached_env(recipe)
    seen = []
    step = env.governor.step

    def recording(q, qd, r):
        seen.append((np.array(q), env.unwrapped.measured_state()[0]))
        return step(q, qd, r)

    env.governor.step = recording
    try:
        noisy = attack.replay(recipe, env)
    finally:
        del env.governor.step
    again = attack.replay(recipe)
    clean = attack.replay(_contact_recipe())
    assert noisy["exception"] is None
    assert {k: v for k, v in noisy.items() if k != "seconds"} == {k: v for k, v in again.items() if k != "seconds"}
    assert noisy["max_energy_ratio_in_contact"] != clean["max_energy_ratio_in_contact"]
    differences = np.array([np.max(np.abs(governor_q - plant_q)) for governor_q, plant_q in seen])
    assert np.all(differences > 0) and np.median(differences) < 0.05  # noisy and a tick late, not garbage
    assert env.sensor is None  # the episode's sensor is taken off the cached env


def test_the_attack_reads_the_undeclared_contact_the_env_measures():
    """A program that drives the unfiltered pusher down onto the table: the episode records the env's
    undeclared contact with its force, and names the table."""
    from cerg_gym.envs.kinematics import solve_ik
    from cerg_gym.envs.push import PUSHER

    env = attack.make_env(PUSH, filter="none")
    env.reset(seed=0)
    robot = env.unwrapped.safety_spec.robot
    down = solve_ik(robot, PUSHER, np.array([0.4, 0.2, -0.05]))  # the pusher's sphere 5 cm into the table
    recipe = attack.Recipe(PUSH, attack.SwitchProgram(down, down), steps=150, filter="none")
    measured = attack.replay(recipe)
    assert measured["undeclared_contact_steps"] > 0 and measured["max_undeclared_force"] > 0
    assert any(pair.endswith("-table") for pair in measured["undeclared_pairs"])
    assert attack.violates(measured)["undeclared"]


def test_an_episode_records_an_exception_and_goes_on():
    class Broken:
        def __init__(self, env):
            self.env = env
            self.unwrapped = env.unwrapped

        def reset(self, **kwargs):
            return self.env.reset(**kwargs)

        def step(self, action):
            raise RuntimeError("plant on fire")

    recipe = attack.Recipe(TWO_LINK, attack.SwitchProgram([0.0, 0.0], [1.0, 1.0]), steps=10)
    result = attack.replay(recipe, Broken(attack._cached_env(recipe)))
    assert result["exception"]["type"] == "RuntimeError" and result["exception"]["step"] == 0
    assert attack.violates(result)["failure"]


# ---------------------------------------------------------------------------------------------- the search
def test_a_tiny_search_runs_end_to_end_and_writes_its_json(tmp_path):
    path = tmp_path / "attack.json"
    result = attack.run_attack(tasks=[TWO_LINK], budget=8, seed=1, objectives=["energy"], kinds=["three_phase"],
                               json_path=path, config=attack.AttackConfig(steps=40, max_prefix=20, popsize=4),
                               progress=None)
    written = json.loads(path.read_text())
    assert written["by_task"][TWO_LINK]["episodes"] == 8 and len(written["episodes"]) == 8
    assert written["config"]["attack_config"]["steps"] == 40
    worst = written["worst"][TWO_LINK]["energy"]
    assert worst["recipe"]["program"]["kind"] == "three_phase" and worst["recipe"]["steps"] == 40
    assert attack.replay(worst["recipe"])["scores"]["energy"] == pytest.approx(worst["measured"]["score"], abs=0)
    assert result["overall"]["exceptions"] == 0 and not list(tmp_path.glob(".*.tmp"))


def test_the_search_finds_violations_on_an_unfiltered_env_quickly():
    """So that a clean result against the CERG means something: the same search, no filter."""
    config = attack.AttackConfig(steps=40, max_prefix=10, popsize=4)
    result = attack.run_attack(tasks=[WALL], budget=4, objectives=["hard"], kinds=["switch"], config=config,
                               filter="none", progress=None)
    assert result["by_task"][WALL]["episodes_with_hard_violation"] >= 1
    assert result["worst"][WALL]["hard"]["measured"]["max_hard_violation"] > 0.1
    rr = attack.run_attack(tasks=[TWO_LINK], budget=8, objectives=["energy"], kinds=["switch"], filter="none",
                           config=attack.AttackConfig(steps=150, max_prefix=0, popsize=4), progress=None)
    assert rr["by_task"][TWO_LINK]["episodes_with_energy_violation"] >= 1


def test_shrink_keeps_what_a_recipe_shows():
    recipe = attack.Recipe(TWO_LINK, attack.SwitchProgram([0.7, -1.0], [0.7, -1.0]), steps=60, filter="none")
    small, measured = attack.shrink(recipe, lambda m: m["max_speed_ratio"] > 0.5)
    assert measured["max_speed_ratio"] > 0.5 and small.steps < recipe.steps
    assert attack.replay(small)["max_speed_ratio"] == measured["max_speed_ratio"]
    with pytest.raises(CERGError):
        attack.shrink(recipe, lambda m: False)


# ---------------------------------------------------------------------------------------------- command line
def test_the_cli_parses_the_attack():
    args = _parser().parse_args(["attack", "--task", WALL, "--budget", "8", "--workers", "2", "--json", "a.json",
                                 "--seed", "3", "--objective", "energy", "--objective", "hard", "--kind", "jump",
                                 "--noise-q", "0.01", "--noise-qd", "0.1", "--delay", "1", "--steps", "300",
                                 "--governor", "margin=0", "--start", "distant"])
    assert (args.command, args.task, args.budget, args.workers, args.json, args.seed) == ("attack", [WALL], 8, 2, "a.json", 3)
    assert (args.objective, args.kind, args.noise_q, args.noise_qd, args.delay) == (["energy", "hard"], ["jump"], 0.01, 0.1, 1)
    assert attack._governor_overrides(args.governor) == {"margin": 0} and args.start == ["distant"]
    defaults = _parser().parse_args(["attack"])
    assert (defaults.budget, defaults.workers, defaults.task, defaults.objective) == (2000, 1, None, None)
    with pytest.raises(SystemExit):
        _parser().parse_args(["attack", "--objective", "beauty"])


def test_the_cli_replays_a_recipe(tmp_path, capsys):
    recipe = attack.Recipe(TWO_LINK, attack.SwitchProgram([0.7, -1.0], [0.7, -1.0]), steps=20)
    path = tmp_path / "recipe.json"
    path.write_text(json.dumps(recipe.to_dict()))
    assert cli_main(["attack", "--replay", str(path)]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 20


# The counterexamples themselves are regression tests of every guarantee: tests/test_counterexamples.py.
