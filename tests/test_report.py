"""The report runs end to end (``--quick``), and its Table 1 follows the physics, not a hand-written cell."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from cerg_gym.training.learning.evaluate import evaluate
from cerg_gym.training.report.suite import Run
from cerg_gym.training.report.tables import table_one

pytestmark = pytest.mark.slow  # the main job end to end (a quick report, about 2 minutes): `make test-slow`, which CI runs


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    """``cerg-gym report --quick`` as a user on a headless machine runs it: no MUJOCO_GL, no display."""
    out = tmp_path_factory.mktemp("report")
    environ = {key: value for key, value in os.environ.items() if key not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    done = subprocess.run([sys.executable, "-m", "cerg_gym.training.cli", "report", "--quick", "--out", str(out)],
                          env=environ, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "rendering offscreen with MUJOCO_GL=egl" in done.stderr
    return out


def test_quick_report_writes_every_file(quick_report):
    for name in ("report.md", "report.html", "results.json", "two_link_paths.png", "two_link_force.png",
                 "wall_slide_energy_force.png", "wiping_energy_force.png", "pushing_energy_force.png",
                 "wiping_margins.png", "panda_tool_paths.png", "frame_PandaPush.png"):
        assert (quick_report / name).stat().st_size > 0, name
    assert not list(quick_report.parent.glob(".report-*"))  # the staging directory is gone


def test_quick_report_fills_table_one_from_episodes(quick_report):
    results = json.loads((quick_report / "results.json").read_text())
    rows = results["table_1"]
    assert {(r["task"], r["controller"]) for r in rows} >= {("Wiping", "CERG"), ("Pushing", "ERG")}
    for row in rows:
        assert row["episodes"] > 0, row
        assert all(0.0 <= rate <= 1.0 for rate in row["rates"])
    report = (quick_report / "report.md").read_text()
    assert "| Pushing | CERG |" in report and "Table 1" in report


def test_the_energy_cell_changes_with_e_max():
    """ERG pushing exceeds the task's E_max; with E_max raised far above its contact energy it does not."""
    runs = [Run("push_erg", "Pushing", "ERG", "cerg_gym/PandaPush-v0", "erg", starts=("nominal",))]
    cells = {}
    for E_max in (0.03, 100.0):
        result = {"push_erg": {"nominal": evaluate("cerg_gym/PandaPush-v0", filter="erg", episodes=1, E_max=E_max,
                                                  max_steps=400)}}
        _, rows = table_one(result, runs)
        cells[E_max] = next(r for r in rows if (r["task"], r["controller"]) == ("Pushing", "ERG"))["rates"][1]
    assert cells[0.03] == 0.0
    assert cells[100.0] == 1.0


def test_the_backend_is_chosen_only_when_unset_and_headless():
    from cerg_gym.rendering import choose_gl_backend

    environ: dict = {}
    assert "MUJOCO_GL=egl" in choose_gl_backend(environ, "linux", {})
    assert environ == {"MUJOCO_GL": "egl"}
    for environ, platform, imported in (({"MUJOCO_GL": "osmesa"}, "linux", {}), ({"DISPLAY": ":0"}, "linux", {}),
                                        ({"WAYLAND_DISPLAY": "w"}, "linux", {}), ({}, "darwin", {}),
                                        ({}, "linux", {"mujoco": object()})):
        before = dict(environ)
        assert choose_gl_backend(environ, platform, imported) is None
        assert environ == before


def test_the_reports_runs_over_processes_are_those_in_one():
    """``--workers``: the same episodes, whichever process runs them (each is seeded)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from cerg_gym.training.report.suite import run_suite

    runs = [Run("push_erg", "Pushing", "ERG", "cerg_gym/PandaPush-v0", "erg", starts=("nominal", "distant"))]
    here = run_suite(runs, 1, lambda label: None)
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        spread = run_suite(runs, 1, lambda label: None, pool)
    for start in ("nominal", "distant"):
        assert spread["push_erg"][start]["episodes"] == here["push_erg"][start]["episodes"]


@pytest.mark.parametrize("workers", [0, 1.5, True])
def test_a_report_refuses_a_bad_worker_count(workers, tmp_path):
    from cerg_gym.errors import ConfigError
    from cerg_gym.training.report.write import write_report

    with pytest.raises(ConfigError, match="workers"):
        write_report(tmp_path / "report", quick=True, workers=workers)
