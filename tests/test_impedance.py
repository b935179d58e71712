"""The Panda tasks with the paper's ungoverned baseline, ``controller="cartesian_impedance"``, on the real
simulator: Gymnasium API, the law the plant runs (and whose energy it reports), the tool frame the law
controls, the refusal of a governor, bad settings, and the scripted policies making progress from the
nominal start without a filter.

No mocks: every test compiles the MuJoCo scene and the Pinocchio model from the Panda URDF.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on a headless machine

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from cerg_gym.controllers import JointPD  # noqa: E402
from cerg_gym.impedance import CartesianImpedance  # noqa: E402
from cerg_gym.errors import ConfigError, ModelError  # noqa: E402
from cerg_gym.wrapper import CERGWrapper  # noqa: E402
from cerg_gym.envs import push, wall_slide, wipe  # noqa: E402
from cerg_gym.envs.policies import scripted_policy  # noqa: E402

MODULES = {"wall_slide": wall_slide, "wipe": wipe, "push": push}
CLASSES = {"wall_slide": wall_slide.PandaWallSlideEnv, "wipe": wipe.PandaWipeEnv, "push": push.PandaPushEnv}


@pytest.fixture(scope="module")
def envs():
    made = {name: cls(controller="cartesian_impedance") for name, cls in CLASSES.items()}
    yield made
    for env in made.values():
        env.close()


# ------------------------------------------------------------------------------------------------ API
@pytest.mark.parametrize("name", sorted(CLASSES))
def test_check_env_passes_with_the_impedance_controller(name):
    env = CLASSES[name](controller="cartesian_impedance")
    check_env(env, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_the_spec_publishes_the_tasks_default_tuning_on_its_tool_frame(envs, name):
    env, module = envs[name], MODULES[name]
    law, robot = env.safety_spec.law, env.safety_spec.robot
    assert env.controller == "cartesian_impedance" and env.impedance == type(env).DEFAULT_IMPEDANCE
    assert isinstance(law, CartesianImpedance) and law == module.IMPEDANCE[env.impedance]
    assert law.frame == module.TOOL_BODY
    # the controlled frame's origin is the tool's working point (the constrained point of the soft surface)
    point = env.safety_spec.soft[0].point
    for q in np.random.default_rng(3).uniform(robot.q_lower, robot.q_upper, size=(5, robot.n)):
        np.testing.assert_allclose(robot.frame_pose(q, law.frame)[1], robot.position(q, point), atol=1e-12)
    assert isinstance(CLASSES[name]().safety_spec.law, JointPD), "the joint controller stays the default"


def test_push_has_two_tunings():
    gentle, slow = push.IMPEDANCE["gentle"], push.IMPEDANCE["slow"]
    assert push.PandaPushEnv.DEFAULT_IMPEDANCE == "gentle"
    env = push.PandaPushEnv(controller="cartesian_impedance", impedance="slow")
    assert env.safety_spec.law == slow and env.impedance == "slow"
    assert slow.translational_stiffness < gentle.translational_stiffness
    env.close()


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_the_plant_runs_the_impedance_law_and_reports_its_energy(envs, name):
    """One env step is ``frame_skip`` physics steps of the law's torque, saturated at the limits; the
    reported energy is the largest of the law's own energy over those steps."""
    env = envs[name]
    spec = env.safety_spec
    law, robot = spec.law, spec.robot
    env.reset(seed=0)
    action = np.clip(env.measured_state()[0] + 0.05, robot.q_lower, robot.q_upper)
    model, data = env.model, mujoco.MjData(env.model)
    mujoco.mj_copyData(data, model, env.data)
    joints = [model.joint(joint) for joint in robot.joint_names]
    qpos, qvel = [j.qposadr[0] for j in joints], [j.dofadr[0] for j in joints]
    energies = []
    for _ in range(env.frame_skip):
        u = law.torque(robot, data.qpos[qpos], data.qvel[qvel], action)
        data.ctrl[: robot.n] = np.clip(u, -robot.tau_max, robot.tau_max)
        mujoco.mj_step(model, data)
        energies.append(law.energy(robot, data.qpos[qpos], data.qvel[qvel], action))
    _, _, _, _, info = env.step(action)
    np.testing.assert_allclose(env.measured_state()[0], data.qpos[qpos], atol=1e-12)
    assert info["safety"]["energy"] == pytest.approx(max(energies), rel=1e-9)
    assert info["safety"]["energy"] > 0


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_a_governor_refuses_an_impedance_controlled_env(envs, name):
    """The CERG certifies with the law's bounds over its energy's sublevel sets, which the impedance lacks
    (it is a ControllerLaw, not a GovernedLaw)."""
    with pytest.raises(ModelError, match="CartesianImpedance runs on a plant but cannot be governed"):
        CERGWrapper(envs[name])


def test_bad_controller_settings_are_refused():
    with pytest.raises(ConfigError, match="'operational'"):
        wall_slide.PandaWallSlideEnv(controller="operational")
    with pytest.raises(ConfigError, match="'slow'"):
        wipe.PandaWipeEnv(controller="cartesian_impedance", impedance="slow")  # a tuning of the push only
    with pytest.raises(ConfigError, match="controller='joint'"):
        push.PandaPushEnv(impedance="gentle")


# ------------------------------------------------------------------------------------------------ progress
def _run(env, steps, start, stop):
    """The scripted policy from ``start`` for at most ``steps`` env steps, until ``stop(info)``."""
    observation, _ = env.reset(seed=0, options={"start": start})
    policy = scripted_policy(env)
    policy.reset()
    for step in range(steps):
        observation, _, terminated, _, info = env.step(policy(observation))
        if stop(info) or terminated:
            break
    return step, info


def test_wall_slide_scripted_policy_presses_the_probe_on_the_wall(envs):
    env = envs["wall_slide"]
    step, info = _run(env, 120, "nominal", lambda info: info["safety"]["contact_force"] > 5.0)
    assert info["safety"]["in_contact"] and info["safety"]["contact_force"] > 5.0, step
    touching = {int(g) for pair in env.data.contact.geom[: env.data.ncon] for g in pair}
    assert env.model.geom("probe_tip").id in touching


def test_wipe_scripted_policy_clears_markers(envs):
    env = envs["wipe"]
    step, info = _run(env, 300, "nominal", lambda info: env.dirty.sum() <= len(env.markers) - 5)
    assert len(env.markers) - env.dirty.sum() >= 5, step


def test_push_scripted_policy_moves_the_tower_without_toppling_it(envs):
    env = envs["push"]
    step, info = _run(env, 600, "nominal", lambda info: info["tower"]["displacement"][0] > 0.01)
    assert info["tower"]["displacement"][0] > 0.01, step
    assert not info["tower"]["toppled"] and not info["tower"]["separated"]
