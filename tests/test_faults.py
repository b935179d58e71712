"""Faults (docs/design.md §8): an unstable simulation, a governor without a positive margin, a killed training run,
an interrupted report. Each test injects the fault for real and checks what the user is promised."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cerg_gym
from cerg_gym import CERGWrapper, GovernorConfig, HalfSpace, JointPD, JointSpeed, JointTorque
from cerg_gym.governor import Governor
from cerg_gym.envs.two_link import TOOL, WALL_X, TwoLinkWallEnv, build_two_link_robot, two_link_law

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------- unstable plant
class NaNTorqueLaw(JointPD):
    """The paper's joint PD, whose torque turns NaN once ``armed`` (a controller fault)."""

    armed = False

    def torque(self, robot, q, qd, v):
        torque = super().torque(robot, q, qd, v)
        return torque * np.nan if NaNTorqueLaw.armed else torque


class Faulty(TwoLinkWallEnv):
    """The RR task with a fault switched on by ``fault``: ``"force"`` (a 1e20 N m external torque),
    ``"qvel"`` (a NaN joint speed written into the simulator) or ``"timestep"`` (a physics step of 0.5 s,
    at which explicit integration of the PD loop diverges within a few steps)."""

    fault: str | None = None

    def _apply_external(self):
        super()._apply_external()
        if self.fault == "force":
            self.data.qfrc_applied[:] = 1e20
        elif self.fault == "qvel":
            self.data.qvel[0] = math.nan
        elif self.fault == "timestep":
            self.model.opt.timestep = 0.5


def assert_unstable_end(observation, reward, terminated, truncated, info):
    assert truncated is True and terminated is False
    assert info["unstable"] is True
    assert np.all(np.isfinite(observation)) and math.isfinite(reward)


@pytest.fixture
def nan_torque_env():
    env = TwoLinkWallEnv()
    base = env.unwrapped
    law = base.safety_spec.law
    base.set_safety_spec(dataclasses.replace(base.safety_spec, law=NaNTorqueLaw(kp=law.kp, kd=law.kd)))
    NaNTorqueLaw.armed = False
    yield env
    NaNTorqueLaw.armed = False


@pytest.mark.parametrize("wrapped", [False, True])
def test_a_controller_producing_nan_ends_the_episode_as_unstable_without_nan(nan_torque_env, wrapped):
    env = CERGWrapper(nan_torque_env) if wrapped else nan_torque_env
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, truncated, info = env.step(np.array([0.8, -0.5]))
        assert not truncated and info["unstable"] is False
    NaNTorqueLaw.armed = True
    assert_unstable_end(*env.step(np.array([0.8, -0.5])))


FAULTS = ["force", "qvel", "timestep"]


def run_into(fault: str, env: gym.Env, steps: int = 20):
    """A held reference, ``fault`` switched on after three normal steps; steps until the episode ends or
    ``steps`` have passed. Returns the last step's outputs, having checked that none carried NaN."""
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([0.8, -0.5]))
    env.unwrapped.fault = fault
    for _ in range(steps):
        outputs = env.step(np.array([0.8, -0.5]))
        assert np.all(np.isfinite(outputs[0])) and math.isfinite(outputs[1])
        if outputs[2] or outputs[3]:
            break
    return outputs


@pytest.mark.parametrize("fault", FAULTS)
def test_a_diverging_simulation_ends_the_episode_as_unstable(fault):
    assert_unstable_end(*run_into(fault, CERGWrapper(Faulty())))


@pytest.mark.parametrize("fault", FAULTS)
def test_mujoco_flags_every_injected_divergence(fault):
    """The signal the env can use: MuJoCo counts a BADQACC/BADQVEL/BADQPOS warning when it resets a
    diverged state to ``qpos0`` (today the env misses it: the arm jumps to q = 0 and the step looks normal)."""
    env = Faulty()
    run_into(fault, env)
    warnings = [mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS]
    assert sum(env.data.warning[w].number for w in warnings) >= 1


# ---------------------------------------------------------------------------------------------- no margin
@pytest.fixture(scope="module")
def rr_governor():
    # the plain PD: its damping worst case at FAST exceeds joint 2's torque limit (the bounded damping's does not)
    robot, law = build_two_link_robot(), two_link_law("joint_pd")
    wall = HalfSpace(TOOL, normal=(1.0, 0.0, 0.0), offset=WALL_X, name="wall")
    config = GovernorConfig(delta_s=0.1, horizon=1.5, prediction_dt=0.001)
    return Governor(robot, law, (JointSpeed(), JointTorque()), (wall,), config)


Q0 = np.array([np.pi / 2, np.pi / 5])
FAST = np.array([0.0, 2.3])  # [rad/s]: under the 2.5 rad/s limit, but damping it takes 23 N m > 20 N m (plain PD)
FAR = np.array([-1.0, 2.0])


def test_a_governor_that_finds_no_positive_margin_never_moves_v(rr_governor):
    evaluation = rr_governor.reset(Q0, FAST)
    assert evaluation.delta < 0 and evaluation.binding == "hard:joint_torque[joint2]"
    for _ in range(5):
        result = rr_governor.step(Q0, FAST, FAR)
        np.testing.assert_array_equal(result.v, Q0)
        assert result.feasible is False
        assert result.held is False  # no candidate step was made: Delta <= 0 gives v_dot = 0 (eq. 7)
        assert result.evaluation.delta < 0
        assert result.correction == pytest.approx(np.linalg.norm(Q0 - FAR))


def test_a_candidate_that_fails_certification_is_not_applied(rr_governor):
    """A certified ``v`` and then a disturbance: the next candidate fails every halving, ``v`` is held."""
    rr_governor.reset(Q0, np.zeros(2))
    for _ in range(3):
        result = rr_governor.step(Q0, np.zeros(2), FAR)
    assert result.feasible and not result.held
    certified = result.v.copy()
    result = rr_governor.step(Q0, FAST, FAR)  # the arm was kicked
    assert result.held is True and result.feasible is False
    np.testing.assert_array_equal(result.v, certified)
    np.testing.assert_array_equal(rr_governor.v, certified)


def test_the_wrapper_holds_v_on_the_plant_after_a_kick():
    env = cerg_gym.make("cerg_gym/TwoLinkWall-v0", controller="joint_pd", observe_reference=False,
                        normalize_actions=False)
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = env.step(FAR)
    assert info["cerg"]["feasible"]
    before = env.unwrapped.applied_reference
    env.unwrapped.data.qvel[:] = FAST  # an impact between two steps
    _, _, _, _, info = env.step(FAR)
    assert info["cerg"]["held"] is True and info["cerg"]["feasible"] is False
    np.testing.assert_array_equal(env.unwrapped.applied_reference, before)


# ---------------------------------------------------------------------------------------------- killed training
TRAIN_SCRIPT = textwrap.dedent("""
    import sys
    import gymnasium as gym
    gym.register("cerg_gym_test/TwoLinkWallShort-v0", entry_point="cerg_gym.envs.two_link:TwoLinkWallEnv",
                 max_episode_steps=100, kwargs={"start_noise": 0.1})
    from cerg_gym.training.learning.train import train
    train("cerg_gym_test/TwoLinkWallShort-v0", filter="cerg", algo="ppo", steps=int(sys.argv[2]), seed=0,
          out=sys.argv[1], checkpoint_every=512, resume=sys.argv[3] == "1", progress_bar=False)
""")
RUN_NAME = "TwoLinkWallShort-v0-cerg-ppo-seed0"


def _train_command(script: Path, out: Path, steps: int, resume: bool) -> list[str]:
    return [sys.executable, str(script), str(out), str(steps), "1" if resume else "0"]


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    """Train PPO in a subprocess, SIGKILL it after its 1024-step checkpoint, resume to 2048 steps."""
    root = tmp_path_factory.mktemp("killed")
    script = root / "train_short.py"
    script.write_text(TRAIN_SCRIPT)
    environment = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    run_dir = root / "runs" / RUN_NAME
    checkpoint = run_dir / "checkpoints" / "model_1024_steps.zip"
    process = subprocess.Popen(_train_command(script, root / "runs", 4096, False), cwd=root, env=environment,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 240
    try:
        while not checkpoint.exists():
            if process.poll() is not None or time.time() > deadline:
                raise AssertionError(f"no checkpoint: {process.communicate()[0].decode()[-2000:]}")
            time.sleep(0.1)
        size = -1
        while checkpoint.stat().st_size != size:  # the zip is complete when it stops growing
            size = checkpoint.stat().st_size
            time.sleep(0.3)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    rows_before = (run_dir / "episodes.csv").read_text().splitlines()
    from cerg_gym.training.learning.train import latest_checkpoint

    resumed_from = latest_checkpoint(run_dir)
    done = subprocess.run(_train_command(script, root / "runs", 2048, True), cwd=root, env=environment,
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return {"run_dir": run_dir, "rows_before": rows_before, "resumed_from": resumed_from, "stdout": done.stdout}


@pytest.mark.slow
def test_training_killed_after_a_checkpoint_resumes_and_keeps_every_row(killed_and_resumed):
    run_dir, rows_before = killed_and_resumed["run_dir"], killed_and_resumed["rows_before"]
    assert f"resuming from {killed_and_resumed['resumed_from']}" in killed_and_resumed["stdout"]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["timesteps"] == 2048
    rows_after = (run_dir / "episodes.csv").read_text().splitlines()
    # rows of episodes that ended by the checkpoint (1024 steps) are kept as written; those the killed run
    # wrote after it (the kill waits for the checkpoint file to be complete, so some may be) belong to
    # steps the resumed run takes again, and are written once, by it
    kept = [row for row in rows_before[1:] if int(row.split(",")[0]) <= 1024]
    assert len(kept) >= 10  # the 100-step episodes of the first 1024 steps
    assert rows_after[: 1 + len(kept)] == rows_before[: 1 + len(kept)]  # nothing before the checkpoint is lost
    assert len(rows_after) > 1 + len(kept)
    assert (run_dir / "final_model.zip").exists()


@pytest.mark.slow
def test_training_killed_after_a_checkpoint_loses_no_counts(killed_and_resumed):
    run_dir = killed_and_resumed["run_dir"]
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = list(csv.DictReader((run_dir / "episodes.csv").open()))
    episodes = [int(r["episode"]) for r in rows]
    assert episodes == list(range(1, len(rows) + 1))  # one numbering over the whole run
    timesteps = [int(r["timesteps"]) for r in rows]
    assert timesteps == sorted(timesteps) and timesteps[-1] <= 2048  # each step counted once
    assert summary["steps"] == summary["timesteps"] == 2048  # the totals include the part before the kill
    assert summary["episodes"] == len(rows)


# ---------------------------------------------------------------------------------------------- interrupted report
def _old_report(out: Path) -> dict[str, str]:
    out.mkdir(parents=True)
    files = {"report.md": "# an earlier report\n", "results.json": "{}\n"}
    for name, text in files.items():
        (out / name).write_text(text)
    return files


def test_an_exception_mid_way_leaves_no_report_files(tmp_path, monkeypatch):
    from cerg_gym.training.report import two_link_experiment, write

    def plot(results, staging):
        (Path(staging) / "two_link_paths.png").write_bytes(b"half a figure")
        raise RuntimeError("interrupted while plotting")

    monkeypatch.setattr(write, "run_jobs", lambda *args, **kwargs: ({}, {}))  # no episodes: straight to the figures
    monkeypatch.setattr(two_link_experiment, "plot", plot)
    fresh = tmp_path / "fresh"
    with pytest.raises(RuntimeError, match="interrupted"):
        write.write_report(fresh, quick=True, progress=lambda message: None)
    assert not fresh.exists() or not any(fresh.iterdir())
    assert not list(tmp_path.glob(".report-*"))  # the staging directory is gone
    old = tmp_path / "old"
    files = _old_report(old)
    with pytest.raises(RuntimeError, match="interrupted"):
        write.write_report(old, quick=True, progress=lambda message: None)
    assert {p.name: p.read_text() for p in old.iterdir()} == files  # the earlier report is untouched
    assert not list(tmp_path.glob(".report-*"))
