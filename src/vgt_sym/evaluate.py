"""Calling CasADi functions from NumPy with little overhead: single states and batches.

Two mechanisms, both built on ``casadi.Function.buffer()`` (arguments and results bound once to
NumPy memory, so a call costs a fraction of a microsecond instead of the tens of microseconds of
DM conversion):

* :class:`FunctionBuffer`: one state; the caller writes the input arrays in place and calls it.
  This is the documented path for users' own control loops.
* :class:`BatchEvaluator`: ``(N, n)`` rows through ``Function.map`` in fixed chunks, so batches
  of any length run in compiled code without building a new mapped function per ``N``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

CHUNK = 2048


def _out_shape(sp: ca.Sparsity) -> tuple[int, ...]:
    r, c = sp.size1(), sp.size2()
    return (r,) if c == 1 else (r, c)


def _check_map(f: ca.Function, mapped: ca.Function, chunk: int) -> None:
    """``mapped`` must evaluate ``f`` on exactly ``chunk`` states per call: the chunking below
    trusts it, and a wrong chunk would return other states' values without any error."""
    ok = mapped.n_in() == f.n_in() and mapped.n_out() == f.n_out()
    for n, a, b in ((f.n_in(), f.sparsity_in, mapped.sparsity_in),
                    (f.n_out(), f.sparsity_out, mapped.sparsity_out)):
        for i in range(n if ok else 0):
            ok = ok and b(i).size1() == a(i).size1() and b(i).size2() == a(i).size2() * chunk
    if not ok:
        raise ValueError(f"{mapped.name()} is not a map of {f.name()} over {chunk} states: "
                         f"{mapped} vs {f}")


class FunctionBuffer:
    """Low-overhead single-state evaluator of one function (not thread-safe: one per thread).

    ``inputs`` and ``outputs`` are NumPy arrays bound to the function's memory: write inputs in
    place (``buf.inputs[0][:] = q``), call ``buf()``, read outputs (matrices are
    Fortran-ordered views, indexed as usual). Outputs are overwritten by the next call.

    Example (the M + C hot path, about 1 microsecond a call)::

        mc = model.buffer("vgt_mc")
        q, qd = mc.inputs
        M, C = mc.outputs
        q[:] = ...; qd[:] = ...; mc()
    """

    def __init__(self, f: ca.Function):
        self.function = f
        self._buf, self._trigger = f.buffer()
        self.inputs = [np.zeros(_out_shape(f.sparsity_in(i)), order="F") for i in range(f.n_in())]
        self.outputs = [
            np.zeros(_out_shape(f.sparsity_out(i)), order="F") for i in range(f.n_out())
        ]
        for i, a in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(a.reshape(-1, order="F")))
        for i, a in enumerate(self.outputs):
            self._buf.set_res(i, memoryview(a.reshape(-1, order="F")))

    def __call__(self) -> None:
        self._trigger()


class BatchEvaluator:
    """Evaluate a function with vector inputs over ``N`` rows in compiled code.

    Inputs are ``(N, n_i)`` C-ordered float arrays (which is exactly the memory layout of the
    mapped function's ``n_i x N`` column-major argument, so chunks are passed without copying).
    Outputs are ``(N, r)`` for vectors and ``(N, r, c)`` for matrices.
    """

    def __init__(self, f: ca.Function, mapped: ca.Function | None = None, chunk: int = CHUNK,
                 fixed: tuple[np.ndarray, ...] = ()):
        """``mapped``: a generated C map of ``f`` over ``chunk`` states, if there is one.
        ``fixed``: the values of ``f``'s last ``len(fixed)`` inputs, the same for every row
        (the parameter vector of the parametric family): bound once, repeated over the chunk,
        and not passed to a call."""
        self.function = f
        self.chunk = chunk
        if mapped is not None:
            _check_map(f, mapped, chunk)
        self._mapped = mapped if mapped is not None else f.map(chunk)
        self._buf, self._trigger = self._mapped.buffer()
        n_var = f.n_in() - len(fixed)
        # Kept by the evaluator: the mapped function reads this memory at every call.
        self._fixed = [np.ascontiguousarray(np.tile(np.asarray(v, dtype=float).reshape(1, -1),
                                                    (chunk, 1))) for v in fixed]
        for j, a in enumerate(self._fixed):
            self._buf.set_arg(n_var + j, memoryview(a.reshape(-1)))
        self._in_rows = [f.sparsity_in(i).size1() for i in range(n_var)]
        self._out_shapes = [_out_shape(f.sparsity_out(i)) for i in range(f.n_out())]
        self._pad_in = [np.zeros((chunk, n)) for n in self._in_rows]
        self._pad_out = [np.zeros((chunk, *s[::-1])) for s in self._out_shapes]

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        # CasADi reads the memory as is: it must be C-ordered float64 (no copy if it already is).
        args = [np.ascontiguousarray(a, dtype=float) for a in args]
        n = args[0].shape[0]
        # Stored transposed per row (column-major r x c == row-major c x r), fixed at the end.
        outs = [np.empty((n, *s[::-1])) for s in self._out_shapes]
        k = self.chunk
        full = n - n % k
        for start in range(0, full, k):
            for i, a in enumerate(args):
                self._buf.set_arg(i, memoryview(a[start : start + k].reshape(-1)))
            for i, o in enumerate(outs):
                self._buf.set_res(i, memoryview(o[start : start + k].reshape(-1)))
            self._trigger()
        if full < n:
            rest = n - full
            for i, a in enumerate(args):
                pad = self._pad_in[i]
                pad[:rest] = a[full:]
                pad[rest:] = a[n - 1]  # a valid row, so the padding computes nothing odd
                self._buf.set_arg(i, memoryview(pad.reshape(-1)))
            for i, o in enumerate(self._pad_out):
                self._buf.set_res(i, memoryview(o.reshape(-1)))
            self._trigger()
            for o, p in zip(outs, self._pad_out):
                o[full:] = p[:rest]
        return [o if o.ndim == 2 else o.transpose(0, 2, 1) for o in outs]
