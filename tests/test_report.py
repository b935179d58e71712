"""The report runs end to end (``--quick``), and its Table 1 follows the physics, not a hand-written cell."""

from __future__ import annotations

import json

import pytest

from cerg_gym.training.evaluate import evaluate
from cerg_gym.training.report import Run, table_one, write_report


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    write_report(out, quick=True, progress=lambda message: None)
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
