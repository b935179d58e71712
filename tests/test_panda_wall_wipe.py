"""``PandaWallSlideEnv`` and ``PandaWipeEnv`` on the real simulator: Gymnasium API, determinism, rendering,
the plant and governor models of the arm with its tool, the contact stiffness the modules document, the
scripted policies, and the paper's claim on the wall (CERG keeps the contact energy below ``E_max``, the
ERG does not).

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
from cerg_gym.errors import ConfigError, InputError, ModelError  # noqa: E402
from cerg_gym.governor import Governor  # noqa: E402
from cerg_gym.envs import panda_model as pm  # noqa: E402
from cerg_gym.envs.base import START_NOISE  # noqa: E402
from cerg_gym.envs import kinematics as ik  # noqa: E402
from cerg_gym.envs.panda_control import PANDA_KD, PANDA_KP  # noqa: E402
from cerg_gym.envs import wall_slide as ws  # noqa: E402
from cerg_gym.envs import wipe as wp  # noqa: E402
from cerg_gym.envs.policies import scripted_policy  # noqa: E402

CLASSES = {"wall_slide": ws.PandaWallSlideEnv, "wipe": wp.PandaWipeEnv}


@pytest.fixture(scope="module")
def wall():
    env = ws.PandaWallSlideEnv()
    yield env
    env.close()


@pytest.fixture(scope="module")
def wipe():
    env = wp.PandaWipeEnv()
    yield env
    env.close()


@pytest.fixture(params=sorted(CLASSES))
def env(request, wall, wipe):
    return {"wall_slide": wall, "wipe": wipe}[request.param]


def _module(env):
    return ws if isinstance(env, ws.PandaWallSlideEnv) else wp


# ------------------------------------------------------------------------------------------------ API
@pytest.mark.parametrize("name", sorted(CLASSES))
def test_gymnasium_env_checker_passes(name):
    env = CLASSES[name]()
    check_env(env, skip_render_check=True)
    env.close()


def test_starts_are_random_by_default_and_seeded(env):
    """Two seeds, two starts; one seed, one start; start_noise=0 the exact one; one start vocabulary."""
    assert env.start_noise == START_NOISE > 0
    first, second, again = (env.reset(seed=seed)[0][:7] for seed in (1, 2, 1))
    assert not np.array_equal(first, second) and np.array_equal(first, again)
    assert np.max(np.abs(first - env.start_configuration)) <= START_NOISE
    exact = type(env)(start_noise=0.0)
    np.testing.assert_array_equal(exact.reset(seed=1)[0][:7], exact.start_configuration)
    with pytest.raises(InputError, match=r"start must be one of \('nominal', 'distant'\)"):
        env.reset(seed=0, options={"start": "paper"})


def test_same_seed_and_actions_give_the_same_trajectory(env):
    env.start_noise = 0.05
    try:
        rng = np.random.default_rng(7)
        actions = np.clip(
            env.start_configuration + rng.normal(0.0, 0.1, size=(25, 7)), env.action_space.low, env.action_space.high
        ).astype(np.float32)

        def rollout(seed):
            observation, _ = env.reset(seed=seed)
            observations, rewards = [observation], []
            for action in actions:
                observation, reward, _, _, info = env.step(action)
                observations.append(observation)
                rewards.append((reward, info["safety"]["energy"], info["safety"]["contact_force"]))
            return np.array(observations), np.array(rewards)

        first, second, other = rollout(11), rollout(11), rollout(12)
        np.testing.assert_array_equal(first[0], second[0])
        np.testing.assert_array_equal(first[1], second[1])
        assert not np.array_equal(first[0][0], other[0][0]), "the seed perturbs the start"
    finally:
        env.start_noise = START_NOISE


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_render_returns_an_rgb_image_of_the_scene(name):
    env = CLASSES[name](render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    image = env.render()
    env.close()
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    assert image.std() > 10, "not a blank frame"


def test_observation_layout_is_as_documented(env):
    observation, _ = env.reset(seed=0)
    q, qd = env.measured_state()
    np.testing.assert_array_equal(observation[:7], q)
    np.testing.assert_array_equal(observation[7:14], qd)
    np.testing.assert_allclose(observation[14:17], env.tool_position())
    surface = env.safety_spec.soft[0]
    np.testing.assert_allclose(observation[17], surface.distance(env.safety_spec.robot, q), atol=1e-12)
    assert observation[18] == 0.0  # no contact at the start
    assert env.observation_space.contains(observation)
    if isinstance(env, wp.PandaWipeEnv):
        assert observation.shape == (20 + len(env.markers),)
        assert observation[19] == 1.0 and np.all(observation[20:] == 1.0)


def test_bad_settings_raise_config_errors_naming_the_value(wall):
    with pytest.raises(InputError, match="nowhere"):  # a reset option is input, as on every task
        wall.reset(options={"start": "nowhere"})
    with pytest.raises(ConfigError, match="E_max"):
        ws.PandaWallSlideEnv(E_max=-1.0)
    with pytest.raises(ConfigError, match="start_noise"):
        ws.PandaWallSlideEnv(start_noise=-0.1)
    with pytest.raises(ConfigError, match="success_fraction"):
        wp.PandaWipeEnv(success_fraction=0.0)
    with pytest.raises(ConfigError, match="wipe_force"):
        wp.PandaWipeEnv(wipe_force=float("nan"))
    with pytest.raises(InputError, match="shape"):
        wall.reset(seed=0)
        wall.step(np.zeros(6))


# ------------------------------------------------------------------------------------------------ models
def test_spec_is_the_papers_setup(env):
    spec = env.safety_spec
    assert spec.physics_dt == 0.001 and spec.control_dt == 0.01 and env.frame_skip == 10
    # Franka's limits, then the floor: forbidden to the whole arm and the tool (tests/test_declared.py)
    assert [type(c) for c in spec.hard] == [JointRange, JointSpeed, JointTorque, SphereHalfSpace]
    assert spec.hard[-1].name == "floor"
    # the tool's surface, then the sentinel of the rest of the arm (tests/test_whole_arm.py): on the wall's own
    # box (finite: the wrist passes above it), on the board's plane (the table under it spans the workspace)
    sentinel = SphereBox if isinstance(env, ws.PandaWallSlideEnv) else SphereHalfSpace
    assert [type(c) for c in spec.soft] == [HalfSpace, sentinel]
    assert spec.law.kp == PANDA_KP and spec.law.kd == PANDA_KD
    config = spec.governor_config()
    assert config.E_max == spec.E_max and config.dt == 0.01
    assert config.prediction_dt == spec.physics_dt == 0.001 and config.horizon == 0.6


def test_plant_and_governor_model_of_the_arm_with_its_tool_agree(env):
    """The tool's mass is in both models: M(q), g(q) and the tool point agree to rounding."""
    robot, model = env.safety_spec.robot, env.model
    data = env.data
    site = model.site("probe_tip" if isinstance(env, ws.PandaWallSlideEnv) else "felt_face").id
    tool = _module(env).TOOL
    rng = np.random.default_rng(20240611)
    for q in rng.uniform(robot.q_lower, robot.q_upper, size=(20, robot.n)):
        env.set_state(q)
        mass = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass)
        np.testing.assert_allclose(mass, robot.mass(q), atol=1e-8)
        np.testing.assert_allclose(data.qfrc_bias, robot.gravity(q), atol=1e-8)
        np.testing.assert_allclose(data.site_xpos[site], robot.position(q, tool), atol=1e-10)
    tool_body = "probe" if isinstance(env, ws.PandaWallSlideEnv) else "eraser"
    carried = sum(inertia.mass for inertia in robot.model.inertias) - sum(
        inertia.mass for inertia in pm.build_panda_robot().model.inertias
    )
    assert carried == pytest.approx(model.body(tool_body).mass[0], rel=1e-12) and carried > 0.05
    assert robot.source != str(pm.panda_urdf_path()) and os.path.isfile(robot.source)


def test_starts_are_in_free_motion_and_the_distant_one_is_far(env):
    for start in ("nominal", "distant"):
        observation, info = env.reset(seed=0, options={"start": start})
        assert not info["safety"]["in_contact"] and observation[17] < -0.02, start
    distant = np.linalg.norm(env.distant_configuration - env.start_configuration)
    assert distant > 2.0


def test_ik_reaches_the_papers_end_effector_reference(wall):
    robot = wall.safety_spec.robot
    np.testing.assert_allclose(robot.position(wall.task_reference, ws.TOOL), ws.EE_REFERENCE, atol=1e-6)
    rotation = ik.frame_rotation(robot, wall.task_reference, pm.HAND_FRAME)
    np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-6)  # the probe points down
    np.testing.assert_allclose(robot.position(wall.start_configuration, ws.TOOL), [0.0, -0.3, 0.59], atol=1e-6)
    assert np.array_equal(ik.solve_ik(robot, ws.TOOL, ws.EE_REFERENCE), ik.solve_ik(robot, ws.TOOL, ws.EE_REFERENCE))
    with pytest.raises(ModelError, match="did not reach"):
        ik.solve_ik(robot, ws.TOOL, [2.0, 0.0, 0.0])


# ------------------------------------------------------------------------------------------------ contact
def _settle(env, target, start, point, rotation, steps=200):
    """Hold the IK reference of ``target`` from the IK pose of ``start``; the contact's force [N] and
    largest penetration [m] at the end."""
    robot = env.safety_spec.robot
    reference = ik.solve_ik(robot, point, target, rotation=rotation)
    env.reset(seed=0)
    env.set_state(ik.solve_ik(robot, point, start, rotation=rotation))
    for _ in range(steps):
        _, _, _, _, info = env.step(reference)
    depth = max([-env.data.contact[i].dist for i in range(env.data.ncon)] + [0.0])
    return info["safety"]["contact_force"], depth


def test_wall_stiffness_is_as_documented(wall):
    rotation, x = ik.home_rotation(wall.safety_spec.robot), ws.WALL_X - ws.PROBE_TIP_RADIUS
    (f1, d1), (f2, d2) = (
        _settle(wall, [x + depth, 0.0, 0.59], [x - 0.002, 0.0, 0.59], ws.TOOL, rotation) for depth in (0.005, 0.02)
    )
    assert 5e4 < (f2 - f1) / (d2 - d1) < 2e5  # module: 8.9e4 rising to 1.98e5 N/m
    assert 1.0e3 < f2 / (0.02 - d2) < 1.5e3  # the arm's Cartesian stiffness: about 1.2e3 N/m


def test_felt_stiffness_is_as_documented(wipe):
    (f1, d1), (f2, d2) = (
        _settle(wipe, [0.5, 0.0, wp.BOARD_TOP - depth], [0.5, 0.0, wp.BOARD_TOP + 0.002], wp.TOOL, wipe.tool_rotation)
        for depth in (0.005, 0.02)
    )
    assert 3e5 < (f2 - f1) / (d2 - d1) < 2e6  # scene: 4.2e5-3.6e6 N/m, corner to flat
    assert 2e3 < f2 / 0.02 < 4e3  # the arm's vertical stiffness: about 3e3 N/m


def test_a_marker_is_wiped_only_under_the_pressing_pad(wipe):
    robot, marker = wipe.safety_spec.robot, 2 * wp.MARKER_COLUMNS + 5  # a marker in the middle row
    x, y, _ = wipe.markers[marker]
    for depth, wiped in ((-0.01, False), (0.01, True)):  # hovering 1 cm above, then pressed 1 cm deep
        reference = ik.solve_ik(robot, wp.TOOL, [x, y, wp.BOARD_TOP - depth], rotation=wipe.tool_rotation)
        wipe.reset(seed=0)
        wipe.set_state(reference)
        for _ in range(50):
            observation, *_ = wipe.step(reference)
        assert (not wipe.dirty[marker]) == wiped
        footprint = (np.abs(wipe.markers[:, 0] - x) > 0.07) | (np.abs(wipe.markers[:, 1] - y) > 0.03)
        assert np.all(wipe.dirty[footprint]), "markers away from the pad stay dirty"
        np.testing.assert_array_equal(observation[20:], wipe.dirty.astype(float))
        assert observation[19] == pytest.approx(wipe.dirty.mean())


def test_the_markers_under_the_pad_are_those_inside_its_box(wipe):
    """The wipe's marker loop against the pad's footprint computed here with numpy, on random eraser poses
    near the board: a marker is cleared at a pressing step exactly when, in the face's frame, it lies within
    half the pad's length and width and WIPE_REACH of the face; never at a step that does not press."""
    rng = np.random.default_rng(4)
    markers = wipe.markers
    offset, face_rotation = wipe._face_offset, wipe._face_rotation
    half = np.array([wp.ERASER_SIZE[0] / 2, wp.ERASER_SIZE[1] / 2, wp.WIPE_REACH])
    cleared_somewhere = 0
    for _ in range(200):
        steps = 10
        forces = rng.uniform(0.0, 2 * wp.WIPE_FORCE, steps)
        # eraser bodies over the patch, turned a little about every axis
        rotations = np.array([_rotation(rng.normal(0.0, 0.3, 3)) @ _rotation(np.array([np.pi, 0.0, 0.0]))
                              for _ in range(steps)])
        faces = np.column_stack([rng.uniform(0.35, 0.65, steps), rng.uniform(-0.3, 0.3, steps),
                                 wp.BOARD_TOP + rng.uniform(-0.01, 0.02, steps)])
        positions = faces - rotations @ offset
        dirty = rng.uniform(size=len(markers)) < 0.7
        expected = np.zeros(len(markers), dtype=bool)
        for k in np.flatnonzero(forces >= wp.WIPE_FORCE):
            local = (markers - faces[k]) @ (rotations[k] @ face_rotation)
            expected |= np.all(np.abs(local) <= half, axis=1)
        expected &= dirty
        after, cleared = dirty.copy(), np.zeros(len(markers), dtype=bool)
        count = wp._clear_under_pad(forces, wp.WIPE_FORCE, positions, rotations, offset, face_rotation, markers,
                                    wp._PAD_REACH, after, cleared)
        np.testing.assert_array_equal(cleared, expected)
        np.testing.assert_array_equal(after, dirty & ~expected)
        assert count == expected.sum()
        cleared_somewhere += count
        point = rng.uniform([0.3, -0.35, 0.0], [0.7, 0.35, 0.2])
        nearest = np.min(np.linalg.norm(markers[dirty] - point, axis=1)) if dirty.any() else np.inf
        assert wp._nearest_dirty(markers, dirty, point) == pytest.approx(nearest, rel=1e-12)
    assert cleared_somewhere > 50  # the poses put the pad over markers often enough to test both answers
    assert wp._nearest_dirty(markers, np.zeros(len(markers), dtype=bool), np.zeros(3)) == np.inf


def _rotation(rotation_vector: np.ndarray) -> np.ndarray:
    matrix = np.empty(9)
    quaternion = np.empty(4)
    mujoco.mju_axisAngle2Quat(quaternion, rotation_vector / max(np.linalg.norm(rotation_vector), 1e-12),
                              float(np.linalg.norm(rotation_vector)))
    mujoco.mju_quat2Mat(matrix, quaternion)
    return matrix.reshape(3, 3)


# ------------------------------------------------------------------------------------------------ policies
def test_wall_slide_scripted_policy_touches_the_wall(wall):
    observation, _ = wall.reset(seed=0)
    policy = scripted_policy(wall)
    forces = []
    for _ in range(150):
        action = policy(observation)
        np.testing.assert_allclose(action, wall.task_reference, atol=1e-6)
        observation, _, _, _, info = wall.step(action)
        forces.append(info["safety"]["contact_force"] if info["safety"]["in_contact"] else 0.0)
    assert max(forces) > 1.0, "the unfiltered scripted policy makes contact with the wall"


def test_wipe_scripted_policy_cleans_the_board(wipe):
    observation, _ = wipe.reset(seed=0)
    policy = scripted_policy(wipe)
    total, steps = 0.0, 0
    for steps in range(1, 2001):
        observation, reward, terminated, truncated, info = wipe.step(policy(observation))
        total += reward
        if terminated:
            break
    assert info["is_success"] and terminated and steps < 2000
    assert wipe.remaining_fraction <= 1 - wipe.success_fraction
    assert total > 0.9 * len(wipe.markers)


def _governed_episode(env, mode, steps):
    spec = env.safety_spec
    governor = Governor(spec.robot, spec.law, spec.hard, spec.soft, spec.governor_config(mode=mode))
    observation, _ = env.reset(seed=0)
    governor.reset(*env.measured_state())
    policy = scripted_policy(env)
    energy_in_contact, hard, contact_geoms, limits = 0.0, 0.0, set(), []
    for _ in range(steps):
        result = governor.step(*env.measured_state(), policy(observation))
        observation, _, _, _, info = env.step(result.v)
        safety = info["safety"]
        if safety["in_contact"]:
            energy_in_contact = max(energy_in_contact, safety["energy_in_contact"])
            limits.append(result.evaluation.contact_energy_limit)
        hard = max(hard, safety["hard_violation"])
        count = env.data.ncon
        contact_geoms |= set(env.data.contact.geom1[:count].tolist()) | set(env.data.contact.geom2[:count].tolist())
    return energy_in_contact, hard, contact_geoms, limits


def test_on_the_wall_cerg_keeps_the_energy_below_its_contact_limit_and_erg_does_not(wall):
    """Paper Sec. 5.2 from the paper's start: the CERG touches and slides with V below its contact energy
    limit (E_max, or the smaller energy the hard limits allow in contact: 0.17 J here, joint 5's torque under
    the bounded damping; 11 mJ under the plain PD) and no hard violation, touching with the probe's ball only;
    the ERG brings several times that into contact (0.92 J measured; 2.7 J under the plain PD)."""
    energy, hard, geoms, limits = _governed_episode(wall, "cerg", 1300)
    assert limits and 0.15 <= min(limits) and max(limits) < 0.25 * wall.safety_spec.E_max
    assert 0.3 * min(limits) < energy <= max(limits) * (1 + 1e-6) and hard == 0.0
    assert geoms == {wall.model.geom("wall").id, wall.model.geom("probe_tip").id}
    erg_energy, _, _, _ = _governed_episode(wall, "erg", 150)
    assert erg_energy > 3.0 * max(limits)


def test_on_the_wall_cerg_moves_freely_as_erg_does_until_the_wall_is_near(wall):
    """The paper's Drake figure: in free motion the CERG's energy follows the ERG's (the energy limit
    applies only once the wall itself is within reach, not while the wrist passes above it), then stays
    under the contact limit in contact. With the wall's infinite plane as the sentinel the CERG stayed
    below 0.4 J from the first second while the ERG reached 2.8 J."""
    peaks = {}
    for mode in ("cerg", "erg"):
        spec = wall.safety_spec
        governor = Governor(spec.robot, spec.law, spec.hard, spec.soft, spec.governor_config(mode=mode))
        observation, _ = wall.reset(seed=0)
        governor.reset(*wall.measured_state())
        policy = scripted_policy(wall)
        free, in_contact = [], []
        for _ in range(700):
            result = governor.step(*wall.measured_state(), policy(observation))
            observation, _, _, _, info = wall.step(result.v)
            (in_contact if info["safety"]["in_contact"] else free).append(info["safety"]["energy"])
            if info["safety"]["in_contact"] and mode == "erg":
                break
        peaks[mode] = (max(free), max(in_contact, default=0.0), result.evaluation.contact_energy_limit)
    assert peaks["cerg"][0] >= 0.8 * peaks["erg"][0] > wall.safety_spec.E_max
    assert 0.0 < peaks["cerg"][1] <= peaks["cerg"][2] * (1 + 1e-6)
