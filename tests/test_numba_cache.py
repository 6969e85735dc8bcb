"""scenarios.numba_cache: a compiled function cached with its callees' files is recompiled when any of those
files changes, and loaded from the cache while none has; numba's plain cache keeps a callee's old code (why the
helper exists: if numba ever tracks callees itself, the last check fails and the helper can go)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CALLER = """\
    from numba import njit
    import first, second
    from scenarios.numba_cache import cached_with

    def _stamped():
        return first.value() + 10 * second.value()
    stamped = cached_with(njit(_stamped), first, second)

    @njit(cache=True)
    def plain():
        return first.value() + 10 * second.value()
    """


def _run(pkg: Path, cache_dir: Path) -> tuple[int, int, int]:
    """(stamped(), plain(), the stamped function's cache hits) in a fresh process."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), PYTHONPATH=f"{pkg}{os.pathsep}{ROOT}")
    code = ("import caller; a, b = caller.stamped(), caller.plain(); "
            "print(a, b, sum(caller.stamped.stats.cache_hits.values()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True,
                         timeout=120).stdout.split()
    return int(out[0]), int(out[1]), int(out[2])


def _callee(path: Path, value: int) -> None:
    path.write_text(f"from numba import njit\n\n@njit(cache=True)\ndef value():\n    return {value}\n")


def test_a_changed_callee_is_recompiled_only_with_its_file_in_the_stamp(tmp_path):
    """Catches (tried): ``cached_with`` leaving numba's stamp alone (the stamped caller then answers the old
    value after a change, as the plain one does); the stamp covering the first callee's file only (the second
    one's change is missed); a stamp that differs run to run (no cache hit on an unchanged tree)."""
    pkg, cache = tmp_path / "pkg", tmp_path / "cache"
    pkg.mkdir()
    _callee(pkg / "first.py", 1)
    _callee(pkg / "second.py", 2)
    (pkg / "caller.py").write_text(textwrap.dedent(_CALLER))
    assert _run(pkg, cache) == (21, 21, 0)                 # compiled, written
    assert _run(pkg, cache) == (21, 21, 1)                 # loaded from the cache
    _callee(pkg / "first.py", 3)
    assert _run(pkg, cache) == (23, 21, 0)                 # plain: the stale inlined callee
    _callee(pkg / "second.py", 4)
    assert _run(pkg, cache) == (43, 21, 0)
    assert _run(pkg, cache) == (43, 21, 1)
