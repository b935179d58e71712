"""``SphereCapsule``: a constraint added as one file through the core's seam. Its signed distance against
sampling of the capsule (not its own formula), its readable and compiled forms against each other on random
states, the fast path taken without a word, the sublevel bound over sampled displacements, and a governor
keeping a Panda's whole-arm cover out of a capsule on the MuJoCo plant."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import cerg_gym
from cerg_gym import ConfigError, GovernorConfig, JointSpeed, JointTorque, SphereCapsule
from cerg_gym.backends import CompiledMargin, ReadableMargin, SlowPathWarning, make_margin
from cerg_gym.compiled import AVAILABLE
from cerg_gym.controllers import JointPD
from cerg_gym.envs import panda_model as pm
from cerg_gym.governor import Governor
from cerg_gym.margins import sublevel_bounds, trajectory_margin
from cerg_gym.prediction.chain import ChainPredictor
from cerg_gym.registry import margin_path
from cerg_gym.robot import PointRef

PANDA_LAW = JointPD(kp=[600, 600, 600, 600, 250, 150, 50], kd=[50, 50, 50, 20, 20, 20, 10])
SPHERES = ((pm.TCP, 0.02), (PointRef("panda_hand", (0.0, 0.05, 0.02)), 0.06), (PointRef("panda_link5"), 0.08),
           (PointRef("panda_link7", (0.0, 0.0, 0.1)), 0.0))
needs_numba = pytest.mark.skipif(not AVAILABLE, reason="the compiled forms need numba")


@pytest.fixture(scope="module")
def panda():
    return pm.build_panda_robot()


def _random_capsule(rng, spheres=SPHERES, ball=False, near=None):
    """A capsule in the arm's workspace, or with its start within 15 cm of the point ``near``."""
    start = rng.uniform(-0.3, 0.6, 3) if near is None else near + rng.uniform(-0.15, 0.15, 3)
    end = start if ball else start + rng.uniform(-0.4, 0.4, 3)
    return SphereCapsule(spheres, start=tuple(start), end=tuple(end), radius=float(rng.uniform(0.0, 0.15)),
                         scale=float(rng.uniform(0.02, 0.2)), name="capsule")


@pytest.mark.parametrize("seed", range(4))
def test_the_signed_distance_is_the_distance_to_the_sampled_capsule(seed):
    """Outside: the densely sampled segment comes within the sampling resolution of ``sd + radius`` and no
    sample is closer; inside: ``-sd`` is ``radius`` less the distance to the segment. A ball too."""
    rng = np.random.default_rng(seed)
    capsule = _random_capsule(rng, ball=seed == 3)
    start, end = np.array(capsule.start), np.array(capsule.end)
    segment = start + np.linspace(0.0, 1.0, 20001)[:, None] * (end - start)
    resolution = np.linalg.norm(end - start) / 20000
    points = rng.uniform(-0.6, 0.9, (300, 3))
    distance = capsule.signed_distance_of_points(points)
    for point, value in zip(points, distance):
        nearest = np.min(np.linalg.norm(segment - point, axis=1))
        assert nearest - capsule.radius - 1e-12 <= value + resolution
        assert value <= nearest - capsule.radius + 1e-12


@needs_numba
def test_the_compiled_form_is_the_readable_one_on_random_states(panda, rng):
    """Margins (every candidate, the binding term and the terminal flag) and sublevel bounds of lists with
    capsules, on the chain kernel's predictions from random states: the compiled form is the readable one
    bit for bit (it forms the same operations in the same order), within the issue's 1e-12 a fortiori."""
    chain = ChainPredictor(panda, PANDA_LAW, 0.002, 120, tuple(point for point, _ in SPHERES), nthread=0)
    lower, upper = np.maximum(panda.q_lower, -np.pi), np.minimum(panda.q_upper, np.pi)
    bindings = 0
    for trial in range(30):
        q = rng.uniform(lower, upper)
        capsules = (_random_capsule(rng, near=panda.position(q, pm.TCP)),
                    _random_capsule(rng, SPHERES[1:3], ball=trial % 5 == 0, near=panda.position(q, SPHERES[2][0])))
        constraints = (JointSpeed(), capsules[0], JointTorque(), capsules[1]) if trial % 2 else capsules
        assert isinstance(make_margin(panda, PANDA_LAW, constraints), CompiledMargin)
        v = np.clip(q + rng.uniform(-0.5, 0.5, panda.n), panda.q_lower, panda.q_upper)
        trajectory = chain.predict(q, rng.uniform(-1.0, 1.0, panda.n) * panda.qd_max, v)
        compiled = CompiledMargin(panda, PANDA_LAW, constraints)
        readable = ReadableMargin(panda, PANDA_LAW, constraints)
        for energy in (None, 0.0, float(rng.uniform(0.01, 20.0))):
            (fast, fast_bound), (slow, slow_bound) = (m(trajectory, v, energy, 2.0, bound=True)
                                                      for m in (compiled, readable))
            assert (fast.value, fast.binding, fast.at_terminal) == (slow.value, slow.binding, slow.at_terminal)
            np.testing.assert_array_equal(fast_bound.offset, slow_bound.offset)
            np.testing.assert_array_equal(fast_bound.slope, slow_bound.slope)
            bindings += fast.binding.startswith("capsule")
            every = np.concatenate([np.max(c.values(panda, trajectory), axis=0) for c in constraints])
            np.testing.assert_array_equal(-compiled.fused.candidates(trajectory, v, None)[0], every)
        expected = trajectory_margin(panda, PANDA_LAW, constraints, trajectory, v, 0.5, 2.0)
        assert compiled(trajectory, v, 0.5, 2.0)[0] == expected
        np.testing.assert_array_equal(compiled(trajectory, v, None, 2.0, bound=True)[1].offset,
                                      sublevel_bounds(panda, PANDA_LAW, constraints, v).offset)
    assert bindings > 0  # a capsule set the margin somewhere: its terms were compared where they matter


@needs_numba
def test_a_governor_with_a_capsule_takes_the_fast_path_and_says_nothing(panda, rng):
    capsule = _random_capsule(rng)
    hard = (JointSpeed(), JointTorque(), capsule)
    assert margin_path(PANDA_LAW, hard)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SlowPathWarning)
        governor = Governor(panda, PANDA_LAW, hard, (dataclasses.replace(capsule, name="soft capsule"),),
                            GovernorConfig(horizon=0.2))
    assert isinstance(governor._hard_margin, CompiledMargin)
    assert isinstance(governor._soft_margin, CompiledMargin)


def test_the_signed_distance_is_1_lipschitz_and_its_gradient_points_out(rng):
    """The two facts the sublevel bound and the field rest on: ``|sd(p) - sd(p')| <= |p - p'|`` on random
    pairs (near-tight along the way out), and a step along ``outward_of_points`` raises ``sd`` at its rate."""
    for trial in range(20):
        capsule = _random_capsule(rng, ball=trial % 5 == 0)
        points = rng.uniform(-0.6, 0.9, (200, 3))
        others = points + rng.normal(0.0, 0.05, (200, 3))
        change = np.abs(capsule.signed_distance_of_points(points) - capsule.signed_distance_of_points(others))
        assert np.all(change <= np.linalg.norm(points - others, axis=1) + 1e-12)
        outward = capsule.outward_of_points(points)
        np.testing.assert_allclose(np.linalg.norm(outward, axis=1), 1.0, atol=1e-12)
        step = capsule.signed_distance_of_points(points + 1e-6 * outward) - capsule.signed_distance_of_points(points)
        np.testing.assert_allclose(step, 1e-6, rtol=1e-3)  # along the gradient: sd grows at rate 1


def test_the_repulsion_moves_each_sphere_out_of_the_capsule(panda, rng):
    """A small step of ``v`` along a component's repulsion row lowers that component's steady state (the
    field points into the admissible set), sphere by sphere, near and inside the capsule."""
    lower, upper = np.maximum(panda.q_lower, -np.pi), np.minimum(panda.q_upper, np.pi)
    lowered = 0
    for _ in range(10):
        v = rng.uniform(lower, upper)
        capsule = _random_capsule(rng, near=panda.position(v, pm.TCP))
        rows = capsule.repulsion(panda, v)
        before = capsule.steady_state(panda, v)
        for i, row in enumerate(rows):
            if np.any(row):
                after = capsule.steady_state(panda, v + 1e-5 * row)[i]
                assert after < before[i]
                lowered += 1
    assert lowered > 0


def test_the_sublevel_bound_holds_over_sampled_displacements(panda, rng):
    """Each sphere's value moves by at most its displacement over ``scale``: states of the sublevel set (the
    law's displacement bound of the points), sampled, never exceed the bound at their energy."""
    capsule = _random_capsule(rng)
    v = np.array([0.0, 0.2, 0.0, -1.9, 0.0, 2.1, 0.8])
    bound = capsule.sublevel(panda, PANDA_LAW, v)
    for _ in range(200):
        q = np.clip(v + rng.normal(0.0, 0.05, panda.n), panda.q_lower, panda.q_upper)
        energy = PANDA_LAW.energy(panda, q, np.zeros(panda.n), v)
        assert np.all(capsule.steady_state(panda, q) <= bound.at(energy) + 1e-12)


def test_bad_arguments_are_refused_naming_them():
    for kwargs, match in ((dict(start=(0, 0)), "start"), (dict(end=(0, np.nan, 0)), "end"),
                          (dict(radius=-0.1), "radius"), (dict(radius=True), "radius"), (dict(scale=0.0), "scale"),
                          (dict(stiffness=-1.0), "stiffness"), (dict(spheres=()), "at least one sphere")):
        arguments = dict(spheres=SPHERES, start=(0.0, 0.0, 0.0), end=(0.1, 0.0, 0.0), radius=0.05) | kwargs
        with pytest.raises(ConfigError, match=match):
            SphereCapsule(**arguments)


def test_the_governor_keeps_the_arm_out_of_a_capsule_on_the_plant():
    """A post in the wall slide's workspace as a hard constraint on the whole-arm cover, the reference turning
    the arm through it about its first joint: on the MuJoCo plant no sphere enters the post, the env's
    measurement finds no violation, and the cover comes close to it (the constraint is what held the arm)."""
    env = cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg", observe_reference=False,
                        normalize_actions=False)
    base = env.unwrapped
    spec = base.safety_spec
    cover = next(c for c in spec.soft if hasattr(c, "spheres"))  # the wall's whole-arm sentinel
    robot = spec.robot
    env.reset(seed=0)
    q0, _ = base.measured_state()
    turn = np.zeros(robot.n)
    turn[0] = 1.2
    target = q0 + turn
    halfway = robot.position(q0 + turn / 2, pm.TCP)  # the post stands where the tool passes halfway
    bar = SphereCapsule(cover.spheres, start=tuple(halfway - (0.0, 0.0, 0.3)), end=tuple(halfway + (0.0, 0.0, 0.3)),
                        radius=0.02, scale=0.05, name="post")
    assert bar.steady_state(robot, q0 + turn / 2).max() > 0  # the way to the reference leads through the post
    assert bar.depths(robot, q0).max() < -0.01  # the start is clear of it
    base.set_safety_spec(dataclasses.replace(spec, hard=spec.hard + (bar,)))
    env = cerg_gym.CERGWrapper(base)  # built after the new spec: it reads the bar
    env.reset(seed=0)
    deepest, violation = -np.inf, 0.0
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(target)
        q, _ = base.measured_state()
        deepest = max(deepest, float(bar.depths(robot, q).max()))
        violation = max(violation, info["safety"]["hard_violation"])
        if terminated or truncated:
            break
    assert deepest <= 0.0
    assert violation == 0.0
    assert deepest > -0.05  # within 5 cm of the bar: it held the arm back
