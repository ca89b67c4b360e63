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

Why the cache is stamped with every source file of ours (:func:`sources_digest`), not only the
kernel's own: numba reuses a cached kernel while its own file is unchanged, but a kernel's
machine code also holds the compiled functions it calls or inlines from other files and the
constants it imported from them. Edit only one of those (a checkout, an upgrade that keeps the
cache directory) and numba would go on running the old code, silently, in the decision path.
Stamped with the digest of every .py file of companion, drivers and sitl_mock, any change to
them recompiles every kernel once (~1 min here) instead.

Numerics: ``error_model="numpy"`` (division by zero gives inf/nan as in numpy, no exception);
no fastmath, so results follow IEEE rules as numpy's do (sums may still round differently from
numpy's pairwise summation: compare with tolerances, not bit for bit).
"""

from __future__ import annotations

import functools
import hashlib
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
from numba.core import caching

_log = logging.getLogger(__name__)

F = TypeVar("F", bound=Callable[..., Any])

# Every kernel compiled in this process, by qualified name (tests check the list, the daemon's
# start-up log counts them).
KERNELS: dict[str, Any] = {}
_warned_no_cache = False


# the packages whose files a kernel may call into or import constants from
_SOURCE_ROOTS = tuple(
    Path(__file__).resolve().parents[1] / name for name in ("companion", "drivers", "sitl_mock")
)


def sources_digest(roots: tuple[Path, ...]) -> str:
    """SHA-256 over every .py file under ``roots`` (its path relative to its root, then its
    bytes, in sorted order): what a kernel's cache entry is valid for, besides its own file."""
    h = hashlib.sha256()
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            h.update(f"{root.name}/{path.relative_to(root).as_posix()}\0".encode())
            h.update(path.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


@functools.cache
def _digest() -> str:
    """:func:`sources_digest` of our packages, read once a process (~150 files, a few ms)."""
    return sources_digest(_SOURCE_ROOTS)


class _StampedSources:
    """A numba cache locator's stamp: its own file's (numba's content hash) and our sources'
    digest, so an entry made with other sources anywhere in our packages is stale."""

    def get_source_stamp(self) -> Any:
        return (super().get_source_stamp(), _digest())  # type: ignore[misc]


# numba's own locators in its order (NUMBA_CACHE_DIR, then __pycache__, then the user's cache
# directory), each with the stamp above
class UserDirKernelLocator(_StampedSources, caching.UserProvidedCacheLocator):  # type: ignore[misc]
    pass


class InTreeKernelLocator(_StampedSources, caching.InTreeCacheLocator):  # type: ignore[misc]
    pass


class UserWideKernelLocator(_StampedSources, caching.UserWideCacheLocator):  # type: ignore[misc]
    pass


_LOCATORS = ",".join(
    f"{__name__}.{c.__name__}"
    for c in (UserDirKernelLocator, InTreeKernelLocator, UserWideKernelLocator)
)


def _njit_cached(signature: str, fn: Any, options: dict[str, Any]) -> Any:
    """``numba.njit(signature, cache=True)`` with our locators: numba reads
    ``config.CACHE_LOCATOR_CLASSES`` (NUMBA_CACHE_LOCATOR_CLASSES) when the dispatcher's cache
    is made, before the signature is compiled or loaded; it is set for that call only, so other
    numba users in the process keep their own."""
    config: Any = numba.config  # (numba.config has no stubs)
    saved = config.CACHE_LOCATOR_CLASSES
    config.CACHE_LOCATOR_CLASSES = _LOCATORS
    try:
        return numba.njit(signature, cache=True, **options)(fn)
    finally:
        config.CACHE_LOCATOR_CLASSES = saved


def kernel(signature: str) -> Callable[[F], F]:
    """Compile ``fn`` now for exactly ``signature`` (numba's string form), cached on disk.

    Use array types with any layout (``float64[:, :]``) unless every caller passes contiguous
    arrays: a view with another layout would not match a ``::1`` signature and raise.
    """

    def wrap(fn: F) -> F:
        global _warned_no_cache
        options: dict[str, Any] = {"nogil": True, "error_model": "numpy"}
        try:
            compiled = _njit_cached(signature, fn, options)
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
