"""Which OpenGL backend MuJoCo renders with, chosen before anything imports ``mujoco``.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is imported, and its default (GLFW) needs a display: on a
headless machine the first rendered frame fails with "an OpenGL platform library has not been loaded".
So ``cerg_gym`` (which imports ``mujoco``) first calls :func:`choose_gl_backend`: with ``MUJOCO_GL`` unset
and no display on Linux, it selects EGL, the offscreen backend of MuJoCo's own headless examples, and the
command line says so. An explicit ``MUJOCO_GL`` is never overridden.
"""

from __future__ import annotations

import os
import sys

HEADLESS_BACKEND = "egl"

# What choose_gl_backend did on import of cerg_gym: a sentence when it chose the backend, else None.
BACKEND_NOTE: str | None = None


def choose_gl_backend(environ=os.environ, platform: str = sys.platform, imported=sys.modules) -> str | None:
    """Set ``MUJOCO_GL`` to :data:`HEADLESS_BACKEND` in ``environ`` when it is unset, the platform is Linux,
    there is no display (``DISPLAY``, ``WAYLAND_DISPLAY``) and ``mujoco`` is not imported yet; return a
    sentence saying so, or ``None`` when nothing was changed."""
    if environ.get("MUJOCO_GL") or not platform.startswith("linux"):
        return None
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY") or "mujoco" in imported:
        return None
    environ["MUJOCO_GL"] = HEADLESS_BACKEND
    return (f"no display and MUJOCO_GL unset: rendering offscreen with MUJOCO_GL={HEADLESS_BACKEND} "
            "(set MUJOCO_GL to choose another backend)")
