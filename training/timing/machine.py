"""The machine a bench ran on: platform, CPU model, cores, load average and the library versions."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np


def _versions() -> dict:
    import mujoco
    import pinocchio

    from cerg_gym import compiled

    versions = {"python": platform.python_version(), "numpy": np.__version__, "mujoco": mujoco.__version__,
                "pinocchio": pinocchio.__version__}
    if compiled.AVAILABLE:
        versions["numba"] = compiled.numba.__version__
    return versions


def machine_info() -> dict:
    """Platform, CPU model (``/proc/cpuinfo``), core count, load average and library versions."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        **_versions(),
    }
