"""Compiled kernels: numba's ``njit``, typed for mypy, compiled when the module is imported.

Why compiled: perception and the solver do a few hundred small numpy operations per scan, and at
75 scans a second the interpreter's per-call overhead, not the arithmetic, was the cost. A
kernel does one stage's loop in machine code.

Why eager (an explicit signature, compiled at import) and not on first call: a lazy compile
takes a second or more, and on the first scan in flight that would be a stale-data gap and a
missed systemd watchdog. With a signature, everything is compiled (or loaded from the on-disk
cache) before the daemon says READY, and a call with other types fails with a TypeError instead
of compiling mid-flight.

Why cached: compiling every kernel takes seconds; the cache makes later starts a load. numba
writes the cache next to the source (``__pycache__``) or, when that is read-only (an install
under /opt with ProtectSystem=strict), into ``NUMBA_CACHE_DIR`` (the systemd unit points it at
its CacheDirectory=). When no cache location is writable at all, the kernel is still compiled,
only not cached, and one warning says so.

Numerics: ``error_model="numpy"`` (division by zero gives inf/nan as in numpy, no exception);
no fastmath, so results follow IEEE rules as numpy's do (sums may still round differently from
numpy's pairwise summation: compare with tolerances, not bit for bit).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

_log = logging.getLogger(__name__)

F = TypeVar("F", bound=Callable[..., Any])

# Every kernel compiled in this process, by qualified name (tests check the list, the daemon's
# start-up log counts them).
KERNELS: dict[str, Any] = {}
_warned_no_cache = False


def kernel(signature: str) -> Callable[[F], F]:
    """Compile ``fn`` now for exactly ``signature`` (numba's string form), cached on disk.

    Use array types with any layout (``float64[:, :]``) unless every caller passes contiguous
    arrays: a view with another layout would not match a ``::1`` signature and raise.
    """

    def wrap(fn: F) -> F:
        global _warned_no_cache
        options: dict[str, Any] = {"nogil": True, "error_model": "numpy"}
        try:
            compiled = numba.njit(signature, cache=True, **options)(fn)
        except RuntimeError as exc:  # "cannot cache function ...: no locator available"
            if "cannot cache" not in str(exc):
                raise
            if not _warned_no_cache:
                _warned_no_cache = True
                _log.warning(
                    "no writable cache for compiled kernels (%s); compiling at every start: "
                    "set NUMBA_CACHE_DIR to a writable directory",
                    exc,
                )
            compiled = numba.njit(signature, **options)(fn)
        KERNELS[f"{fn.__module__}.{fn.__qualname__}"] = compiled
        return cast(F, compiled)

    return wrap
