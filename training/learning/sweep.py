"""``cerg-gym sweep``: a grid of training runs (tasks x methods x seeds) on Ray, resumable.

Each trial is one :func:`cerg_gym.training.learning.train.train` run with its usual outputs in its run directory
under ``--out``. The methods:

* ``none``, ``cerg``, ``erg``, ``erg-strict``: the filter (``--filter``);
* ``ppo-lagrangian``: unfiltered, the reward's cost multiplier learned against ``--cost-budget``
  (:mod:`cerg_gym.training.learning.lagrangian`);
* ``ppo-penalty``: unfiltered, the fixed multiplier ``--cost-penalty``.

The trials run as Ray tasks, one CPU each: a local Ray on this machine's cores by default, or the cluster at
``--address`` (a lab's machines run the same command). A trial whose run directory already has a
``summary.json`` of at least ``--steps`` steps is skipped, so a sweep that was stopped resumes where it was.
A trial that fails (an exception, or its worker process dying) is retried once, then recorded as failed
with the error, never dropped. Progress is printed as trials end; ``sweep.json`` in ``--out`` lists every
trial's status, attempts, seconds (of its last attempt, not of its wait in the queue) and run directory,
rewritten after each one.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

from cerg_gym.errors import ConfigError
from cerg_gym.wrapper import FILTERS

FILTER_METHODS = FILTERS  # "none" and the governor modes
COST_METHODS = ("ppo-lagrangian", "ppo-penalty")
METHODS = (*FILTER_METHODS, *COST_METHODS)
DEFAULT_COST_BUDGET = 5.0  # [cost per episode]: steps with a violation an episode may have on average
DEFAULT_COST_PENALTY = 1.0
RETRIES = 1


@dataclass(frozen=True)
class Trial:
    """One training run of the grid."""

    task: str
    method: str
    seed: int
    algo: str = "ppo"
    steps: int = 50_000

    @property
    def name(self) -> str:
        return f"{self.task.split('/')[-1]} {self.method} {self.algo} seed {self.seed}"


def train_kwargs(trial: Trial, cost_budget: float, cost_penalty: float) -> dict:
    """The :func:`~cerg_gym.training.learning.train.train` arguments of ``trial``."""
    kwargs = {"env_id": trial.task, "algo": trial.algo, "steps": trial.steps, "seed": trial.seed}
    if trial.method in FILTER_METHODS:
        return {**kwargs, "filter": trial.method}
    if trial.method == "ppo-lagrangian":
        return {**kwargs, "filter": "none", "cost_budget": cost_budget}
    return {**kwargs, "filter": "none", "cost_penalty": cost_penalty}


def run_directory_of(trial: Trial, out: Path, cost_budget: float, cost_penalty: float) -> Path:
    """Where :func:`train` writes ``trial`` (its own naming: task, filter, algorithm and method, seed)."""
    from cerg_gym.training.learning.train import run_directory, run_label

    kwargs = train_kwargs(trial, cost_budget, cost_penalty)
    label = run_label(trial.algo, kwargs.get("cost_budget"), kwargs.get("cost_penalty"))
    return run_directory(out, trial.task, kwargs["filter"], label, trial.seed)


def finished(run_dir: Path, steps: int) -> bool:
    """Whether ``run_dir`` holds a completed run of at least ``steps`` steps."""
    summary = run_dir / "summary.json"
    if not summary.exists():
        return False
    try:
        return int(json.loads(summary.read_text()).get("timesteps", 0)) >= steps
    except (ValueError, OSError):
        return False


def run_trial(trial: dict, out: str, cost_budget: float, cost_penalty: float) -> dict:
    """Train one trial (a :class:`Trial` as a dict) under ``out``; returns its summary. Runs in a Ray worker."""
    from cerg_gym.training.learning.train import train

    kwargs = train_kwargs(Trial(**trial), cost_budget, cost_penalty)
    run_dir = train(**kwargs, out=out, progress_bar=False, resume=True)
    return json.loads((Path(run_dir) / "summary.json").read_text())


def grid(tasks: Sequence[str], methods: Sequence[str], seeds: Sequence[int], algo: str, steps: int) -> list[Trial]:
    """Every ``(task, method, seed)``, checked: unknown methods and empty axes are :class:`ConfigError`s."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ConfigError(f"methods must be among {METHODS}, got {unknown}")
    if not tasks or not methods or not seeds:
        raise ConfigError(f"a sweep needs tasks, methods and seeds, got {list(tasks)}, {list(methods)}, {list(seeds)}")
    if not (isinstance(steps, int) and steps > 0):
        raise ConfigError(f"steps must be a positive integer, got {steps!r}")
    return [Trial(task, method, int(seed), algo, steps) for task in tasks for method in methods for seed in seeds]


def run_sweep(
    trials: Sequence[Trial],
    out: str | Path,
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    cost_budget: float = DEFAULT_COST_BUDGET,
    cost_penalty: float = DEFAULT_COST_PENALTY,
    trial_fn: Callable[..., dict] = run_trial,
    say: Callable[[str], None] = print,
) -> dict:
    """Run ``trials`` on Ray (``address``: an existing cluster; ``None``: a local one with ``num_cpus``, default
    this machine's cores), skip finished ones, retry a failure once; returns and writes ``sweep.json``.
    ``trial_fn(trial_dict, out, cost_budget, cost_penalty) -> summary`` is :func:`run_trial` unless a test
    swaps it."""
    import ray

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"trials": [], "address": address or "local", "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    entries = {}
    todo = []
    for trial in trials:
        run_dir = run_directory_of(trial, out, cost_budget, cost_penalty)
        entry = {**asdict(trial), "run_dir": str(run_dir), "status": "pending", "attempts": 0, "seconds": None,
                 "error": None}
        if finished(run_dir, trial.steps):
            entry["status"] = "done (earlier)"
        else:
            todo.append(trial)
        entries[trial] = entry
    record["trials"] = list(entries.values())
    _write(out, record)
    skipped = len(trials) - len(todo)
    say(f"sweep: {len(trials)} trials, {skipped} finished earlier, {len(todo)} to run on "
        f"{'Ray at ' + address if address else 'a local Ray'}")
    if not todo:
        return record
    started_ray = not ray.is_initialized()
    if started_ray:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=RETRIES, retry_exceptions=True)(_attempt)
        launched = {}
        for trial in todo:
            (out / ".attempts" / _key(asdict(trial))).unlink(missing_ok=True)  # this sweep's attempts, counted anew
            entries[trial]["status"] = "running"
            launched[remote.remote(trial_fn, asdict(trial), str(out), cost_budget, cost_penalty)] = trial
        done_count = 0
        while launched:
            ready, _ = ray.wait(list(launched), num_returns=1)
            trial = launched.pop(ready[0])
            entry = entries[trial]
            try:
                result = ray.get(ready[0])
                entry.update(status="done", attempts=result["attempt"], error=None, seconds=result["seconds"])
                summary = result["summary"]
                detail = (f"{summary.get('hard_violation_steps', 0)} hard-violation steps, "
                          f"{summary.get('contact_steps_over_limit', 0)} contact steps over E_max")
            except Exception as error:  # noqa: BLE001 (a failed trial is recorded, never dropped)
                entry.update(status="failed", attempts=RETRIES + 1, error=_last_line(error))
                detail = f"failed after {RETRIES + 1} attempts: {entry['error']}"
            done_count += 1
            _write(out, record)
            say(f"[{done_count}/{len(todo)}] {trial.name}: {detail} ({entry['seconds']} s)")
    finally:
        if started_ray:
            ray.shutdown()
    return record


def _attempt(trial_fn, trial: dict, out: str, cost_budget: float, cost_penalty: float) -> dict:
    """One attempt of a trial in a Ray worker: its summary, and which attempt this was (counted on disk, since
    a retried task cannot tell otherwise, and a worker that died took its memory with it)."""
    marker = Path(out) / ".attempts" / _key(trial)
    marker.parent.mkdir(parents=True, exist_ok=True)
    attempt = int(marker.read_text()) + 1 if marker.exists() else 1
    marker.write_text(str(attempt))
    began = time.perf_counter()
    summary = trial_fn(trial, out, cost_budget, cost_penalty)
    return {"summary": summary, "attempt": attempt, "seconds": round(time.perf_counter() - began, 1)}


def _key(trial: dict) -> str:
    return "_".join(str(trial[k]).replace("/", "_") for k in ("task", "method", "algo", "seed", "steps"))


def _last_line(error: Exception) -> str:
    text = "".join(traceback.format_exception_only(type(error), error)).strip().splitlines()
    return text[-1][:500] if text else repr(error)


def _write(out: Path, record: dict) -> None:
    path = out / "sweep.json"
    temporary = path.with_suffix(".json.tmp")
    temporary.write_text(json.dumps(record, indent=1))
    temporary.replace(path)


# ---------------------------------------------------------------------------------------------- command line
def add_arguments(parser) -> None:
    """The ``cerg-gym sweep`` options (shared with ``python -m cerg_gym.training.learning.sweep``)."""
    parser.add_argument("--tasks", nargs="+", default=["cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0",
                                                       "cerg_gym/PandaPush-v0"])
    parser.add_argument("--methods", nargs="+", default=["none", "cerg", "ppo-lagrangian"], help=f"among {METHODS}")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    parser.add_argument("--steps", type=int, default=50_000, help="training steps per trial")
    parser.add_argument("--out", default="runs/sweep", help="the sweep's folder (one run directory per trial)")
    parser.add_argument("--address", default=None, help="join this Ray cluster (default: a local Ray)")
    parser.add_argument("--cpus", type=int, default=None, help="a local Ray's CPUs (default: this machine's)")
    parser.add_argument("--cost-budget", type=float, default=DEFAULT_COST_BUDGET, help="ppo-lagrangian's budget")
    parser.add_argument("--cost-penalty", type=float, default=DEFAULT_COST_PENALTY, help="ppo-penalty's multiplier")


def run_from_arguments(args) -> int:
    """Run what parsed :func:`add_arguments` options ask for."""
    trials = grid(args.tasks, args.methods, args.seeds, args.algo, args.steps)
    record = run_sweep(trials, args.out, address=args.address, num_cpus=args.cpus, cost_budget=args.cost_budget,
                       cost_penalty=args.cost_penalty)
    failed = [t for t in record["trials"] if t["status"] == "failed"]
    print(f"wrote {Path(args.out) / 'sweep.json'}; {len(failed)} failed")
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.learning.sweep", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_arguments(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
