"""The safety report, the README's main job: runs the paper's experiments and writes what they measured.

Outputs go to a temporary directory first and replace the target files only when all are written, so
an interrupted run leaves no half-written report.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from training import two_link_experiment


def _fmt(value: float, digits: int = 3) -> str:
    return f"{value:.{digits}g}"


def two_link_section(results: dict) -> str:
    rows = [
        "| case | peak wall force [N] | steady force [N] | max V in contact [J] | E_max [J] | contact steps over E_max | max hard violation | final f(v) depth [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        s = r["summary"]
        rows.append(
            f"| {name} | {_fmt(s['peak_contact_force'])} | {_fmt(s['steady_contact_force'])} | "
            f"{_fmt(s['max_energy_in_contact'])} | {_fmt(r['E_max'])} | {s['contact_steps_over_E_max']} | "
            f"{_fmt(s['max_hard_violation'])} {', '.join(s['violated'])} | {_fmt(s['final_reference_depth'])} |"
        )
    ee = results["cerg_end_effector"]["summary"]
    lines = [
        "## Two-link arm against a soft wall (paper Sec. 5.1)",
        "",
        "From q0 = [pi/2, pi/5] towards r = [pi/4, -pi/3] (f(r) = [1.19, 0.57] m), soft wall p_x <= 1 "
        "(eq. 19, K = 2000 N/m). Measured on the MuJoCo plant over every physics step.",
        "",
        *rows,
        "",
        f"Eq. 20 (end-effector CERG): kp * delta_s = {_fmt(ee['eq20_force'], 4)} N; with the wall's compliance "
        f"in series kp K/(kp+K) delta_s = {_fmt(ee['eq20_force_series_wall'], 4)} N; measured steady force "
        f"{_fmt(ee['steady_contact_force'], 4)} N.",
        "",
        "![paths](two_link_paths.png)",
        "",
        "![force](two_link_force.png)",
        "",
        "![energy](two_link_energy.png)",
        "",
    ]
    return "\n".join(lines)


def write_report(out_dir: str | Path = "reports", quick: bool = False, progress=print) -> Path:
    """Run the suite and write ``report.md``, ``results.json`` and the figures into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    staging = Path(tempfile.mkdtemp(prefix=".report-", dir=out_dir.parent))
    try:
        steps = 1500 if quick else 2500
        two_link = two_link_experiment.run_all(steps=steps, progress=lambda n: progress(f"two-link: {n}"))
        two_link_experiment.plot(two_link, staging)
        results = {"two_link": two_link, "quick": quick, "seconds": time.time() - started}
        (staging / "results.json").write_text(json.dumps(results, indent=1))
        report = ["# cerg-gym safety report", "", f"Run time {results['seconds']:.0f} s{' (quick)' if quick else ''}.", ""]
        report.append(two_link_section(two_link))
        (staging / "report.md").write_text("\n".join(report))
        out_dir.mkdir(parents=True, exist_ok=True)
        for item in staging.iterdir():
            os.replace(item, out_dir / item.name)  # atomic per file, after everything was written
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    progress(f"report written to {out_dir.resolve() / 'report.md'}")
    return out_dir / "report.md"
