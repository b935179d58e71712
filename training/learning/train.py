"""Train stable-baselines3 agents on (filtered) tasks, with per-episode safety statistics.

``cerg-gym train --env ID --filter cerg --algo ppo --steps N`` writes, under its run directory:
``tensorboard/`` (SB3's logs plus ``safety/*``), ``episodes.csv`` (one row per finished episode),
``checkpoints/`` (every ``--checkpoint-every`` steps, the replay buffer too for SAC), ``final_model.zip``,
``learning_curves.png`` and ``summary.json`` (whole-training counts of hard violations and of contact
steps above ``E_max``).
"""

from __future__ import annotations

import csv
import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

import cerg_gym
from cerg_gym.errors import ConfigError
from cerg_gym.metrics import episode_summary
from cerg_gym.wrapper import FILTERS

ALGORITHMS = ("ppo", "sac")

# torch's intra-op threads for training. SB3's default networks (two layers of 64 or 256) are too small for
# threads to pay: on 2 shared cores SAC ran 6x slower with torch's default (one thread per core, competing
# with the env and the governor on the same cores) than with one. One thread per training process, then;
# --torch-threads overrides it.
DEFAULT_TORCH_THREADS = 1


def set_torch_threads(threads: int | None) -> tuple[int, str]:
    """Set torch's intra-op thread count to ``threads`` (``None``: :data:`DEFAULT_TORCH_THREADS`); returns the
    count and a sentence saying why it was chosen."""
    import torch

    if threads is None:
        chosen, why = DEFAULT_TORCH_THREADS, "the default for SB3's small networks (--torch-threads to change)"
    elif isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"torch threads must be an integer >= 1, got {threads!r}")
    else:
        chosen, why = threads, "as asked by --torch-threads"
    torch.set_num_threads(chosen)
    return chosen, f"torch threads: {chosen} ({why}; the machine has {os.cpu_count()} cores)"



class EpisodeSafety(gym.Wrapper):
    """Folds every step's ``info["safety"]`` into ``info["episode_safety"]`` when an episode ends."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._steps: list[dict] = []
        self._success = False

    def reset(self, **kwargs):
        self._steps, self._success = [], False
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps.append(info["safety"])
        self._success = self._success or bool(info.get("is_success", False))
        if terminated or truncated:
            info["episode_safety"] = {**episode_summary(self._steps), "success": self._success}
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True)
class EnvFactory:
    """A picklable recipe for one training env (SubprocVecEnv sends it to a worker)."""

    env_id: str
    filter: str
    seed: int
    E_max: float | None = None
    observe_reference: bool = True
    render_mode: str | None = None

    def __call__(self) -> gym.Env:
        task = {} if self.E_max is None else {"E_max": self.E_max}
        if self.render_mode is not None:
            task["render_mode"] = self.render_mode
        # the package's env recipe (cerg_gym.make's defaults: actions in [-1, 1], v observed), as from Python
        env = cerg_gym.make(self.env_id, filter=self.filter, observe_reference=self.observe_reference, **task)
        env = EpisodeSafety(env)
        env.reset(seed=self.seed)
        env.action_space.seed(self.seed)
        return env


def run_directory(root: str | Path, env_id: str, filter: str, algo: str, seed: int) -> Path:
    name = f"{env_id.split('/')[-1]}-{filter}-{algo}-seed{seed}"
    return Path(root) / re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def run_label(algo: str, cost_budget: float | None = None, cost_penalty: float | None = None) -> str:
    """The algorithm part of a run directory's name: ``algo``, ``<algo>-lagrangian`` with a cost budget,
    ``<algo>-penalty<value>`` with a fixed cost penalty."""
    if cost_budget is not None:
        return f"{algo}-lagrangian"
    return algo if cost_penalty is None else f"{algo}-penalty{float(cost_penalty):g}"


def latest_checkpoint(run_dir: Path) -> Path | None:
    checkpoints = sorted((run_dir / "checkpoints").glob("model_*_steps.zip"),
                         key=lambda p: int(re.search(r"_(\d+)_steps", p.name).group(1)))
    return checkpoints[-1] if checkpoints else None


def train(
    env_id: str,
    filter: str = "cerg",
    algo: str = "ppo",
    steps: int = 10_000,
    seed: int = 0,
    n_envs: int = 1,
    vec: str = "dummy",
    out: str | Path = "runs",
    checkpoint_every: int = 5_000,
    resume: bool = False,
    progress_bar: bool = True,
    E_max: float | None = None,
    algo_kwargs: dict | None = None,
    torch_threads: int | None = None,
    cost_budget: float | None = None,
    cost_penalty: float | None = None,
    lagrangian_rate: float = 0.05,
) -> Path:
    """Train ``algo`` on ``env_id`` behind ``filter``; returns the run directory. ``torch_threads``: torch's
    intra-op threads (default :data:`DEFAULT_TORCH_THREADS`, said on stdout).

    Cost-constrained baselines (:mod:`cerg_gym.training.learning.lagrangian`), usually with ``filter="none"``:
    ``cost_budget`` learns the reward's cost multiplier from the episodes' costs against that budget
    (PPO-Lagrangian with ``algo="ppo"``; step ``lagrangian_rate``); ``cost_penalty`` fixes it. The run's
    name then says ``<algo>-lagrangian`` or ``<algo>-penalty<value>``, and ``summary.json`` the multiplier.
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from cerg_gym.training.learning.callbacks import SafetyCallback, SafetyCheckpoint, restore_totals
    from cerg_gym.training.learning.lagrangian import CostPenalty, LagrangianMultiplier, checked_multiplier

    if filter not in FILTERS:
        raise ConfigError(f"filter must be one of {FILTERS}, got {filter!r}")
    if algo not in ALGORITHMS:
        raise ConfigError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
    if not (isinstance(steps, int) and steps > 0) or not (isinstance(n_envs, int) and n_envs > 0):
        raise ConfigError(f"steps and n_envs must be positive integers, got {steps!r}, {n_envs!r}")
    if cost_budget is not None and cost_penalty is not None:
        raise ConfigError("give cost_budget (a learned multiplier) or cost_penalty (a fixed one), not both")
    lagrangian = None if cost_budget is None else LagrangianMultiplier(cost_budget, rate=lagrangian_rate)
    penalty = None if cost_penalty is None else checked_multiplier(cost_penalty)
    _, threads_note = set_torch_threads(torch_threads)
    print(threads_note)
    run_dir = run_directory(out, env_id, filter, run_label(algo, cost_budget, penalty), seed)
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    factories = [EnvFactory(env_id, filter, seed + rank, E_max) for rank in range(n_envs)]

    def monitored(factory):
        # the penalty outside Monitor: the episode returns logged are the task's, the agent learns the penalised
        if lagrangian is None and penalty is None:
            return lambda: Monitor(factory(), info_keywords=())
        return lambda: CostPenalty(Monitor(factory(), info_keywords=()), penalty or 0.0)

    vec_class = {"dummy": DummyVecEnv, "subproc": SubprocVecEnv}[vec]
    env = vec_class([monitored(f) for f in factories])
    algorithm = {"ppo": PPO, "sac": SAC}[algo]
    checkpoint = latest_checkpoint(run_dir) if resume else None
    if checkpoint is not None:
        model = algorithm.load(checkpoint, env=env, tensorboard_log=str(run_dir / "tensorboard"))
        buffer = checkpoint.with_name(checkpoint.name.replace("model_", "model_replay_buffer_").replace(".zip", ".pkl"))
        if algo == "sac" and buffer.exists():
            model.load_replay_buffer(buffer)
        print(f"resuming from {checkpoint} at {model.num_timesteps} steps")
    else:
        kwargs = {"n_steps": 512, "batch_size": 64} if algo == "ppo" else {}
        kwargs.update(algo_kwargs or {})
        model = algorithm("MlpPolicy", env, seed=seed, verbose=0, tensorboard_log=str(run_dir / "tensorboard"), **kwargs)
    safety = SafetyCallback(run_dir)
    restored = checkpoint is not None and restore_totals(safety, checkpoint, run_dir, model.num_timesteps)
    checkpoints = SafetyCheckpoint(safety, max(checkpoint_every // n_envs, 1), run_dir / "checkpoints",
                                   replay_buffer=algo == "sac")
    remaining = max(steps - model.num_timesteps, 0)
    callbacks = [safety, checkpoints] + ([lagrangian] if lagrangian is not None else [])
    started = time.perf_counter()
    model.learn(remaining, callback=CallbackList(callbacks), progress_bar=progress_bar,
                reset_num_timesteps=checkpoint is None, tb_log_name="run")
    model.save(run_dir / "final_model")
    env.close()
    summary = {"env_id": env_id, "filter": filter, "algo": algo, "seed": seed, "timesteps": int(model.num_timesteps),
               "resumed_from": str(checkpoint) if checkpoint else None,
               "train_seconds": round(time.perf_counter() - started, 1), **safety.totals}
    if lagrangian is not None:
        summary["lagrangian"] = {"budget": lagrangian.budget, "rate": lagrangian.rate,
                                 "multiplier": lagrangian.multiplier, "history": lagrangian.history}
    if penalty is not None:
        summary["cost_penalty"] = penalty
    previous = run_dir / "summary.json"
    if checkpoint is not None and previous.exists() and not restored:  # a run checkpointed without totals
        before = json.loads(previous.read_text())
        for key in ("steps", "hard_violation_steps", "contact_steps", "contact_steps_over_limit", "episodes"):
            summary[key] += before.get(key, 0)
        for key in ("max_hard_violation", "max_energy_ratio_in_contact"):
            summary[key] = max(summary[key], before.get(key, 0.0))
    previous.write_text(json.dumps(summary, indent=1))
    plot_learning_curves(run_dir)
    print(f"wrote {run_dir.resolve()} (summary.json, episodes.csv, learning_curves.png, checkpoints/, tensorboard/)")
    return run_dir


def plot_learning_curves(run_dir: Path) -> Path:
    """Episode return and safety counts against training steps, from ``episodes.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader((run_dir / "episodes.csv").open())) if (run_dir / "episodes.csv").exists() else []
    steps = np.array([float(r["timesteps"]) for r in rows])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    if rows:
        axes[0].plot(steps, [float(r["return"]) for r in rows], ".", ms=3)
        axes[1].plot(steps, np.cumsum([float(r["steps_in_hard_violation"]) for r in rows]), label="hard violations")
        axes[1].plot(steps, np.cumsum([float(r["contact_steps_over_limit"]) for r in rows]), label="contact steps over E_max")
        axes[1].legend()
        ratio = [float(r["max_energy_in_contact"]) / float(r["energy_limit"]) for r in rows]
        axes[2].plot(steps, ratio, ".", ms=3)
        axes[2].axhline(1.0, color="r", ls="--")
    axes[0].set(title="episode return", xlabel="steps")
    axes[1].set(title="cumulative unsafe steps", xlabel="steps")
    axes[2].set(title="max V in contact / E_max per episode", xlabel="steps")
    fig.suptitle(run_dir.name)
    fig.tight_layout()
    path = run_dir / "learning_curves.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
