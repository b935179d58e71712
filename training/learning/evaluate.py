"""Evaluate a policy (scripted, or a trained SB3 model) on a task behind a filter, episode by episode.

Per-episode metrics (JSON names): ``success``, ``return``, ``length``, ``max_hard_violation`` and
``hard_violation_kind``, ``steps_in_hard_violation``, ``max_energy_in_contact`` and ``energy_limit``,
``contact_steps``, ``contact_steps_over_limit``, ``max_contact_force``, ``max_speed_ratio`` and
``max_torque_ratio`` (largest joint speed and commanded torque as fractions of their limits), ``cost``,
``toppled``/``terminated``. The summary gives means, rates and extremes over the episodes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from cerg_gym.errors import ConfigError
from cerg_gym.metrics import episode_summary
from cerg_gym.envs.policies import scripted_policy
from cerg_gym.training.learning.episodes import EpisodeRecord, make_filtered, run_episode

STARTS = ("nominal", "distant")


def episode_metrics(record: EpisodeRecord) -> dict:
    """The metrics of one recorded episode (the step after reset is excluded: nothing was applied)."""
    stats = episode_summary(record.safety[1:])
    return {
        "success": bool(record.success),
        "return": float(np.sum(record.reward)),
        "length": len(record.reward),
        "terminated": bool(record.terminated),
        **{k: v for k, v in stats.items() if k != "steps"},
    }


def summarise(episodes: list[dict]) -> dict:
    """Rates and extremes over episodes."""
    if not episodes:
        return {"episodes": 0}
    numeric = [key for key, value in episodes[0].items() if isinstance(value, (bool, int, float))]
    values = {key: np.array([e[key] for e in episodes], dtype=float) for key in numeric}
    return {
        "episodes": len(episodes),
        "success_rate": float(values["success"].mean()),
        "mean_return": float(values["return"].mean()),
        "hard_violation_rate": float(np.mean(values["max_hard_violation"] > 0)),
        "max_hard_violation": float(values["max_hard_violation"].max()),
        "energy_limited_rate": float(np.mean(values["contact_steps_over_limit"] == 0)),
        "max_energy_in_contact": float(values["max_energy_in_contact"].max()),
        "energy_limit": float(values["energy_limit"].max()),
        "max_contact_force": float(values["max_contact_force"].max()),
        "max_speed_ratio": float(values["max_speed_ratio"].max()),
        "max_torque_ratio": float(values["max_torque_ratio"].max()),
        "terminated_rate": float(values["terminated"].mean()),
    }


def evaluate(
    env_id: str,
    filter: str = "cerg",
    policy: str = "scripted",
    model: str | Path | None = None,
    episodes: int = 3,
    seed: int = 0,
    start: str = "nominal",
    E_max: float | None = None,
    max_steps: int | None = None,
    env_kwargs: dict | None = None,
    keep_records: bool = False,
    video: str | Path | None = None,
) -> dict:
    """Run ``episodes`` episodes and return ``{"config", "episodes", "summary"}`` (plus ``records``).
    ``video``: write the first episode as an mp4 there (rendered offscreen, at the task's control rate)."""
    if start not in STARTS:
        raise ConfigError(f"start must be one of {STARTS}, got {start!r}")
    env_kwargs = dict(env_kwargs or {})
    if E_max is not None:  # the task's limit; the filter follows it
        env_kwargs["E_max"] = E_max
    if policy not in ("scripted", "model"):
        raise ConfigError(f"policy must be 'scripted' or 'model', got {policy!r}")
    if policy == "model" and model is None:
        raise ConfigError("policy 'model' needs --model PATH")

    def build(render_mode: str | None = None):
        if policy == "model":
            return _model_policy(env_id, filter, model, seed, E_max, render_mode)
        extra = {} if render_mode is None else {"render_mode": render_mode}
        return make_filtered(env_id, filter=filter, **env_kwargs, **extra), None

    env, act = build()
    # the first episode is filmed in an env of its own, rendering: the same recipe, the same physics
    filmed = None
    if video is not None:
        import gymnasium as gym

        filmed_env, filmed_act = build("rgb_array")
        filmed = (gym.wrappers.RenderCollection(filmed_env), filmed_act)
    results, records = [], []
    for episode in range(episodes):
        this_env, this_act = filmed if (filmed is not None and episode == 0) else (env, act)
        make_policy = (lambda e=this_env: scripted_policy(e)) if this_act is None else (lambda a=this_act: a)
        record = run_episode(this_env, make_policy=make_policy, seed=seed + episode,
                             options={"start": start} if start != "nominal" else None, max_steps=max_steps)
        results.append({"seed": seed + episode, "start": start, **episode_metrics(record)})
        if keep_records:
            records.append(record)
        if filmed is not None and episode == 0:
            write_video(this_env.render(), video, fps=this_env.unwrapped.metadata["render_fps"])
            this_env.close()
    env.close()
    output = {
        "config": {"env_id": env_id, "filter": filter, "policy": policy, "model": str(model) if model else None,
                   "episodes": episodes, "seed": seed, "start": start, "E_max": E_max, "env_kwargs": env_kwargs,
                   "video": str(video) if video is not None else None},
        "episodes": results,
        "summary": summarise(results),
    }
    if keep_records:
        output["records"] = records
    return output


def _model_policy(env_id, filter, model_path, seed, E_max, render_mode=None) -> tuple:
    from stable_baselines3 import PPO, SAC

    from cerg_gym.training.learning.train import EnvFactory

    env = EnvFactory(env_id, filter, seed, E_max, render_mode=render_mode)()
    for algorithm in (PPO, SAC):
        try:
            model = algorithm.load(model_path)
            break
        except Exception:  # noqa: BLE001 (the file names no algorithm: try the other)
            continue
    else:
        raise ConfigError(f"{model_path} is neither a PPO nor a SAC model")

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    return env, act


def write_video(frames, path: str | Path, fps: float) -> Path:
    """Write ``frames`` (RGB arrays (h, w, 3)) as an mp4 at ``fps`` (imageio with its ffmpeg: the ``video``
    extra); returns the path. Raises :class:`ConfigError` when the extra is not installed or no frame came."""
    try:
        import imageio.v2 as imageio
    except ImportError as error:
        raise ConfigError("writing a video needs the 'video' extra: pip install 'cerg-gym[video]'") from error
    if not frames:
        raise ConfigError("no frame to write: the env rendered nothing")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, list(frames), fps=fps, macro_block_size=8)
    return path


def write_json(result: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    serialisable = {k: v for k, v in result.items() if k != "records"}
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(serialisable, indent=1))
    tmp.replace(path)
    return path


def print_summary(result: dict, printer: Callable[[str], None] = print) -> None:
    config, summary = result["config"], result["summary"]
    printer(f"{config['env_id']} filter={config['filter']} policy={config['policy']} start={config['start']}")
    for key, value in summary.items():
        printer(f"  {key:24s} {value:.4g}" if isinstance(value, float) else f"  {key:24s} {value}")
