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
from cerg_gym.training.mismatch import CASES, perturb_plant

TASKS = ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")


def _unwrapped(task):
    import gymnasium as gym

    return gym.make(task).unwrapped


def _capture_states(env):
    """Make ``env`` keep a copy of MuJoCo's arm state at every physics step it records; returns the list."""
    recorder, states = env._recorder, []
    record = recorder.record

    def record_and_keep(data):
        record(data)
        states.append((data.qpos[recorder.qpos_index].copy(), data.qvel[recorder.dof_index].copy()))

    recorder.record = record_and_keep
    return states


def _policy_with_noise(env, rng):
    policy = scripted_policy(env)
    robot = env.safety_spec.robot

    def act(observation):
        action = np.asarray(policy(observation), dtype=float) + rng.normal(0.0, 0.05, size=robot.n)
        return np.clip(action, robot.q_lower, robot.q_upper)

    return act


@pytest.mark.parametrize("task", TASKS)
def test_the_plant_measurement_equals_the_model_one_on_the_nominal_plant(task):
    env = _unwrapped(task)
    spec = env.safety_spec
    robot, law = spec.robot, spec.law
    rng = np.random.default_rng(3)
    observation, _ = env.reset(seed=3)
    act = _policy_with_noise(env, rng)
    states = _capture_states(env)
    compared_points = 0
    for _ in range(60):
        states.clear()
        action = act(observation)
        observation, _, terminated, truncated, info = env.step(action)
        qs = np.array([q for q, _ in states])
        qds = np.array([qd for _, qd in states])
        # the old measurement: Pinocchio's M and forward kinematics, point by point
        energies = [law.energy(robot, q, qd, env.applied_reference) for q, qd in zip(qs, qds)]
        assert info["safety"]["energy"] == pytest.approx(max(energies), rel=1e-9, abs=1e-12)
        points = {point: np.array([robot.position(q, point) for q in qs]) for point in env._recorder.points}
        plant = env._recorder.positions()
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


def test_under_a_mass_mismatch_the_energy_is_the_plants_not_the_models():
    env = _unwrapped("cerg_gym/PandaWallSlide-v0")
    case = next(case for case in CASES if case.name == "mass+10%")
    observation, _ = env.reset(seed=0)
    perturb_plant(env, case, np.random.default_rng(0))
    spec = env.safety_spec
    robot, law = spec.robot, spec.law
    states = _capture_states(env)
    scratch = mujoco.MjData(env.model)
    full = np.zeros((env.model.nv, env.model.nv))
    dofs = env.arm_dof_indices
    far = np.clip(env.start_configuration + 0.6, robot.q_lower, robot.q_upper)  # a large move: kinetic energy
    differences = []
    for _ in range(40):
        states.clear()
        _, _, _, _, info = env.step(far)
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


def test_a_plant_whose_bodies_are_not_the_models_frames_is_refused():
    from cerg_gym.envs.plant import PlantRecorder
    from cerg_gym.errors import ModelError

    env = _unwrapped("cerg_gym/PandaWallSlide-v0")
    model = env.model
    body = model.body("panda_link4").id
    model.body_pos[body] += (0.0, 0.0, 0.01)  # the plant's link 4 one centimetre off the model's
    with pytest.raises(ModelError, match="from where the governor's model puts it"):
        PlantRecorder(model, env.safety_spec.robot, env._recorder.points, capacity=10)
