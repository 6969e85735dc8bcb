"""CasADi functions and NLP solvers compiled to C, cached on disk (``MPCParams.compiled``; the robot's default).

CasADi's SX virtual machine interprets each NLP's expression graph; the same graph generated as C and
compiled with ``-O1`` evaluates the exact Hessian of the tilt-pour Lagrangian about 2x and the start grid's
60 roll-outs about 5x faster, with the same IEEE double operations in the same order (no fast-math), so
plans are bit-identical to the interpreted ones (tests/test_codegen.py). Compiling a material's NLPs takes
~8-20 s, so each library is cached under ``$PHRI_POUR_CASADI_CACHE`` (default ``~/.cache/phri-pour/casadi``),
named by the SHA-256 of its C source, the compiler and its flags; a build is written to a temporary name,
flushed to the disk and renamed into place, so concurrent workers never load half a file, and a SHA-256
stamp beside it says it is whole (a library cut short, e.g. by a crash or a copy, is built again: loading
one crashes the process).
``-ffp-contract=off``: no fused multiply-adds where the interpreter rounds twice (gcc contracts by default
where the target has FMA, as aarch64 always does). Where there is no C compiler, or with
``PHRI_POUR_MPC_COMPILE=0`` (the test suite's setting: every test's model and config would be compiled),
``enabled()`` is False and the MPC runs the interpreter: the same plans.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shlex
import subprocess
import sys
import tempfile
from functools import lru_cache
from pathlib import Path

import casadi as ca

CC = os.environ.get("CC", "gcc")
CFLAGS = ("-O1", "-ffp-contract=off", "-fPIC", "-shared")   # no -ffast-math: the arithmetic stays the interpreter's
ENV_SWITCH = "PHRI_POUR_MPC_COMPILE"


def cache_dir() -> Path:
    d = Path(os.environ.get("PHRI_POUR_CASADI_CACHE", Path.home() / ".cache" / "phri-pour" / "casadi"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def enabled() -> bool:
    """Compile the MPC's NLPs here: ``PHRI_POUR_MPC_COMPILE`` is not "0" and a C compiler runs (if none does,
    that is said once on stderr)."""
    if os.environ.get(ENV_SWITCH, "1") == "0":
        return False
    compiler, why = _probe()
    if compiler is None:
        say_once("no compiler", f"the MPC runs interpreted: {why}")
    return compiler is not None


_SAID: set[str] = set()


def say_once(kind: str, text: str) -> None:
    """A warning on stderr, the first time one of this ``kind`` comes up in the process."""
    if kind not in _SAID:
        _SAID.add(kind)
        print(f"pour: warning: {text}", file=sys.stderr)


def _cc() -> list[str]:
    return shlex.split(CC)                 # CC="gcc -std=c99" is a command with its arguments


@lru_cache(maxsize=1)
def _probe() -> tuple[str | None, str]:
    """(the compiler's first --version line, "") or (None, why not): asked once per process."""
    try:
        out = subprocess.run([*_cc(), "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, ValueError, subprocess.CalledProcessError) as e:
        return None, f"no C compiler ({CC!r}: {e})"
    return (out.splitlines()[0] if out else CC), ""


def _compiler_id() -> str:
    compiler, why = _probe()
    if compiler is None:
        raise RuntimeError(f"MPC compilation needs a C compiler: {why}")
    return compiler


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _synced(path: Path) -> None:
    """``path`` flushed to the disk (before it is renamed into place)."""
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def _library(source: str, stem: str) -> Path:
    """The shared library of this C source, compiled once and then taken from the cache. Each library has a
    SHA-256 stamp beside it, written after it; a library whose stamp is missing or does not match (a copy
    cut short, a file emptied: loading a truncated library crashes the process with SIGBUS, not an
    exception) is compiled again and replaced."""
    key = hashlib.sha256("\n".join([source, _compiler_id(), *CFLAGS]).encode()).hexdigest()[:20]
    out = cache_dir() / f"{stem}-{key}.so"
    stamp = out.with_name(out.name + ".sha256")
    try:
        if out.is_file() and stamp.read_text() == _digest(out):
            return out
    except OSError:                        # no stamp yet (or unreadable): build
        pass
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp) / f"{stem}.c"
        c_file.write_text(source)
        partial = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        partial_stamp = stamp.with_name(f".{stamp.name}.{os.getpid()}.tmp")
        try:
            subprocess.run([*_cc(), *CFLAGS, str(c_file), "-o", str(partial)], check=True, capture_output=True)
            _synced(partial)
            partial_stamp.write_text(_digest(partial))
            _synced(partial_stamp)
        except subprocess.CalledProcessError as e:
            raise RuntimeError(f"compiling {stem} failed: {e.stderr.decode(errors='replace')[:500]}") from e
        finally:
            if not partial_stamp.exists():
                partial.unlink(missing_ok=True)
        os.replace(partial, out)
        os.replace(partial_stamp, stamp)
    return out


def _generated(write) -> str:
    """The C source a CasADi generator writes (``write(name)``: a bare file name, written to the current
    directory, which is a fresh temporary one meanwhile)."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        write("gen.c")
        return (Path(tmp) / "gen.c").read_text()


def compiled_function(fn: ca.Function) -> ca.Function:
    """``fn`` (and everything it calls) as compiled C, same name, inputs and outputs."""
    name = fn.name()

    def write(file_name: str) -> None:
        gen = ca.CodeGenerator(file_name)
        gen.add(fn)
        gen.generate()

    source = _generated(write)
    return ca.external(name, str(_library(source, name)))


def compiled_nlpsol(solver: ca.Function, plugin: str, opts: dict) -> ca.Function:
    """A solver of the same NLP whose functions (objective, constraints, their derivatives and the
    Hessian of the Lagrangian) are compiled C; ``opts`` are the solver's options (without ``expand``)."""
    source = _generated(solver.generate_dependencies)
    return ca.nlpsol(solver.name(), plugin, str(_library(source, solver.name())), opts)
