"""The report's Panda figures: energy and contact force per task, the CERG's margins, the tool's paths, and a
rendered frame of each task."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cerg_gym.training.report.suite import Run

PANDA_CONTROL_DT = 0.01  # [s], every Panda task's env step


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
            # where the early stop decided, Delta_h and Delta_s are the first step's alone (upper bounds of the
            # horizon's, which was not predicted): not drawn
            stopped = np.array([bool(c.get("stopped_early", False)) for c in record.cerg])
            for ax, (key, label) in zip(axes, (("delta_hard", "Δ_h (hard; blank where energy decided at once)"),
                                               ("delta_soft", "Δ_s (soft; blank where energy decided at once)"),
                                               ("delta_energy", "Δ_E (energy)"))):
                values = np.array([c[key] for c in record.cerg], dtype=float)
                if key != "delta_energy":
                    values[stopped] = np.nan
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
