"""scenarios.numba_cache: a compiled function cached with its callees' files is recompiled when a callee's file
changes; numba's plain cache keeps the callee's old code (why the helper exists)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(pkg: Path, cache_dir: Path) -> tuple[int, int]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), PYTHONPATH=f"{pkg}{os.pathsep}{ROOT}")
    out = subprocess.run([sys.executable, "-c", "import caller; print(caller.stamped(), caller.plain())"],
                         capture_output=True, text=True, env=env, check=True, timeout=120).stdout.split()
    return int(out[0]), int(out[1])


def test_a_changed_callee_is_recompiled_only_with_its_file_in_the_stamp(tmp_path):
    """Catches: ``cached_with`` leaving numba's stamp alone (the stamped caller then answers 1 after the change,
    as the plain one does)."""
    pkg, cache = tmp_path / "pkg", tmp_path / "cache"
    pkg.mkdir()
    callee = pkg / "callee.py"
    callee.write_text("from numba import njit\n\n@njit(cache=True)\ndef value():\n    return 1\n")
    (pkg / "caller.py").write_text(textwrap.dedent("""\
        from numba import njit
        import callee
        from scenarios.numba_cache import cached_with

        def _stamped():
            return callee.value()
        stamped = cached_with(njit(_stamped), callee)

        @njit(cache=True)
        def plain():
            return callee.value()
        """))
    assert _run(pkg, cache) == (1, 1)
    assert _run(pkg, cache) == (1, 1)                     # from the cache: index files written
    assert any(cache.rglob("caller._stamped-*.nbi"))
    callee.write_text(callee.read_text().replace("return 1", "return 2"))
    assert _run(pkg, cache) == (2, 1)                      # plain: the stale inlined callee
