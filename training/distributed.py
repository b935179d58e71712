"""The campaigns' Ray backend: ``pool.map`` over Ray tasks, for ``cerg-gym fuzz``, ``attack`` and ``report``
with ``--ray`` (``cerg-gym sweep`` runs its trials on Ray itself).

:class:`RayPool` has the part of ``concurrent.futures.ProcessPoolExecutor`` the campaigns use (``map`` in the
jobs' order, ``shutdown``, a context manager), so a campaign picks its backend in one place and computes the
same results either way. Each job is a Ray task of one CPU on a local Ray over this machine's cores, or on
the cluster at ``address``; a job whose worker process dies is retried once.
"""

from __future__ import annotations

import os
from typing import Callable, Iterable


def add_ray_arguments(parser) -> None:
    """``--ray`` and ``--address``, the same on every command that can run on Ray."""
    parser.add_argument("--ray", action="store_true", help="run the jobs as Ray tasks (a local Ray by default)")
    parser.add_argument("--address", default=None, help="with --ray: join this Ray cluster instead")


class RayPool:
    """``map(function, jobs)`` as Ray tasks. Starts a local Ray (``num_cpus``, default this machine's cores) or
    joins ``address`` unless Ray is running in this process already; ``shutdown`` stops only a Ray it started."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        import ray

        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False)
        self._remotes: dict[Callable, object] = {}

    def map(self, function: Callable, jobs: Iterable, chunksize: int = 1) -> list:
        """``[function(job) for job in jobs]``, computed as Ray tasks (``chunksize`` is accepted and ignored:
        one task per job)."""
        remote = self._remotes.get(function)
        if remote is None:
            remote = self._remotes[function] = self._ray.remote(num_cpus=1, max_retries=1)(function)
        return self._ray.get([remote.remote(job) for job in jobs])

    def shutdown(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()
