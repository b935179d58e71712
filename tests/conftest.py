"""Shared fixtures: the RR arm's models, built from the one URDF the plant uses too."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from cerg_gym.envs.two_link import TOOL, build_two_link_robot, two_link_law


@pytest.fixture(scope="session")
def rr_robot():
    return build_two_link_robot()


@pytest.fixture(scope="session")
def rr_joint_law():
    return two_link_law("joint")


@pytest.fixture(scope="session")
def rr_ee_law():
    return two_link_law("end_effector")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def tool():
    return TOOL


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs, as CI's machine has, for the tests of the Ray backends."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
