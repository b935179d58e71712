"""Member ticks per second of a :class:`~cerg_gym.batch.BatchGovernor` on one and two threads (the
``batch_scaling`` figures of :mod:`cerg_gym.training.timing.bench`)."""

from __future__ import annotations

import time

import numpy as np


def batch_scaling(spec, config, records, batch_ticks: int, repeats: int) -> dict:
    """Member ticks per second of batches of 1, 2 and 8 on 1 and 2 threads.

    For each batch size a one-thread and a two-thread batch filter the same inputs tick by tick, in
    alternating order, so that both see the machine at the same moments (its speed here changes from
    second to second: another tenant on the host); ticks per second are ``count`` over the median tick,
    and ``batch_8_two_threads_over_one`` is the median of the per-tick time ratios. The predictions of
    the batch of 8 alone are timed the same way."""
    from cerg_gym.batch import BatchGovernor

    results, ratios = {}, {}
    ticks = batch_ticks * repeats
    for count in (1, 2, 8):
        batches = {threads: BatchGovernor(spec.robot, spec.law, spec.hard, spec.soft, config, count, nthread=threads)
                   for threads in (1, 2)}
        start = [records[(7 * i) % len(records)] for i in range(count)]
        for batch in batches.values():
            batch.reset(np.array([row[0] for row in start]), np.array([row[1] for row in start]))
        seconds: dict[int, list[float]] = {1: [], 2: []}
        for t in range(ticks):
            rows = [records[(t + 7 * i) % len(records)] for i in range(count)]
            inputs = tuple(np.array([row[j] for row in rows]) for j in (0, 1, 2))
            for threads in ((1, 2) if t % 2 == 0 else (2, 1)):
                began = time.perf_counter()
                batches[threads].step(*inputs)
                seconds[threads].append(time.perf_counter() - began)
        for threads in (1, 2):
            results[f"batch_{count}_threads_{threads}"] = round(count / float(np.median(seconds[threads])), 1)
        ratios[count] = float(np.median(np.array(seconds[1]) / np.array(seconds[2])))
        if count == 8:  # the same batch's predictions alone: compiled code on both threads
            qs, qds, vs = (np.array([row[j] for row in start]) for j in (0, 1, 3))
            alone: dict[int, list[float]] = {1: [], 2: []}
            for t in range(ticks):
                for threads in ((1, 2) if t % 2 == 0 else (2, 1)):
                    began = time.perf_counter()
                    batches[threads].predictor.predict_batch(qs, qds, vs)
                    alone[threads].append(time.perf_counter() - began)
            results["predict_batch_8_two_threads_over_one"] = round(
                float(np.median(np.array(alone[1]) / np.array(alone[2]))), 3)
        for batch in batches.values():
            batch.close()
    results["batch_8_two_threads_over_one"] = round(ratios[8], 3)
    return results
