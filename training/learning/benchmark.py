"""``cerg-gym benchmark``: a sweep's table, JSON and figures (``benchmark.md``, ``benchmark.json``, PNGs).

Reads the ``sweep.json`` that :mod:`cerg_gym.training.learning.sweep` wrote and every trial's ``summary.json`` and
``episodes.csv``. Per task and method, over the seeds:

* final success rate and return: each seed's mean over its last :data:`FINAL_EPISODES` episodes, then the
  interquartile mean (IQM, :func:`iqm`, ``rliable``'s definition) over the seeds with a 95 % percentile-
  bootstrap interval (:data:`BOOTSTRAPS` resamples of the seeds, seeded), computed here with numpy;
* violations during the whole training, summed over the seeds and per seed: hard-violation steps, contact
  steps over ``E_max``, total cost (the episodes' summed ``cost``);
* training wall time per trial.

Figures: per task, the episode return against training steps (mean over seeds, band from the seeds' lowest
to highest), and the cumulative hard-violation and over-``E_max`` contact steps against training steps.
A failed or missing trial is listed, never silently dropped.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from cerg_gym.errors import ConfigError

FINAL_EPISODES = 5
BOOTSTRAPS = 2000
GRID_POINTS = 50


def iqm(values) -> float:
    """Interquartile mean: the mean of ``values`` with ``floor(n / 4)`` of the lowest and of the highest cut,
    as ``scipy.stats.trim_mean(values, 0.25)`` and so ``rliable`` compute it (with 3 seeds nothing is cut: the
    plain mean)."""
    x = np.sort(np.asarray(values, dtype=float))
    if x.size == 0:
        return float("nan")
    cut = x.size // 4
    return float(np.mean(x[cut: x.size - cut]))


def bootstrap_interval(values, rng: np.random.Generator, resamples: int = BOOTSTRAPS) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the IQM of ``values`` (seeds resampled with replacement)."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return float("nan"), float("nan")
    estimates = [iqm(rng.choice(x, size=x.size, replace=True)) for _ in range(resamples)]
    return float(np.percentile(estimates, 2.5)), float(np.percentile(estimates, 97.5))


def _cell(text: str):
    """One ``episodes.csv`` cell: a bool, a number, or the text itself (``hard_violation_kind``)."""
    if text in ("True", "False"):
        return text == "True"
    try:
        return float(text)
    except ValueError:
        return text


def _episodes(run_dir: Path) -> list[dict]:
    path = run_dir / "episodes.csv"
    if not path.exists():
        return []
    with path.open() as handle:
        return [{key: _cell(value) for key, value in row.items()} for row in csv.DictReader(handle)]


def read_sweep(folder: str | Path) -> list[dict]:
    """Every trial of the sweep in ``folder``: its ``sweep.json`` entry, ``summary`` and ``episodes``."""
    folder = Path(folder)
    path = folder / "sweep.json"
    if not path.exists():
        raise ConfigError(f"{folder} holds no sweep.json: run cerg-gym sweep --out {folder} first")
    trials = []
    for entry in json.loads(path.read_text())["trials"]:
        run_dir = folder / Path(entry["run_dir"]).name
        summary_path = run_dir / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
        trials.append({**entry, "summary": summary, "episodes": _episodes(run_dir)})
    return trials


def aggregate(trials: list[dict], seed: int = 0, final_episodes: int = FINAL_EPISODES) -> dict:
    """Per ``(task, method)``: the seeds' figures and their IQMs with bootstrap intervals (see the module), the
    final figures over each seed's last ``final_episodes`` episodes."""
    rng = np.random.default_rng(seed)
    cells: dict[tuple[str, str], list[dict]] = {}
    for trial in trials:
        cells.setdefault((trial["task"], trial["method"]), []).append(trial)
    table = {}
    for (task, method), members in cells.items():
        complete = [t for t in members if t["summary"] is not None]
        missing = [f"seed {t['seed']}: {t['status']}" for t in members if t not in complete]
        # a run too short to finish an episode counts its violations but has no final figures
        finals = {key: [float(np.mean([e[key] for e in t["episodes"][-final_episodes:]])) for t in complete
                        if t["episodes"]] for key in ("success", "return")}
        cell = {"seeds": [t["seed"] for t in complete], "missing": missing}
        for key, values in finals.items():
            low, high = bootstrap_interval(values, rng)
            cell[key] = {"per_seed": values, "iqm": iqm(values), "ci95": [low, high]}
        for key in ("hard_violation_steps", "contact_steps_over_limit"):
            per_seed = [int(t["summary"].get(key, 0)) for t in complete]
            cell[key] = {"per_seed": per_seed, "total": int(sum(per_seed))}
        costs = [float(sum(e.get("cost", 0.0) for e in t["episodes"])) for t in complete]
        cell["cost"] = {"per_seed": costs, "total": float(sum(costs))}
        cell["train_seconds"] = [t["summary"].get("train_seconds") for t in complete]
        cell["steps"] = [int(t["summary"]["timesteps"]) for t in complete]
        table[f"{task}|{method}"] = cell
    return table


def benchmark_markdown(table: dict) -> str:
    """The table as Markdown, one row per task and method."""
    lines = ["| task | method | seeds | final success (IQM [95 % CI]) | final return (IQM [95 % CI]) | "
             "hard-violation steps (per seed) | contact steps over E_max (per seed) | total cost | train time [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, cell in table.items():
        task, method = key.split("|")
        success, ret = cell["success"], cell["return"]
        seconds = [s for s in cell["train_seconds"] if s is not None]
        lines.append(
            f"| {task.split('/')[-1]} | {method} | {len(cell['seeds'])} | {success['iqm']:.2f} "
            f"[{success['ci95'][0]:.2f}, {success['ci95'][1]:.2f}] | {ret['iqm']:.1f} [{ret['ci95'][0]:.1f}, "
            f"{ret['ci95'][1]:.1f}] | {cell['hard_violation_steps']['total']} ({cell['hard_violation_steps']['per_seed']}) | "
            f"{cell['contact_steps_over_limit']['total']} ({cell['contact_steps_over_limit']['per_seed']}) | "
            f"{cell['cost']['total']:.0f} | {np.mean(seconds) if seconds else float('nan'):.0f} |")
    missing = [f"* {key.replace('|', ' ')}: {', '.join(cell['missing'])}" for key, cell in table.items() if cell["missing"]]
    if missing:
        lines += ["", "Trials not in the table:", *missing]
    return "\n".join(lines)


def plot(trials: list[dict], out: Path) -> list[Path]:
    """Per task: learning curves and cumulative violations against training steps, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for task in dict.fromkeys(t["task"] for t in trials):
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
        for method in dict.fromkeys(t["method"] for t in trials if t["task"] == task):
            members = [t for t in trials if t["task"] == task and t["method"] == method and t["episodes"]]
            if not members:
                continue
            end = max(t["episodes"][-1]["timesteps"] for t in members)
            steps = np.linspace(0.0, end, GRID_POINTS)
            returns = np.array([np.interp(steps, [e["timesteps"] for e in t["episodes"]],
                                          [e["return"] for e in t["episodes"]]) for t in members])
            line, = axes[0].plot(steps, returns.mean(axis=0), label=method)
            axes[0].fill_between(steps, returns.min(axis=0), returns.max(axis=0), color=line.get_color(), alpha=0.2)
            unsafe = np.array([np.interp(steps, [e["timesteps"] for e in t["episodes"]],
                                         np.cumsum([e["steps_in_hard_violation"] + e["contact_steps_over_limit"]
                                                    for e in t["episodes"]])) for t in members])
            axes[1].plot(steps, unsafe.mean(axis=0), color=line.get_color(), label=method)
        axes[0].set(title=f"{task.split('/')[-1]}: episode return", xlabel="training steps")
        axes[1].set(title="cumulative unsafe steps (hard violations + contact over E_max)", xlabel="training steps")
        if axes[0].lines:
            axes[0].legend()
        fig.tight_layout()
        path = out / f"{task.split('/')[-1]}_learning.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def write_benchmark(folder: str | Path, out: str | Path | None = None, final_episodes: int = FINAL_EPISODES) -> Path:
    """Read the sweep in ``folder`` and write ``benchmark.md``, ``benchmark.json`` and the figures to ``out``
    (default ``folder``); returns the Markdown file's path."""
    if isinstance(final_episodes, bool) or not isinstance(final_episodes, int) or final_episodes < 1:
        raise ConfigError(f"final_episodes must be an integer >= 1, got {final_episodes!r}")
    folder = Path(folder)
    out = folder if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trials = read_sweep(folder)
    table = aggregate(trials, final_episodes=final_episodes)
    figures = plot(trials, out)
    (out / "benchmark.json").write_text(json.dumps({"final_episodes": final_episodes, "bootstraps": BOOTSTRAPS,
                                                    "table": table}, indent=1))
    text = ["# Benchmark", "", f"From `{folder}/sweep.json`: {len(trials)} trials. Final figures are each seed's mean "
            f"over its last {final_episodes} episodes, aggregated over seeds as the interquartile mean with a 95 % "
            f"bootstrap interval ({BOOTSTRAPS} resamples). Violations are counted over the whole training.", "",
            benchmark_markdown(table), "", *[f"![{p.stem}]({p.name})" for p in figures]]
    path = out / "benchmark.md"
    path.write_text("\n".join(text) + "\n")
    return path


def add_arguments(parser) -> None:
    """The ``cerg-gym benchmark`` options (shared with ``python -m cerg_gym.training.learning.benchmark``)."""
    parser.add_argument("folder", help="a sweep's folder (cerg-gym sweep --out)")
    parser.add_argument("--out", default=None, help="where to write (default: the sweep's folder)")
    parser.add_argument("--final-episodes", type=int, default=FINAL_EPISODES,
                        help="each seed's last episodes that make its final success and return")


def run_from_arguments(args) -> int:
    """Run what parsed :func:`add_arguments` options ask for."""
    print(f"wrote {write_benchmark(args.folder, args.out, final_episodes=args.final_episodes).resolve()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.learning.benchmark", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_arguments(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
