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
file: so a compiled function calls compiled functions of its own file only (the prediction kernel's
callees are in its module, each plane constraint's compiled form beside the projections it calls). Without numba,
:data:`AVAILABLE` is False, the decorators return the Python function itself, and
:mod:`cerg_gym.registry` sends every spec to the readable margins and predictor (said here once, not by a
warning per spec; the MuJoCo rollout predictor and the native plant need no numba).
"""

from __future__ import annotations

try:  # an optional accelerator: the package works (more slowly) without it
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False

__all__ = ["AVAILABLE", "exact_jit", "fast_jit"]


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
