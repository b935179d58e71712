"""One exception family for the whole package.

Every error the package raises on purpose derives from :class:`CERGError`, so a caller can catch the
package's refusals in one ``except`` while programming errors (``TypeError`` from numpy, say) still
surface. The subclasses also derive from the matching builtin so ``except ValueError`` keeps working.
"""

from __future__ import annotations


class CERGError(Exception):
    """Base of every error raised by cerg-gym."""


class ConfigError(CERGError, ValueError):
    """A configuration value is outside its documented bounds (the message names the value)."""


class InputError(CERGError, ValueError):
    """An action, state or reference of the wrong shape, dtype or value (the message names it)."""


class ModelError(CERGError, ValueError):
    """A robot model cannot be built or lacks what a constraint or controller needs."""


class UnsafeStateError(CERGError, RuntimeError):
    """A state that already violates a hard constraint where the caller asked for a safe one."""


class SearchError(CERGError, RuntimeError):
    """A search or sampling (a configuration behind a surface, say) found no answer in its tries."""
