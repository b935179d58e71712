"""info["safety"] is measured on the plant (MuJoCo's body poses and mass matrix), and the split stepping
(mj_step2, then mj_step1) is MuJoCo's mj_step.

Against definitions computed apart from the code under test: Pinocchio's model for the nominal plant (the
measurement before it moved onto the plant), MuJoCo's dense mass matrix (``mj_fullM`` on a scratch data)
for a plant whose masses are off, and a twin ``MjData`` stepped by plain ``mj_step`` for the physics.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import cerg_gym
from cerg_gym.envs.policies import scripted_policy
from cerg_gym.metrics import hard_violations
from cerg_gym.prediction import Trajectory
from cerg_gym.training.campaigns.mismatch import CASES, perturb_plant

TASKS = ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")


def _unwrapped(task):
    import gymnasium as gym

    return gym.make(task).unwrapped


def _recorded_states(env):
    """The arm states the env's plant recorded in its last step (one per physics step), either path."""
    samples = env._samples
    return list(zip(samples.q[: samples.count].copy(), samples.qd[: samples.count].copy()))


PLANTS = [(task, "python") for task in TASKS] + [(task, "native") for task in TASKS[1:]]


def _policy_with_noise(env, rng):
    policy = scripted_policy(env)
    robot = env.safety_spec.robot

    def act(observation):
        action = np.asarray(policy(observation), dtype=float) + rng.normal(0.0, 0.05, size=robot.n)
        return np.clip(action, robot.q_lower, robot.q_upper)

    return act


@pytest.mark.parametrize("task, plant", PLANTS)
def test_the_plant_measurement_equals_the_model_one_on_the_nominal_plant(task, plant):
    env = _unwrapped(task)
    env.native_plant = plant == "native"
    spec = env.safety_spec
    robot, law = spec.robot, spec.law
    rng = np.random.default_rng(3)
    observation, _ = env.reset(seed=3)
    act = _policy_with_noise(env, rng)
    compared_points = 0
    for _ in range(60):
        action = act(observation)
        observation, _, terminated, truncated, info = env.step(action)
        states = _recorded_states(env)
        qs = np.array([q for q, _ in states])
        qds = np.array([qd for _, qd in states])
        # the old measurement: Pinocchio's M and forward kinematics, point by point
        energies = [law.energy(robot, q, qd, env.applied_reference) for q, qd in zip(qs, qds)]
        assert info["safety"]["energy"] == pytest.approx(max(energies), rel=1e-9, abs=1e-12)
        points = {point: np.array([robot.position(q, point) for q in qs]) for point in env._recorder.points}
        plant = env._samples.positions()
        for i, point in enumerate(env._recorder.points):
            np.testing.assert_allclose(plant[:, i], points[point], rtol=0, atol=1e-9)
            compared_points += len(qs)
        old = Trajectory(qs, qds, np.zeros_like(qs), points, spec.physics_dt)
        worst, _ = hard_violations(robot, [c for c in spec.hard if c.points], old)
        plant_worst, _ = hard_violations(robot, [c for c in spec.hard if c.points],
                                         Trajectory(qs, qds, np.zeros_like(qs),
                                                    {p: plant[:, i] for i, p in enumerate(env._recorder.points)},
                                                    spec.physics_dt))
        assert plant_worst == pytest.approx(worst, abs=1e-9)
        if terminated or truncated:
            break
    assert compared_points > 0 or not env._recorder.points


@pytest.mark.parametrize("plant", ("python", "native"))
def test_under_a_mass_mismatch_the_energy_is_the_plants_not_the_models(plant):
    env = _unwrapped("cerg_gym/PandaWallSlide-v0")
    env.native_plant = plant == "native"
    case = next(case for case in CASES if case.name == "mass+10%")
    observation, _ = env.reset(seed=0)
    perturb_plant(env, case, np.random.default_rng(0))
    spec = env.safety_spec
    robot, law = spec.robot, spec.law
    scratch = mujoco.MjData(env.model)
    full = np.zeros((env.model.nv, env.model.nv))
    dofs = env.arm_dof_indices
    far = np.clip(env.start_configuration + 0.6, robot.q_lower, robot.q_upper)  # a large move: kinetic energy
    differences = []
    for _ in range(40):
        _, _, _, _, info = env.step(far)
        states = _recorded_states(env)
        plant_energies, model_energies = [], []
        for q, qd in states:
            scratch.qpos[:] = env.data.qpos
            scratch.qpos[env._recorder.qpos_index] = q
            mujoco.mj_forward(env.model, scratch)
            mujoco.mj_fullM(env.model, scratch, full)
            mass = full[np.ix_(dofs, dofs)]
            plant_energies.append(0.5 * qd @ mass @ qd + law.potential(robot, q, far))
            model_energies.append(law.energy(robot, q, qd, far))
        assert info["safety"]["energy"] == pytest.approx(max(plant_energies), rel=1e-9, abs=1e-12)
        differences.append(abs(max(plant_energies) - max(model_energies)) / max(model_energies))
    # heavier links: the plant's kinetic energy exceeds the model's while the arm moves
    assert max(differences) > 1e-3


@pytest.mark.parametrize("task", ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0"))
def test_split_stepping_is_mj_step_to_the_bit(task):
    env = _unwrapped(task)
    env.native_plant = False  # the Python path's stepping (the native plant's: the next test)
    observation, _ = env.reset(seed=1)
    twin = mujoco.MjData(env.model)
    mujoco.mj_copyData(twin, env.model, env.data)
    apply_external = env._apply_external

    def apply_and_step_twin():
        apply_external()
        twin.ctrl[:] = env.data.ctrl
        twin.qfrc_applied[:] = env.data.qfrc_applied
        mujoco.mj_step(env.model, twin)

    env._apply_external = apply_and_step_twin
    act = _policy_with_noise(env, np.random.default_rng(1))
    touched = False
    for k in range(150):
        observation, _, terminated, truncated, info = env.step(act(observation))
        touched |= bool(info["safety"]["in_contact"])
        np.testing.assert_array_equal(env.data.qpos, twin.qpos)
        np.testing.assert_array_equal(env.data.qvel, twin.qvel)
        if k == 75:  # a state written between steps (as a test or a user may): the step runs mj_step1 again
            env.data.qvel[env.arm_dof_indices] += 0.1
            twin.qvel[:] = env.data.qvel
        if terminated or truncated:
            break
    assert env.data.time == twin.time > 0
    assert touched or task == "cerg_gym/TwoLinkWall-v0"  # the Panda runs compared contact physics too


@pytest.mark.parametrize("task", TASKS[1:])
def test_the_native_plant_is_mj_step_to_the_bit(task):
    """One rollout per env step is MuJoCo's own mj_step of the PD actuators, from the same state and warm
    start, sleeping islands included (the tower sleeps until touched)."""
    env = _unwrapped(task)
    assert env.native_plant
    observation, _ = env.reset(seed=1)
    twin = mujoco.MjData(env.model)
    mujoco.mj_copyData(twin, env.model, env.data)
    act = _policy_with_noise(env, np.random.default_rng(1))
    touched = False
    for _ in range(150):
        action = act(observation)
        twin.ctrl[env._native._actuators] = action
        for _ in range(env.frame_skip):
            mujoco.mj_step(env.model, twin)
        observation, _, terminated, truncated, info = env.step(action)
        touched |= bool(info["safety"]["in_contact"])
        np.testing.assert_array_equal(env.data.qpos, twin.qpos)
        np.testing.assert_array_equal(env.data.qvel, twin.qvel)
        if terminated or truncated:
            break
    assert env.data.time == twin.time > 0
    assert touched


@pytest.mark.parametrize("task", TASKS[1:])
@pytest.mark.parametrize("case", ("nominal", *(pytest.param(case, marks=pytest.mark.slow)  # 4-5 s each: make test-slow
                                               for case in ("mass+10%", "mass-10%,friction2%", "unfiltered"))))
def test_the_native_plant_steps_and_measures_as_the_python_path(task, case):
    """The same actions on the native plant and on the Python path (the law on Pinocchio, MuJoCo's arrays
    read at every physics step): the same states and info["safety"] to 1e-9, in free motion and in contact,
    on the nominal plant and on one whose masses and friction are off (the controller compensating the
    nominal gravity either way), and with the torque saturated (the commanded torque beyond the limit)."""
    import gymnasium as gym

    recorded = cerg_gym.make(task, filter="none" if case == "unfiltered" else "cerg", observe_reference=False,
                             normalize_actions=False)
    observation, _ = recorded.reset(seed=2)
    policy, actions = scripted_policy(recorded), []
    robot = recorded.unwrapped.safety_spec.robot
    far = np.clip(recorded.unwrapped.measured_state()[0] + 1.0, robot.q_lower, robot.q_upper)
    # the wall slide's first contact comes after 450-600 steps
    for k in range(700 if task == "cerg_gym/PandaWallSlide-v0" and case == "nominal" else 300):
        action = far if case == "unfiltered" and k < 40 else policy(observation)
        observation, *_ = recorded.step(action)
        actions.append(recorded.unwrapped.applied_reference)
    runs = []
    for native in (False, True):
        env = gym.make(task).unwrapped
        env.native_plant = native
        env.reset(seed=2)
        if case != "nominal" and case != "unfiltered":
            mismatch = next(c for c in CASES if c.name == case)
            perturb_plant(env, mismatch, np.random.default_rng(0))
        steps = []
        for action in actions:
            observation, reward, terminated, truncated, info = env.step(action)
            steps.append((env.measured_state(), observation, reward, info))
            if terminated or truncated:
                break
        runs.append(steps)
    python, native = runs
    assert len(python) == len(native)
    in_contact = saturated = False
    for (state_p, obs_p, reward_p, info_p), (state_n, obs_n, reward_n, info_n) in zip(python, native):
        np.testing.assert_allclose(state_n[0], state_p[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(state_n[1], state_p[1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(obs_n, obs_p, rtol=1e-9, atol=1e-9)
        assert reward_n == pytest.approx(reward_p, rel=1e-9, abs=1e-9)
        for key, value in info_p["safety"].items():
            if isinstance(value, (bool, tuple, str)):
                assert info_n["safety"][key] == value, key
            else:
                assert info_n["safety"][key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
        in_contact |= info_p["safety"]["in_contact"]
        saturated |= info_p["safety"]["torque_ratio"] > 1.0
    assert in_contact or case != "nominal"  # the plant off the model may not reach the surface in time
    assert saturated == (case == "unfiltered")


@pytest.mark.parametrize("task", TASKS[1:])
def test_the_compiled_reading_of_the_native_plant_is_the_readable_one(task):
    """The native plant's one compiled pass over a step's sensors (points, kinetic energy, contacts, the
    law's potential, the extremes and ratios the measurement reduces) against its readable numpy methods and
    the law's own potential, step by step along a CERG episode that touches its surface."""
    from cerg_gym.prediction import chain_kernel

    if not chain_kernel.AVAILABLE:
        pytest.skip("numba is not importable: the native plant reads its sensors with the numpy methods")
    env = cerg_gym.make(task, filter="cerg", observe_reference=False, normalize_actions=False)
    base = env.unwrapped
    native, spec = base._native, base.safety_spec
    observation, _ = env.reset(seed=0)
    policy = scripted_policy(env)
    touched = reduced = 0
    for _ in range(700 if task == "cerg_gym/PandaWallSlide-v0" else 300):
        observation, _, terminated, truncated, info = env.step(policy(observation))
        np.testing.assert_allclose(native.positions(), native.readable_positions(), rtol=0, atol=1e-13)
        np.testing.assert_allclose(native.kinetic_energy(), native.readable_kinetic_energy(), rtol=1e-12, atol=1e-15)
        for name, (touching, force) in native.readable_contacts().items():
            compiled_touching, compiled_force = native.contacts()[name]
            np.testing.assert_array_equal(compiled_touching, touching)
            np.testing.assert_allclose(compiled_force, force, rtol=1e-12, atol=1e-12)
        count = native.count
        qs, qds, us = native.q[:count], native.qd[:count], native.torques[:count]
        if native.reduced:
            reduced += 1
            np.testing.assert_allclose(native.potentials, spec.law.potentials(spec.robot, qs, base.applied_reference),
                                       rtol=1e-12, atol=1e-15)
            joints = np.concatenate([qs, qds, us], axis=1)
            np.testing.assert_array_equal(native.packed, np.stack([joints.min(axis=0), joints.max(axis=0)]))
            assert native.ratios == (float((np.abs(qds) / spec.robot.qd_max).max()),
                                     float((np.abs(us) / spec.robot.tau_max).max()))
        touched += info["safety"]["in_contact"]
        if terminated or truncated:
            break
    assert touched > 0 and reduced > 0


def test_the_native_plant_runs_the_joint_pd_only():
    import gymnasium as gym

    from cerg_gym.errors import ConfigError

    env = gym.make("cerg_gym/PandaWipe-v0").unwrapped
    assert env.native_plant and env.native_plant_available
    impedance = gym.make("cerg_gym/PandaWipe-v0", controller="cartesian_impedance").unwrapped
    assert not impedance.native_plant and not impedance.native_plant_available
    with pytest.raises(ConfigError, match="CartesianImpedance is not a GovernedLaw"):  # names the part
        impedance.native_plant = True
    two_link = gym.make("cerg_gym/TwoLinkWall-v0").unwrapped  # its wall is a Python force
    assert not two_link.native_plant_available
    # an experiment's law on the same plant moves the env to the Python path, and back
    original = env.safety_spec
    env.set_safety_spec(impedance.safety_spec)
    assert not env.native_plant
    env.set_safety_spec(original)
    assert env.native_plant


def test_a_plant_whose_bodies_are_not_the_models_frames_is_refused():
    from cerg_gym.envs.plant import PlantRecorder
    from cerg_gym.errors import ModelError

    env = _unwrapped("cerg_gym/PandaWallSlide-v0")
    model = env.model
    body = model.body("panda_link4").id
    model.body_pos[body] += (0.0, 0.0, 0.01)  # the plant's link 4 one centimetre off the model's
    with pytest.raises(ModelError, match="from where the governor's model puts it"):
        PlantRecorder(model, env.safety_spec.robot, env._recorder.points, capacity=10)


def test_plant_sensors_refuse_what_they_cannot_watch():
    from cerg_gym.envs import panda_model as pm
    from cerg_gym.envs.native import add_plant_sensors
    from cerg_gym.errors import ModelError

    spec = pm.build_panda_spec()
    with pytest.raises(ModelError, match="no body 'base'"):
        add_plant_sensors(spec, "base", soft_geoms=[])
    wall = spec.worldbody.add_geom(name="wall", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1], pos=[1, 0, 0])
    spec.add_pair(geomname1="wall", geomname2="wall")
    with pytest.raises(ModelError, match="explicit contact pairs"):
        add_plant_sensors(spec, pm.BASE_BODY, soft_geoms=[wall])


@pytest.mark.parametrize("task", TASKS[1:])
def test_the_measured_hard_violations_are_the_readable_ones(task):
    """The env measures its hard constraints with the compiled margins' kernel on the step's extremes and
    positions; metrics.hard_violations over the same samples, as a Trajectory, must give the same worst
    value and names. Unfiltered references across the joint range make the arm break its limits."""
    env = _unwrapped(task)
    spec = env.safety_spec
    robot = spec.robot
    rng = np.random.default_rng(11)
    env.reset(seed=11)
    violating = 0
    for step in range(120):
        if step % 30 == 0:
            reference = rng.uniform(robot.q_lower, robot.q_upper)
        _, _, terminated, truncated, info = env.step(reference)
        samples = env._samples
        count = samples.count
        positions = samples.positions()
        trajectory = Trajectory(samples.q[:count], samples.qd[:count], samples.torques[:count],
                                {point: positions[:, i] for i, point in enumerate(samples.points)},
                                spec.physics_dt)
        worst, names = hard_violations(robot, spec.hard, trajectory)
        safety = info["safety"]
        undeclared = 1.0 if safety["undeclared_contact"] else 0.0
        assert safety["hard_violation"] == max(worst, undeclared)
        assert set(safety["violated"]) - {"undeclared_contact", "energy_in_contact"} == set(names)
        violating += worst > 0
        if terminated or truncated:
            env.reset(seed=step)
    assert violating > 10  # the comparison covered steps that break limits


@pytest.mark.parametrize("native", (True, False))
def test_a_new_spec_on_a_point_the_old_one_did_not_read_is_measured(native):
    """An experiment's spec may constrain a point the task's did not (a forbidden plane under link 3): the env
    then measures that point, on either plant path, and a violation of it is a hard violation."""
    import dataclasses

    import gymnasium as gym

    from cerg_gym import HalfSpace
    from cerg_gym.robot import PointRef

    env = gym.make("cerg_gym/PandaWallSlide-v0").unwrapped
    spec = env.safety_spec
    point = PointRef("panda_link3")
    assert point not in spec.points
    env.reset(seed=0)
    height = float(spec.robot.position(env.measured_state()[0], point)[2])
    floor = HalfSpace(point, normal=(0.0, 0.0, 1.0), offset=height - 0.01, scale=0.01, name="low ceiling")
    env.set_safety_spec(dataclasses.replace(spec, hard=spec.hard + (floor,)))
    env.native_plant = native
    _, _, _, _, info = env.step(env.measured_state()[0])
    assert "low ceiling" in info["safety"]["violated"] and info["safety"]["hard_violation"] > 0.5
