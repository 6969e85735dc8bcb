"""numba's disk cache for a compiled function that calls compiled functions of other files.

numba decides whether a cached machine-code file is fresh from the source of the one file the function is
defined in (numba 0.68: a hash of its bytes). A compiled function inlines its compiled callees, so one that
calls into another file would keep running the callee's old code from the cache after that file changes.
The compiled code of control/ and planner/ avoids that by keeping each chain in one file; a stage that
spans rooms (scenarios/compiled_sense.py: the scale's observer from planner/, the wrench from control/)
cannot, so its cache is stamped with its callees' files too: ``cached_with(dispatcher, *modules)``.

It is numba's own cache with one locator method wrapped: ``Dispatcher.enable_caching`` sets ``_cache`` to a
``FunctionCache`` (numba/core/dispatcher.py), and this sets it to a subclass whose locator's source stamp
is (numba's stamp, the callees' hashes). tests/test_numba_cache.py checks a changed callee is recompiled.
"""

from __future__ import annotations

import hashlib
import inspect
from types import ModuleType

from numba.core.caching import CompileResultCacheImpl, FunctionCache


def _file_hash(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


class _StampedLocator:
    """A numba cache locator whose source stamp also covers other files (every other method its own)."""

    def __init__(self, locator, paths: tuple[str, ...]) -> None:
        self._locator = locator
        self._paths = paths

    def get_source_stamp(self):
        return (self._locator.get_source_stamp(), tuple(_file_hash(p) for p in self._paths))

    def __getattr__(self, name: str):
        return getattr(self._locator, name)


def cached_with(dispatcher, *modules: ModuleType):
    """Turn on ``dispatcher``'s disk cache (as ``njit(cache=True)`` would), fresh only while its own file and
    the files of ``modules`` (those its compiled callees are defined in) are unchanged. Returns it."""
    paths = tuple(inspect.getfile(m) for m in modules)

    class _Impl(CompileResultCacheImpl):
        def __init__(self, py_func) -> None:
            super().__init__(py_func)
            self._locator = _StampedLocator(self._locator, paths)

    class _Cache(FunctionCache):
        _impl_class = _Impl

    dispatcher._cache = _Cache(dispatcher.py_func)
    return dispatcher
