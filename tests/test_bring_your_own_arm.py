"""Bring your own arm: the README's UR5 guide runs filtered against a wall it touches, a wall guarded at the
tool only is flagged before it runs, and a plant that differs from the model is refused naming the difference."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest

from cerg_gym import CERGWrapper, RobotModel
from cerg_gym.envs.arm import (DeclarationWarning, arm_plant_spec, check_plant, mujoco_readable_urdf,
                               package_file)
from cerg_gym.errors import ModelError

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def guide():
    """The README's UR5 snippet, run as written (it builds the env, filters 400 steps into the wall)."""
    snippet = next(s for s in re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)
                   if "class UR5Wall" in s)
    namespace: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeclarationWarning)  # the guide's own env declares everything
        exec(compile(snippet, "README.md UR5 guide", "exec"), namespace)
    return namespace


@pytest.mark.slow  # the UR5 guide's episode, 8 s: make test-slow
def test_the_ur5_guide_touches_its_wall_safely(guide):
    steps, touching = guide["steps"], guide["touching"]
    assert len(touching) >= 50  # it does reach the wall and stays on it
    limit = steps[0]["energy_limit"]
    assert max(s["energy_in_contact"] for s in touching) <= limit
    assert max(s["hard_violation"] for s in steps) == 0.0
    assert not any(s["undeclared_contact"] for s in steps)
    assert guide["env"].unwrapped.native_plant  # the guide's plant sensors put the UR5 on the native plant


@pytest.mark.slow  # the UR5 guide, built once for both: make test-slow
def test_a_wall_guarded_at_the_tool_only_is_flagged_before_it_runs(guide):
    with pytest.warns(DeclarationWarning, match="touches the soft surface geom wall"):
        bare = guide["UR5Wall"](sentinel=False)
    env = CERGWrapper(bare)
    env.reset(seed=0)
    steps = [env.step(guide["target"])[4]["safety"] for _ in range(400)]
    touching = [s for s in steps if s["in_contact"]]
    # what the warning is about: the governor does not see the forearm's contact, whose energy it never limits
    assert touching and max(s["energy_in_contact"] for s in touching) > steps[0]["energy_limit"]


def _ur5(**plant):
    urdf = mujoco_readable_urdf(package_file("example-robot-data", "robots/ur_description/urdf/ur5_robot.urdf"))
    model = arm_plant_spec(urdf, **{"armature": 0.1, **plant}).compile()
    return model, RobotModel.from_urdf(urdf, armature=0.1)


def test_a_plant_that_is_the_model_passes_and_each_difference_is_named():
    model, robot = _ur5()
    check_plant(model, robot)
    zeroed, _ = _ur5(armature=0.0)
    with pytest.raises(ModelError, match=r"armature of shoulder_pan_joint: plant 0, model 0\.1"):
        check_plant(zeroed, robot)
    weaker, _ = _ur5(torque_limits=[150, 150, 150, 28, 28, 20])
    with pytest.raises(ModelError, match="torque limit of wrist_3_joint: plant 20, model 28"):
        check_plant(weaker, robot)
    heavier, _ = _ur5()
    heavier.body_mass[heavier.body("forearm_link").id] *= 1.1
    with pytest.raises(ModelError, match=r"mass moved by elbow_joint.*M\(q\) differs"):
        check_plant(heavier, robot)
    moved, _ = _ur5()
    moved.body_pos[moved.body("wrist_1_link").id] += (0.0, 0.0, 0.02)
    with pytest.raises(ModelError, match="the body moved by wrist_1_joint is 0.02 m from the model's joint frame"):
        check_plant(moved, robot)


def test_a_urdf_mujoco_cannot_read_is_made_readable():
    source = package_file("example-robot-data", "robots/ur_description/urdf/ur5_robot.urdf")
    assert ".dae" in source.read_text()  # the original's visuals are COLLADA, which MuJoCo does not load
    with pytest.raises(ValueError, match="package:"):  # and its meshes are package:// paths it cannot open
        mujoco.MjModel.from_xml_path(str(source))
    readable = mujoco_readable_urdf(source)
    text = readable.read_text()
    assert ".dae" not in text and "package://" not in text
    assert mujoco_readable_urdf(source) == readable  # cached
    model = mujoco.MjModel.from_xml_path(str(readable))
    assert model.njnt == 6 and np.all(model.geom_type[model.geom_type == mujoco.mjtGeom.mjGEOM_MESH] >= 0)
    with pytest.raises(ModelError, match="ships no file"):
        package_file("example-robot-data", "robots/no_such_robot.urdf")


def test_an_mjcf_arm_goes_the_same_way(tmp_path):
    """The same helpers take an MJCF arm: the plant from arm_plant_spec, the model from RobotModel.from_mjcf."""
    urdf = mujoco_readable_urdf(package_file("example-robot-data", "robots/ur_description/urdf/ur5_robot.urdf"))
    spec = mujoco.MjSpec.from_file(str(urdf))
    spec.compiler.fusestatic = False
    spec.compiler.balanceinertia = False
    mjcf = tmp_path / "ur5.xml"
    mjcf.write_text(spec.to_xml())
    robot = RobotModel.from_mjcf(mjcf, armature=0.1)
    plant = arm_plant_spec(mjcf, armature=0.1, torque_limits=robot.tau_max).compile()
    assert plant.nu == 6 and robot.n == 6
    check_plant(plant, robot)
    unlike = arm_plant_spec(mjcf, armature=0.0, torque_limits=robot.tau_max).compile()
    with pytest.raises(ModelError, match="armature"):
        check_plant(unlike, robot)
