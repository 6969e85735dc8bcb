"""CasADi Functions called through a FunctionBuffer: numpy arrays in, numpy arrays out, the same numbers.

A Python call of a CasADi Function converts each argument with SWIG's overload resolution, ~40 us here
whatever its size, and builds a CasADi matrix for each result: more than most of the planner's functions
take to evaluate (a tilt-pour roll-out ~16 us compiled), six calls and four conversions a replan. A
``FunctionBuffer`` binds numpy arrays to the Function's inputs and outputs once; each call then copies the
arguments into them and runs the same evaluation (the same compiled C or the same SX virtual machine on the
same doubles), so every result is the Python call's bit for bit (tests/test_buffered.py). The buffer has its
own working memory: a solver's statistics are ``stats()`` here, not the Function's.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class BufferedFunction:
    """``fn`` with its dense inputs and outputs bound to numpy arrays; ``__call__`` takes every input, in order.

    A matrix input (n x m) is given as its n*m entries column by column (``np.ravel(x, order="F")``: CasADi
    stores by column), a scalar input as a number or a one-entry array; results come back as flat copies."""

    def __init__(self, fn: ca.Function) -> None:
        for kind, count, sparsity in (("input", fn.n_in(), fn.sparsity_in), ("output", fn.n_out(), fn.sparsity_out)):
            for i in range(count):
                if not sparsity(i).is_dense():
                    raise ValueError(f"{fn.name()}: {kind} {i} is sparse; BufferedFunction binds dense ones only")
        self.fn = fn
        self.inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buffer, self._eval = fn.buffer()
        for i, a in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self, *args: Any) -> list[np.ndarray]:
        """Evaluate at ``args`` (one per input: numpy arrays, lists or floats of each input's size). An error
        CasADi raises is raised here as by the Python call (RuntimeError: a solver with ``error_on_fail``);
        a nonzero return code alone is not (``ret``): the Python call returns the outputs then too (sqpmethod
        without ``error_on_fail`` returns 1 on a NaN in its Jacobian, and its last iterate)."""
        if len(args) != len(self.inputs):
            raise TypeError(f"{self.fn.name()} takes {len(self.inputs)} inputs, got {len(args)}")
        for slot, value in zip(self.inputs, args):
            slot[:] = value
        self._eval()
        return [a.copy() for a in self.outputs]

    def ret(self) -> int:
        """The last evaluation's return code (0: no error reported)."""
        return self._buffer.ret()

    def stats(self) -> dict:
        """The last evaluation's statistics (a solver's success, iterations, timings)."""
        return self._buffer.stats()
