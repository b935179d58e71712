"""The mathematics of the governor, checked numerically on the RR arm (paper Secs. 3-4).

Models are real (Pinocchio from the URDF, MuJoCo from the same file); nothing is mocked.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from cerg_gym import GovernorConfig, HalfSpace, JointRange, JointSpeed, JointTorque, PointRef
from cerg_gym.governor import Governor
from cerg_gym.margins import compose, energy_margin, trajectory_margin
from cerg_gym.navigation import attraction, hard_repulsion, soft_repulsion
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.envs.two_link import URDF_PATH, WALL_X

WALL = HalfSpace(PointRef("tool"), normal=(1.0, 0.0, 0.0), offset=WALL_X, name="wall")
HARD = (JointSpeed(), JointTorque())
# joint ranges tighter than the URDF's +-pi, so that range constraints bind in these tests
RANGE = JointRange()


def random_state(rng, robot, speed=1.0):
    q = rng.uniform(-2.5, 2.5, size=robot.n)
    return q, rng.uniform(-speed, speed, size=robot.n)


def finite_difference(function, x, step=1e-6):
    columns = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = step
        columns.append((np.asarray(function(x + dx)) - np.asarray(function(x - dx))) / (2 * step))
    return np.stack(columns, axis=-1)


# ---------------------------------------------------------------------------- the two models agree
def test_mujoco_and_pinocchio_models_of_the_rr_arm_agree(rr_robot, rng):
    spec = mujoco.MjSpec.from_file(str(URDF_PATH))
    spec.compiler.fusestatic = False
    model = spec.compile()
    data = mujoco.MjData(model)
    tool_body = model.body("tool").id
    for _ in range(30):
        q, qd = random_state(rng, rr_robot)
        data.qpos[:], data.qvel[:] = q, 0.0
        mujoco.mj_forward(model, data)
        mass = np.zeros((2, 2))
        mujoco.mj_fullM(model, data, mass)
        np.testing.assert_allclose(mass, rr_robot.mass(q), atol=1e-10)
        np.testing.assert_allclose(data.qfrc_bias, rr_robot.gravity(q), atol=1e-10)
        np.testing.assert_allclose(data.xpos[tool_body], rr_robot.position(q, PointRef("tool")), atol=1e-12)


# ---------------------------------------------------------------------------- Jacobians vs finite differences
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.1, -0.2, 0.05)])
def test_point_jacobian_matches_finite_differences(rr_robot, rng, offset):
    point = PointRef("link2", offset)
    for _ in range(10):
        q, _ = random_state(rng, rr_robot)
        numeric = finite_difference(lambda x: rr_robot.position(x, point), q)
        np.testing.assert_allclose(rr_robot.jacobian(q, point), numeric, atol=1e-7)


def test_gravity_jacobian_matches_finite_differences(rr_robot, rng):
    for _ in range(10):
        q, _ = random_state(rng, rr_robot)
        np.testing.assert_allclose(rr_robot.gravity_jacobian(q), finite_difference(rr_robot.gravity, q), atol=1e-5)


def test_surface_gradient_and_torque_repulsion_match_finite_differences(rr_robot, rng):
    torque = JointTorque()
    for _ in range(10):
        q, _ = random_state(rng, rr_robot)
        numeric = finite_difference(lambda x: WALL.distance(rr_robot, x), q)
        np.testing.assert_allclose(WALL.gradient(rr_robot, q), numeric, atol=1e-7)
        # the torque field points down the gradient of each steady-state component
        gradient = finite_difference(lambda x: torque.steady_state(rr_robot, x), q)  # (m, n)
        expected = -gradient / np.linalg.norm(gradient, axis=1, keepdims=True)
        np.testing.assert_allclose(torque.repulsion(rr_robot, q), expected, atol=1e-5)


def test_surface_repulsion_is_the_normalised_pseudo_inverse_of_the_normal(rr_robot, rng):
    for _ in range(10):
        q, _ = random_state(rng, rr_robot)
        direction = np.linalg.pinv(rr_robot.jacobian(q, WALL.point)) @ np.array([1.0, 0.0, 0.0])
        unit = WALL.repulsion(rr_robot, q)[0]
        np.testing.assert_allclose(unit, -direction / np.linalg.norm(direction), atol=1e-12)
        assert WALL.gradient(rr_robot, q) @ unit < 0  # moving along it leaves the surface


# ---------------------------------------------------------------------------- navigation field
def test_attraction_has_norm_at_most_one(rng):
    for _ in range(200):
        v, r = rng.normal(size=2), rng.normal(size=2) * rng.choice([1e-3, 1.0, 10.0])
        rho = attraction(v, v + r, eta=0.05)
        assert np.linalg.norm(rho) <= 1.0 + 1e-12
        if np.linalg.norm(r) >= 0.05:
            assert np.linalg.norm(rho) == pytest.approx(1.0)
        else:
            np.testing.assert_allclose(rho, r / 0.05)


def _reference_at_depth(robot, depth):
    """A configuration whose tool is ``depth`` [m] beyond the wall (bisection along joint 1)."""
    low, high = 0.2, np.pi / 2  # s(low) > 0.3 > s(high) for q2 = -0.6
    for _ in range(80):
        mid = 0.5 * (low + high)
        if WALL.distance(robot, np.array([mid, -0.6])) > depth:
            low = mid
        else:
            high = mid
    return np.array([0.5 * (low + high), -0.6])


def test_soft_repulsion_is_zero_outside_and_unit_at_depth_delta_s(rr_robot, rng):
    delta_s = 0.1
    for _ in range(50):
        v, _ = random_state(rng, rr_robot)
        if WALL.distance(rr_robot, v) < 0:
            assert np.all(soft_repulsion(rr_robot, [WALL], v, delta_s) == 0.0)
    v = _reference_at_depth(rr_robot, delta_s)
    assert WALL.distance(rr_robot, v) == pytest.approx(delta_s, abs=1e-9)
    assert np.linalg.norm(soft_repulsion(rr_robot, [WALL], v, delta_s)) == pytest.approx(1.0, abs=1e-8)
    deeper = _reference_at_depth(rr_robot, 2 * delta_s)
    assert np.linalg.norm(soft_repulsion(rr_robot, [WALL], deeper, delta_s)) == pytest.approx(2.0, abs=1e-7)


def test_hard_repulsion_is_zero_far_away_and_unit_at_delta_h(rr_robot):
    zeta, delta_h = 0.3, 0.1
    far = np.zeros(2)
    assert np.all(hard_repulsion(rr_robot, [RANGE], far, zeta, delta_h) == 0.0)
    # joint 1 at delta_h (scale 1 rad) below its upper limit: a unit push down joint 1
    v = np.array([rr_robot.q_upper[0] - delta_h, 0.0])
    np.testing.assert_allclose(hard_repulsion(rr_robot, [RANGE], v, zeta, delta_h), [-1.0, 0.0], atol=1e-12)


# ---------------------------------------------------------------------------- energy along predictions
@pytest.mark.parametrize("law_name", ["rr_joint_law", "rr_ee_law"])
def test_energy_never_grows_along_a_prediction_with_constant_v(rr_robot, rng, law_name, request):
    law = request.getfixturevalue(law_name)
    predictor = ReferencePredictor(rr_robot, law, dt=0.001, steps=1500)
    worst = -np.inf
    for _ in range(10):
        q, qd = random_state(rng, rr_robot, speed=2.0)
        v = q + rng.uniform(-0.8, 0.8, size=2)
        trajectory = predictor.predict(q, qd, v)
        energy = np.array([law.energy(rr_robot, a, b, v) for a, b in zip(trajectory.q, trajectory.qd)])
        worst = max(worst, float(np.max(np.diff(energy) / max(energy[0], 1e-12))))
    # symplectic Euler dissipates like the continuous law up to O(dt^2) per step: allow 1e-6 of V(0)
    assert worst <= 1e-6


# ---------------------------------------------------------------------------- sublevel-set bounds
@pytest.mark.parametrize("law_name", ["rr_joint_law", "rr_ee_law"])
def test_terminal_bounds_hold_over_sampled_sublevel_sets(rr_robot, rng, law_name, request):
    """Every state with V(x, v) <= E satisfies c(x) <= terminal(v, E): the closure is conservative."""
    law = request.getfixturevalue(law_name)
    constraints = [JointSpeed(), JointTorque(), WALL] + ([RANGE] if law_name == "rr_joint_law" else [])
    checked = 0
    for _ in range(20):
        v = rng.uniform(-2.0, 2.0, size=2)
        energy = float(rng.uniform(0.01, 2.0))
        bounds = {c.name: c.terminal(rr_robot, law, v, energy) for c in constraints}
        reach = np.sqrt(2 * energy / 16.0)  # kp = 16 for both laws
        for _ in range(100):
            q = v + rng.uniform(-reach, reach, size=2)
            qd = rng.uniform(-1, 1, size=2) * np.sqrt(2 * energy * rr_robot.inverse_mass_bound)
            if law.energy(rr_robot, q, qd, v) > energy:
                continue
            checked += 1
            u = law.torque(rr_robot, q, qd, v)
            sample = ReferencePredictor(rr_robot, law, 0.001, 1, [WALL.point]).predict(q, qd, v)
            values = {
                "joint_speed": np.abs(qd) / rr_robot.qd_max - 1,
                "joint_torque": np.abs(u) / rr_robot.tau_max - 1,
                "wall": np.array([WALL.distance(rr_robot, q) / WALL.scale]),
                "joint_range": RANGE.values(rr_robot, sample)[0],
            }
            for name, bound in bounds.items():
                assert np.all(values[name] <= bound + 1e-12), (name, values[name], bound)
    assert checked > 200


# ---------------------------------------------------------------------------- Definition 1
def _margin(robot, law, constraints, q, qd, v, dt=0.001, horizon=1.5):
    trajectory = ReferencePredictor(robot, law, dt, round(horizon / dt), [WALL.point]).predict(q, qd, v)
    terminal = law.energy(robot, trajectory.q[-1], trajectory.qd[-1], v)
    return trajectory_margin(robot, law, constraints, trajectory, v, terminal, kappa=1.0)


def test_positive_hard_margin_implies_the_long_run_prediction_satisfies_the_constraints(rr_robot, rr_joint_law, rng):
    """A 1.5 s horizon closed by the terminal condition certifies a 10 s prediction."""
    certified = 0
    for _ in range(40):
        q, qd = random_state(rng, rr_robot, speed=2.0)
        v = q + rng.uniform(-1.0, 1.0, size=2)
        if _margin(rr_robot, rr_joint_law, HARD, q, qd, v).value < 0:
            continue
        certified += 1
        long_run = ReferencePredictor(rr_robot, rr_joint_law, 0.001, 10_000).predict(q, qd, v)
        for constraint in HARD:
            assert np.all(constraint.values(rr_robot, long_run) <= 0)
    assert certified >= 5


@pytest.mark.slow  # 6 s: make test-slow
def test_hard_and_soft_margins_never_decrease_along_the_real_closed_loop(rr_robot, rr_joint_law, rng):
    """Lemma 1 and Proposition 1 on the MuJoCo plant, ``v`` held, away from the wall."""
    import gymnasium as gym

    env = gym.make("cerg_gym/TwoLinkWall-v0").unwrapped
    checked = 0
    for _ in range(8):
        env.reset(seed=int(rng.integers(1 << 30)))
        q0 = np.array([rng.uniform(1.2, 2.2), rng.uniform(-0.5, 1.5)])
        env.data.qpos[:], env.data.qvel[:] = q0, rng.uniform(-1, 1, size=2)
        mujoco.mj_forward(env.model, env.data)
        v = q0 + rng.uniform(-0.4, 0.4, size=2)
        q, qd = env.measured_state()
        hard = [_margin(rr_robot, rr_joint_law, HARD, q, qd, v).value]
        soft = [_margin(rr_robot, rr_joint_law, [WALL], q, qd, v).value]
        for _ in range(15):
            _, _, _, _, info = env.step(v)
            assert not info["safety"]["in_contact"]
            q, qd = env.measured_state()
            hard.append(_margin(rr_robot, rr_joint_law, HARD, q, qd, v).value)
            soft.append(_margin(rr_robot, rr_joint_law, [WALL], q, qd, v).value)
        checked += 1
        assert np.all(np.diff(hard) >= -1e-9), np.diff(hard).min()
        assert np.all(np.diff(soft) >= -1e-9), np.diff(soft).min()
    assert checked == 8


def test_margins_are_positive_at_strictly_admissible_equilibria(rr_robot, rr_joint_law, rng):
    """Definition 1, last property: x = [v; 0] with c(v) <= -delta gives Delta >= epsilon > 0."""
    for _ in range(20):
        v = rng.uniform(-2.5, 2.5, size=2)
        steady = np.concatenate([c.steady_state(rr_robot, v) for c in HARD])
        margin = _margin(rr_robot, rr_joint_law, HARD, v, np.zeros(2), v).value
        assert margin == pytest.approx(-steady.max(), abs=1e-9)
        assert margin > 0


def test_energy_margin_and_composition():
    assert energy_margin(0.25, 0.5, kappa=2.0) == pytest.approx(1.0)
    assert energy_margin(0.75, 0.5, kappa=2.0) == pytest.approx(-1.0)
    assert energy_margin(0.0, 0.0, kappa=2.0) == -np.inf  # no contact energy allowed at all
    # (hard AND no contact) OR energy (the energy margin includes the hard limits over its sublevel set)
    assert compose(1.0, -1.0, 0.5) == 0.5
    assert compose(1.0, 0.3, -1.0) == 0.3
    assert compose(-0.1, 2.0, -0.5) == -0.1
    assert compose(1.0, -1.0, -0.2) == -0.2


def test_governor_composes_the_margins_of_theorem_1(rr_robot, rr_joint_law, rng):
    config = GovernorConfig(E_max=0.3, horizon=0.5, prediction_dt=0.002)
    governor = Governor(rr_robot, rr_joint_law, HARD, (WALL,), config)
    kinds = set()
    for _ in range(40):
        q, qd = random_state(rng, rr_robot)
        v = q + rng.uniform(-0.3, 0.3, size=2)
        ev = governor.evaluate(q, qd, v)
        assert ev.delta == max(min(ev.delta_hard, ev.delta_soft), ev.delta_energy)
        assert ev.contact_energy_limit <= 0.3
        assert ev.delta_energy == pytest.approx(
            config.kappa_E * (ev.contact_energy_limit - ev.energy) / ev.contact_energy_limit)
        if min(ev.delta_hard, ev.delta_soft) >= ev.delta_energy:
            expected = "hard:" if ev.delta_hard <= ev.delta_soft else "soft:wall"
            assert ev.binding.startswith(expected)
        else:
            assert ev.binding == ("energy" if ev.contact_energy_binding == "E_max"
                                  else f"energy:{ev.contact_energy_binding}")
        kinds.add(ev.binding.split(":")[0])
    assert kinds == {"hard", "soft", "energy"}


def test_reference_predictor_reproduces_the_mujoco_plant_at_its_step(rr_robot, rr_joint_law, rng):
    import gymnasium as gym

    env = gym.make("cerg_gym/TwoLinkWall-v0").unwrapped
    env.reset(seed=0)
    q, qd = env.measured_state()
    v = q + np.array([-0.3, 0.4])
    trajectory = ReferencePredictor(rr_robot, rr_joint_law, 0.001, 200).predict(q, qd, v)
    for step in range(20):
        env.step(v)
        q, qd = env.measured_state()
        np.testing.assert_allclose(q, trajectory.q[10 * (step + 1)], atol=1e-9)
        np.testing.assert_allclose(qd, trajectory.qd[10 * (step + 1)], atol=1e-9)
