"""The bounded-damping law (``BoundedDampingPD``, docs/contact.md "The bounded-damping law"): each step of
its argument on the real models, its compiled forms against its readable one, and the tasks' contact energy
limit it restores."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cerg_gym  # noqa: F401  (registers the envs)
from cerg_gym import BoundedDampingPD, JointPD
from cerg_gym.constraints import JointTorque
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.panda_control import PANDA_DAMPING_SPEED, PANDA_KD, PANDA_KP
from cerg_gym.envs.two_link import build_two_link_robot, two_link_law
from cerg_gym.errors import ConfigError, ModelError
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.prediction.chain import ChainPredictor
from cerg_gym.prediction.rollout import RolloutPredictor

LAW = BoundedDampingPD(kp=PANDA_KP, kd=PANDA_KD, damping_speed=PANDA_DAMPING_SPEED)
PLAIN = JointPD(kp=PANDA_KP, kd=PANDA_KD)


@pytest.fixture(scope="module")
def panda():
    return pm.build_panda_robot()


def _sublevel_states(robot, law, v, energy, rng, count):
    """Seeded states of ``{V(x, v) <= energy}`` spread over it: a random split of the energy between the
    spring and the kinetic energy, a random direction of each, scaled onto (or inside) the set."""
    kp = np.broadcast_to(np.asarray(law.kp), (robot.n,))
    for _ in range(count):
        share = rng.uniform()
        offset = rng.normal(size=robot.n)
        offset *= np.sqrt(2 * energy * share) / np.sqrt(offset @ (kp * offset))
        q = v + offset
        qd = rng.normal(size=robot.n) * rng.choice([0.05, 1.0, 10.0], size=robot.n)
        kinetic = 0.5 * qd @ robot.mass(q) @ qd
        qd *= np.sqrt(energy * (1 - share) * rng.uniform() / kinetic)
        yield q, qd


def test_the_torque_is_the_plain_pd_with_each_damping_torque_clipped(panda, rng):
    for _ in range(20):
        q, v = rng.uniform(-1, 1, panda.n), rng.uniform(-1, 1, panda.n)
        qd = rng.uniform(-2, 2, panda.n)
        clipped = np.clip(np.asarray(PANDA_KD) * qd, -LAW.damping_limit(panda), LAW.damping_limit(panda))
        expected = PLAIN.torque(panda, q, qd, v) + np.asarray(PANDA_KD) * qd - clipped
        np.testing.assert_allclose(LAW.torque(panda, q, qd, v), expected, rtol=0, atol=1e-12)
        slow = np.abs(qd) < np.asarray(PANDA_DAMPING_SPEED)
        np.testing.assert_allclose(LAW.torque(panda, q, qd, v)[slow], PLAIN.torque(panda, q, qd, v)[slow], atol=1e-12)
    np.testing.assert_allclose(LAW.torques(panda, np.tile(q, (3, 1)), np.tile(qd, (3, 1)), v),
                               np.tile(LAW.torque(panda, q, qd, v), (3, 1)), rtol=0, atol=1e-12)


def test_the_energy_does_not_grow_along_the_free_loop_where_the_damping_clips(panda, rng):
    """Step 1 (passivity): from states whose speeds clip, V along the reference predictor (eq. 11 at 1 ms)
    never rises by more than the integrator's own error, as for the plain PD."""
    predictor = ReferencePredictor(panda, LAW, 0.001, 400, ())
    clipped_samples = 0
    for _ in range(3):
        q = rng.uniform(-1, 1, panda.n)
        v, qd = q + rng.uniform(-0.2, 0.2, panda.n), rng.uniform(-1.5, 1.5, panda.n)
        trajectory = predictor.predict(q, qd, v)
        energies = np.array([LAW.energy(panda, a, b, v) for a, b in zip(trajectory.q, trajectory.qd)])
        assert np.all(np.diff(energies) <= 1e-3 * energies[0])
        assert energies[-1] < 0.9 * energies[0]
        clipped_samples += int(np.sum(np.abs(trajectory.qd) > np.asarray(PANDA_DAMPING_SPEED)))
    assert clipped_samples > 1000


@pytest.mark.parametrize("energy", [1e-5, 1e-3, 0.05, 0.2, 1.0])
def test_the_torque_bound_holds_over_the_sublevel_set_on_both_sides_of_its_knee(panda, rng, energy):
    """Step 2: every sampled state of ``{V <= E}`` has ``|u_i| <= JointTorque.sublevel(...).at(E)``, with the
    knee; and the bound is never above either affine bound it is the smaller of."""
    constraint = JointTorque()
    knee, after = LAW.torque_bound_knee(panda)
    assert np.all(np.isfinite(knee)) and np.all(after > 0)
    for _ in range(4):
        v = rng.uniform(np.maximum(panda.q_lower, -2.5), np.minimum(panda.q_upper, 2.5))
        bound = constraint.sublevel(panda, LAW, v).at(energy)
        plain = constraint.sublevel(panda, PLAIN, v).at(energy)
        offset, _ = LAW.torque_bound(panda, v)
        clipped = (offset + LAW.damping_limit(panda) + after * np.sqrt(energy)) / panda.tau_max - 1.0
        assert np.all(bound <= np.minimum(plain, clipped) + 1e-12)
        assert np.allclose(bound, np.minimum(plain, clipped), rtol=0, atol=1e-12)
        worst = -np.inf * np.ones(panda.n)
        for q, qd in _sublevel_states(panda, LAW, v, energy, rng, 200):
            assert LAW.energy(panda, q, qd, v) <= energy * (1 + 1e-9)
            worst = np.maximum(worst, np.abs(LAW.torque(panda, q, qd, v)) / panda.tau_max - 1.0)
        assert np.all(worst <= bound + 1e-12), (worst - bound).max()


def test_the_energy_limit_of_a_knee_bound_is_where_the_bound_meets_the_limit(panda, rng):
    bound = JointTorque().sublevel(panda, LAW, pm.Q_HOME)
    for limit in (-0.9, -0.5, -0.2, -0.05, 0.0):
        energies = bound.energy_limits(limit)
        for i, energy in enumerate(energies):
            if 0 < energy < np.inf:
                assert bound.at(energy)[i] == pytest.approx(limit, abs=1e-9)
                assert bound.at(energy * 1.01)[i] > limit
    knee = bound.knee
    below, beyond = bound.energy_limits(-0.9), bound.energy_limits(0.0)  # both sides of some knee
    assert np.any(np.sqrt(below) < knee) and np.any(np.sqrt(beyond) > knee)


def test_a_clip_at_infinity_is_the_plain_pd_in_every_form(panda, rng):
    unclipped = BoundedDampingPD(kp=PANDA_KP, kd=PANDA_KD, damping_speed=np.inf)
    knee, _ = unclipped.torque_bound_knee(panda)
    assert np.all(np.isinf(knee))
    v = pm.Q_HOME
    np.testing.assert_array_equal(unclipped.torque_bound(panda, v)[0], PLAIN.torque_bound(panda, v)[0])
    np.testing.assert_array_equal(unclipped.torque_bound(panda, v)[1], PLAIN.torque_bound(panda, v)[1])
    q, qd = v + rng.uniform(-0.3, 0.3, panda.n), rng.uniform(-2, 2, panda.n)
    ours, theirs = (ChainPredictor(panda, law, 0.001, 200, (pm.TCP,), nthread=0).predict(q, qd, v)
                    for law in (unclipped, PLAIN))
    for a, b in ((ours.q, theirs.q), (ours.qd, theirs.qd), (ours.u, theirs.u)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("predictor", [ChainPredictor, RolloutPredictor])
def test_the_compiled_predictions_are_the_readable_law(panda, rng, predictor):
    """The chain kernel's clip and the rollout's two actuators per joint against the reference predictor, from
    states whose speeds clip."""
    fast = predictor(panda, LAW, 0.001, 300, (pm.TCP,), nthread=0)
    reference = ReferencePredictor(panda, LAW, 0.001, 300, (pm.TCP,))
    for _ in range(3):
        q, v = rng.uniform(-1, 1, panda.n), rng.uniform(-1, 1, panda.n)
        qd = rng.uniform(-1.5, 1.5, panda.n)
        ours, theirs = fast.predict(q, qd, v), reference.predict(q, qd, v)
        assert np.max(np.abs(ours.q - theirs.q)) < 1e-8
        assert np.max(np.abs(ours.u - theirs.u)) < 1e-6 * max(1.0, np.max(np.abs(theirs.u)))
        assert np.any(np.abs(theirs.qd) > np.asarray(PANDA_DAMPING_SPEED))


def test_bad_clip_levels_are_refused_by_name(panda):
    for speed in (0.0, -1.0, np.nan, ()):
        with pytest.raises(ConfigError, match="damping_speed"):
            BoundedDampingPD(kp=PANDA_KP, kd=PANDA_KD, damping_speed=speed)
    with pytest.raises(ConfigError, match="damping_speed"):
        BoundedDampingPD(kp=PANDA_KP, kd=PANDA_KD, damping_speed=(0.1, 0.2))
    with pytest.raises(ModelError, match="damping_speed"):
        BoundedDampingPD(kp=1.0, kd=1.0, damping_speed=(0.1, 0.2, 0.3)).check_robot(panda)


# ---------------------------------------------------------------------------------------------- the tasks
@pytest.mark.parametrize("task", ["cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0"])
def test_the_panda_tasks_run_it_natively_and_their_contact_limit_is_the_budget(task):
    """The issue's must-show: in each task's scripted contact the contact energy limit is at least
    min(0.15 J, E_max (1 - margin)), its binding named; on the native plant (two actuators per joint)."""
    from cerg_gym.envs.policies import scripted_policy

    env = cerg_gym.make(task, filter="cerg", observe_reference=False, normalize_actions=False)
    base = env.unwrapped
    assert isinstance(base.safety_spec.law, BoundedDampingPD) and base._native is not None
    config = env.governor.config
    observation, _ = env.reset(seed=0)
    policy = scripted_policy(env)
    limits, bindings = [], set()
    for _ in range(600):
        observation, _, terminated, truncated, info = env.step(policy(observation))
        if info["safety"]["in_contact"]:
            limits.append(info["cerg"]["contact_energy_limit"])
            bindings.add(info["cerg"]["contact_energy_binding"])
        if terminated or truncated:
            break
    assert limits, "the scripted policy touched its surface"
    assert min(limits) >= min(0.15, config.E_max * (1 - config.margin)) * (1 - 1e-9)
    assert bindings and all(bindings)


def test_the_rr_arm_rests_at_the_papers_depth():
    """With joint 2's damping clipped the contact limit (0.35 J, joint 2's speed) is above E_ss at delta_s =
    0.1 m (0.175 J), so v comes to rest at the field's equilibrium, 0.1 m into the wall (the plain PD: 0.062 m)."""
    from cerg_gym.training.report.two_link_experiment import run_case

    summary = run_case("joint", "cerg", steps=4000)["summary"]
    assert summary["final_reference_depth"] == pytest.approx(0.1, abs=5e-3)
    assert summary["contact_steps_over_E_max"] == 0 and summary["max_hard_violation"] == 0.0
    assert summary["contact_energy_limit"] > 0.3


def test_the_rr_arms_joint_law_is_the_bounded_damping():
    robot = build_two_link_robot()
    assert isinstance(two_link_law("joint"), BoundedDampingPD)
    assert isinstance(two_link_law("joint_pd"), JointPD) and not isinstance(two_link_law("joint_pd"), BoundedDampingPD)
    assert np.isinf(two_link_law("joint").damping_limit(robot)[0])
