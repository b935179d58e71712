"""The one validator of actions (joint references), shared by the envs, the filter and its vector form,
so that a bad action gets the same error wherever it enters."""

from __future__ import annotations

import math

import numpy as np

from cerg_gym.errors import InputError

_REAL_KINDS = frozenset("iuf")  # numpy's signed, unsigned and floating kinds: not bool, complex or text


def all_finite(array: np.ndarray) -> bool:
    """Whether every value of ``array`` (real numbers) is finite.

    An action holds a few numbers, checked at every step (twice behind the filter): Python's ``isfinite``
    over them as a list takes a fifth of numpy's ufunc and reduction, ``np.isfinite(array).all()``."""
    return all(map(math.isfinite, array.ravel().tolist()))


def check_action(action, shape: tuple[int, ...], *, require_finite: bool = True) -> np.ndarray:
    """``action`` as a float array of ``shape``, or an :class:`InputError` naming what was received.

    ``require_finite=False`` leaves NaN/inf to the caller (``CERGWrapper(nonfinite="hold")``)."""
    array = np.asarray(action)
    if array.shape != tuple(shape):
        raise InputError(f"action must be a joint reference of shape {tuple(shape)}, got shape {array.shape}: {action!r}")
    if array.dtype.kind not in _REAL_KINDS:
        raise InputError(f"action must be real numbers, got dtype {array.dtype}: {action!r}")
    array = array.astype(float)
    if require_finite and not all_finite(array):
        raise InputError(f"action must be finite, got {array}")
    return array
