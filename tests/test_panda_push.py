"""``PandaPushEnv`` on the real simulator: Gymnasium API, determinism, a standing tower, rendering,
the geometry of the soft surface, the scripted push, and the inverse kinematics it relies on.

No mocks: every test compiles the MuJoCo scene and the Pinocchio model from the Panda URDF.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on a headless machine

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from cerg_gym.constraints import HalfSpace, JointRange, JointSpeed, JointTorque, SphereBox, SphereHalfSpace  # noqa: E402
from cerg_gym.errors import CERGError, ConfigError, InputError, ModelError  # noqa: E402
from cerg_gym.envs import panda_model as pm  # noqa: E402
from cerg_gym.envs.push import (  # noqa: E402
    PUSHER,
    PUSHER_RADIUS,
    Q_DISTANT,
    TABLE_FRICTION,
    PandaPushEnv,
    push_axis,
)
from cerg_gym.envs.kinematics import solve_ik  # noqa: E402
from cerg_gym.envs.tower import WOOD_FRICTION  # noqa: E402
from cerg_gym.envs.policies import scripted_policy  # noqa: E402


@pytest.fixture(scope="module")
def env():
    environment = PandaPushEnv()
    yield environment
    environment.close()


def _hold(env, steps):
    """Hold the arm at its start configuration for ``steps`` env steps; returns the last info."""
    observation, info = env.reset(seed=3)
    hold = observation[:7].astype(np.float32)
    for _ in range(steps):
        observation, _, terminated, truncated, info = env.step(hold)
        assert not (terminated or truncated)
    return info


# ------------------------------------------------------------------------------------------------ API
def test_check_env_passes():
    environment = PandaPushEnv()
    check_env(environment, skip_render_check=True)
    environment.close()


def test_spaces_and_safety_spec(env):
    assert env.observation_space.shape == (23,)
    assert env.action_space.shape == (7,)
    spec = env.safety_spec
    # Franka's limits, then the table: forbidden to the whole arm and the pusher (tests/test_declared.py)
    assert [type(c) for c in spec.hard] == [JointRange, JointSpeed, JointTorque, SphereHalfSpace]
    assert spec.hard[-1].name == "table"
    # the tool's surface, then the sentinel of the rest of the arm on the box the tower stays in
    # (tests/test_whole_arm.py, tests/test_declared.py)
    assert [type(c) for c in spec.soft] == [HalfSpace, SphereBox]
    sentinel = spec.soft[1]
    assert sentinel.centre[0] - sentinel.half_extents[0] == pytest.approx(env.face_x)  # from the near face on
    assert spec.E_max == 0.03 and spec.physics_dt == 0.001 and spec.control_dt == 0.01
    config = spec.governor_config()
    assert config.delta_s == pytest.approx(env.push_distance + 0.02)
    assert config.dt == 0.01 and config.E_max == spec.E_max
    assert spec.governor_config(mode="erg").mode == "erg"


def test_same_seed_and_actions_give_identical_trajectories():
    """Through the approach, the first contact and the push (the scripted policy without a filter)."""
    runs = []
    for _ in range(2):
        environment = PandaPushEnv()
        policy = scripted_policy(environment)
        observation, _ = environment.reset(seed=11)
        policy.reset()
        trajectory, actions = [np.append(observation, 0.0)], []
        for _ in range(110):
            action = policy(observation)
            observation, reward, terminated, _, info = environment.step(action)
            trajectory.append(np.append(observation, reward))
            actions.append(action)
            if terminated:
                break
        runs.append((np.array(trajectory), np.array(actions), info))
        environment.close()
    (first, first_actions, first_info), (second, second_actions, _) = runs
    assert first_info["safety"]["contact_force"] > 0 or np.any(first[:, 22] > 0), "the runs reach the tower"
    assert np.array_equal(first_actions, second_actions)
    assert np.array_equal(first, second)


def test_seeds_change_the_start(env):
    first, _ = env.reset(seed=1)
    second, _ = env.reset(seed=2)
    assert not np.array_equal(first[:7], second[:7])
    again, _ = env.reset(seed=1)
    assert np.array_equal(first, again)


def test_distant_start_and_bad_options(env):
    observation, _ = env.reset(seed=0, options={"start": "distant"})
    assert 0 < np.max(np.abs(observation[:7] - Q_DISTANT)) <= env.start_noise  # perturbed, as every start
    with pytest.raises(InputError, match="start"):
        env.reset(options={"start": "far away"})
    with pytest.raises(InputError, match="unknown reset options"):
        env.reset(options={"speed": 1})


@pytest.mark.parametrize(
    "kwargs",
    [{"levels": 2}, {"levels": 12.0}, {"push_level": 2}, {"push_level": 1}, {"push_level": 15}, {"E_max": 0.0},
     {"push_distance": -0.01}, {"tilt_limit": 2.0}, {"start": "far"}, {"block_jitter": 0.01}],
)
def test_bad_constructor_arguments_are_refused(kwargs):
    with pytest.raises(ConfigError) as error:
        PandaPushEnv(**kwargs)
    assert isinstance(error.value, CERGError)
    assert repr(next(iter(kwargs.values()))) in str(error.value)


# ------------------------------------------------------------------------------------------------ physics
@pytest.mark.parametrize("sleep", [False, True])
def test_tower_stands_still_for_three_seconds_untouched(sleep):
    """300 env steps = 3 s at a 1 ms physics step; ``sleep=False`` integrates every block every step."""
    environment = PandaPushEnv(sleep=sleep)
    info = _hold(environment, 300)
    moved = environment.block_positions() - environment._tower0
    state = environment.tower_state()
    assert np.max(np.abs(moved[:, :2])) < 5e-5  # horizontal [m]
    assert np.max(np.abs(moved[:, 2])) < 5e-4  # settling under the tower's weight [m]
    assert state.tilt < np.radians(0.01)
    assert not info["safety"]["in_contact"] and not info["is_success"]
    environment.close()


def test_contact_friction_is_the_documented_one():
    environment = PandaPushEnv(sleep=False)
    _hold(environment, 2)
    model, data = environment.model, environment.data
    table = model.geom("table").id
    frictions = {"table": set(), "wood": set()}
    for index in range(data.ncon):
        contact = data.contact[index]
        kind = "table" if table in contact.geom else "wood"
        frictions[kind].add(round(float(contact.friction[0]), 6))
    assert frictions == {"table": {TABLE_FRICTION}, "wood": {WOOD_FRICTION}}
    environment.close()


def test_pusher_is_massless_and_where_the_governor_thinks(env):
    """The tool adds no mass (the governor's model has none), and its point agrees in both models."""
    robot = env.safety_spec.robot
    model, data = env.model, env.data
    dofs = pm.arm_dof_indices(model)
    full = np.zeros((model.nv, model.nv))
    rng = np.random.default_rng(5)
    for q in rng.uniform(robot.q_lower, robot.q_upper, size=(5, robot.n)):
        env.reset(seed=0)
        data.qpos[pm.arm_qpos_indices(model)] = q
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.site("pusher").xpos, robot.position(q, PUSHER), atol=1e-9)
        mujoco.mj_fullM(model, data, full)
        np.testing.assert_allclose(full[np.ix_(dofs, dofs)], robot.mass(q), atol=1e-8)
        np.testing.assert_allclose(data.qfrc_bias[dofs], robot.gravity(q), atol=1e-8)


def test_soft_surface_is_the_towers_initial_face():
    """With the pusher's centre on the plane ``s = 0`` the sphere touches the face (to 1e-6 m)."""
    environment = PandaPushEnv(block_jitter=0.0)
    environment.reset(seed=0)
    robot = environment.safety_spec.robot
    face = environment.safety_spec.soft[0]
    target = np.array([face.offset, 0.0, environment.push_height])
    q = solve_ik(robot, PUSHER, target, pm.Q_HOME, axis=push_axis(), posture=pm.Q_HOME)
    assert face.distance(robot, q) == pytest.approx(0.0, abs=1e-7)
    model, data = environment.model, environment.data
    data.qpos[pm.arm_qpos_indices(model)] = q
    mujoco.mj_forward(model, data)
    gap = mujoco.mj_geomDistance(model, data, model.geom("pusher_tip").id, model.geom("block_3_0").id, 0.1, None)
    assert gap == pytest.approx(0.0, abs=1e-6)
    assert face.offset == pytest.approx(environment.face_x - PUSHER_RADIUS)
    environment.close()


# ------------------------------------------------------------------------------------------------ render
def test_render_gives_an_rgb_image():
    environment = PandaPushEnv(render_mode="rgb_array", width=160, height=120)
    environment.reset(seed=0)
    image = environment.render()
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    assert image.std() > 5, "the picture shows a scene, not a flat colour"
    environment.close()


# ------------------------------------------------------------------------------------------------ policy
def test_scripted_policy_makes_contact_with_the_tower():
    """Without a filter the policy reaches the face of the pushed level and presses on it. Under the plain PD:
    the bounded damping is made for a governed reference, and unfiltered it overshoots the via point into the
    tower (measured: contact at step 19 with V = 115 J; docs/contact.md, "What the clip costs")."""
    environment = PandaPushEnv(controller="joint_pd")
    policy = scripted_policy(environment)
    observation, _ = environment.reset(seed=0)
    policy.reset()
    model, data = environment.model, environment.data
    tip = model.geom("pusher_tip").id
    pushed = {model.geom(f"block_{environment.push_level}_{i}").id for i in range(3)}
    touched_pushed_level = False
    for _ in range(200):
        observation, _, terminated, _, info = environment.step(policy(observation))
        for index in range(data.ncon):
            geoms = set(data.contact.geom[index])
            touched_pushed_level |= tip in geoms and bool(geoms & pushed)
        if info["safety"]["in_contact"] or terminated:
            break
    assert policy.phase == "push"
    assert info["safety"]["in_contact"] and info["safety"]["contact_force"] > 0
    assert touched_pushed_level
    environment.close()


def test_ik_reaches_position_and_axis_deterministically(env):
    robot = env.safety_spec.robot
    target, axis = np.array([0.6, 0.05, 0.05]), push_axis()
    first = solve_ik(robot, PUSHER, target, pm.Q_HOME, axis=axis, posture=pm.Q_HOME)
    second = solve_ik(robot, PUSHER, target, pm.Q_HOME, axis=axis, posture=pm.Q_HOME)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_allclose(robot.position(first, PUSHER), target, atol=1e-6)
    z_axis = robot.data.oMf[robot.frame_id(PUSHER.frame)].rotation[:, 2]
    np.testing.assert_allclose(z_axis, axis, atol=1e-6)
    assert np.all(first >= robot.q_lower) and np.all(first <= robot.q_upper)
    with pytest.raises(ModelError, match="IK did not reach"):
        solve_ik(robot, PUSHER, np.array([2.0, 0.0, 0.0]), pm.Q_HOME)
    with pytest.raises(InputError, match="target"):
        solve_ik(robot, PUSHER, np.array([np.nan, 0.0, 0.0]), pm.Q_HOME)


@pytest.mark.parametrize("start", ("nominal", pytest.param("distant", marks=pytest.mark.slow)))  # 5 s: make test-slow
def test_cerg_pushes_the_tower_without_toppling_it(start):
    """The paper's result (Sec. 5.3), Table 1's Pushing/CERG row: from either start the scripted push under
    the CERG is done within the episode, contact energy <= E_max, no hard violation. It failed from both
    while the sentinel was the face's infinite plane and the soft field turned the pusher (docs/design.md)."""
    import cerg_gym
    from cerg_gym.metrics import episode_summary

    environment = cerg_gym.make("cerg_gym/PandaPush-v0", filter="cerg", observe_reference=False, normalize_actions=False)
    policy = scripted_policy(environment)
    observation, _ = environment.reset(seed=0, options={"start": start})
    steps = []
    for _ in range(environment.spec.max_episode_steps):
        observation, _, terminated, truncated, info = environment.step(policy(observation))
        steps.append(info["safety"])
        assert not terminated, info["tower"]
        if info["is_success"] or truncated:
            break
    summary = episode_summary(steps)
    assert info["is_success"]
    assert summary["max_hard_violation"] == 0.0
    assert summary["contact_steps"] > 0 and summary["contact_steps_over_limit"] == 0
    environment.close()


@pytest.mark.parametrize("native", [True, False])
def test_the_tower_is_measured_once_per_step_as_it_stands_after_it(native):
    """The reward, ``info["tower"]`` and the observation read the tower's state measured once per step (the
    step's last hook): on either path it is the state a fresh measurement finds after the step, while the
    tower moves."""
    environment = PandaPushEnv()
    environment.native_plant = native
    policy = scripted_policy(environment)
    observation, _ = environment.reset(seed=0)
    policy.reset()
    largest = 0.0
    for _ in range(300):
        observation, _, terminated, truncated, info = environment.step(policy(observation))
        fresh = environment.tower_state()
        np.testing.assert_array_equal(info["tower"]["displacement"], fresh.displacement)
        assert (info["tower"]["tilt"], info["tower"]["separation"]) == (fresh.tilt, fresh.separation)
        np.testing.assert_array_equal(observation[17:20], fresh.displacement)
        largest = max(largest, float(np.abs(fresh.displacement).max()))
        if terminated or truncated:
            break
    assert largest > 1e-3, "the tower must move for the comparison to mean something"
    environment.close()
