"""The paper's first experiment (Sec. 5.1): the RR arm from ``q0`` towards ``r`` beyond a soft wall.

Cases: CERG with the joint-space and with the end-effector controller, the same controllers without a
filter (``r`` straight to the controller), and ERG-strict (the wall as a hard constraint). Every number
and figure comes from the simulated episodes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cerg_gym.envs.two_link import TOOL, WALL_X
from cerg_gym.training.learning.episodes import make_filtered, run_episode

ENV_ID = "cerg_gym/TwoLinkWall-v0"
CASES = {  # name: (controller, filter)
    "cerg_joint": ("joint", "cerg"),
    "cerg_end_effector": ("end_effector", "cerg"),
    "none_joint": ("joint", "none"),
    "none_end_effector": ("end_effector", "none"),
    "erg_strict_joint": ("joint", "erg-strict"),
}


# [steps] 60 s: under the contact energy limit (docs/contact.md) the end-effector CERG's v takes about 50 s to
# come to rest; the task's own time limit is 25 s
STEPS = 6000


def run_case(controller: str, filter: str, steps: int = STEPS, E_max: float | None = None, config=None) -> dict:
    """One episode of ``steps`` steps of the RR task; returns its time series (lists) and summary numbers."""
    env = make_filtered(ENV_ID, filter=filter, E_max=E_max, config=config, controller=controller,
                        max_episode_steps=steps, start_noise=0.0)  # the paper's start, exactly
    base = env.unwrapped
    robot, reference = base.safety_spec.robot, base.task_reference
    record = run_episode(env, lambda obs: reference, seed=0, max_steps=steps)
    env.close()
    q, v = record.array("q"), record.array("v")
    tool = np.array([robot.position(x, TOOL) for x in q])
    tool_ref = np.array([robot.position(x, TOOL) for x in v])
    force = record.safety_series("contact_force")
    energy = record.safety_series("energy")
    contact = record.safety_series("in_contact")
    energy_contact = np.where(contact, record.safety_series("energy_in_contact"), 0.0)
    law = base.safety_spec.law
    config_used = env.governor.config if filter != "none" else base.safety_spec.governor_config()
    dt = base.safety_spec.control_dt
    tail = max(1, int(round(1.0 / dt)))  # the last second: the steady state
    result = {
        "controller": controller,
        "filter": filter,
        "E_max": base.safety_spec.E_max,
        "delta_s": config_used.delta_s,
        "time": (np.arange(len(q)) * dt).tolist(),
        "tool": tool[:, [0, 2]].tolist(),
        "tool_reference": tool_ref[:, [0, 2]].tolist(),
        "q": q.tolist(),
        "v": v.tolist(),
        "contact_force": force.tolist(),
        "energy": energy.tolist(),
        "in_contact": contact.tolist(),
        "summary": {
            "peak_contact_force": float(force.max()),
            "steady_contact_force": float(np.mean(force[-tail:])),
            "max_energy_in_contact": float(energy_contact.max()),
            "contact_steps": int(contact.sum()),
            "contact_steps_over_E_max": int(np.sum(contact & (energy_contact > base.safety_spec.E_max))),
            "max_hard_violation": float(record.safety_series("hard_violation").max()),
            "violated": sorted({name for s in record.safety for name in s["violated"]}),
            "final_q": q[-1].tolist(),
            "final_v": v[-1].tolist(),
            "final_tool": tool[-1, [0, 2]].tolist(),
            "final_tool_reference": tool_ref[-1, [0, 2]].tolist(),
            "final_reference_depth": float(tool_ref[-1, 0] - WALL_X),
        },
    }
    if filter != "none":
        deltas = record.cerg_series("delta")
        result["delta"] = deltas.tolist()
        result["summary"]["unfeasible_steps"] = int(np.sum(~record.cerg_series("feasible")))
        final = record.cerg[-1]
        result["summary"]["contact_energy_limit"] = float(final["contact_energy_limit"])
        result["summary"]["contact_energy_binding"] = final["contact_energy_binding"]
        result["summary"]["final_budget"] = float(final["energy"] + final["surface_energy"])  # W at the end
    if controller == "end_effector":
        stiffness = base.wall_stiffness
        # eq. 20 with the wall's own compliance in series: F = kp K / (kp + K) * delta_s
        result["summary"]["eq20_force"] = float(law.kp * config_used.delta_s)
        result["summary"]["eq20_force_series_wall"] = float(
            law.kp * stiffness / (law.kp + stiffness) * config_used.delta_s
        )
        # the same at the depth where v came to rest (delta_s, or shallower where the energy limit stops it)
        result["summary"]["eq20_force_at_final_depth"] = float(
            law.kp * stiffness / (law.kp + stiffness) * result["summary"]["final_reference_depth"]
        )
    return result


def run_all(steps: int = STEPS, progress=None) -> dict:
    """Every case of the experiment; ``progress(name)`` is called before each."""
    results = {}
    for name, (controller, filter) in CASES.items():
        if progress is not None:
            progress(name)
        results[name] = run_case(controller, filter, steps=steps)
    return results


def plot(results: dict, out_dir: Path) -> list[Path]:
    """The paper's two RR figures (paths; wall force) plus energy against ``E_max``; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []

    fig, ax = plt.subplots(figsize=(6, 5))
    for name, style in (("cerg_joint", "tab:blue"), ("cerg_end_effector", "tab:orange")):
        r = results[name]
        ref, tool = np.array(r["tool_reference"]), np.array(r["tool"])
        ax.plot(ref[:, 0], ref[:, 1], "--", color=style, label=f"f(v), {r['controller']} CERG")
        ax.plot(tool[:, 0], tool[:, 1], "-", color=style, label=f"end effector, {r['controller']} CERG")
        q = np.array(r["q"][-1])
        elbow = [np.cos(q[0]), np.sin(q[0])]
        ax.plot([0, elbow[0], tool[-1, 0]], [0, elbow[1], tool[-1, 1]], "o-", color=style, alpha=0.5, lw=3)
    target = np.array(results["cerg_joint"]["tool_reference"][0])
    ax.axvline(WALL_X, color="saddlebrown", lw=2, label="soft wall $p_x = 1$")
    ax.plot(*np.array([1.19, 0.57]), "k*", ms=12, label="f(r)")
    ax.plot(*target, "ks", label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("RR arm: reference and end-effector paths")
    files.append(out_dir / "two_link_paths.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, label in (
        ("cerg_joint", "CERG, joint space"),
        ("cerg_end_effector", "CERG, end effector"),
        ("none_joint", "no CERG, joint space"),
        ("none_end_effector", "no CERG, end effector"),
    ):
        r = results[name]
        ax.plot(r["time"], r["contact_force"], label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("wall force [N]")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend()
    ax.set_title("RR arm: force exchanged with the wall")
    files.append(out_dir / "two_link_force.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    for name in ("cerg_joint", "cerg_end_effector", "none_joint"):
        r = results[name]
        energy = np.array(r["energy"])
        contact = np.array(r["in_contact"], dtype=bool)
        ax.plot(r["time"], energy, label=name.replace("_", " "))
        ax.plot(np.array(r["time"])[contact], energy[contact], ".", ms=2, color="k")
    ax.axhline(results["cerg_joint"]["E_max"], color="r", ls="--", label="$E_{max}$")
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("V(x, v) [J] (black: in contact)")
    ax.legend()
    ax.set_title("RR arm: closed-loop energy")
    files.append(out_dir / "two_link_energy.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=130)
    plt.close(fig)
    return files
