"""The native rollout predictor predicts what the Pinocchio reference predictor predicts.

Real models, no mocks: the RR arm and the Panda, each compiled by MuJoCo from the same URDF Pinocchio
reads. Agreement achieved on these seeds (MuJoCo 4.0.1, Pinocchio): |q| ~1e-15 rad, |qd| ~1e-14 rad/s,
|u| ~1e-12 N m, points ~1e-15 m; the tolerances below are the contract, a few orders looser.
"""

from __future__ import annotations

import pickle

import numpy as np
import pinocchio as pin
import pytest

from cerg_gym import ConfigError, GovernorConfig, HalfSpace, JointSpeed, JointTorque
from cerg_gym.controllers import EndEffectorPD, JointPD
from cerg_gym.errors import InputError, ModelError
from cerg_gym.backends import SlowPathWarning, make_predictor
from cerg_gym.prediction import chain_kernel, chain_kinematics
from cerg_gym.prediction.chain import ChainPredictor, chain_parameters
from cerg_gym.prediction.rollout import RolloutPredictor
from cerg_gym.margins import trajectory_margin
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.envs import panda_model as pm
from cerg_gym.governor import Governor
from cerg_gym.envs.two_link import Q_START, Q_TASK, TOOL, WALL_X, build_two_link_robot, two_link_law

Q_TOL = 1e-8  # [rad]
QD_TOL = 1e-7  # [rad/s]
U_RTOL = 1e-8  # relative to the largest |u| of the trajectory
POINT_TOL = 1e-8  # [m]

PANDA_LAW = JointPD(kp=[600, 600, 600, 600, 250, 150, 50], kd=[50, 50, 50, 20, 20, 20, 10])
# a link frame, a link frame with an offset, and a joint frame (not a body in MuJoCo) with an offset
RR_POINTS = (TOOL, PointRef("link2", (0.25, 0.0, 0.1)), PointRef("joint2", (0.1, 0.02, -0.05)))
PANDA_POINTS = (pm.TCP, PointRef(pm.FLANGE_FRAME, (0.02, -0.03, 0.05)), PointRef("panda_joint7", (0.01, 0.0, 0.1)))


@pytest.fixture(scope="module")
def rr():
    return build_two_link_robot()


@pytest.fixture(scope="module")
def panda():
    return pm.build_panda_robot()


def _states(robot, rng, count, speed):
    """Seeded (q, qd, v): q and v uniform in the (finite part of the) joint range, qd up to ``speed`` x qd_max."""
    lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    for _ in range(count):
        q, v = rng.uniform(lower, upper), rng.uniform(lower, upper)
        yield q, speed * rng.uniform(-1.0, 1.0, robot.n) * robot.qd_max, v


def _differences(fast, reference):
    """Largest |difference| of q [rad], qd [rad/s], u relative to max |u|, and of every point [m]."""
    u_scale = max(1.0, float(np.max(np.abs(reference.u))))
    return {
        "q": float(np.max(np.abs(fast.q - reference.q))),
        "qd": float(np.max(np.abs(fast.qd - reference.qd))),
        "u": float(np.max(np.abs(fast.u - reference.u))) / u_scale,
        "points": max(float(np.max(np.abs(fast.points[p] - reference.points[p]))) for p in reference.points),
    }


def _assert_agree(fast, reference):
    assert fast.q.shape == fast.qd.shape == fast.u.shape == reference.q.shape
    assert fast.dt == reference.dt and set(fast.points) == set(reference.points)
    for point in reference.points:
        assert fast.points[point].shape == reference.points[point].shape
    diff = _differences(fast, reference)
    assert diff["q"] <= Q_TOL and diff["qd"] <= QD_TOL and diff["u"] <= U_RTOL and diff["points"] <= POINT_TOL, diff
    return diff


# ---------------------------------------------------------------------------------- agreement
@pytest.mark.parametrize("dt, steps", [(0.001, 1500), (0.01, 200)])
def test_rr_arm_agrees_with_the_reference(rr, dt, steps):
    law = two_link_law("joint")
    fast = RolloutPredictor(rr, law, dt, steps, RR_POINTS, nthread=0)
    reference = ReferencePredictor(rr, law, dt, steps, RR_POINTS)
    for q, qd, v in _states(rr, np.random.default_rng(7), count=4, speed=1.0):
        _assert_agree(fast.predict(q, qd, v), reference.predict(q, qd, v))


def test_panda_agrees_with_the_reference(panda):
    fast = RolloutPredictor(panda, PANDA_LAW, 0.001, 1000, PANDA_POINTS, nthread=0)
    reference = ReferencePredictor(panda, PANDA_LAW, 0.001, 1000, PANDA_POINTS)
    for q, qd, v in _states(panda, np.random.default_rng(11), count=3, speed=0.5):
        _assert_agree(fast.predict(q, qd, v), reference.predict(q, qd, v))


def test_the_prediction_is_free_and_unsaturated(rr):
    """Past the joint ranges and above the torque limits, nothing in MuJoCo clips what the reference predicts."""
    law = JointPD(kp=200.0, kd=5.0)
    fast = RolloutPredictor(rr, law, 0.001, 800, (TOOL,), nthread=0)
    q, qd, v = np.array([3.0, -3.0]), np.array([2.5, -2.5]), np.array([3.1, -3.1])
    predicted = fast.predict(q, qd, v)
    _assert_agree(predicted, ReferencePredictor(rr, law, 0.001, 800, (TOOL,)).predict(q, qd, v))
    assert np.max(predicted.q[:, 0]) > rr.q_upper[0] and np.min(predicted.q[:, 1]) < rr.q_lower[1]
    assert np.any(np.abs(predicted.u) > rr.tau_max)


def test_sample_alignment(rr):
    """Sample 0 is the given state, u[k] is the law at sample k (u[N] included), one row per step."""
    law = two_link_law("joint")
    fast = RolloutPredictor(rr, law, 0.002, 50, (TOOL,), nthread=0)
    q, qd, v = np.array([0.3, -0.4]), np.array([0.5, 1.0]), np.array([1.0, 0.2])
    predicted = fast.predict(q, qd, v)
    assert predicted.q.shape == (51, 2) and predicted.points[TOOL].shape == (51, 3)
    np.testing.assert_array_equal(predicted.q[0], q)
    np.testing.assert_array_equal(predicted.qd[0], qd)
    for k in (0, 17, 50):
        np.testing.assert_allclose(
            predicted.u[k], law.torque(rr, predicted.q[k], predicted.qd[k], v), rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(predicted.points[TOOL][k], rr.position(predicted.q[k], TOOL), rtol=0, atol=1e-14)
    # symplectic Euler: q+ = q + dt qd+
    np.testing.assert_allclose(np.diff(predicted.q, axis=0), 0.002 * predicted.qd[1:], rtol=0, atol=1e-15)


def test_a_governor_on_the_fast_predictor_filters_as_on_the_reference(rr):
    """The RR wall experiment's first 0.5 s of ticks: the same v and margins with either predictor."""
    law, config = two_link_law("joint"), GovernorConfig()
    wall = HalfSpace(TOOL, normal=(1.0, 0.0, 0.0), offset=WALL_X, name="wall")
    hard = (JointSpeed(), JointTorque())
    fast = RolloutPredictor(rr, law, config.prediction_dt, config.prediction_steps, (TOOL,), nthread=0)
    governors = [Governor(rr, law, hard, (wall,), config), Governor(rr, law, hard, (wall,), config, predictor=fast)]
    q, qd = Q_START.copy(), np.zeros(2)
    for governor in governors:
        governor.reset(q, qd)
    ticks = round(config.dt / config.prediction_dt)
    for _ in range(50):
        reference, native = (governor.step(q, qd, Q_TASK) for governor in governors)
        np.testing.assert_allclose(native.v, reference.v, rtol=0, atol=1e-12)
        assert abs(native.evaluation.delta - reference.evaluation.delta) <= 1e-9
        assert native.evaluation.binding == reference.evaluation.binding
        # the arm follows the certified prediction for one tick
        q, qd = native.evaluation.trajectory.q[ticks].copy(), native.evaluation.trajectory.qd[ticks].copy()
    assert np.linalg.norm(native.v - Q_START) > 0.1, "the reference moved"


# ---------------------------------------------------------------------------------- batches
@pytest.mark.parametrize("nthread, batch", [(2, 5), (2, 1), (0, 3)])
def test_batch_equals_one_by_one(panda, nthread, batch):
    fast = RolloutPredictor(panda, PANDA_LAW, 0.002, 200, PANDA_POINTS[:2], nthread=nthread)
    qs, qds, vs = map(np.array, zip(*_states(panda, np.random.default_rng(3), count=batch, speed=0.5)))
    trajectories = fast.predict_batch(qs, qds, vs)
    assert len(trajectories) == batch
    for b, trajectory in enumerate(trajectories):
        single = fast.predict(qs[b], qds[b], vs[b])
        for field in ("q", "qd", "u"):
            np.testing.assert_array_equal(getattr(trajectory, field), getattr(single, field))
        for point in fast.points:
            np.testing.assert_array_equal(trajectory.points[point], single.points[point])
    fast.close()


def test_results_are_read_only_and_survive_the_next_call(rr):
    fast = RolloutPredictor(rr, two_link_law("joint"), 0.001, 100, (TOOL,), nthread=0)
    first = fast.predict(np.zeros(2), np.zeros(2), np.array([0.5, 0.5]))
    kept = first.q.copy()
    fast.predict(np.ones(2), np.ones(2), np.array([-0.5, 0.5]))
    np.testing.assert_array_equal(first.q, kept)
    with pytest.raises(ValueError):
        first.q[0, 0] = 1.0


# ---------------------------------------------------------------------------------- failing clearly
def test_other_laws_are_refused_by_name(rr):
    with pytest.raises(ModelError, match="EndEffectorPD"):
        RolloutPredictor(rr, EndEffectorPD(point=TOOL, kp=16, kd=10), 0.001, 100, (TOOL,))


def test_a_robot_without_its_file_is_refused(rr):
    with pytest.raises(ModelError, match="robot.source"):
        RolloutPredictor(RobotModel(rr.model), two_link_law("joint"), 0.001, 100)


def test_a_model_that_differs_from_its_file_is_refused(rr):
    """The construction check: a Pinocchio model whose link mass is not the URDF's cannot be predicted natively."""
    model = pin.Model(rr.model)
    inertia = model.inertias[2]
    model.inertias[2] = pin.Inertia(inertia.mass * 1.5, inertia.lever, inertia.inertia)
    with pytest.raises(ModelError, match="disagree"):
        RolloutPredictor(RobotModel(model, source=rr.source), two_link_law("joint"), 0.001, 100)


def test_bad_inputs_raise_input_errors_naming_them(rr):
    fast = RolloutPredictor(rr, two_link_law("joint"), 0.001, 10, nthread=0)
    with pytest.raises(InputError, match="qd"):
        fast.predict(np.zeros(2), np.zeros(3), np.zeros(2))
    with pytest.raises(InputError, match="v must be finite"):
        fast.predict(np.zeros(2), np.zeros(2), np.array([0.0, np.nan]))
    with pytest.raises(InputError, match="qs"):
        fast.predict_batch(np.zeros(2), np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(InputError, match="one shape"):
        fast.predict_batch(np.zeros((2, 2)), np.zeros((1, 2)), np.zeros((1, 2)))


def test_a_diverging_prediction_ends_in_nan_not_in_a_frozen_state(panda, tmp_path, monkeypatch):
    """An unstable step (0.05 s against kp = 600 N m/rad): MuJoCo stops the rollout; the samples after it
    are nan, as the reference predictor's are eventually, not the last state repeated."""
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its instability warning to ./MUJOCO_LOG.TXT
    fast = RolloutPredictor(panda, PANDA_LAW, 0.05, 60, (pm.TCP,), nthread=0)
    q = 0.5 * (panda.q_lower + panda.q_upper)
    predicted = fast.predict(q, np.zeros(7), q + 0.3)
    finite = np.all(np.isfinite(predicted.q), axis=1)
    assert finite[0] and not finite[-1]
    assert np.all(np.isnan(predicted.points[pm.TCP][~finite]))
    with np.errstate(all="ignore"):
        reference = ReferencePredictor(panda, PANDA_LAW, 0.05, 60, (pm.TCP,)).predict(q, np.zeros(7), q + 0.3)
    assert not np.all(np.isfinite(reference.q[-1]))
    last = int(np.flatnonzero(finite)[-1])
    np.testing.assert_allclose(predicted.q[: last + 1], reference.q[: last + 1], rtol=1e-9)


# ---------------------------------------------------------------------------------- processes
def test_pickles_by_rebuilding(rr):
    fast = RolloutPredictor(rr, two_link_law("joint"), 0.001, 300, RR_POINTS, nthread=2)
    clone = pickle.loads(pickle.dumps(fast))
    assert (clone.dt, clone.steps, clone.points, clone.nthread) == (fast.dt, fast.steps, fast.points, fast.nthread)
    q, qd, v = np.array([0.2, 0.1]), np.array([-1.0, 0.5]), np.array([1.0, -1.0])
    a, b = fast.predict(q, qd, v), clone.predict(q, qd, v)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.points[TOOL], b.points[TOOL])


MJCF_RR = """<mujoco model="rr">
  <option timestep="0.002"/>
  <worldbody>
    <body name="link1">
      <joint name="joint1" type="hinge" axis="0 -1 0" range="-3.1 3.1" damping="0.5" armature="0.02"/>
      <geom type="capsule" fromto="0 0 0 1 0 0" size="0.03" mass="0"/>
      <inertial pos="1 0 0" mass="2" diaginertia="0.002 0.002 0.002"/>
      <body name="link2" pos="1 0 0">
        <joint name="joint2" type="hinge" axis="0 -1 0" range="-3.1 3.1"/>
        <inertial pos="0.5 0 0" mass="1.5" diaginertia="0.0015 0.0015 0.0015"/>
        <site name="tool" pos="0.5 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="joint1"/><motor joint="joint2"/></actuator>
  <sensor><jointpos joint="joint1"/></sensor>
  <keyframe><key name="home" qpos="0.1 0.2" ctrl="0 0"/></keyframe>
</mujoco>
"""


def test_an_mjcf_robot_is_predicted_from_its_file(tmp_path):
    """The file's own actuators, sensors, keyframe and joint damping are not part of the prediction; its
    armature (read by Pinocchio) is, and a site (an operational frame in Pinocchio) is a point."""
    path = tmp_path / "rr.xml"
    path.write_text(MJCF_RR)
    robot = RobotModel.from_mjcf(path, tau_max=np.array([60.0, 20.0]), qd_max=np.array([2.5, 2.5]))
    law, points = JointPD(kp=16.0, kd=10.0), (PointRef("tool"), PointRef("link2", (0.25, 0.0, 0.0)))
    fast = RolloutPredictor(robot, law, 0.001, 500, points, nthread=0)
    reference = ReferencePredictor(robot, law, 0.001, 500, points)
    for q, qd, v in _states(robot, np.random.default_rng(5), count=2, speed=1.0):
        _assert_agree(fast.predict(q, qd, v), reference.predict(q, qd, v))


# ====================================================================== the compiled chain kernel
# Agreement achieved (numba 0.68, Pinocchio 4.1): |q| ~1e-15 rad, |qd| ~1e-13 rad/s, |u| ~1e-12 N m,
# V ~1e-12 J, points ~1e-15 m, for the RR arm (unaligned axes, turned frames) and the Panda (axes z).
needs_numba = pytest.mark.skipif(not chain_kernel.AVAILABLE, reason="the chain kernel needs numba")


def _assert_energy_and_extremes(fast, law, robot, v):
    energy = np.array([law.energy(robot, q, qd, v) for q, qd in zip(fast.q, fast.qd)])
    np.testing.assert_allclose(fast.energy, energy, rtol=1e-10, atol=1e-10)
    extremes = fast.extremes
    assert extremes.finite
    for name in ("q", "qd", "u"):
        values = getattr(fast, name)
        np.testing.assert_array_equal(getattr(extremes, f"{name}_min"), values.min(axis=0))
        np.testing.assert_array_equal(getattr(extremes, f"{name}_max"), values.max(axis=0))


def _assert_the_chain_agrees(robot, law, dt, steps, points, seed, count, speed):
    """The chain kernel against the reference predictor at seeded states: trajectories, energy, extremes."""
    fast = ChainPredictor(robot, law, dt, steps, points, nthread=0)
    reference = ReferencePredictor(robot, law, dt, steps, points)
    for q, qd, v in _states(robot, np.random.default_rng(seed), count=count, speed=speed):
        predicted = fast.predict(q, qd, v)
        _assert_agree(predicted, reference.predict(q, qd, v))
        _assert_energy_and_extremes(predicted, law, robot, v)


@needs_numba
@pytest.mark.parametrize("dt, steps", [(0.001, 1500), (0.01, 200)])
def test_chain_kernel_agrees_with_the_reference_on_the_rr_arm(rr, dt, steps):
    _assert_the_chain_agrees(rr, two_link_law("joint"), dt, steps, RR_POINTS, seed=1, count=4, speed=1.0)


@pytest.mark.slow  # 14 s with its 1500-step predictions: make test-slow
@needs_numba
@pytest.mark.parametrize("point", [TOOL, RR_POINTS[1]], ids=["tool", "off-axis"])
def test_chain_kernel_agrees_with_the_reference_under_the_end_effector_law(rr, point):
    """The kernel's end-effector PD (its point's Jacobian from the motion subspace, f(v) by its own kinematics)
    against the law on Pinocchio, on the RR arm's turned frames, for its tool and a point off a link's axis;
    at 2 ms and at the plant's 1 ms."""
    law = EndEffectorPD(point=point, kp=16.0, kd=10.0)
    for dt, steps in ((0.002, 750), (0.001, 400)):
        _assert_the_chain_agrees(rr, law, dt, steps, RR_POINTS, seed=3, count=3, speed=1.0)


@needs_numba
def test_chain_kernel_agrees_with_the_reference_under_the_end_effector_law_on_the_panda(panda):
    """A point on link 4: the joints beyond it only damp (their Jacobian column is zero); and the TCP."""
    for point in (PointRef("panda_link4", (0.05, -0.02, 0.1)), pm.TCP):
        law = EndEffectorPD(point=point, kp=400.0, kd=[20, 20, 20, 20, 10, 10, 5])
        _assert_the_chain_agrees(panda, law, 0.002, 300, PANDA_POINTS, seed=4, count=2, speed=0.5)


@needs_numba
def test_chain_kernel_agrees_with_the_reference_on_the_panda(panda):
    _assert_the_chain_agrees(panda, PANDA_LAW, 0.001, 1000, PANDA_POINTS, seed=2, count=2, speed=0.5)


@needs_numba
@pytest.mark.parametrize("nthread, batch", [(2, 5), (2, 1), (0, 3)])
def test_chain_batch_equals_one_by_one(panda, nthread, batch):
    fast = ChainPredictor(panda, PANDA_LAW, 0.002, 200, PANDA_POINTS[:2], nthread=nthread)
    qs, qds, vs = map(np.array, zip(*_states(panda, np.random.default_rng(3), count=batch, speed=0.5)))
    trajectories = fast.predict_batch(qs, qds, vs)
    assert len(trajectories) == batch
    for b, trajectory in enumerate(trajectories):
        single = fast.predict(qs[b], qds[b], vs[b])
        for name in ("q", "qd", "u", "energy"):
            np.testing.assert_array_equal(getattr(trajectory, name), getattr(single, name))
        for point in fast.points:
            np.testing.assert_array_equal(trajectory.points[point], single.points[point])
        for name in ("q_min", "q_max", "qd_min", "qd_max", "u_min", "u_max"):
            np.testing.assert_array_equal(getattr(trajectory.extremes, name), getattr(single.extremes, name))
    fast.close()


@needs_numba
def test_chain_kernel_diverges_into_nan_and_certifies_nothing(panda):
    """An unstable step (0.05 s against kp = 600 N m/rad): every sample from the first non-finite one on is
    nan, the extremes say so, and the margin over it is -inf."""
    fast = ChainPredictor(panda, PANDA_LAW, 0.05, 60, (pm.TCP,), nthread=0)
    q = 0.5 * (panda.q_lower + panda.q_upper)
    with np.errstate(all="ignore"):
        predicted = fast.predict(q, np.zeros(7), q + 0.3)
        reference = ReferencePredictor(panda, PANDA_LAW, 0.05, 60, (pm.TCP,)).predict(q, np.zeros(7), q + 0.3)
    finite = np.all(np.isfinite(predicted.q), axis=1)
    assert finite[0] and not finite[-1] and not predicted.extremes.finite
    first_bad = int(np.flatnonzero(~finite)[0])
    assert np.all(np.isnan(predicted.q[first_bad:])) and np.all(np.isnan(predicted.points[pm.TCP][first_bad:]))
    growing = int(np.argmax(np.max(np.abs(reference.q), axis=1) > 1e3))  # before rounding is amplified
    np.testing.assert_allclose(predicted.q[:growing], reference.q[:growing], rtol=1e-9)
    margin = trajectory_margin(panda, PANDA_LAW, (JointSpeed(), JointTorque()), predicted, q + 0.3, 1.0, 2.0)
    assert margin.value == -np.inf


@pytest.mark.slow  # 15 s: make test-slow
@needs_numba
def test_chain_kernel_stops_where_the_mass_matrix_is_not_positive_definite(panda):
    """A negative armature makes M indefinite: the articulated-body pivots D_i say so, the sample taken
    there is kept and every later one, and the extremes, are nan (nothing is integrated through it)."""
    params = list(chain_parameters(panda, PANDA_LAW, (pm.TCP,)))
    params[6] = params[6] - 50.0  # the armature
    q = 0.5 * (panda.q_lower + panda.q_upper)
    rows, extremes = np.empty((1, 11, 3 * 7 + 1 + 3)), np.empty((1, 2, 3 * 7))
    chain_kernel.rollout_batch(tuple(params), q[None], np.zeros((1, 7)), (q + 0.3)[None], 0.002, rows, extremes)
    assert np.all(np.isfinite(rows[0, 0])) and np.all(np.isnan(rows[0, 1:])) and np.all(np.isnan(extremes))
    np.testing.assert_allclose(rows[0, 0, 14:21], PANDA_LAW.torque(panda, q, np.zeros(7), q + 0.3), rtol=1e-12)


@needs_numba
def test_chain_kernel_sine_and_cosine_are_the_library_ones():
    """The kernel's own sin and cos (one argument reduction for both) are the library's to 2 ulp, and
    hand inf and nan (a diverging prediction) to the library."""
    sincos = chain_kernel.numba.njit(lambda x: chain_kinematics._sincos(x))
    rng = np.random.default_rng(0)
    for scale in (1.0, 4.0, 100.0, 1e4, 1e6):
        for x in (*rng.uniform(-scale, scale, 2000), *(np.arange(-40, 41) * np.pi / 4)):
            cosine, sine = sincos(x)
            assert abs(cosine - np.cos(x)) <= 2 * np.spacing(abs(np.cos(x))) + 1e-300
            assert abs(sine - np.sin(x)) <= 2 * np.spacing(abs(np.sin(x))) + 1e-300
    for x in (np.inf, -np.inf, np.nan):
        assert all(np.isnan(sincos(x)))
    assert sincos(0.0) == (1.0, 0.0) and sincos(1e300) == (np.cos(1e300), np.sin(1e300))


@needs_numba
def test_chain_kernel_refuses_what_it_cannot_integrate(rr, tmp_path):
    class Stiffer(EndEffectorPD):  # a subclass may change the torque the kernel computes
        pass

    with pytest.raises(ModelError, match="Stiffer is a subclass that does not define its own form in the chain kernel"):
        ChainPredictor(rr, Stiffer(point=TOOL, kp=16, kd=10), 0.001, 100, (TOOL,))
    with pytest.raises(ModelError, match="fixed to the base"):
        ChainPredictor(rr, EndEffectorPD(point=PointRef("base"), kp=16, kd=10), 0.001, 100, (TOOL,))
    path = tmp_path / "slider.urdf"
    path.write_text(SLIDER_URDF)
    slider = RobotModel.from_urdf(path)
    with pytest.raises(ModelError, match="revolute"):
        ChainPredictor(slider, JointPD(kp=10.0, kd=2.0), 0.001, 10)
    # the default falls back to a predictor that can (here the MuJoCo rollout, the robot has its file)
    config = GovernorConfig(prediction_dt=0.001, horizon=0.01)
    assert isinstance(make_predictor(slider, JointPD(kp=10.0, kd=2.0), config, ()), RolloutPredictor)
    assert isinstance(make_predictor(rr, two_link_law("joint"), config, (TOOL,)), ChainPredictor)
    assert isinstance(make_predictor(rr, two_link_law("end_effector"), config, (TOOL,)), ChainPredictor)
    with pytest.warns(SlowPathWarning, match="Stiffer"):  # the default takes the readable one, and says so
        assert isinstance(make_predictor(rr, Stiffer(point=TOOL, kp=16, kd=10), config, (TOOL,)), ReferencePredictor)
    with pytest.raises(ConfigError, match="EndEffectorPD has no form in the rollout predictor"):
        make_predictor(rr, two_link_law("end_effector"), GovernorConfig(prediction_dt=0.001, horizon=0.01,
                                                                        predictor="rollout"), (TOOL,))


def test_a_subclass_of_the_pd_law_is_predicted_by_the_reference_and_told_so(rr):
    """The native predictors compute JointPD's own torque: a subclass that changes it must not reach them."""

    class Softer(JointPD):
        def torque(self, robot, q, qd, v):
            return 0.5 * super().torque(robot, q, qd, v)

    config = GovernorConfig(prediction_dt=0.001, horizon=0.01)
    with pytest.warns(SlowPathWarning, match="Softer"):
        predictor = make_predictor(rr, Softer(kp=16.0, kd=10.0), config, (TOOL,))
    assert isinstance(predictor, ReferencePredictor)
    with pytest.raises(ConfigError, match="Softer is a subclass that does not define its own form in the chain kernel"):
        make_predictor(rr, Softer(kp=16.0, kd=10.0), GovernorConfig(prediction_dt=0.001, horizon=0.01, predictor="chain"), ())


@needs_numba
def test_chain_kernel_works_without_a_robot_file(rr):
    """The kernel reads the Pinocchio model only: no URDF, no MuJoCo."""
    bare = RobotModel(rr.model)
    fast = ChainPredictor(bare, two_link_law("joint"), 0.001, 200, (TOOL,), nthread=0)
    reference = ReferencePredictor(bare, two_link_law("joint"), 0.001, 200, (TOOL,))
    q, qd, v = np.array([0.3, -0.2]), np.array([0.5, 1.0]), np.array([1.0, 0.4])
    _assert_agree(fast.predict(q, qd, v), reference.predict(q, qd, v))


@pytest.mark.slow  # 11 s: make test-slow
@needs_numba
def test_chain_kernel_refuses_a_model_it_would_predict_wrongly(rr, monkeypatch):
    """The construction check compares one kernel step with Pinocchio: a corrupted parameter is caught."""
    from cerg_gym.prediction import chain as chain_module

    real = chain_module.chain_parameters

    def corrupted(robot, law, points):
        params = list(real(robot, law, points))
        params[3] = params[3] * 1.01  # the link masses
        return tuple(params)

    monkeypatch.setattr(chain_module, "chain_parameters", corrupted)
    with pytest.raises(ModelError, match="disagree"):
        ChainPredictor(rr, two_link_law("joint"), 0.001, 10)


@needs_numba
def test_chain_predictor_pickles_and_checks_inputs(rr):
    fast = ChainPredictor(rr, two_link_law("joint"), 0.001, 300, RR_POINTS, nthread=2)
    clone = pickle.loads(pickle.dumps(fast))
    q, qd, v = np.array([0.2, 0.1]), np.array([-1.0, 0.5]), np.array([1.0, -1.0])
    np.testing.assert_array_equal(fast.predict(q, qd, v).q, clone.predict(q, qd, v).q)
    with pytest.raises(InputError, match="v must be finite"):
        fast.predict(q, qd, np.array([0.0, np.nan]))
    with pytest.raises(InputError, match="qs"):
        fast.predict_batch(np.zeros(2), np.zeros((1, 2)), np.zeros((1, 2)))
    trajectory = fast.predict(q, qd, v)
    with pytest.raises(ValueError):
        trajectory.q[0, 0] = 1.0


SLIDER_URDF = """<robot name="slider">
  <link name="base"/>
  <link name="carriage">
    <inertial><origin xyz="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="carriage"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="50" velocity="1"/>
  </joint>
</robot>
"""
