"""The report's tables from the measured episodes: the paper's Table 1, every run, the two-link experiment,
and the notes on the cells that differ from the paper."""

from __future__ import annotations

import numpy as np

from cerg_gym.training.report.suite import Run

PAPER_TABLE = {  # paper Table 1: (task done, E_max limited, constraints enforced)
    ("Wiping", "Impedance"): (True, False, False),
    ("Wiping", "ERG"): (True, False, True),
    ("Wiping", "CERG"): (True, True, True),
    ("Pushing", "Impedance"): (False, False, False),
    ("Pushing", "ERG"): (False, False, True),
    ("Pushing", "CERG"): (True, True, True),
}


def _episodes(results: dict, runs: list[Run], task: str, controller: str) -> list[dict]:
    return [e for run in runs if run.task == task and run.controller == controller
            for by_start in results[run.key].values() for e in by_start["episodes"]]


def table_rates(episodes: list[dict]) -> tuple[float, float, float]:
    """(task done, E_max limited, constraints enforced) as rates over ``episodes``."""
    done = np.mean([e["success"] for e in episodes])
    limited = np.mean([e["contact_steps_over_limit"] == 0 for e in episodes])
    enforced = np.mean([e["max_hard_violation"] == 0 for e in episodes])
    return float(done), float(limited), float(enforced)


def _mark(value: bool) -> str:
    return "✓" if value else "✗"


def table_one(results: dict, runs: list[Run]) -> tuple[str, list[dict]]:
    """The paper's Table 1 from the measured episodes; a measured check means a rate of 1."""
    lines = [
        "| task | controller | episodes | task done | E_max limited | constraints enforced | paper | agrees |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = []
    for (task, controller), paper in PAPER_TABLE.items():
        episodes = _episodes(results, runs, task, controller)
        if not episodes:
            rows.append({"task": task, "controller": controller, "episodes": 0, "rates": None, "measured": None,
                         "paper": paper, "disagreements": ["not run"]})
            lines.append(f"| {task} | {controller} | 0 | not run | not run | not run | {''.join(map(_mark, paper))} | not run |")
            continue
        rates = table_rates(episodes)
        measured = tuple(rate == 1.0 for rate in rates)
        disagreements = [name for name, m, p in zip(("task done", "E_max limited", "constraints enforced"), measured, paper) if m != p]
        rows.append({"task": task, "controller": controller, "episodes": len(episodes), "rates": rates,
                     "measured": measured, "paper": paper, "disagreements": disagreements})
        cells = " | ".join(f"{rate:.2f} {_mark(m)}" for rate, m in zip(rates, measured))
        lines.append(f"| {task} | {controller} | {len(episodes)} | {cells} | {''.join(map(_mark, paper))} | "
                     f"{'yes' if not disagreements else 'no: ' + ', '.join(disagreements)} |")
    return "\n".join(lines), rows


def runs_table(results: dict, runs: list[Run]) -> str:
    lines = [
        "| run | start | episodes | success | max hard violation (kind) | max V in contact / E_max [J] | contact steps over E_max | max contact force [N] | max speed / limit | max torque / limit |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        for start, result in results[run.key].items():
            episodes = result["episodes"]
            s = result["summary"]
            kinds = sorted({e["hard_violation_kind"] for e in episodes if e["hard_violation_kind"]})
            over = sum(e["contact_steps_over_limit"] for e in episodes)
            lines.append(
                f"| {run.key} | {start} | {len(episodes)} | {s['success_rate']:.2f} | {s['max_hard_violation']:.3g} "
                f"{'(' + ', '.join(kinds) + ')' if kinds else ''} | {s['max_energy_in_contact']:.3g} / {s['energy_limit']:.3g} | "
                f"{over} | {s['max_contact_force']:.3g} | {s['max_speed_ratio']:.2f} | {s['max_torque_ratio']:.2f} |"
            )
    return "\n".join(lines)


def two_link_section(results: dict) -> str:
    rows = [
        "| case | peak wall force [N] | steady force [N] | max V in contact [J] | E_max [J] | contact energy limit E_c [J] (set by) | contact steps over E_max | max hard violation | final f(v) depth [m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        s = r["summary"]
        limit = (f"{s['contact_energy_limit']:.3g} ({s['contact_energy_binding']})"
                 if np.isfinite(s.get("contact_energy_limit", np.inf)) else "-")
        rows.append(
            f"| {name} | {s['peak_contact_force']:.3g} | {s['steady_contact_force']:.3g} | "
            f"{s['max_energy_in_contact']:.3g} | {r['E_max']:.3g} | {limit} | {s['contact_steps_over_E_max']} | "
            f"{s['max_hard_violation']:.3g} {', '.join(s['violated'])} | {s['final_reference_depth']:.3g} |"
        )
    ee = results["cerg_end_effector"]["summary"]
    return "\n".join([
        "## Two-link arm against a soft wall (paper Sec. 5.1)",
        "",
        "From q0 = [pi/2, pi/5] towards r = [pi/4, -pi/3] (f(r) = [1.19, 0.57] m), soft wall p_x <= 1 "
        "(eq. 19, K = 2000 N/m). Measured on the MuJoCo plant at every physics step.",
        "",
        *rows,
        "",
        f"Eq. 20 (end-effector CERG): kp delta_s = {ee['eq20_force']:.4g} N; with the wall's compliance in series "
        f"kp K/(kp+K) delta_s = {ee['eq20_force_series_wall']:.4g} N; at the depth where v came to rest, "
        f"{ee['final_reference_depth']:.4g} m, {ee['eq20_force_at_final_depth']:.4g} N; measured steady force "
        f"{ee['steady_contact_force']:.4g} N.",
        "",
        "In contact the governor allows the energy V + 1/2 K s^2 only up to the contact energy limit E_c: E_max, or "
        "less where a hard limit could be reached in contact (docs/contact.md). Under the joint law, its damping "
        "clipped (BoundedDampingPD), joint 2's speed limit sets E_c at 0.35 J, above the steady-state energy of "
        "eq. 20 at delta_s (0.175 J), and v comes to rest at delta_s as in the paper; under the end-effector law "
        "joint 2's torque sets E_c (0.09 J) just above the steady-state energy at delta_s (0.08 J), which the soft "
        "field's energy term lets v reach (it pushes v back only above 0.8 E_c): v rests at delta_s too.",
        "",
        "![paths](two_link_paths.png)",
        "",
        "![force](two_link_force.png)",
        "",
        "![energy](two_link_energy.png)",
        "",
    ])


def push_impedance_note(results: dict, runs: list[Run]) -> str:
    """Why the simulated tower slides where the paper's toppled, with the forces these runs measured."""
    measured = []
    for run in runs:
        if run.task == "Pushing" and run.controller == "Impedance" and run.key in results:
            for start, result in results[run.key].items():
                summary = result["summary"]
                measured.append(f"{run.env_kwargs.get('impedance', run.key)} from the {start} start: task done "
                                f"{summary['success_rate']:.2f}, largest contact force {summary['max_contact_force']:.3g} N")
    if not measured:
        return ""
    return ("  In the paper the gentle tuning violated joint speed limits from distant starts and the slower one "
            "toppled the tower. Here the tower slides under every impedance tuning tried (" + "; ".join(measured)
            + "; the violations are in the runs' table): pushed 3.75 cm above the table, a 7.5 cm deep tower tips "
            "quasi-statically only if the table's friction exceeds half its footprint over the push height "
            "(0.25 here against 1), so a push slides it before it can tip, and an impact must be fast to topple it. "
            "The scene's friction and stiffness are physical choices documented in `cerg_gym.envs.push`, not tuned "
            "to a result.")


def wipe_cerg_note(results: dict, runs: list[Run]) -> str:
    """Why the CERG's scripted wipe does not finish, with the forces these runs measured."""
    forces = [result["summary"]["max_contact_force"] for run in runs if run.task == "Wiping" and run.controller == "CERG"
              and run.key in results for result in results[run.key].values()]
    if not forces:
        return ""
    return (f"  The CERG certifies the hard limits in contact too (docs/contact.md), which caps the energy in contact "
            f"at the smaller of E_max and the contact energy limit E_c the wrist torques allow (about 0.18 J under the "
            f"bounded damping, 11 mJ under the plain PD); a marker is wiped only under at least 5 N, and the pad "
            f"pressed with at most {max(forces):.3g} N in these runs, most of the energy going to the PD's lag behind "
            f"the moving reference and the kinetic energy (docs/contact.md, \"What it costs\"). The paper's governor "
            f"does not certify the hard limits in contact.")


def table_notes(rows: list[dict], results: dict | None = None, runs: list[Run] | None = None) -> str:
    notes = []
    for row in rows:
        if row["rates"] is None:
            notes.append(f"* {row['task']}, {row['controller']}: not run.")
        elif row["disagreements"]:
            notes.append(f"* {row['task']}, {row['controller']}: measured {', '.join(row['disagreements'])} "
                         f"differs from the paper (rates {', '.join(f'{r:.2f}' for r in row['rates'])}).")
            explain = {("Pushing", "Impedance"): push_impedance_note, ("Wiping", "CERG"): wipe_cerg_note}
            if (row["task"], row["controller"]) in explain and results is not None:
                notes[-1] += "\n" + explain[(row["task"], row["controller"])](results, runs)
    return "\n".join(notes) if notes else "Every cell agrees with the paper."
