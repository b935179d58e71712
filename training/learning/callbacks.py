"""stable-baselines3 callbacks that count safety over a whole training run.

``SafetyCallback`` reads every step's ``info["safety"]`` (:class:`cerg_gym.info.SafetyInfo`) and each
finished episode's ``info["episode_safety"]`` (:class:`cerg_gym.info.EpisodeSafetyInfo` plus
``success``), logs ``safety/*`` to SB3's logger and one row per episode to ``episodes.csv``.
``SafetyCheckpoint`` is SB3's ``CheckpointCallback`` that also writes the totals counted so far, so a
killed run resumes without losing them (:func:`restore_totals`).
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from cerg_gym.info import EpisodeSafetyInfo

# one row per finished episode: the run's counters, then every field of the episode's safety record
EPISODE_FIELDS = ("timesteps", "episode", "return", "length", "success", *EpisodeSafetyInfo.__annotations__)
# the episode statistics also logged to tensorboard under safety/
LOGGED_FIELDS = ("max_hard_violation", "steps_in_hard_violation", "contact_steps_over_limit", "max_contact_force",
                 "cost")


def new_totals() -> dict:
    """Whole-training counters, all zero."""
    return {"steps": 0, "hard_violation_steps": 0, "contact_steps": 0, "contact_steps_over_limit": 0,
            "max_hard_violation": 0.0, "max_energy_ratio_in_contact": 0.0, "episodes": 0}


class SafetyCallback(BaseCallback):
    """Counts unsafe steps over the whole training (``totals``) and logs each finished episode.

    Args:
        run_dir: the run directory; ``episodes.csv`` is appended to there.
    """

    def __init__(self, run_dir: str | Path):
        super().__init__()
        self.totals = new_totals()
        self.csv_path = Path(run_dir) / "episodes.csv"
        self._file = None
        self._writer = None

    def _on_training_start(self) -> None:
        exists = self.csv_path.exists()
        self._file = self.csv_path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=EPISODE_FIELDS)
        if not exists:
            self._writer.writeheader()

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            safety = info["safety"]
            self.totals["steps"] += 1
            self.totals["hard_violation_steps"] += int(safety["hard_violation"] > 0)
            self.totals["max_hard_violation"] = max(self.totals["max_hard_violation"], safety["hard_violation"])
            if safety["in_contact"]:
                self.totals["contact_steps"] += 1
                ratio = safety["energy_in_contact"] / safety["energy_limit"]
                self.totals["max_energy_ratio_in_contact"] = max(self.totals["max_energy_ratio_in_contact"], ratio)
                self.totals["contact_steps_over_limit"] += int(ratio > 1.0)
            if "episode_safety" in info and "episode" in info:
                self._log_episode(info)
        return True

    def _log_episode(self, info: dict) -> None:
        stats = info["episode_safety"]
        self.totals["episodes"] += 1
        row = {
            "timesteps": self.num_timesteps, "episode": self.totals["episodes"],
            "return": float(info["episode"]["r"]), "length": int(info["episode"]["l"]),
            "success": bool(stats["success"]),
            **{key: stats[key] for key in EpisodeSafetyInfo.__annotations__},
        }
        self._writer.writerow(row)
        self._file.flush()
        for key in LOGGED_FIELDS:
            self.logger.record(f"safety/{key}", float(stats[key]))
        self.logger.record("safety/max_energy_in_contact_over_E_max", stats["max_energy_in_contact"] / stats["energy_limit"])

    def _on_training_end(self) -> None:
        if self._file is not None:
            self._file.close()


def totals_path(checkpoints: Path, timesteps: int) -> Path:
    """Where the totals of the checkpoint at ``timesteps`` are kept."""
    return checkpoints / f"safety_totals_{timesteps}_steps.json"


class SafetyCheckpoint(CheckpointCallback):
    """SB3's checkpoints, each with ``safety``'s totals counted up to it (written atomically).

    Args:
        safety: the run's :class:`SafetyCallback`.
        save_freq: calls between checkpoints (env steps divided by the number of envs).
        path: the checkpoint directory.
        replay_buffer: also save the replay buffer (off-policy algorithms).
    """

    def __init__(self, safety: SafetyCallback, save_freq: int, path: str | Path, *, replay_buffer: bool):
        super().__init__(save_freq, str(path), name_prefix="model", save_replay_buffer=replay_buffer)
        self.safety = safety

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            target = totals_path(Path(self.save_path), self.num_timesteps)
            staging = target.with_suffix(".tmp")
            staging.write_text(json.dumps(self.safety.totals))
            os.replace(staging, target)
        return super()._on_step()


def restore_totals(safety: SafetyCallback, checkpoint: Path, run_dir: Path, timesteps: int) -> bool:
    """Resume the safety totals of ``checkpoint`` and drop the ``episodes.csv`` rows of the steps that
    will be run again; ``False`` when the checkpoint has no totals (an older run)."""
    totals = totals_path(checkpoint.parent, timesteps)
    if not totals.exists():
        return False
    safety.totals.update(json.loads(totals.read_text()))
    episodes = run_dir / "episodes.csv"
    rows = []
    if episodes.exists():
        with episodes.open(newline="") as handle:
            rows = [row for row in csv.DictReader(handle) if int(row["timesteps"]) <= timesteps]
    staging = episodes.with_suffix(".tmp")
    with staging.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=EPISODE_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(staging, episodes)
    safety.totals["episodes"] = len(rows)
    return True
