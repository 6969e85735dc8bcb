"""OSQP's C API, called directly (ctypes for setup, numba for the per-tick calls).

The ``osqp`` wheel's extension module exports the whole C API (``osqp_setup``,
``osqp_update_data_vec``, ``osqp_update_data_mat``, ``osqp_warm_start``, ``osqp_solve``, ...). Going
through the Python bindings costs ~1 us of argument conversion per call and a copy of the solution;
for a 7-variable QP at 1 kHz that is a third of the tick. Here the workspace is set up through ctypes
and the per-tick calls are made from compiled code (``control.compiled.osqp_tick``/``osqp_resume``,
through the functions' addresses), with the solution read in place.

The C structs are declared from the wheel's own headers (``osqp/codegen/codegen_src/inc/public``).
``layout_matches`` checks the declaration against the Python bindings (every default setting, read
both ways) before anything is used; on any mismatch or missing symbol ``load`` returns None, on a
failed setup ``setup`` does, and ``control.osqp_path.OsqpPath`` keeps to the Python bindings.
"""

from __future__ import annotations

import ctypes as C
import glob
import os
from dataclasses import dataclass

import numpy as np

from control.compiled import TICK_FUNCTIONS

_INT = C.c_int            # OSQPInt: the wheel is built without OSQP_USE_LONG (checked in layout_matches)
_FLOAT = C.c_double       # OSQPFloat: built without OSQP_USE_FLOAT (checked)
_PTR = C.c_void_p


class CscMatrix(C.Structure):
    """OSQPCscMatrix."""

    _fields_ = [("m", _INT), ("n", _INT), ("p", _PTR), ("i", _PTR), ("x", _PTR), ("nzmax", _INT), ("nz", _INT),
                ("owned", _INT)]


_SETTING_FIELDS = [
    ("device", _INT), ("linsys_solver", C.c_int), ("allocate_solution", _INT), ("verbose", _INT),
    ("profiler_level", _INT), ("warm_starting", _INT), ("scaling", _INT), ("polishing", _INT),
    ("rho", _FLOAT), ("rho_is_vec", _INT), ("sigma", _FLOAT), ("alpha", _FLOAT),
    ("cg_max_iter", _INT), ("cg_tol_reduction", _INT), ("cg_tol_fraction", _FLOAT), ("cg_precond", C.c_int),
    ("adaptive_rho", _INT), ("adaptive_rho_interval", _INT), ("adaptive_rho_fraction", _FLOAT),
    ("adaptive_rho_tolerance", _FLOAT), ("max_iter", _INT), ("eps_abs", _FLOAT), ("eps_rel", _FLOAT),
    ("eps_prim_inf", _FLOAT), ("eps_dual_inf", _FLOAT), ("scaled_termination", _INT), ("check_termination", _INT),
    ("check_dualgap", _INT), ("time_limit", _FLOAT), ("delta", _FLOAT), ("polish_refine_iter", _INT)]


class Settings(C.Structure):
    """OSQPSettings (plus spare room at the end, so a longer struct could not be written past)."""

    _fields_ = _SETTING_FIELDS + [("_spare", C.c_char * 256)]


class SolverHeader(C.Structure):
    """OSQPSolver: pointers to settings, solution, info and the private workspace."""

    _fields_ = [("settings", _PTR), ("solution", _PTR), ("info", _PTR), ("work", _PTR)]


class SolutionHeader(C.Structure):
    """OSQPSolution: primal x, dual y and the two infeasibility certificates."""

    _fields_ = [("x", _PTR), ("y", _PTR), ("prim_inf_cert", _PTR), ("dual_inf_cert", _PTR)]


# OSQPInfo: char status[32]; OSQPInt status_val, status_polish; 5 OSQPFloat; OSQPInt iter, ...
_INFO_STATUS_OFFSET = 32
_INFO_ITER_OFFSET = 32 + 2 * C.sizeof(_INT) + 5 * C.sizeof(_FLOAT)

_SIGNATURES = {
    "osqp_set_default_settings": (None, [C.POINTER(Settings)]),
    "osqp_setup": (_INT, [C.POINTER(_PTR), C.POINTER(CscMatrix), _PTR, C.POINTER(CscMatrix), _PTR, _PTR, _INT, _INT,
                          C.POINTER(Settings)]),
    "osqp_solve": (_INT, [_PTR]),
    "osqp_update_data_vec": (_INT, [_PTR, _PTR, _PTR, _PTR]),
    "osqp_update_data_mat": (_INT, [_PTR, _PTR, _PTR, _INT, _PTR, _PTR, _INT]),
    "osqp_warm_start": (_INT, [_PTR, _PTR, _PTR]),
    "osqp_update_settings": (_INT, [_PTR, _PTR]),
    "osqp_cleanup": (_INT, [_PTR]),
}


def _library() -> C.CDLL | None:
    try:
        import osqp
    except ImportError:     # pragma: no cover - osqp is a dependency
        return None
    found = glob.glob(os.path.join(os.path.dirname(osqp.__file__), "ext_builtin*.so"))
    if not found:
        return None
    try:
        lib = C.CDLL(found[0])
        for name, (restype, argtypes) in _SIGNATURES.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes
    except (OSError, AttributeError):
        return None
    return lib


def layout_matches(lib: C.CDLL) -> bool:
    """The ctypes declaration reads every default setting exactly as the Python bindings do."""
    try:
        import osqp.ext_builtin as ext
    except ImportError:     # pragma: no cover
        return False
    if bool(getattr(ext, "OSQP_USE_LONG", True)) or bool(getattr(ext, "OSQP_USE_FLOAT", True)):
        return False
    ours = Settings()
    lib.osqp_set_default_settings(C.byref(ours))
    theirs = ext.OSQPSettings()
    ext.osqp_set_default_settings(theirs)
    compared = 0
    for name, _ in _SETTING_FIELDS:
        if not hasattr(theirs, name):
            continue          # not every field is exposed by the bindings; the neighbours pin the layout
        value = getattr(theirs, name)
        value = value if isinstance(value, float) else int(value)
        if float(value) != float(getattr(ours, name)):
            return False
        compared += 1
    return compared >= len(_SETTING_FIELDS) - 2


@dataclass
class Workspace:
    """One OSQP solver set up through the C API; ``x``/``y`` view the solver's own solution memory."""

    lib: C.CDLL
    address: int
    x: np.ndarray
    y: np.ndarray
    status: np.ndarray        # (1,) int32 view of info->status_val
    iterations: np.ndarray    # (1,) int32 view of info->iter
    functions: np.ndarray     # addresses of the per-tick C functions (function_addresses)
    _keep: tuple              # the arrays the C side was given at setup (it copies them, but be safe)

    def close(self) -> None:
        if self.address:
            self.lib.osqp_cleanup(self.address)
            self.address = 0

    def __del__(self) -> None:
        self.close()


def _csc(shape: tuple[int, int], indptr: np.ndarray, indices: np.ndarray, data: np.ndarray) -> tuple:
    p = np.ascontiguousarray(indptr, dtype=np.int32)
    i = np.ascontiguousarray(indices, dtype=np.int32)
    x = np.ascontiguousarray(data, dtype=float)
    mat = CscMatrix(shape[0], shape[1], p.ctypes.data, i.ctypes.data, x.ctypes.data, len(x), -1, 0)
    return mat, (p, i, x)


_LIB: C.CDLL | None = None
_CHECKED = False


def load() -> C.CDLL | None:
    """The OSQP C library if its layout checks out, else None (then use the Python bindings)."""
    global _LIB, _CHECKED
    if not _CHECKED:
        _CHECKED = True
        lib = _library()
        _LIB = lib if lib is not None and layout_matches(lib) else None
    return _LIB


def make_settings(lib: C.CDLL, **settings) -> Settings:
    """OSQP's defaults with ``settings`` (by OSQPSettings field name) changed."""
    st = Settings()
    lib.osqp_set_default_settings(C.byref(st))
    for name, value in settings.items():
        if name not in dict(_SETTING_FIELDS):
            raise ValueError(f"unknown OSQP setting {name!r}")
        setattr(st, name, value)
    return st


def setup(P, q: np.ndarray, A, l: np.ndarray, u: np.ndarray, **settings) -> Workspace | None:
    """``osqp_setup`` on scipy CSC ``P`` (upper triangle) and ``A``; ``settings`` by OSQPSettings field name."""
    lib = load()
    if lib is None:
        return None
    st = make_settings(lib, **settings)
    p_mat, p_keep = _csc(P.shape, P.indptr, P.indices, P.data)
    a_mat, a_keep = _csc(A.shape, A.indptr, A.indices, A.data)
    vecs = tuple(np.ascontiguousarray(v, dtype=float) for v in (q, l, u))
    handle = _PTR()
    rc = lib.osqp_setup(C.byref(handle), C.byref(p_mat), vecs[0].ctypes.data, C.byref(a_mat), vecs[1].ctypes.data,
                        vecs[2].ctypes.data, A.shape[0], A.shape[1], C.byref(st))
    if rc != 0 or not handle.value:
        return None
    head = SolverHeader.from_address(handle.value)
    sol = SolutionHeader.from_address(head.solution)
    n, m = A.shape[1], A.shape[0]
    x = np.ctypeslib.as_array(C.cast(sol.x, C.POINTER(_FLOAT)), shape=(n,))
    y = np.ctypeslib.as_array(C.cast(sol.y, C.POINTER(_FLOAT)), shape=(m,))
    status = np.ctypeslib.as_array(C.cast(head.info + _INFO_STATUS_OFFSET, C.POINTER(_INT)), shape=(1,))
    iters = np.ctypeslib.as_array(C.cast(head.info + _INFO_ITER_OFFSET, C.POINTER(_INT)), shape=(1,))
    return Workspace(lib, handle.value, x, y, status, iters, function_addresses(lib), (p_keep, a_keep, vecs))


def function_addresses(lib: C.CDLL) -> np.ndarray:
    """Addresses of the per-tick C functions, in the order compiled code indexes them
    (``control.compiled.TICK_FUNCTIONS``)."""
    return np.array([C.cast(getattr(lib, name), C.c_void_p).value for name in TICK_FUNCTIONS], np.int64)
