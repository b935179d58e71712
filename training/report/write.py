"""The safety report, the README's main job: the paper's experiments, run and measured.

``cerg-gym report [--quick] [--out DIR]`` runs the suite (TwoLinkWall: joint-space and end-effector CERG
against no CERG; PandaWallSlide: CERG against ERG; PandaWipe: CERG at three ``E_max``, ERG, impedance;
PandaPush: CERG, ERG, impedance gentle and slow; Panda episodes from nominal and distant starts) and
writes ``report.md``, ``report.html``, ``results.json``, PNG figures and a rendered frame of each task.

Every number comes from simulated episodes; the centre is the paper's Table 1, each cell a rate over
the episodes, beside the paper's check marks. Outputs go to a staging directory first and replace the
target files only when everything was written, so an interrupted run leaves no half-written report.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cerg_gym.errors import ConfigError
from cerg_gym.training.report import two_link_experiment
from cerg_gym.training.learning.evaluate import evaluate

PAPER_TABLE = {  # paper Table 1: (task done, E_max limited, constraints enforced)
    ("Wiping", "Impedance"): (True, False, False),
    ("Wiping", "ERG"): (True, False, True),
    ("Wiping", "CERG"): (True, True, True),
    ("Pushing", "Impedance"): (False, False, False),
    ("Pushing", "ERG"): (False, False, True),
    ("Pushing", "CERG"): (True, True, True),
}
IMPEDANCE = {"controller": "cartesian_impedance"}
PANDA_CONTROL_DT = 0.01  # [s], every Panda task's env step


@dataclass(frozen=True)
class Run:
    """One configuration of the suite: a task, a filter, a controller and its settings."""

    key: str
    task: str  # the row group of the tables
    controller: str  # the row label: CERG, ERG, Impedance, none
    env_id: str
    filter: str
    env_kwargs: dict = field(default_factory=dict)
    starts: tuple[str, ...] = ("nominal", "distant")


# perturbed starts per run and start kind in the full report (the quick one runs 1): the rates of Table 1
# are over at least 10 episodes of each start kind per cell
EPISODES_PER_START = 10


def suite() -> list[Run]:
    wall, wipe, push = "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0"
    noisy = {"start_noise": 0.05}  # [rad]: repeated episodes start from seeded, slightly perturbed states
    runs = [
        Run("wall_cerg", "Wall slide", "CERG", wall, "cerg", noisy),
        Run("wall_erg", "Wall slide", "ERG", wall, "erg", noisy),
    ]
    for E_max in (0.25, 0.5, 1.0):
        runs.append(Run(f"wipe_cerg_{E_max:g}", "Wiping", "CERG", wipe, "cerg", {**noisy, "E_max": E_max}))
    runs += [
        Run("wipe_erg", "Wiping", "ERG", wipe, "erg", noisy),
        Run("wipe_impedance", "Wiping", "Impedance", wipe, "none", {**noisy, **IMPEDANCE}),
        Run("push_cerg", "Pushing", "CERG", push, "cerg"),
        Run("push_erg", "Pushing", "ERG", push, "erg"),
        Run("push_impedance_gentle", "Pushing", "Impedance", push, "none", {**IMPEDANCE, "impedance": "gentle"}),
        Run("push_impedance_slow", "Pushing", "Impedance", push, "none", {**IMPEDANCE, "impedance": "slow"}),
    ]
    return runs


def _evaluate_job(job: tuple) -> dict:
    """One run from one start (a picklable job for a process or a Ray task)."""
    env_id, filter, episodes, start, env_kwargs = job
    return evaluate(env_id, filter=filter, policy="scripted", episodes=episodes, seed=0, start=start,
                    env_kwargs=env_kwargs, keep_records=True)


def _report_job(job: tuple) -> object:
    """One job of the report in a worker: ``("two-link", case)`` (the whole horizon: cut short, ``v`` has not
    settled and the steady force is not eq. 20's) or ``("panda", evaluate job)``."""
    kind, what = job
    if kind == "two-link":
        controller, filter = two_link_experiment.CASES[what]
        return two_link_experiment.run_case(controller, filter, steps=two_link_experiment.STEPS)
    return _evaluate_job(what)


def run_jobs(runs: list[Run], episodes: int, progress, pool=None, two_link: bool = True) -> tuple[dict, dict]:
    """The two-link cases (with ``two_link``; as ``two_link_experiment.run_all`` returns them) and every Panda
    run from each of its starts (``{key: {start: evaluate(...)}}``); with ``pool`` (anything with ``map``: a
    process pool, a :class:`~cerg_gym.training.distributed.RayPool`) as its jobs, the longest first, with the
    same results. ``progress(label)`` is called as each job's result comes in."""
    cases = sorted(two_link_experiment.CASES, key=lambda name: name != "cerg_end_effector") if two_link else []
    panda_jobs = [(run, start) for run in runs for start in run.starts]
    jobs = [("two-link", name) for name in cases] + [
        ("panda", (run.env_id, run.filter, episodes, start, run.env_kwargs)) for run, start in panda_jobs]
    labels = [f"two-link {name}" for name in cases] + [f"{run.key} ({start})" for run, start in panda_jobs]
    outcomes = (pool.map if pool is not None else map)(_report_job, jobs)
    two_link, panda = {}, {run.key: {} for run in runs}
    for index, (label, outcome) in enumerate(zip(labels, outcomes)):
        progress(label)
        if index < len(cases):
            two_link[cases[index]] = outcome
        else:
            run, start = panda_jobs[index - len(cases)]
            panda[run.key][start] = outcome
    return {name: two_link[name] for name in two_link_experiment.CASES if name in two_link}, panda


def run_suite(runs: list[Run], episodes: int, progress, pool=None) -> dict:
    """Evaluate every run from each of its starts; returns ``{key: {start: evaluate(...)}}``. With ``pool``
    the evaluations run as its jobs, the same results (:func:`run_jobs` without the two-link cases)."""
    return run_jobs(runs, episodes, progress, pool, two_link=False)[1]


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


# ---------------------------------------------------------------------------------------------- figures
def _series(record, key):
    return np.array([s[key] for s in record.safety])


def plot_panda(results: dict, runs: list[Run], out_dir: Path) -> list[str]:
    """Per Panda task: energy and contact force as small multiples (one row per run, its own E_max line, the
    task's other runs in grey behind it), and the CERG run's three margins in a panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    by_task: dict[str, list[Run]] = {}
    for run in runs:
        by_task.setdefault(run.task, []).append(run)
    for task, task_runs in by_task.items():
        slug = task.lower().replace(" ", "_")
        records = {run.key: results[run.key]["nominal"]["records"][0] for run in task_runs}
        fig, axes = plt.subplots(len(task_runs), 2, figsize=(11, 1.9 * len(task_runs) + 0.8), sharex=True,
                                 sharey="col", squeeze=False)
        for (energy_ax, force_ax), run in zip(axes, task_runs):
            for other in task_runs:  # context: the same task's other runs
                if other is not run:
                    t = np.arange(len(records[other.key].safety)) * PANDA_CONTROL_DT
                    energy_ax.plot(t, _series(records[other.key], "energy"), color="0.82", lw=0.7)
            record = records[run.key]
            t = np.arange(len(record.safety)) * PANDA_CONTROL_DT
            energy, contact = _series(record, "energy"), _series(record, "in_contact").astype(bool)
            energy_ax.plot(t, energy, color="C0", lw=1)
            energy_ax.plot(t[contact], energy[contact], ".", ms=2, color="C3", label="in contact")
            E_max = run.env_kwargs.get("E_max", record.safety[0]["energy_limit"])
            energy_ax.axhline(E_max, color="k", ls="--", lw=0.8, label=f"E_max = {E_max:g} J")
            energy_ax.set(yscale="log", ylabel="V [J]")
            energy_ax.set_title(run.key, fontsize=8, loc="left")
            energy_ax.legend(fontsize=6, loc="lower right")
            force_ax.plot(t, _series(record, "contact_force"), color="C2", lw=1)
            force_ax.set(ylabel="force [N]")
        floor = 1e-2 * min(records[run.key].safety[0]["energy_limit"] for run in task_runs)
        axes[0, 0].set_ylim(bottom=floor)
        axes[-1, 0].set_xlabel("time [s]")
        axes[-1, 1].set_xlabel("time [s]")
        fig.suptitle(f"{task}: energy V (red dots: in contact; dashed: E_max; grey: the other runs) and contact force",
                     fontsize=9)
        fig.tight_layout()
        name = f"{slug}_energy_force.png"
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        files.append(name)

        cerg = next(run for run in task_runs if run.filter == "cerg")
        record = records[cerg.key]
        if record.cerg:
            fig, axes = plt.subplots(3, 1, figsize=(8, 5.5), sharex=True)
            t = np.arange(len(record.cerg)) * PANDA_CONTROL_DT
            applied = np.array([c["delta"] for c in record.cerg])
            for ax, (key, label) in zip(axes, (("delta_hard", "Δ_h (hard)"), ("delta_soft", "Δ_s (soft)"),
                                               ("delta_energy", "Δ_E (energy)"))):
                values = np.array([c[key] for c in record.cerg])
                shown = np.isfinite(values)
                ax.plot(t[shown], np.clip(values[shown], -1.0, 10.0), color="C0", lw=1, label=label)
                ax.plot(t, np.clip(applied, -1.0, 10.0), color="0.6", lw=0.7, label="Δ = max(min(Δ_h, Δ_s), Δ_E)")
                ax.axhline(0, color="k", lw=0.5)
                ax.set(ylabel="[rad/s]", ylim=(-1.05, 10.5))
                ax.legend(fontsize=7, loc="upper right")
            axes[-1].set_xlabel("time [s]")
            axes[0].set_title(f"{task}, {cerg.key}: the safety margins (clipped to [-1, 10])", fontsize=9)
            fig.tight_layout()
            name = f"{slug}_margins.png"
            fig.savefig(out_dir / name, dpi=110)
            plt.close(fig)
            files.append(name)
    return files


def plot_paths(results: dict, runs: list[Run], out_dir: Path) -> str:
    """The tool's path per Panda task, one panel per filtered run (CERG, ERG) on shared axes, with the soft
    surface's plane."""
    import matplotlib

    matplotlib.use("Agg")
    import gymnasium as gym
    import matplotlib.pyplot as plt

    import cerg_gym.envs  # noqa: F401 (registers the tasks)

    tasks = ("Wall slide", "Wiping", "Pushing")
    columns = max(sum(run.task == task and run.filter in ("cerg", "erg") for run in runs) for task in tasks)
    fig, axes = plt.subplots(len(tasks), columns, figsize=(3.3 * columns, 3.0 * len(tasks)), squeeze=False)
    for row, task in zip(axes, tasks):
        task_runs = [run for run in runs if run.task == task and run.filter in ("cerg", "erg")]
        env = gym.make(task_runs[0].env_id).unwrapped
        spec = env.safety_spec
        surface = spec.soft[0]
        axis = int(np.argmax(np.abs(surface.normal)))
        paths = {run.key: np.array([spec.robot.position(q, surface.point) for q in results[run.key]["nominal"]["records"][0].q])
                 for run in task_runs}
        every = np.concatenate(list(paths.values()))
        spread = np.ptp(every, axis=0)
        plane = max((i for i in range(3) if i != axis), key=lambda i: spread[i])  # the plane the tool moves in
        low, high = every.min(axis=0) - 0.02, every.max(axis=0) + 0.02
        for ax, (key, path) in zip(row, paths.items()):
            ax.plot(path[:, plane], path[:, axis], color="C1" if "erg" in key and "cerg" not in key else "C0", lw=1)
            ax.plot(path[0, plane], path[0, axis], "o", color="k", ms=3)
            ax.axhline(surface.offset * np.sign(surface.normal[axis]), color="saddlebrown", lw=2)
            ax.set(xlim=(low[plane], high[plane]), ylim=(low[axis], high[axis]), xlabel=f"{'xyz'[plane]} [m]",
                   ylabel=f"{'xyz'[axis]} [m]")
            ax.set_title(f"{task}: {key}", fontsize=8, loc="left")
        for ax in row[len(paths):]:
            ax.axis("off")
        env.close()
    fig.suptitle("Tool paths (dot: start; brown: the soft surface's plane)", fontsize=9)
    fig.tight_layout()
    name = "panda_tool_paths.png"
    fig.savefig(out_dir / name, dpi=110)
    plt.close(fig)
    return name


def render_frames(out_dir: Path) -> list[str]:
    """One rendered frame per task, after 2 s of its scripted policy under the CERG."""
    from PIL import Image

    import cerg_gym
    from cerg_gym.envs.policies import scripted_policy

    files = []
    for env_id in ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0"):
        env = cerg_gym.make(env_id, filter="cerg", observe_reference=False, normalize_actions=False, render_mode="rgb_array")
        obs, _ = env.reset(seed=0)
        policy = scripted_policy(env)
        for _ in range(200):
            obs, *_ = env.step(policy(obs))
        name = f"frame_{env_id.split('/')[-1].replace('-v0', '')}.png"
        Image.fromarray(env.render()).save(out_dir / name)
        env.close()
        files.append(name)
    return files


# ---------------------------------------------------------------------------------------------- report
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
        "less where a hard limit could be reached in contact (docs/contact.md). Here joint 2's torque limit sets "
        "E_c near the steady-state energy of eq. 20 (0.08 J), so v comes to rest where the energy meets E_c when "
        "that comes before the depth delta_s, not at delta_s as in the paper, whose governor does not certify the "
        "hard limits in contact.",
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
    return (f"  The CERG certifies the wrist torque limits in contact too (docs/contact.md), which caps the energy in "
            f"contact at E_c of about 11 mJ whatever E_max (0.25, 0.5 or 1 J); a marker is wiped only under at least "
            f"5 N, and with most of that energy spent on the PD's lag behind the moving reference the pad pressed "
            f"with at most {max(forces):.3g} N in these runs. Pressing 5 N holds 2.8-6.3 mJ and moving the pad costs "
            f"about 1.9 mJ per (cm/s)^2, so no policy wipes 95 % of the dirt within the task's 30 s under this limit "
            f"(it would take more than 40 s: docs/contact.md). The paper's governor does not certify the hard limits "
            f"in contact.")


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


def write_report(out_dir: str | Path = "reports", quick: bool = False, progress=None, use_ray: bool = False,
                 ray_address: str | None = None, workers: int = 1) -> Path:
    """Run the suite and write the report into ``out_dir``; returns the path of ``report.md``. The runs (each
    independent and seeded, so the same results however they are spread) run over ``workers`` processes, or
    with ``use_ray`` as Ray tasks (a local Ray, or the cluster at ``ray_address``)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    runs = suite()
    episodes = 1 if quick else EPISODES_PER_START
    jobs = len(two_link_experiment.CASES) + sum(len(run.starts) for run in runs) + 1
    bar = tqdm(total=jobs, desc="report", unit="run", disable=progress is not None)

    def step(message: str) -> None:
        bar.set_postfix_str(message)
        bar.update(1)
        if progress is not None:
            progress(message)

    staging = Path(tempfile.mkdtemp(prefix=".report-", dir=out_dir.parent))
    try:
        if use_ray:
            from cerg_gym.training.distributed import RayPool

            with RayPool(ray_address) as pool:
                two_link, panda = run_jobs(runs, episodes, step, pool)
        elif workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            # spawn: a fresh interpreter per worker (forking a process that has loaded MuJoCo and numba is not safe)
            with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                two_link, panda = run_jobs(runs, episodes, step, pool)
        else:
            two_link, panda = run_jobs(runs, episodes, step)
        two_link_experiment.plot(two_link, staging)
        step("figures")
        figures = plot_panda(panda, runs, staging) + [plot_paths(panda, runs, staging)] + render_frames(staging)
        table, rows = table_one(panda, runs)
        seconds = time.time() - started
        results = {
            "quick": quick, "seconds": seconds, "episodes_per_start": episodes,
            "two_link": two_link,
            "panda": {key: {start: {k: v for k, v in r.items() if k != "records"} for start, r in by_start.items()}
                      for key, by_start in panda.items()},
            "table_1": rows,
        }
        (staging / "results.json").write_text(json.dumps(results, indent=1, default=float))
        markdown = "\n".join([
            "# cerg-gym safety report",
            "",
            f"Generated by `cerg-gym report{' --quick' if quick else ''}` in {seconds:.0f} s; "
            f"{episodes} episode(s) per run and start. Every number below was measured on the MuJoCo plant.",
            "",
            "## Table 1: the paper's real-world comparison, simulated",
            "",
            "Each cell is the rate over the episodes (nominal and distant starts; CERG wiping at E_max = 0.25, "
            "0.5 and 1 J; impedance pushing with the gentle and the slow tuning) and a check when the rate "
            "is 1. *Task done*: `info['is_success']`; *E_max limited*: no contact step with V > E_max "
            "(each controller's own energy function); *constraints enforced*: no hard violation.",
            "",
            table,
            "",
            table_notes(rows, panda, runs),
            "",
            "## Every run",
            "",
            runs_table(panda, runs),
            "",
            *[f"![{name}]({name})\n" for name in figures],
            two_link_section(two_link),
        ])
        (staging / "report.md").write_text(markdown)
        (staging / "report.html").write_text(_html(markdown))
        out_dir.mkdir(parents=True, exist_ok=True)
        for item in staging.iterdir():
            os.replace(item, out_dir / item.name)  # each file atomic, and only once all were written
    finally:
        bar.close()
        shutil.rmtree(staging, ignore_errors=True)
    print(f"report written to {(out_dir / 'report.md').resolve()} (and report.html, results.json, figures)")
    return out_dir / "report.md"


def _html(markdown_text: str) -> str:
    import markdown

    body = markdown.markdown(markdown_text, extensions=["tables"])
    return ("<!doctype html><html><head><meta charset='utf-8'><title>cerg-gym safety report</title>"
            "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
            "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px}img{max-width:100%}</style></head>"
            f"<body>{body}</body></html>")
