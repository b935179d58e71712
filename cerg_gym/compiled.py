"""The one place that compiles: numba's decorators with the package's options, and whether numba is here.

Every compiled function of the package (the prediction kernel, each constraint's compiled form, the native
plant's reading, a task's marker loop) is decorated by one of the two below, so that the options and the
fallback are chosen once:

* :func:`fast_jit`: lets LLVM contract ``a * b + c`` into one FMA (about 10 % faster in the prediction
  kernel, differences about 1e-15); none of the flags that assume finite values, so a diverging
  prediction is still seen as non-finite.
* :func:`exact_jit`: no fast-math flag at all, so that every value is the numpy expression's bit for bit
  (the compiled margins, the plant's measurement).

Both cache on disk next to the module (``__pycache__``) and release the GIL. numba's cache of a function is
invalidated by a change of that function's own file only, not of a compiled function it calls in another
file (its old machine code would run on): so a compiled function calls compiled functions of its own file
(each plane constraint's compiled form beside the projections it calls), or its module declares the other
modules it calls with :func:`recompile_with` (the prediction kernel and its kinematics). Without numba,
:data:`AVAILABLE` is False, the decorators return the Python function itself, and
:mod:`cerg_gym.registry` sends every spec to the readable margins and predictor (said here once, not by a
warning per spec; the MuJoCo rollout predictor and the native plant need no numba).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from types import ModuleType

try:  # an optional accelerator: the package works (more slowly) without it
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False

__all__ = ["AVAILABLE", "exact_jit", "fast_jit", "recompile_with"]


def fast_jit(function=None, **options):
    """``numba.njit`` with the prediction kernel's options (FMA contraction) plus ``options``; usable bare or
    with arguments (``@fast_jit(inline="always")``); the function itself without numba."""
    if function is None:
        return lambda f: fast_jit(f, **options)
    if not AVAILABLE:
        return function
    return numba.njit(cache=True, nogil=True, fastmath={"contract"}, error_model="numpy", **options)(function)


def exact_jit(function):
    """``numba.njit`` with no fast-math flag at all, so that every value is the numpy expression's bit for bit;
    the function itself without numba."""
    if not AVAILABLE:
        return function
    return numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(function)


def recompile_with(dispatchers, *callees: ModuleType) -> None:
    """Flush the disk caches of ``dispatchers`` (compiled functions) when the source of the ``callees``
    modules, whose compiled functions they call, differs from the one their cache was written with: numba
    would otherwise run the callees' old machine code. The callees' digest is kept beside each cache; a
    cache that cannot be read or written (none, or a read-only folder) is left to numba."""
    if not AVAILABLE:
        return
    digest = hashlib.sha256(b"".join(Path(module.__file__).read_bytes() for module in callees)).hexdigest()
    for dispatcher in dispatchers:
        cache = getattr(dispatcher, "_cache", None)
        folder = getattr(cache, "cache_path", None)
        if folder is None:
            continue
        stamp = Path(folder) / f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}.callees"
        try:
            if stamp.exists() and stamp.read_text() == digest:
                continue
            cache.flush()
            stamp.write_text(digest)
        except OSError:
            continue
