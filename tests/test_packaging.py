"""The installed package claims one top-level name, ``cerg_gym``: the repository's envs/ and training/
folders install as ``cerg_gym.envs`` and ``cerg_gym.training``, so a user's own ``envs`` and ``training``
packages keep working beside it."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import envs, training  # the user's own packages, first on the path
    assert envs.OWN and training.OWN
    import gymnasium as gym
    import cerg_gym
    env = cerg_gym.make("cerg_gym/TwoLinkWall-v0", observe_reference=False, normalize_actions=False)
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.unwrapped.task_reference)
    assert info["cerg"]["feasible"]
    import cerg_gym.envs
    gym.make("cerg_gym/PandaWallSlide-v0")  # registered by importing cerg_gym.envs
    from cerg_gym.training.cli import main
    assert envs.OWN and training.OWN and cerg_gym.envs is not envs
    print("ok")
""")


@pytest.mark.slow  # 5 s of fresh interpreters: make test-slow
def test_a_directory_with_its_own_envs_and_training_packages(tmp_path):
    for name in ("envs", "training"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("OWN = True\n")
    run = subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env={"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip().endswith("ok")


REGISTRATION = textwrap.dedent("""
    import gymnasium as gym
    env = gym.make("cerg_gym.envs:cerg_gym/TwoLinkWall-v0")  # Gymnasium imports the module named before ':'
    assert env.spec.id == "cerg_gym/TwoLinkWall-v0"
    import cerg_gym.envs
    gym.register_envs(cerg_gym.envs)
    assert gym.make("cerg_gym/PandaWallSlide-v0").spec.max_episode_steps == 1000
    print("ok")
""")


def test_the_tasks_register_the_gymnasium_1_way(tmp_path):
    run = subprocess.run([sys.executable, "-c", REGISTRATION], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300, env={"PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip().endswith("ok")


def test_every_package_folder_is_installed():
    """Each folder with an ``__init__.py`` under cerg_gym/, envs/ and training/ is listed in pyproject's
    packages (setuptools installs only those; an editable install would hide a missing one)."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {"cerg_gym": "cerg_gym", "envs": "cerg_gym.envs", "training": "cerg_gym.training"}
    found = set()
    for folder, name in folders.items():
        for init in (root / folder).rglob("__init__.py"):
            parts = init.parent.relative_to(root / folder).parts
            if "__pycache__" not in parts and not any(p.startswith(".") for p in parts):
                found.add(".".join((name, *parts)))
    assert found == listed, f"folders not installed: {sorted(found - listed)}; listed, no folder: {sorted(listed - found)}"


def _imported_modules(path) -> set[str]:
    import ast

    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):  # module level and inside functions (lazy imports count too)
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_imports_point_downward_only():
    """training -> envs -> cerg_gym: the core imports neither layer above it, the tasks not training."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    above = {"cerg_gym": ("cerg_gym.envs", "cerg_gym.training", "envs", "training"),
             "envs": ("cerg_gym.training", "training")}
    wrong = []
    for folder, forbidden in above.items():
        for path in sorted((root / folder).rglob("*.py")):
            for name in _imported_modules(path):
                if any(name == f or name.startswith(f + ".") for f in forbidden):
                    wrong.append(f"{path.relative_to(root)} imports {name}")
    assert not wrong, wrong
    assert any(path.name == "governor.py" for path in (root / "cerg_gym").rglob("*.py"))  # the walk found the core
