"""The guarantee in contact (docs/contact.md), step by step, on the real models and the MuJoCo plant.

1. Sublevel bounds: every state with ``V(x, v) <= E`` has each hard component below ``offset + slope
   sqrt(E)`` (``Constraint.sublevel``), sampled on the Panda and the RR arm.
2. The contact energy limit ``E_c`` is the largest energy those bounds allow (closed form against a
   bisection of ``Constraint.terminal``).
3. Passivity: with ``v`` held, ``V`` never passes ``W = V + S`` of an earlier instant on the plant, in contact
   too (``S`` by the surfaces' declared stiffness; the RR wall's is its exact storage, so there ``W`` does not
   grow at all).
4. Together: a ``v`` certified in contact keeps every hard limit and ``V <= E_max`` on the plant, whatever
   the contact does, where the contact-free prediction alone certifies nothing.
5. Recovery: a held ``v`` that a disturbance left uncertified is moved until a margin is restored.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cerg_gym
import cerg_gym.envs  # noqa: F401 (registers the tasks)
from cerg_gym import GovernorConfig, HalfSpace, JointSpeed, JointTorque
from cerg_gym.governor import Governor
from cerg_gym.margins import energy_capacity, sublevel_bounds
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.envs.two_link import TOOL, WALL_X
from cerg_gym.training.campaigns import fuzz

PANDA_TASKS = ("cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")


def _sublevel_state(rng, robot, law, v, energy):
    """A random state with ``V(x, v) <= energy``: a random direction ``(d, w)`` of ``(q - v, qd)`` scaled by
    bisection onto a random fraction (0.2 to 1) of the level set, so that samples reach its boundary,
    where the bounds are tight. Half of the directions move one joint only (the per-joint worst cases)."""
    d, w = rng.normal(size=robot.n), rng.normal(size=robot.n)
    if rng.random() < 0.5:
        others = np.arange(robot.n) != rng.integers(robot.n)
        d[others] *= 1e-3
        w[others] *= 1e-3
    target = energy * rng.uniform(0.2, 1.0)

    def level(scale):
        return law.energy(robot, v + scale * d, scale * w, v)

    low, high = 0.0, 1e-3
    while level(high) < target and high < 1e3:
        high *= 2.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if level(middle) <= target else (low, middle)
    return v + low * d, low * w


@pytest.mark.parametrize("task", PANDA_TASKS)
def test_the_hard_bounds_hold_over_sampled_sublevel_sets_on_the_panda(task, rng):
    """Step 1 on each Panda task's hard list (joint range, speed, torque and its forbidden region)."""
    env = gym.make(task).unwrapped
    spec = env.safety_spec
    robot, law = spec.robot, spec.law
    checked, tightest = 0, -np.inf
    predictor = ReferencePredictor(robot, law, 0.001, 1, [p for c in spec.hard for p in c.points])
    for _ in range(25):
        v = rng.uniform(robot.q_lower + 0.3, robot.q_upper - 0.3)
        energy = float(rng.choice([0.005, 0.02, 0.1, 0.5]))
        bounds = [(c, c.terminal(robot, law, v, energy)) for c in spec.hard]
        for _ in range(12):
            q, qd = _sublevel_state(rng, robot, law, v, energy)
            if law.energy(robot, q, qd, v) > energy:
                continue
            sample = predictor.predict(q, qd, v)  # sample 0 is the state itself, with its torque
            checked += 1
            for constraint, bound in bounds:
                value = constraint.values(robot, sample)[0]
                assert np.all(value <= bound + 1e-9), (constraint.name, value, bound)
                tightest = max(tightest, float(np.max(value - bound)))
    assert checked >= 250
    assert tightest > -0.05  # some samples come close to the bound: the test can fail


@pytest.mark.parametrize("task", ("cerg_gym/TwoLinkWall-v0", *PANDA_TASKS))
def test_the_contact_energy_limit_is_the_largest_energy_the_bounds_allow(task, rng):
    """Step 2: ``energy_capacity`` in closed form equals a bisection on the bounds themselves."""
    env = gym.make(task).unwrapped
    spec = env.safety_spec
    robot, law = spec.robot, spec.law
    labels = tuple(label for c in spec.hard for label in c.labels(robot))
    for _ in range(10):
        v = rng.uniform(np.maximum(robot.q_lower, -2.5), np.minimum(robot.q_upper, 2.5))
        capacity, binding = energy_capacity(sublevel_bounds(robot, law, spec.hard, v), labels)

        def fits(energy):
            return all(np.all(c.terminal(robot, law, v, energy) <= 0.0) for c in spec.hard)

        if capacity == 0.0:
            assert not fits(1e-12)
            continue
        assert fits(capacity * (1 - 1e-9)) and not fits(capacity * (1 + 1e-6))
        assert binding in labels


# ---------------------------------------------------------------------------------------------- passivity
def _hold(base, v, steps):
    """``steps`` physics steps of the plant with ``v`` held (the law's torque, saturated by the plant): ``V``
    and ``S`` (what the surfaces store by their declared stiffness) at each, whether the surface was touched,
    and the largest torque / limit."""
    spec = base.safety_spec
    robot, law = spec.robot, spec.law
    base.native_plant = False  # the law's torque into the motors, by hand: the Python path's actuation
    compliant = [s for s in spec.soft if s.stiffness is not None]
    energies, stored, touching, torque = [], [], 0, 0.0
    for _ in range(steps):
        q, qd = base.measured_state()
        u = law.torque(robot, q, qd, v)
        torque = max(torque, float(np.max(np.abs(u) / robot.tau_max)))
        base.data.ctrl[: robot.n] = u
        base._apply_external()
        mujoco.mj_step(base.model, base.data)
        touching += base._contact().touching
        q, qd = base.measured_state()
        energies.append(law.energy(robot, q, qd, v))
        stored.append(sum(s.stored_energy(robot, q) for s in compliant))
    return np.array(energies), np.array(stored), touching, torque


def _contact_snapshots(task, episodes, per_episode, seed=0):
    """States of CERG-governed episodes (the scripted policy, then an attack behind the surface) at
    steps in contact that press (the tool's point at ``v`` past its surface, or more than 0.5 N) and whose
    ``v`` the governor certified there (a tick that holds a ``v`` it cannot certify anew, what a surface
    stores counting against it, keeps the guarantee of the tick that certified it), with the governor's
    ``v``: ``(env, data copy, v)`` lists."""
    env = cerg_gym.make(task, filter="cerg", observe_reference=False, normalize_actions=False, **fuzz.TASK_KWARGS.get(task, {}))
    base = env.unwrapped
    from cerg_gym.envs.policies import scripted_policy

    snapshots = []
    robot, tool = base.safety_spec.robot, base.safety_spec.soft[0]
    for episode in range(episodes):
        rng = np.random.default_rng(seed + episode)
        observation, info = env.reset(seed=seed + episode)
        policy, attack = scripted_policy(env), fuzz.AdversarialPolicy(
            "behind_surface", env, rng, fuzz.task_anchors(env, observation))
        taken, touched = 0, None
        for step in range(2500):
            # the scripted policy until 100 steps after its first contact, then the attack
            scripted = touched is None or step < touched + 100
            action = policy(observation) if scripted else attack(observation, info)
            observation, _, terminated, truncated, info = env.step(action)
            if info["safety"]["in_contact"] and touched is None:
                touched = step
            # a hold that presses: in contact with the tool's reference point past the surface, or pressing
            pressing = info["safety"]["in_contact"] and info["cerg"]["feasible"] and (
                tool.distance(robot, env.governor.v) > 0 or info["safety"]["contact_force"] > 0.5)
            if pressing and rng.random() < 0.1 and taken < per_episode:
                state = mujoco.MjData(base.model)
                mujoco.mj_copyData(state, base.model, base.data)
                snapshots.append((state, env.governor.v, info["cerg"]))
                taken += 1
            if terminated or truncated or taken == per_episode:
                break
    return base, snapshots


# the measured energy the tower, declared without a stiffness (a free body that rocks and slides), gives back
# (relative to W at the hold); the wall and the board give back no more than their declared stiffness counts
TOWER_RETURN = 2e-3


@pytest.mark.parametrize("task", ("cerg_gym/TwoLinkWall-v0", *PANDA_TASKS))
def test_with_v_held_the_energy_never_passes_what_was_counted_earlier_in_contact(task):
    """Step 1 (assumptions: passive contact, what a surface stores bounded by its declared stiffness): from
    every instant of a hold, ``V`` stays at or below that instant's ``W = V + S``. The RR wall's ``S`` is its
    exact storage ``1/2 K s^2``, so ``W`` itself never grows there. MuJoCo's wall and board declare an upper
    bound of their stiffness (tests/test_surface_stiffness.py), so ``S`` can count more than a contact pressed
    in stores, and ``W`` can rise, but ``V`` never passes it; the tower is declared without one."""
    base, snapshots = _contact_snapshots(task, episodes=4, per_episode=4)
    assert len(snapshots) >= 6
    worst, touched = 0.0, 0
    for state, v, _ in snapshots:
        mujoco.mj_copyData(base.data, base.model, state)
        energies, stored, touching, torque = _hold(base, v, 300)
        assert torque <= 1.0  # the plant applies the law unsaturated (the certificate's torque limit)
        touched += touching > 50
        counted = energies + stored
        later = np.maximum.accumulate(energies[::-1])[::-1]  # the largest V from each instant on
        worst = max(worst, float(np.max(later - counted)) / counted[0])
        if task == "cerg_gym/TwoLinkWall-v0":
            assert float(np.max(counted - np.minimum.accumulate(counted))) <= 1e-9 * counted[0]
    assert touched >= len(snapshots) // 2  # most holds press on the surface
    allowed = TOWER_RETURN if task == "cerg_gym/PandaPush-v0" else 1e-9
    assert worst <= allowed, worst


def test_the_rr_wall_gives_back_energy_that_v_alone_does_not_count(rr_robot, rr_joint_law):
    """Why S is counted: the arm thrown at the wall at 1 m/s with v where it is, 2 cm in front: V alone
    grows again as the wall's spring pushes the arm back, while V + 1/2 K s^2 does not."""
    env = gym.make("cerg_gym/TwoLinkWall-v0").unwrapped
    env.reset(seed=0)
    wall = env.safety_spec.soft[0]
    q = np.array([1.2, -0.9])
    for _ in range(50):  # Newton on joint 1: the tool 2 cm in front of the wall
        q[0] += (WALL_X - 0.02 - rr_robot.position(q, TOOL)[0]) / rr_robot.jacobian(q, TOOL)[0, 0]
    qd = np.linalg.pinv(rr_robot.jacobian(q, TOOL)[[0, 2]]) @ np.array([1.0, 0.0])  # 1 m/s along +x
    env.data.qpos[:], env.data.qvel[:] = q, qd
    mujoco.mj_forward(env.model, env.data)
    v = q.copy()
    spring, total = [], []
    for _ in range(800):
        q, qd = env.measured_state()
        env.data.ctrl[:2] = rr_joint_law.torque(rr_robot, q, qd, v)
        env._apply_external()
        mujoco.mj_step(env.model, env.data)
        q, qd = env.measured_state()
        V = rr_joint_law.energy(rr_robot, q, qd, v)
        spring.append(V)
        total.append(V + wall.stored_energy(rr_robot, q))
    spring, total = np.array(spring), np.array(total)
    grew = np.max(spring - np.minimum.accumulate(spring)) > 1e-3
    assert grew and wall.stiffness == env.wall_stiffness
    assert np.max(total - np.minimum.accumulate(total)) <= 1e-9 * total[0]


# ---------------------------------------------------------------------------------------------- the whole argument
@pytest.mark.parametrize("task", ("cerg_gym/TwoLinkWall-v0", *PANDA_TASKS))
def test_a_v_certified_in_contact_keeps_every_hard_limit_and_e_max_on_the_plant(task):
    """Step 4: from governed contact states, the certified ``v`` held for 1 s of whatever the contact does:
    no hard value above 0 on the plant, ``V <= E_c <= E_max``."""
    base, snapshots = _contact_snapshots(task, episodes=2, per_episode=4, seed=100)
    spec = base.safety_spec
    robot = spec.robot
    assert len(snapshots) >= 4
    for state, v, cerg in snapshots:
        assert cerg["feasible"] and cerg["contact_energy_limit"] <= spec.E_max
        mujoco.mj_copyData(base.data, base.model, state)
        for _ in range(100):
            _, _, _, _, info = base.step(np.array(v))
            safety = info["safety"]
            assert safety["hard_violation"] <= 1e-6, safety["violated"]
            assert safety["energy"] <= cerg["contact_energy_limit"] * (1 + 1e-6) + (
                TOWER_RETURN * cerg["contact_energy_limit"] if task == "cerg_gym/PandaPush-v0" else 0.0)
    del robot


# ---------------------------------------------------------------------------------------------- recovery
def test_a_v_left_uncertified_by_a_disturbance_is_moved_until_a_margin_is_restored(rr_robot, rr_joint_law):
    """A governor whose held v a disturbance (the arm pushed far from v, at rest) left with a negative
    margin: after ``recovery_ticks`` ticks it moves v towards the measured q, says so, and is certified
    again; never the raw reference."""
    wall = HalfSpace(TOOL, normal=(1.0, 0.0, 0.0), offset=WALL_X, name="wall")
    config = GovernorConfig(delta_s=0.1, horizon=1.5, prediction_dt=0.001, recovery_ticks=3)
    governor = Governor(rr_robot, rr_joint_law, (JointSpeed(), JointTorque()), (wall,), config)
    v0 = np.array([1.2, 0.3])
    governor.reset(v0, np.zeros(2))
    pushed = np.array([2.6, 1.4])  # 16 N m/rad times 1.1 rad on the shoulder plus gravity: over 60 N m
    reference = np.array([0.5, -1.0])
    results = [governor.step(pushed, np.zeros(2), reference) for _ in range(8)]
    assert [r.feasible for r in results[:3]] == [False, False, False]
    assert not any(r.recovering for r in results[:3])
    np.testing.assert_array_equal(results[2].v, v0)  # held, not the reference
    recovered = next(i for i, r in enumerate(results) if r.recovering)
    assert recovered == 3
    moved = results[recovered].v
    assert np.linalg.norm(moved - pushed) < np.linalg.norm(v0 - pushed)  # towards the measured q
    assert np.linalg.norm(moved - reference) > 0.5  # not the raw reference
    assert results[-1].feasible and results[-1].evaluation.delta >= 0


def test_a_recovering_wrapper_says_so_on_the_plant():
    env = cerg_gym.make("cerg_gym/TwoLinkWall-v0", observe_reference=False, normalize_actions=False)
    env.reset(seed=0)
    base = env.unwrapped
    base.data.qpos[:] = [2.6, 1.4]  # the arm thrown far from v (a collision nobody modelled)
    mujoco.mj_forward(base.model, base.data)
    flags = []
    for _ in range(12):
        _, _, _, _, info = env.step(base.task_reference)
        flags.append((info["cerg"]["feasible"], info["cerg"]["recovering"]))
    assert any(recovering for _, recovering in flags)
    assert flags[-1][0]  # certified again



# The adversary's worst wipe episode (cerg-gym attack, energy objective) when the Panda's prediction ran at
# 2 ms: the eraser lifts off, the free-motion certificate sees no contact ahead, and the plant, whose 1 ms
# path strays from the 2 ms prediction by a fraction of a millimetre, grazes the board with twice the
# contact energy limit.
GRAZE = {"task": "cerg_gym/PandaWipe-v0", "seed": 0, "start": "nominal", "steps": 600, "prefix": 214,
         "env_kwargs": {"start_noise": 0.0, "controller": "joint_pd"},  # found from the exact start, plain PD
         "program": {"kind": "limit_push", "delay": 41,
                     "r1": [-0.33992932816208166, 1.8628, 2.9973, 0.0302, -2.9973, -0.1175, 2.9973],
                     "r2": [-2.9973, 1.5701582600248654, 2.9973, -3.1718, 2.9973, 3.8525, 0.9653848841255614]}}


def test_predicting_at_the_plants_step_keeps_a_graze_within_the_contact_limit():
    """Assumption A5 on the plant: with the prediction at the physics step (the task's default) the graze
    stays within the contact energy limit that certified each tick (``V / E_c <= 1``; E_c is 11-12 mJ here,
    under the plain PD the adversary found it with).
    The adversary found it predicting at 2 ms over a 1 s horizon, where it reached twice the limit; since the
    soft field holds the tool's orientation (docs/design.md §9) the same program stays within the limit at
    2 ms too (measured: V / E_c 0.992), so the recipe is kept as a regression at the plant's step."""
    from cerg_gym.training.campaigns import attack

    at_plant_step = attack.replay(GRAZE)
    assert at_plant_step["contact_steps"] > 100
    assert at_plant_step["max_certificate_ratio_in_contact"] <= 1.0
    assert at_plant_step["max_energy_ratio_in_contact"] <= 0.0125 / 0.5  # V <= 12.5 mJ, E_max = 0.5 J
    # the same program under the default law, the bounded damping (E_c 0.16-0.17 J here)
    bounded = attack.replay({**GRAZE, "env_kwargs": {"start_noise": 0.0}})
    assert bounded["max_certificate_ratio_in_contact"] <= 1.0
    assert bounded["max_energy_ratio_in_contact"] <= 1.0
