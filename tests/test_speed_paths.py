"""The fast paths compute what the readable ones do: constraint maxima, margins, energies, the field."""

from __future__ import annotations

import warnings
from types import MappingProxyType

import numpy as np
import pytest

from cerg_gym import GovernorConfig, HalfSpace, JointRange, JointSpeed, JointTorque, SphereBox, SphereHalfSpace
from cerg_gym.backends import CompiledMargin, ReadableMargin, SlowPathWarning, make_margin
from cerg_gym.prediction import chain_kernel
from cerg_gym.bounded_damping import BoundedDampingPD
from cerg_gym.controllers import EndEffectorPD, JointPD
from cerg_gym.margins.fused import FusedMargin
from cerg_gym.prediction.chain import ChainPredictor
from cerg_gym.governor import Governor
from cerg_gym.margins import sublevel_bounds, trajectory_margin
from cerg_gym.prediction import ReferencePredictor, Trajectory
from cerg_gym.robot import PointRef
from cerg_gym.envs import panda_model as pm

PANDA_LAW = JointPD(kp=[600, 600, 600, 600, 250, 150, 50], kd=[50, 50, 50, 20, 20, 20, 10])
PANDA_BOUNDED = BoundedDampingPD(kp=PANDA_LAW.kp, kd=PANDA_LAW.kd, damping_speed=(0.5, 0.5, 0.5, 0.5, 0.1, 0.1, 0.5))
WALL = HalfSpace(pm.TCP, normal=(1.0, 0.0, 0.0), offset=0.45, name="wall")
HARD = (JointRange(), JointSpeed(), JointTorque())
# a whole-arm sentinel on a slanted plane: spheres on three joints' frames, the tool's point among them
SENTINEL = SphereHalfSpace(
    ((pm.TCP, 0.02), (PointRef("panda_hand", (0.0, 0.05, 0.02)), 0.06), (PointRef("panda_link5"), 0.08),
     (PointRef("panda_link7", (0.0, 0.0, 0.1)), 0.0)),
    normal=(0.3, -1.0, 0.4), offset=0.25, scale=0.05, name="sentinel",
)
# a turned box in the arm's workspace, so that spheres are inside it, beside it and past its edges and corners
_TURN = np.array([[np.cos(0.5), np.sin(0.5), 0.0], [-np.sin(0.5), np.cos(0.5), 0.0], [0.0, 0.0, 1.0]])
BOX = SphereBox(SENTINEL.spheres, centre=(0.45, 0.05, 0.35), half_extents=(0.08, 0.25, 0.12),
                axes=tuple(map(tuple, _TURN @ np.array([[1.0, 0, 0], [0, np.cos(0.3), np.sin(0.3)], [0, -np.sin(0.3), np.cos(0.3)]]))),
                scale=0.05, name="box")
needs_numba = pytest.mark.skipif(not chain_kernel.AVAILABLE, reason="the chain kernel needs numba")


@pytest.fixture(scope="module")
def panda():
    return pm.build_panda_robot()


def _slow_margin(robot, law, constraints, trajectory, v, terminal_energy, kappa):
    """The margin exactly as first written: per constraint, per-sample values, a strict-less scan."""
    best, label, terminal = np.inf, "", False
    for constraint in constraints:
        values = constraint.values(robot, trajectory)
        along = np.where(np.all(np.isfinite(values), axis=0), -np.max(values, axis=0), -np.inf)
        candidates = [(along, False)]
        if terminal_energy is not None:
            candidates.append((-constraint.terminal(robot, law, v, terminal_energy), True))
        for margins, is_terminal in candidates:
            margins = np.where(np.isnan(margins), -np.inf, margins)
            index = int(np.argmin(margins))
            if margins[index] < best or not label:
                best, terminal = float(margins[index]), is_terminal
                label = constraint.labels(robot)[index]
    return kappa * best, label, terminal


def _reference_trajectories(panda, count, rng, steps=150):
    predictor = ReferencePredictor(panda, PANDA_LAW, 0.002, steps, (pm.TCP,))
    lower, upper = np.maximum(panda.q_lower, -np.pi), np.minimum(panda.q_upper, np.pi)
    for _ in range(count):
        q = rng.uniform(lower, upper)
        v = np.clip(q + rng.uniform(-0.5, 0.5, panda.n), panda.q_lower, panda.q_upper)
        qd = rng.uniform(-0.8, 0.8, panda.n) * panda.qd_max
        yield predictor.predict(q, qd, v), v


def test_the_vectorised_margin_is_the_per_sample_margin(panda):
    rng = np.random.default_rng(1)
    for trajectory, v in _reference_trajectories(panda, 6, rng):
        for constraints in (HARD, (WALL,), (*HARD, WALL)):
            for energy in (None, 0.0, float(rng.uniform(0.01, 5.0))):
                margin = trajectory_margin(panda, PANDA_LAW, constraints, trajectory, v, energy, 2.0)
                assert (margin.value, margin.binding, margin.at_terminal) == _slow_margin(
                    panda, PANDA_LAW, constraints, trajectory, v, energy, 2.0
                )


@pytest.mark.filterwarnings("ignore:invalid value encountered")
def test_a_non_finite_sample_takes_the_per_sample_path_and_certifies_nothing(panda):
    trajectory, v = next(_reference_trajectories(panda, 1, np.random.default_rng(2)))
    for column, bad in ((0, np.inf), (3, -np.inf), (5, np.nan)):
        q = np.array(trajectory.q)
        q[40:, column] = bad
        broken = Trajectory(q, trajectory.qd, trajectory.u, trajectory.points, trajectory.dt)
        assert not broken.extremes.finite
        margin = trajectory_margin(panda, PANDA_LAW, HARD, broken, v, 0.1, 2.0)
        assert margin.value == -np.inf
        assert (margin.value, margin.binding, margin.at_terminal) == _slow_margin(
            panda, PANDA_LAW, HARD, broken, v, 0.1, 2.0
        )
    points = {pm.TCP: np.where(np.arange(151)[:, None] > 70, -np.inf, trajectory.points[pm.TCP])}
    broken = Trajectory(trajectory.q, trajectory.qd, trajectory.u, MappingProxyType(points), trajectory.dt)
    assert trajectory_margin(panda, PANDA_LAW, (WALL,), broken, v, 0.1, 2.0).value == -np.inf


@needs_numba
@pytest.mark.parametrize("law", [PANDA_LAW, PANDA_BOUNDED], ids=["joint_pd", "bounded_damping"])
def test_the_fused_margin_is_trajectory_margin_bit_for_bit(panda, law):
    """Over random states (some far outside the limits, so that every kind of component binds somewhere),
    on the kernel's trajectories (packed extremes) and the reference's (extremes from the arrays), with
    and without the terminal closure, zero, negative and positive energies: the same value, binding and
    terminal flag as trajectory_margin, and the same sublevel bounds as sublevel_bounds, exactly."""
    rng = np.random.default_rng(11)
    near_wall = HalfSpace(pm.TCP, normal=(1.0, 0.2, -0.3), offset=0.3, scale=0.05, name="slanted")
    lists = (HARD, (WALL,), (*HARD, WALL), (JointTorque(), near_wall, JointRange(scale=0.4), WALL),
             (JointSpeed(), JointRange(scale=0.4)), (JointRange(), near_wall), (WALL, SENTINEL),
             (SENTINEL, JointSpeed(), near_wall, SENTINEL), (BOX,), (JointRange(), WALL, BOX, SENTINEL, BOX))
    # the sentinel's points recorded in another order than the lists name them, the TCP shared
    chain = ChainPredictor(panda, law, 0.002, 150, (*SENTINEL.points[::-1], pm.TCP), nthread=0)
    lower, upper = np.maximum(panda.q_lower, -np.pi), np.minimum(panda.q_upper, np.pi)
    bindings = set()
    for trial in range(12):
        q = rng.uniform(lower, upper)
        v = np.clip(q + rng.uniform(-0.8, 0.8, panda.n), panda.q_lower, panda.q_upper)
        qd = rng.uniform(-1.2, 1.2, panda.n) * panda.qd_max
        trajectory = chain.predict(q, qd, v)
        assert trajectory.extremes.packed is not None
        assert trajectory.point_block is not None
        for column, point in enumerate(trajectory.points):  # the block holds the mapping's arrays, in order
            assert np.shares_memory(trajectory.point_block, trajectory.points[point])
            np.testing.assert_array_equal(trajectory.point_block[:, column], trajectory.points[point])
        if trial % 3 == 0:  # the same samples without the kernel's packed extremes and point block
            trajectory = Trajectory(trajectory.q, trajectory.qd, trajectory.u, trajectory.points, trajectory.dt)
        for constraints in lists:
            fused = FusedMargin(panda, law, constraints)
            for energy in (None, 0.0, -1.0, 1e-4, float(rng.uniform(0.01, 50.0)), float(trajectory.energy[-1])
                           if trajectory.energy is not None else 3.0):
                blocks = []
                for constraint in constraints:
                    blocks.append(-np.max(constraint.values(panda, trajectory), axis=0))
                    if energy is not None:
                        blocks.append(-constraint.terminal(panda, law, v, energy))
                every = np.concatenate(blocks)
                np.testing.assert_array_equal(fused.candidates(trajectory, v, energy)[0], np.where(np.isnan(every), -np.inf, every))
                expected = trajectory_margin(panda, law, constraints, trajectory, v, energy, 2.0)
                got, bound = fused(trajectory, v, energy, 2.0, bound=True)
                assert (got.value, got.binding, got.at_terminal) == (
                    expected.value, expected.binding, expected.at_terminal
                )
                assert fused(trajectory, v, energy, 2.0) == (got, None)
                readable = sublevel_bounds(panda, law, constraints, v)
                np.testing.assert_array_equal(bound.offset, readable.offset)
                np.testing.assert_array_equal(bound.slope, readable.slope)
                torque = any(isinstance(c, JointTorque) for c in constraints)
                for knees in (bound.knee, readable.knee, bound.slope_after, readable.slope_after):
                    assert (knees is None) == (law is PANDA_LAW or not torque)  # the bounded damping's knee
                if readable.knee is not None:
                    np.testing.assert_array_equal(bound.knee, readable.knee)
                    np.testing.assert_array_equal(bound.slope_after, readable.slope_after)
                assert fused.labels == tuple(label for c in constraints for label in c.labels(panda))
                bindings.add(got.binding.split("[")[0])
    assert {"joint_range", "joint_speed", "joint_torque", "wall", "sentinel", "box"} <= bindings, bindings


@needs_numba
@pytest.mark.filterwarnings("ignore:invalid value encountered")
def test_the_fused_margin_leaves_a_non_finite_prediction_to_the_per_sample_path(panda):
    chain = ChainPredictor(panda, PANDA_LAW, 0.002, 400, (pm.TCP,), nthread=0)
    v = np.zeros(7)
    diverging = chain.predict(v, np.full(7, 1e150), v)  # overflows within a few steps
    assert not diverging.extremes.finite
    assert FusedMargin(panda, PANDA_LAW, (*HARD, WALL))(diverging, v, 0.1, 2.0) is None
    margin, _ = make_margin(panda, PANDA_LAW, (*HARD, WALL))(diverging, v, 0.1, 2.0)  # the readable path's
    assert margin.value == -np.inf
    governor = Governor(panda, PANDA_LAW, HARD, (WALL,), GovernorConfig(horizon=0.8), predictor=chain)
    evaluation = governor.evaluate_trajectory(v, np.full(7, 1e150), v, diverging)
    assert evaluation.delta_hard == -np.inf and evaluation.delta < 0.0


@needs_numba
def test_the_fused_margin_applies_only_to_what_it_reproduces_and_says_when_not(panda, rng):
    """Fused: every constraint whose own class carries a compiled form, under any governed law (the fused
    margin reads the law's bounds through its readable methods, so a law subclass that changes them is
    reproduced too: compared here, exactly). Readable, with a SlowPathWarning naming the constraint: a
    subclass that does not define its own compiled form, and a constraint without one."""
    from cerg_gym.constraints import Constraint

    class Tightened(JointSpeed):  # a subclass may change any method: not fused
        pass

    class Halved(JointPD):  # its bounds are its own: the fused margin reads them
        def speed_slope(self, robot):
            return 0.5 * super().speed_slope(robot)

        def point_offset_slopes(self, robot, points):
            return 0.5 * super().point_offset_slopes(robot, points)

    class Uncompiled(Constraint):  # the readable methods only
        name = "uncompiled"
        labels = JointSpeed.labels
        values = JointSpeed.values
        steady_state = JointSpeed.steady_state
        repulsion = JointSpeed.repulsion
        sublevel = JointSpeed.sublevel

    halved = Halved(kp=PANDA_LAW.kp, kd=PANDA_LAW.kd)
    assert isinstance(make_margin(panda, PANDA_LAW, HARD), CompiledMargin)
    assert isinstance(make_margin(panda, PANDA_LAW, ()), ReadableMargin)
    assert isinstance(make_margin(panda, EndEffectorPD(pm.TCP, kp=100.0, kd=10.0), (JointSpeed(), WALL)),
                      CompiledMargin)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SlowPathWarning)
        fused = make_margin(panda, halved, (*HARD, WALL, BOX))
    assert isinstance(fused, CompiledMargin)
    chain = ChainPredictor(panda, PANDA_LAW, 0.002, 100, (*BOX.points, pm.TCP), nthread=0)
    for _ in range(5):
        q = rng.uniform(np.maximum(panda.q_lower, -np.pi), np.minimum(panda.q_upper, np.pi))
        trajectory = chain.predict(q, rng.uniform(-1.0, 1.0, panda.n) * panda.qd_max, q)
        got = fused(trajectory, q, 0.3, 2.0, bound=True)
        expected = ReadableMargin(panda, halved, (*HARD, WALL, BOX))(trajectory, q, 0.3, 2.0, bound=True)
        assert got[0] == expected[0]
        np.testing.assert_array_equal(got[1].slope, expected[1].slope)
        np.testing.assert_array_equal(got[1].offset, expected[1].offset)
    with pytest.warns(SlowPathWarning, match="Tightened"):
        assert isinstance(make_margin(panda, PANDA_LAW, (JointSpeed(), Tightened())), ReadableMargin)
    with pytest.warns(SlowPathWarning, match="'uncompiled': Uncompiled has no compiled form"):
        assert isinstance(make_margin(panda, PANDA_LAW, (JointSpeed(), Uncompiled())), ReadableMargin)


@needs_numba
def test_a_governor_on_the_chain_kernel_filters_the_panda_as_on_the_reference(panda):
    """Ticks of a Panda governor towards the wall (cerg mode, energy limited): the same v, margins and
    binding terms with either predictor; the plant follows the certified prediction."""
    config = GovernorConfig(E_max=0.5, horizon=0.3, prediction_dt=0.002)
    fast = ChainPredictor(panda, PANDA_LAW, config.prediction_dt, config.prediction_steps, (pm.TCP,), nthread=0)
    governors = [Governor(panda, PANDA_LAW, HARD, (WALL,), config),
                 Governor(panda, PANDA_LAW, HARD, (WALL,), config, predictor=fast)]
    assert isinstance(governors[0].predictor, ChainPredictor)  # "auto" picks the kernel
    governors[0].predictor = ReferencePredictor(panda, PANDA_LAW, config.prediction_dt, config.prediction_steps, (pm.TCP,))
    q = np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.8])
    qd = np.zeros(7)
    target = np.array([0.0, 0.9, 0.0, -1.2, 0.0, 2.1, 0.8])  # reaches forward, into the wall
    for governor in governors:
        governor.reset(q, qd)
    ticks = round(config.dt / config.prediction_dt)
    for _ in range(25):
        reference, native = (governor.step(q, qd, target) for governor in governors)
        np.testing.assert_allclose(native.v, reference.v, rtol=0, atol=1e-9)
        assert abs(native.evaluation.delta - reference.evaluation.delta) <= 1e-9
        assert native.evaluation.binding == reference.evaluation.binding
        assert native.evaluation.energy == pytest.approx(reference.evaluation.energy, abs=1e-10)
        # the plant follows the whole prediction under the applied v (the evaluation's may have stopped early)
        followed = governors[1].predictor.predict(q, qd, native.v)
        q, qd = followed.q[ticks].copy(), followed.qd[ticks].copy()
    assert np.linalg.norm(native.v - governors[1].v) == 0.0
    # the tool starts beyond the wall, so v moves only within the contact energy limit (11 mJ here)
    assert np.linalg.norm(native.v - np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.8])) > 0.01, "v moved"


def test_the_field_is_reused_only_for_the_same_v_and_r(panda):
    governor = Governor(panda, PANDA_LAW, HARD, (WALL,), GovernorConfig(predictor="reference", horizon=0.02))
    v = np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.8])
    first = governor.field(v, v + 0.2)
    again = governor.field(v, v + 0.2)
    np.testing.assert_array_equal(first, again)
    again += 1.0  # the caller's copy: the cache is not aliased
    np.testing.assert_array_equal(governor.field(v, v + 0.2), first)
    other = governor.field(v, v - 0.2)
    assert not np.array_equal(other, first)


@pytest.mark.slow
def test_the_quick_bench_reports_every_measurement(tmp_path):
    import json

    from cerg_gym.training.timing.bench import run_bench

    report = run_bench(tmp_path / "bench.json", quick=True, tasks=("cerg_gym/PandaPush-v0",))
    written = json.loads((tmp_path / "bench.json").read_text())
    task = written["tasks"]["cerg_gym/PandaPush-v0"]
    for key in ("speedup", "predictor_max_abs_diff", "wrapped_throughput_ratio", "batch_scaling", "tick_fast",
                "tick_fast_profile", "env_overhead_ratio", "wrapped_over_budget", "train_steps_per_s"):
        assert key in task
    throughput = task["throughput"]
    assert 0 < throughput["physics_us_per_env_step"] < throughput["bare_us_per_env_step"]
    # both ratios are medians of paired repeats: within the spread of the repeats' own ratios
    assert 1 < throughput["env_overhead_ratio"] < 2 * throughput["bare_us_per_env_step"] / throughput["physics_us_per_env_step"]
    assert 0 < throughput["wrapped_over_budget"] == task["wrapped_over_budget"]
    # the budget is the wrapped steps' own mean tick plus twice their physics; the tick is part of the step
    assert 0 < throughput["wrapped_tick_us"] < throughput["wrapped_us_per_env_step"]
    assert throughput["wrapped_budget_us"] == pytest.approx(
        throughput["wrapped_tick_us"] + 2 * throughput["wrapped_physics_us_per_env_step"], rel=0.01)
    assert throughput["wrapped_budget_median_us"] == pytest.approx(
        task["tick_fast"]["median_us"] + 2 * throughput["wrapped_physics_us_per_env_step"], rel=0.01)
    rates = task["train_steps_per_s"]
    assert rates["torch_threads"] == 1 and rates["ppo_train_steps_per_s"] > 0 and rates["sac_train_steps_per_s"] > 0
    profile = task["tick_fast_profile"]
    assert all(profile[f"{part}_us"] > 0 for part in ("begin", "predict", "margins", "finish"))
    assert task["predictor_max_abs_diff"] <= 1e-8
    assert set(written["machine"]) >= {"platform", "cpu", "cores"} and written["peak_memory_mib"] > 0
    assert report["targets"].keys() == written["targets"].keys()


def test_a_point_is_placed_alike_in_any_group(panda):
    """The fused margins place every sentinel's spheres at v in one call, the readable path each
    sentinel's own: the same numbers, bit for bit; and where Pinocchio's frame placement puts them."""
    rng = np.random.default_rng(5)
    points = (*SENTINEL.points, WALL.point, PointRef("panda_link2", (0.01, -0.02, 0.03)))
    for _ in range(10):
        q = rng.uniform(panda.q_lower, panda.q_upper)
        together = panda.positions(q, points)
        np.testing.assert_array_equal(panda.positions(q, points[::-1]), together[::-1])
        np.testing.assert_array_equal(panda.positions(q, panda.point_layout(points)), together)
        for row, point in enumerate(points):
            np.testing.assert_array_equal(panda.positions(q, (point,))[0], together[row])
            np.testing.assert_allclose(together[row], panda.position(q, point), rtol=0, atol=1e-15)


def test_the_bench_takes_medians_over_runs_and_the_worst_difference():
    from cerg_gym.training.timing.bench import _median_of_runs

    runs = [{"tick": {"median_us": 400.0, "ticks": 150}, "predictor_max_abs_diff": 1e-16, "name": "a"},
            {"tick": {"median_us": 900.0, "ticks": 150}, "predictor_max_abs_diff": 4e-16, "name": "b"},
            {"tick": {"median_us": 410.0, "ticks": 152}, "predictor_max_abs_diff": 0.0, "name": "c"}]
    merged = _median_of_runs(runs)
    assert merged["tick"] == {"median_us": 410.0, "ticks": 150}  # one slow run does not set the figure
    assert merged["predictor_max_abs_diff"] == 4e-16 and merged["name"] == "a"


@needs_numba
def test_the_compiled_forms_reduce_a_prediction_chunk_by_chunk_as_a_whole(panda, rng):
    """The streaming tick's premise (docs/design.md, "Room for the streaming tick"): every candidate is minus a
    largest value, so the candidates of a prediction are the smallest of its chunks' candidates, bit for bit,
    for every kind (joint limits, planes, spheres against a plane and a box)."""
    constraints = (*HARD, WALL, SENTINEL, BOX)
    fused = FusedMargin(panda, PANDA_LAW, constraints)
    chain = ChainPredictor(panda, PANDA_LAW, 0.002, 150, (*SENTINEL.points, pm.TCP), nthread=0)
    lower, upper = np.maximum(panda.q_lower, -np.pi), np.minimum(panda.q_upper, np.pi)
    for _ in range(6):
        q = rng.uniform(lower, upper)
        trajectory = chain.predict(q, rng.uniform(-1.2, 1.2, panda.n) * panda.qd_max, q + rng.uniform(-0.5, 0.5, panda.n))
        whole, _, _ = fused.candidates(trajectory, q, None)
        block = trajectory.point_block
        index = fused.block_index({point: column for column, point in enumerate(trajectory.points)})
        states = np.hstack([trajectory.q, trajectory.qd, trajectory.u])
        chunks = []
        for rows in np.array_split(np.arange(len(states)), 3):
            packed = np.array([states[rows].min(axis=0), states[rows].max(axis=0)])
            chunks.append(fused.candidates_of(packed, np.ascontiguousarray(block[rows]), index, q)[0])
        np.testing.assert_array_equal(np.min(chunks, axis=0), whole)
