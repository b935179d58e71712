"""The bench's figures as a plain-text table."""

from __future__ import annotations


def format_table(report: dict) -> str:
    """The bench as a plain-text table, one column per task."""
    tasks = report["tasks"]
    names = [env_id.split("/")[-1].replace("-v0", "") for env_id in tasks]
    rows = [
        ("horizon / step", lambda t: f"{t['horizon_s']} s / {t['prediction_dt_s'] * 1e3:g} ms ({t['prediction_steps']})"),
        ("tick reference median [us]", lambda t: f"{t['tick_reference']['median_us']:.0f}"),
        ("tick reference p95 [us]", lambda t: f"{t['tick_reference']['p95_us']:.0f}"),
        ("tick mujoco rollout median [us]", lambda t: f"{t['tick_rollout']['median_us']:.0f}"),
        ("tick fast median [us]", lambda t: f"{t['tick_fast']['median_us']:.0f}"),
        ("tick fast p95 [us]", lambda t: f"{t['tick_fast']['p95_us']:.0f}"),
        ("tick fast median / p95, CPU time [us]", lambda t: f"{t['tick_fast']['cpu_median_us']:.0f} / {t['tick_fast']['cpu_p95_us']:.0f}"),
        ("yardstick: one fast prediction before / after [us]",
         lambda t: f"{t['machine_speed_before_us']:.0f} / {t['machine_speed_after_us']:.0f}"),
        ("tick whole horizon (no early stop) median [us]", lambda t: f"{t['tick_whole_horizon']['median_us']:.0f}"),
        ("tick whole horizon p95 [us]", lambda t: f"{t['tick_whole_horizon']['p95_us']:.0f}"),
        ("early stop speedup (whole / fast median)", lambda t: f"{t['early_stop_speedup']:.2f}"),
        ("fast tick: begin / evaluate / finish [us]", lambda t: " / ".join(
            f"{t['tick_fast_profile'][f'{part}_us']:.0f}" for part in ("begin", "evaluate", "finish"))),
        ("whole horizon: predict / margins [us]", lambda t: " / ".join(
            f"{t['tick_fast_profile'][f'{part}_us']:.0f}" for part in ("predict", "margins"))),
        ("evaluations per tick, fast / whole horizon", lambda t: f"{t['evaluations']['evaluations_per_tick']:.2f}"
                                                               f" / {t['evaluations_whole_horizon']['evaluations_per_tick']:.2f}"),
        ("samples per evaluation, fast / whole (stopped early)",
         lambda t: f"{t['evaluations']['samples_per_evaluation']:.0f} / {t['evaluations_whole_horizon']['samples_per_evaluation']:.0f}"
                   f" ({100 * t['evaluations']['stopped_early_fraction']:.0f} %)"),
        ("speedup (wall / CPU)", lambda t: f"{t['speedup']:.1f} / {t['speedup_cpu']:.1f}"),
        ("predictor max |dq| [rad]", lambda t: f"{t['predictor_max_abs_diff']:.1e}"),
        ("physics per env step, bare / wrapped [us]", lambda t: f"{t['throughput']['physics_us_per_env_step']:.0f}"
                                                             f" / {t['throughput']['wrapped_physics_us_per_env_step']:.0f}"),
        ("of which dynamics alone, no sensors [us]", lambda t: f"{t['throughput']['dynamics_us_per_env_step']:.0f}"
                                                            f" / {t['throughput']['wrapped_dynamics_us_per_env_step']:.0f}"),
        ("bare env step [us]", lambda t: f"{t['throughput']['bare_us_per_env_step']:.0f}"),
        ("bare env step on the Python path [us]", lambda t: "-" if t["throughput"].get("bare_python_path_us_per_env_step") is None
                                                          else f"{t['throughput']['bare_python_path_us_per_env_step']:.0f}"),
        ("env overhead ratio (bare / its physics)", lambda t: f"{t['env_overhead_ratio']:.2f}"),
        ("bare / its dynamics alone", lambda t: f"{t['throughput']['env_over_dynamics_ratio']:.2f}"),
        ("wrapped env step [us] (steps/s)", lambda t: f"{t['throughput']['wrapped_us_per_env_step']:.0f}"
                                                  f" ({t['throughput']['wrapped_steps_per_s']:.0f})"),
        ("wrapped: its mean tick / the rest but physics [us]", lambda t: f"{t['throughput']['wrapped_tick_us']:.0f}"
                                                                 f" / {t['throughput']['wrapped_rest_us']:.0f}"),
        ("budget: its tick + 2 x wrapped physics [us]", lambda t: f"{t['throughput']['wrapped_budget_us']:.0f}"),
        ("the same with the median tick [us]", lambda t: f"{t['throughput']['wrapped_budget_median_us']:.0f}"),
        ("wrapped over budget, physics / dynamics alone", lambda t: f"{t['wrapped_over_budget']:.3f}"
                                                                 f" / {t['throughput']['wrapped_over_dynamics_budget']:.3f}"),
        ("wrapped throughput ratio", lambda t: f"{t['wrapped_throughput_ratio']:.2f}"),
        ("train steps/s PPO / SAC (torch threads)", lambda t: f"{t['train_steps_per_s']['ppo_train_steps_per_s']:.0f}"
                                                          f" / {t['train_steps_per_s']['sac_train_steps_per_s']:.0f}"
                                                          f" ({t['train_steps_per_s']['torch_threads']})"),
        ("PPO steps/s whole horizon (early stop speedup)",
         lambda t: f"{t['train_steps_per_s_whole_horizon']['ppo_train_steps_per_s']:.0f} ({t['ppo_early_stop_speedup']:.2f})"),
        ("batch ticks/s 1 / 2 / 8, 1 thread", lambda t: " / ".join(f"{t['batch_scaling'][f'batch_{c}_threads_1']:.0f}" for c in (1, 2, 8))),
        ("batch ticks/s 1 / 2 / 8, 2 threads", lambda t: " / ".join(f"{t['batch_scaling'][f'batch_{c}_threads_2']:.0f}" for c in (1, 2, 8))),
        ("batch 8: 2 threads / 1", lambda t: f"{t['batch_scaling']['batch_8_two_threads_over_one']:.2f}"),
        ("predictions alone, batch 8: 2 threads / 1",
         lambda t: f"{t['batch_scaling']['predict_batch_8_two_threads_over_one']:.2f}"),
    ]
    width = max(len(label) for label, _ in rows) + 2
    columns = [[fmt(task) for task in tasks.values()] for _, fmt in rows]
    col_width = max([len(n) for n in names] + [len(cell) for cells in columns for cell in cells]) + 2
    lines = ["".ljust(width) + "".join(n.rjust(col_width) for n in names)]
    for (label, _), cells in zip(rows, columns):
        lines.append(label.ljust(width) + "".join(cell.rjust(col_width) for cell in cells))
    machine = report["machine"]
    lines.append("")
    lines.append(f"machine: {machine['cpu']}, {machine['cores']} cores, {machine['platform']}; "
                 f"load average {machine['load_average']} -> {report['load_average_after']}; "
                 f"peak memory {report['peak_memory_mib']:.0f} MiB")
    missed = [f"{env_id.split('/')[-1]}: {name} = {check['value']:.3g} (target {check['target']:g})"
              for env_id, checks in report["targets"].items() for name, check in checks.items() if not check["met"]]
    lines.append("targets: all met" if not missed else "targets missed: " + "; ".join(missed))
    return "\n".join(lines)
