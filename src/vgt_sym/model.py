"""The read-only VGT ``Model`` loaded from generated/, and :func:`load`.

A ``Model`` holds constants only (parameters, the compiled functions, the manifest), in the
spirit of Pinocchio's ``Model``; the buffers a call writes to live in a :class:`~vgt_sym.data.Data`
(``model.data()``, one per thread). Every method takes an optional ``data=``; without it the
call uses the model's default ``Data`` of the calling thread (:meth:`Model.default_data`), so
one ``Model`` serves several threads either way.

Every method takes NumPy arrays in SI units, one state ``(3,)`` or a batch ``(N, 3)``, and
returns ``(3,)``/``(3, 3)`` or ``(N, 3)``/``(N, 3, 3)``; ``mc`` returns the tuple ``(M, C)``,
``forward_dynamics_jacobian`` the tuple of its three blocks.
Batches run in compiled code, on several threads when they are large (:mod:`vgt_sym.parallel`:
the methods' ``threads=`` keyword, else the data's ``threads``, default ``$VGT_SYM_THREADS`` or
every core; results are bitwise those of ``threads=1``). Inputs are checked by
:mod:`vgt_sym.validate`: a wrong shape, or
anything but real numbers (complex, bool, strings, None, objects) is always refused with
:class:`~vgt_sym.errors.InvalidInputError`. Invalid states are, with ``on_invalid="raise"`` (the
default), refused with an error that says what is wrong:

* NaN or inf in an input: ``InvalidInputError`` naming the argument and the row;
* strokes that do not assemble -- a stroke that is not a positive length, or a triangle
  inequality that fails (:meth:`Model.assembles`): ``NotAssembledError`` naming the stroke or the
  triangle;
* a singular configuration (a triangle flat to float64 precision): ``NotAssembledError``;
* outputs that overflow float64 because velocities or forces are huge, or strokes too large to
  evaluate: ``InvalidInputError`` naming the argument.

With ``on_invalid="mask"`` none of these raise: the call returns one ``Masked(value, valid)``
whose ``value`` is what the call returns with "raise" (an array, or the tuple ``(M, C)`` of
``mc``) with NaN where ``valid`` is False; ``valid`` is (N,) bool for a batch and a bool for one
state. Any other ``on_invalid`` is refused.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Literal, NamedTuple

import casadi as ca
import numpy as np

from . import parallel
from .data import Data, data_for
from .errors import (
    GeneratedCodeError,
    InvalidInputError,
    NotAssembledError,
    OutOfStrokesError,
)
from .evaluate import BatchEvaluator, FunctionBuffer
from .validate import as_float, as_int, as_rows, check_on_invalid, frozen

OnInvalid = Literal["raise", "mask"]
STROKE_TOL = 1e-12  # m: IK round-off allowed at a stroke limit
_ADD_REDUCE = np.add.reduce
# Looked up once for the single-state fast path of Model._call.
_NDARRAY = np.ndarray
_F64 = np.dtype(np.float64)
_STATE = (3,)
_isfinite = math.isfinite
_UNITS = MappingProxyType({"q": "m", "qd": "m/s", "qdd": "m/s^2", "F": "N"})


class Masked(NamedTuple):
    """Result of a call with ``on_invalid="mask"``: ``value`` is what the call returns with
    ``"raise"`` (an array, or a tuple of arrays such as ``mc``'s ``(M, C)``), NaN where ``valid``
    is False; ``valid`` is (N,) bool for a batch, a bool for one state."""

    value: np.ndarray | tuple[np.ndarray, ...]
    valid: np.ndarray | np.bool_


# NamedTuple's generated __new__ lives in another namespace, where the string annotations of
# this module (``from __future__ import annotations``) cannot be resolved: give it the types.
Masked.__new__.__annotations__.update(value=np.ndarray | tuple, valid=np.ndarray | np.bool_)


@dataclass(frozen=True)
class Params:
    """Geometry and mass properties the generated code was made from (SI units, read-only)."""

    b: float
    d: float
    s_min: np.ndarray
    s_max: np.ndarray
    c: float
    bodies: MappingProxyType
    source: str
    sha256: str

    @property
    def s_mid(self) -> np.ndarray:
        """Middle of each stroke, q* of the paper's Eq. 19."""
        return frozen((self.s_min + self.s_max) / 2)

    def stroke_grid(self, n: int) -> np.ndarray:
        """(n^3, 3) strokes on a regular n x n x n grid of the stroke box, corners included
        (n >= 2 a whole number)."""
        n = as_int(n, "n", minimum=2)
        axes = [np.linspace(self.s_min[i], self.s_max[i], n) for i in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)




class Model:
    """The compiled VGT model. Build it with :func:`vgt_sym.load`; do not modify it."""

    FUNCTIONS = (
        "vgt_passive", "vgt_closure", "vgt_fk", "vgt_ik", "vgt_ik_mode", "vgt_loop_residual",
        "vgt_passive_rates", "vgt_passive_acc_bias", "vgt_jacobian", "vgt_jacobian_det",
        "vgt_mass_matrix", "vgt_bias", "vgt_mc", "vgt_forward_dynamics", "vgt_kinetic_energy",
        "vgt_inverse_dynamics", "vgt_task_acc_bias", "vgt_forward_dynamics_jac",
    )

    def __init__(self, generated_dir: Path, manifest: dict, functions: dict[str, ca.Function],
                 backend: str, symbolic: dict[str, ca.Function] | None = None,
                 parametric: Callable | None = None, library: Path | None = None,
                 driver: Path | None = None):
        """Built by :func:`vgt_sym.loader.load` from a checked manifest; ``symbolic``: the
        serialized functions it already deserialized and checked (else read on demand);
        ``parametric``: :func:`vgt_sym.parametric.with_params`, given by the loader (this
        module cannot import it: the parametric model is a subclass of this one);
        ``library``: the verified compiled library the functions were loaded from (None for
        the serialized backend), whose C entry points :mod:`vgt_sym.parallel` calls through
        the driver library ``driver`` (None: batches stay serial)."""
        g = manifest["geometry"]
        p = g["params"]
        params = Params(
            b=float(p["b"]),
            d=float(p["d"]),
            s_min=frozen(p["s_min"]),
            s_max=frozen(p["s_max"]),
            c=float(p["c"]),
            bodies=MappingProxyType({k: MappingProxyType(dict(v)) for k, v in p["bodies"].items()}),
            source=g["source"],
            sha256=g["sha256"],
        )
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "generated_dir", generated_dir)
        object.__setattr__(self, "manifest", MappingProxyType(manifest))
        object.__setattr__(self, "backend", backend)
        object.__setattr__(self, "_functions", MappingProxyType(functions))
        object.__setattr__(self, "_symbolic", MappingProxyType(dict(symbolic or {})))
        object.__setattr__(self, "_parametric", parametric)
        object.__setattr__(self, "_library", library)
        object.__setattr__(self, "_driver", driver)
        # The default Data of each thread (default_data); the only per-thread thing a Model keeps.
        object.__setattr__(self, "_local", threading.local())

    def __setattr__(self, name, value):
        raise AttributeError("a vgt_sym Model is read-only; load another one instead")

    def __repr__(self) -> str:
        p = self.params
        return (f"<vgt_sym.Model b={p.b} d={p.d} strokes={p.s_min.tolist()}..{p.s_max.tolist()} "
                f"backend={self.backend} from {self.generated_dir}>")

    # --- access to the generated functions ---------------------------------------------------
    def function(self, name: str) -> ca.Function:
        """The loaded (compiled, or serialized fallback) CasADi function ``name``: the fastest
        numerical evaluation. The compiled one is a CasADi external without derivative
        functions; to differentiate (``casadi.nlpsol``, ``jacobian``, ``jtimes``) use
        :meth:`casadi`."""
        try:
            return self._functions[name]
        except KeyError:
            raise KeyError(f"no generated function {name!r}; have {sorted(self._functions)}") \
                from None

    def casadi(self, name: str) -> ca.Function:
        """The CasADi function ``name`` for building NLPs and new graphs: its SX form (the
        serialized function, checked by the loader against the manifest's sha256), which
        CasADi differentiates to any order (exact Hessians for IPOPT), inlines into SX graphs
        (``nlpsol(..., {"expand": True})``) and code-generates with the user's own functions.
        It evaluates the same operations as the compiled C of :meth:`function`.

        Example (examples/python/min_force_nlp.py): the least force that gives the tool point
        the acceleration ``xdd_task`` (theta free)::

            qdd = casadi.SX.sym("qdd", 3)
            F = model.casadi("vgt_inverse_dynamics")(q, qd, qdd)
            xdd = model.casadi("vgt_jacobian")(q) @ qdd + model.casadi("vgt_task_acc_bias")(q, qd)
            solver = casadi.nlpsol("s", "ipopt", {"x": qdd, "f": casadi.sumsqr(F), "g": xdd[:2]})
            solver(x0=np.zeros(3), lbg=xdd_task, ubg=xdd_task)
        """
        return self.symbolic(name)

    def symbolic(self, name: str) -> ca.Function:
        """The serialized SX form of ``name``: the same as :meth:`casadi`."""
        f = self._symbolic.get(name)
        if f is None:  # not given by the loader (which gives all): read, not cached (read-only)
            entry = next((f for f in self.manifest["functions"] if f["name"] == name), None)
            if entry is None:
                raise KeyError(f"no generated function {name!r}")
            f = ca.Function.load(str(self.generated_dir / entry["serialized"]))
        return f

    def buffer(self, name: str) -> FunctionBuffer:
        """A new low-overhead single-state evaluator of ``name``, owned by the caller."""
        return self._new_buffer(name)

    def _new_buffer(self, name: str) -> FunctionBuffer:
        """The single-state buffer of ``name`` (Data.single, buffer)."""
        return FunctionBuffer(self.function(name))

    def _new_batch(self, name: str) -> BatchEvaluator:
        """The batch evaluator of ``name`` (Data.batch): through its generated C map if the
        model has one (``<name>_map``, ``map_chunk`` states a call), else CasADi's own map."""
        try:
            mapped = self.function(f"{name}_map")
        except KeyError:
            return BatchEvaluator(self.function(name))
        return BatchEvaluator(self.function(name), mapped, int(self.manifest.get("map_chunk", 0)))

    # --- the parametric family (vgt_sym.parametric) ------------------------------------------
    def with_params(self, **changes: float):
        """A read-only model over the generated parametric family ``vgt_p_*`` with the
        parameters of this model changed by ``changes`` (names of ``vgt_params``: b, d,
        s1_min .. s3_max, c, m2, I2, rho_c2 .. m8, I8, rho_c8; SI units), without regeneration:
        a :class:`vgt_sym.parametric.ParametricModel` with the same methods for the functions
        of the family. Refuses an unknown name (listing the allowed ones) and parameters that
        break a rule of the geometry file (naming it), such as a stroke box in which the
        mechanism assembles nowhere."""
        if self._parametric is None:
            raise GeneratedCodeError("this Model was built without the parametric family; "
                                     "load it with vgt_sym.load()")
        return self._parametric(self, changes)

    # --- per-thread data (vgt_sym.data) ------------------------------------------------------
    def data(self, threads: int | None = None) -> Data:
        """A new :class:`~vgt_sym.data.Data` for this model: the buffers, evaluators, solvers
        and library handles one thread needs. Not thread-safe: one per thread; pass it as
        ``data=`` to any entry point. ``threads``: how many threads its batched calls use
        (:mod:`vgt_sym.parallel`; None: ``$VGT_SYM_THREADS``, else every core)."""
        return Data(self, threads)

    def default_data(self) -> Data:
        """The default :class:`~vgt_sym.data.Data` of the calling thread, made on first use:
        what every entry point uses without ``data=`` (one per model and thread, never
        shared)."""
        local = self._local
        try:
            return local.data
        except AttributeError:
            data = Data(self)
            local.data = data
            local.fast = data._fast  # the fast path of _call reads it in one lookup, as before
            return data

    def _threaded_spec(self, name: str) -> tuple[str, ca.Function, tuple[np.ndarray, ...]]:
        """What :mod:`vgt_sym.parallel` calls for the method function ``name``: the C symbol in
        the compiled library, the scalar function (its shapes) and the values of its last
        inputs that are the same for every row (none here; p for the parametric family)."""
        return name, self.function(name), ()

    def _eval(self, name: str, *rows: np.ndarray, single: bool,
              data: Data | None = None, threads: int | None = None) -> list[np.ndarray]:
        """Outputs of ``name`` at the (N, n) ``rows``: (N, ...) arrays (N = 1 if ``single``),
        evaluated in ``data``'s buffers (default: this thread's default data), a batch on
        ``threads`` threads (a checked count; None: the data's)."""
        return self._eval_flagged(name, rows, single, data, threads, flags=False)[0]

    def _eval_flagged(self, name: str, rows, single: bool, data: Data | None,
                      threads: int | None, flags: bool = True
                      ) -> tuple[list[np.ndarray], np.ndarray | None]:
        """:meth:`_eval`, and the (N,) rows with a non-finite input or output when the batch
        ran threaded (None otherwise: :meth:`_bad_rows` finds them)."""
        d = data_for(self, data)
        if single:
            buf = d.single(name)
            for dst, src in zip(buf.inputs, rows):
                dst[:] = src[0]
            buf()
            return [o.copy()[None] for o in buf.outputs], None
        return parallel.evaluate(d, name, list(rows), threads, flags)

    # --- validity ------------------------------------------------------------------------------
    def closure(self, q, *, data: Data | None = None,
                threads: int | None = None) -> np.ndarray:
        """(cos beta, cos(alpha - beta)) of each state by the law of cosines (Eqs. 1-4 solved).

        These are the raw formulas: they are evaluated for any finite q, also for strokes that are
        not lengths (<= 0). Use :meth:`assembles` to ask whether q assembles."""
        a, single = as_rows(q, 3, "q")
        if threads is not None:
            threads = parallel.check_threads(threads)
        out = self._eval("vgt_closure", a, single=single, data=data, threads=threads)[0]
        return out[0] if single else out

    def assembles(self, q, *, data: Data | None = None) -> np.ndarray:
        """True where both triangles of the mechanism close, non-degenerate: the strict triangle
        inequalities ``|s3 - s2| < 2b < s2 + s3`` of (A0, B0, B11) and ``|s3 - s1| < 2d < s1 + s3``
        of (A0, B11, A11).

        In this form they hold only for positive strokes (a stroke is a length), and they are
        evaluated without squares, so they neither overflow nor cancel for large strokes. (The
        cosines of :meth:`closure` are unchanged or change sign when strokes are negated, so
        ``|cos| < 1`` alone would accept a mirrored mechanism with negative lengths.) Every
        method that takes strokes refuses, or masks, exactly the rows for which this is False.
        Rows holding NaN or inf are False; shapes and dtypes are checked as everywhere.
        (NumPy only: ``data``, if given, is only checked to belong to this model.)
        """
        if data is not None:
            data_for(self, data)
        a, single = as_rows(q, 3, "q", finite=False)
        ok = self._closes(a)
        return ok[0] if single else ok

    def _closes(self, a: np.ndarray) -> np.ndarray:
        """(N,) the triangle inequalities of :meth:`assembles` for the (N, 3) strokes ``a``, in
        the same floating-point operations as the single-state fast path of :meth:`_call`."""
        b2, d2 = 2 * self.params.b, 2 * self.params.d
        s1, s2, s3 = a[:, 0], a[:, 1], a[:, 2]
        with np.errstate(invalid="ignore", over="ignore"):  # inf - inf: NaN, which is False
            return ((np.abs(s3 - s2) < b2) & (b2 < s2 + s3)
                    & (np.abs(s3 - s1) < d2) & (d2 < s1 + s3))

    def in_strokes(self, q, tol: float = STROKE_TOL, *, data: Data | None = None) -> np.ndarray:
        """True where every stroke lies in [s_min, s_max] (within ``tol`` >= 0 metres); rows
        holding NaN are False. (NumPy only: ``data`` is only checked.)"""
        if data is not None:
            data_for(self, data)
        a, single = as_rows(q, 3, "q", finite=False)
        tol = as_float(tol, "tol", nonnegative=True)
        ok = ((a >= self.params.s_min - tol) & (a <= self.params.s_max + tol)).all(axis=1)
        return ok[0] if single else ok

    def _not_assembled(self, what: str, q_row: np.ndarray, where: str,
                       data: Data | None = None) -> NotAssembledError:
        """The error for strokes ``q_row`` that fail :meth:`assembles`: the strokes that are
        not positive lengths, else the triangle inequalities that fail, with their values."""
        p = self.params
        head = f"{what}: q = {q_row.tolist()} m does not assemble"
        s1, s2, s3 = (float(s) for s in q_row)
        neg = [f"s{i + 1} = {s} m" for i, s in enumerate((s1, s2, s3)) if not s > 0]
        if neg:
            what_is = "is not a positive length" if len(neg) == 1 else "are not positive lengths"
            return NotAssembledError(f"{head}: {', '.join(neg)} {what_is} (a stroke is a "
                                     f"length > 0){where}")
        with np.errstate(invalid="ignore", over="ignore"):
            cb, cab = self._eval("vgt_closure", q_row[None, :], single=True, data=data)[0][0]
        parts = []
        if not abs(s3 - s2) < 2 * p.b < s2 + s3:
            parts.append(f"triangle (A0, B0, B11) needs |s3 - s2| < 2b < s2 + s3, but "
                         f"|s3 - s2| = {abs(s3 - s2):.6g} m, 2b = {2 * p.b} m, "
                         f"s2 + s3 = {s2 + s3:.6g} m (cos beta = {cb:.6g})")
        if not abs(s3 - s1) < 2 * p.d < s1 + s3:
            parts.append(f"triangle (A0, B11, A11) needs |s3 - s1| < 2d < s1 + s3, but "
                         f"|s3 - s1| = {abs(s3 - s1):.6g} m, 2d = {2 * p.d} m, "
                         f"s1 + s3 = {s1 + s3:.6g} m (cos(alpha - beta) = {cab:.6g})")
        return NotAssembledError(f"{head}: {'; '.join(parts)}{where}")

    def _row_error(self, name: str, what: str, rows: list[np.ndarray], names: list[str],
                   row: int, where: str, data: Data | None = None) -> Exception:
        """Why row ``row`` of a call of ``name`` is invalid (its inputs are finite): strokes
        that do not assemble, strokes too large for float64, velocities/forces that overflow
        the outputs, or a singular configuration."""
        q_row = rows[0][row]
        if not self._closes(q_row[None, :])[0]:
            return self._not_assembled(what, q_row, where, data)
        with np.errstate(invalid="ignore", over="ignore"):
            cos = self._eval("vgt_closure", q_row[None, :], single=True, data=data)[0][0]
        if not np.isfinite(cos).all():
            return InvalidInputError(
                f"{what}: q = {q_row.tolist()} m: the triangles close, but strokes this large "
                f"overflow float64 in the law of cosines (cos beta = {cos[0]:.6g}, "
                f"cos(alpha - beta) = {cos[1]:.6g}); pass strokes in metres, of the order of "
                f"the stroke box{where}")

        def finite_with(keep: set[int]) -> bool:
            args = [r[row][None, :] if k == 0 or k in keep else np.zeros((1, r.shape[1]))
                    for k, r in enumerate(rows)]
            return all(np.isfinite(o).all()
                       for o in self._eval(name, *args, single=True, data=data))

        if len(rows) > 1 and finite_with(set()):
            # Finite at q with zero velocities/forces: their size makes the outputs overflow.
            culprits = [k for k in range(1, len(rows)) if not finite_with({k})] or \
                list(range(1, len(rows)))
            given = ", ".join(f"{names[k]} = {rows[k][row].tolist()} {_UNITS.get(names[k], '')}"
                              for k in culprits)
            return InvalidInputError(
                f"{what}: the outputs overflow float64 at {given} (q = {q_row.tolist()} m "
                f"assembles): velocities and forces this large are outside any physical range "
                f"of the model{where}")
        return NotAssembledError(
            f"{what}: q = {q_row.tolist()} m is a singular configuration: both triangles close, "
            f"but one is flat to float64 precision (cos beta = {float(cos[0])!r}, "
            f"cos(alpha - beta) = {float(cos[1])!r}; beta = gamma or alpha = theta) and the "
            f"outputs are not finite{where}")

    def _bad_rows(self, rows: list[np.ndarray], outs: list[np.ndarray]) -> np.ndarray:
        """(N,) True where the strokes do not assemble (or are NaN), another input is not
        finite, or an output is not finite."""
        bad = ~self._closes(rows[0])
        for r in rows[1:]:
            bad |= ~np.isfinite(r).all(axis=1)
        # A row sum is NaN/inf when the row holds one, and several times cheaper than isfinite
        # on every element; the rows whose sum is not finite are then checked exactly (a sum of
        # finite huge values can overflow).
        with np.errstate(over="ignore", invalid="ignore"):
            total = sum(_ADD_REDUCE(o, axis=tuple(range(1, o.ndim))) if o.ndim > 1 else o
                        for o in outs)
        suspect = np.flatnonzero(~np.isfinite(total))
        if suspect.size:
            exact = np.zeros(suspect.size, dtype=bool)
            for o in outs:
                exact |= ~np.isfinite(o[suspect].reshape(suspect.size, -1)).all(axis=1)
            bad[suspect[exact]] = True
        return bad

    def _call(self, name: str, args: list[tuple], on_invalid: OnInvalid, what: str,
              data: Data | None = None, threads: int | None = None):
        """``name`` at ``args`` = [(array, argname), ...] (strokes q first), as documented in
        the module docstring: one state or a batch, ``on_invalid`` "raise" or "mask", in
        ``data``'s buffers (default: this thread's default data), a batch on ``threads``
        threads (None: the data's; :mod:`vgt_sym.parallel`)."""
        if threads is not None:  # checked on every call, also where one state ignores it
            threads = parallel.check_threads(threads)
        if on_invalid == "raise":
            # Single-state fast path (a few microseconds) for float64 arrays of shape (3,): the
            # dtype and shape are checked exactly, the strokes by the triangle inequalities of
            # Model.assembles, and a NaN in another input or an overflow shows up as a
            # non-finite output; anything else takes the general path below, which says what is
            # wrong.
            # The entry is found in one lookup chain: the default data's (self._local.fast,
            # as before Data existed) or the given data's; anything else (first use, a Data of
            # another model, not a Data) goes through data_for, which makes or refuses it.
            try:
                if data is None:
                    inputs, buf, flats, read, b2, d2 = self._local.fast[name]
                elif data._model is self:
                    inputs, buf, flats, read, b2, d2 = data._fast[name]
                else:
                    raise KeyError(name)
            except (AttributeError, KeyError):
                inputs, buf, flats, read, b2, d2 = data_for(self, data).fast_entry(name)
            for dst, (arg, _) in zip(inputs, args):
                if type(arg) is not _NDARRAY or arg.dtype is not _F64 or arg.shape != _STATE:
                    break
                dst[:] = arg
            else:
                s1, s2, s3 = inputs[0].tolist()
                # Model.assembles, in Python floats (NaN fails every comparison).
                if abs(s3 - s2) < b2 < s2 + s3 and abs(s3 - s1) < d2 < s1 + s3:
                    buf()
                    total = 0.0
                    for f in flats:
                        total += sum(f.tolist())
                    if _isfinite(total):
                        return read()
        check_on_invalid(on_invalid)
        mask = on_invalid == "mask"
        rows, names, single = [], [], None
        for arg, argname in args:
            a, s = as_rows(arg, 3, argname, finite=not mask)
            if rows and a.shape[0] != rows[0].shape[0]:
                raise InvalidInputError(f"{what}: {argname} has {a.shape[0]} row(s), but q has "
                                        f"{rows[0].shape[0]}; pass one row per state")
            single = s if single is None else single
            rows.append(a)
            names.append(argname)
        outs, flagged = self._eval_flagged(name, rows, single, data, threads)
        if flagged is None:
            bad = self._bad_rows(rows, outs)
        else:  # the threads flagged non-finite inputs and outputs: what _bad_rows finds
            bad = flagged
            bad |= ~self._closes(rows[0])
        if bad.any():
            if not mask:
                row = int(np.flatnonzero(bad)[0])
                where = "" if single else f" (row {row} of {len(bad)}; {int(bad.sum())} bad rows)"
                raise self._row_error(name, what, rows, names, row, where, data)
            for o in outs:
                o[bad] = np.nan
        res = tuple(self._squeeze_scalar(o, single) for o in outs)
        value = res[0] if len(res) == 1 else res
        if mask:
            valid = ~bad
            return Masked(value, valid[0] if single else valid)
        return value

    @staticmethod
    def _squeeze_scalar(o: np.ndarray, single: bool):
        """An (N, ...) output as returned: one state drops N; 1x1 outputs are a float per state,
        () or (N,)."""
        if o.ndim == 2 and o.shape[1] == 1:
            o = o[:, 0]
        return o[0] if single else o

    # --- kinematics (paper section 2.1) ---------------------------------------------------------
    def passive(self, q, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                threads: int | None = None):
        """Passive angles (alpha, beta, gamma, theta) [rad] from strokes q (Eqs. 1-4)."""
        return self._call("vgt_passive", [(q, "q")], on_invalid, "passive", data, threads)

    def fk(self, q, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
           threads: int | None = None):
        """Tool pose (x, y, theta) [m, m, rad] from strokes q (Eqs. 5-6)."""
        return self._call("vgt_fk", [(q, "q")], on_invalid, "fk", data, threads)

    def ik(self, pose, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
           threads: int | None = None):
        """Strokes q [m] from the pose (x, y, theta), in the assembly mode (docs/conventions.md).

        Raises :class:`NotAssembledError` for a pose of the other assembly mode and
        :class:`OutOfStrokesError` for one that needs a stroke outside its limits (also one
        so far away that the strokes overflow float64). With ``on_invalid="mask"`` those poses,
        and rows holding NaN or inf, are masked instead.
        """
        check_on_invalid(on_invalid)
        mask = on_invalid == "mask"
        a, single = as_rows(pose, 3, "pose", finite=not mask)
        if threads is not None:
            threads = parallel.check_threads(threads)
        q2 = self._eval("vgt_ik", a, single=single, data=data, threads=threads)[0]
        s2 = self._eval("vgt_ik_mode", a, single=single, data=data, threads=threads)[0]
        mode_ok = (s2 > 0).all(axis=1)  # NaN (a NaN pose) is not > 0
        q_finite = np.isfinite(q2).all(axis=1)
        lo = q2 < self.params.s_min - STROKE_TOL
        hi = q2 > self.params.s_max + STROKE_TOL
        stroke_ok = ~(lo | hi).any(axis=1) & q_finite
        valid = mode_ok & stroke_ok
        if mask:
            q2[~valid] = np.nan
            return Masked(q2[0], valid[0]) if single else Masked(q2, valid)
        if not valid.all():
            row = int(np.flatnonzero(~valid)[0])
            where = "" if single else f" (row {row} of {len(valid)}; {int((~valid).sum())} bad)"
            if not q_finite[row]:
                raise OutOfStrokesError(
                    f"pose {a[row].tolist()} is so far from the base that the strokes it needs "
                    f"overflow float64 (q = {q2[row].tolist()} m), far outside the stroke box "
                    f"{self.params.s_min.tolist()}..{self.params.s_max.tolist()} m{where}"
                )
            if not mode_ok[row]:
                raise NotAssembledError(
                    f"pose {a[row].tolist()} is outside conventions.md's assembly mode (needs B11 "
                    f"above the base and A11 left of the diagonal A0-B11){where}"
                )
            i = int(np.flatnonzero(lo[row] | hi[row])[0])
            raise OutOfStrokesError(
                f"pose {a[row].tolist()} needs s{i + 1} = {q2[row, i]:.6g} m, outside "
                f"[{self.params.s_min[i]}, {self.params.s_max[i]}] m{where}"
            )
        return q2[0] if single else q2

    def loop_residual(self, q, phi, *, data: Data | None = None,
                      threads: int | None = None) -> np.ndarray:
        """Residuals of the loop closures, Eqs. 1-4, at strokes q and passive angles phi (any
        finite values: a residual is defined everywhere)."""
        a, single = as_rows(q, 3, "q")
        b, _ = as_rows(phi, 4, "phi", rows=a.shape[0])
        if threads is not None:
            threads = parallel.check_threads(threads)
        out = self._eval("vgt_loop_residual", a, b, single=single, data=data, threads=threads)[0]
        return out[0] if single else out

    def passive_rates(self, q, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                      threads: int | None = None):
        """d(alpha, beta, gamma, theta)/dq (4x3), the paper's Appendix 1."""
        return self._call("vgt_passive_rates", [(q, "q")], on_invalid, "passive_rates", data,
                          threads)

    def jacobian(self, q, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                 threads: int | None = None):
        """Task Jacobian d(x, y, theta)/dq (3x3), Eq. 13."""
        return self._call("vgt_jacobian", [(q, "q")], on_invalid, "jacobian", data, threads)

    def jacobian_det(self, q, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                     threads: int | None = None):
        """det J, Eq. 14 (the derived form, not the paper's printed one: see check-derivation)."""
        return self._call("vgt_jacobian_det", [(q, "q")], on_invalid, "jacobian_det", data,
                          threads)

    # --- dynamics (paper section 2.2) ------------------------------------------------------------
    def mass_matrix(self, q, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                    threads: int | None = None):
        """Inertia matrix M(q) (3x3) of Eq. 18."""
        return self._call("vgt_mass_matrix", [(q, "q")], on_invalid, "mass_matrix", data, threads)

    def bias(self, q, qd, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
             threads: int | None = None):
        """C(q, qdot) of Eq. 18: velocity-product forces plus viscous friction c qdot [N]."""
        return self._call("vgt_bias", [(q, "q"), (qd, "qd")], on_invalid, "bias", data, threads)

    def mc(self, q, qd, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
           threads: int | None = None):
        """The tuple (M(q), C(q, qdot)) of Eq. 18 in one compiled call (masked: one ``Masked``
        whose value is that tuple)."""
        return self._call("vgt_mc", [(q, "q"), (qd, "qd")], on_invalid, "mc", data, threads)

    def passive_acc_bias(self, q, qd, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                         threads: int | None = None):
        """Passive angular accelerations at qddot = 0 [rad/s^2]."""
        return self._call("vgt_passive_acc_bias", [(q, "q"), (qd, "qd")], on_invalid,
                          "passive_acc_bias", data, threads)

    def forward_dynamics(self, q, qd, F, on_invalid: OnInvalid = "raise",
                         *, data: Data | None = None, threads: int | None = None):
        """qddot = M^-1 (F - C) for the plant M qddot + C = F (add F_d to F yourself)."""
        return self._call("vgt_forward_dynamics", [(q, "q"), (qd, "qd"), (F, "F")], on_invalid,
                          "forward_dynamics", data, threads)

    def kinetic_energy(self, q, qd, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                       threads: int | None = None):
        """Kinetic energy 0.5 qdot^T M qdot [J]."""
        return self._call("vgt_kinetic_energy", [(q, "q"), (qd, "qd")], on_invalid,
                          "kinetic_energy", data, threads)

    def inverse_dynamics(self, q, qd, qdd, on_invalid: OnInvalid = "raise",
                         *, data: Data | None = None, threads: int | None = None):
        """Actuator forces F = M(q) qddot + C(q, qdot) [N] (Eq. 18 solved for F; C includes
        the viscous friction c qdot) that give the accelerations ``qdd`` [m/s^2] at strokes
        ``q`` [m] and rates ``qd`` [m/s]; the inverse of :meth:`forward_dynamics`."""
        return self._call("vgt_inverse_dynamics", [(q, "q"), (qd, "qd"), (qdd, "qdd")],
                          on_invalid, "inverse_dynamics", data, threads)

    def task_acc_bias(self, q, qd, on_invalid: OnInvalid = "raise", *, data: Data | None = None,
                      threads: int | None = None):
        """Task-space acceleration bias Jdot qdot = d/dt(J(q)) qdot of the pose (x, y, theta)
        [m/s^2, m/s^2, rad/s^2] at strokes ``q`` [m] and rates ``qd`` [m/s]: the task
        acceleration is ``J qddot + Jdot qdot`` (Eq. 13 differentiated in time), so
        ``qddot = J^-1 (xddot - Jdot qdot)`` realises a task acceleration ``xddot``."""
        return self._call("vgt_task_acc_bias", [(q, "q"), (qd, "qd")], on_invalid,
                          "task_acc_bias", data, threads)

    def forward_dynamics_jacobian(self, q, qd, F, on_invalid: OnInvalid = "raise",
                                  *, data: Data | None = None, threads: int | None = None):
        """The linearisation of :meth:`forward_dynamics` (qddot = M^-1 (F - C), Eq. 18) at
        (q [m], qdot [m/s], F [N]), for MPC: the tuple ``(dqdd_dq [1/s^2], dqdd_dqd [1/s],
        dqdd_dF [1/kg])``, each (3, 3) (or (N, 3, 3)) with row i for qddot_i and column j for
        the j-th stroke, rate or force; ``dqdd_dF`` is M^-1. Exact derivatives (CasADi's
        algorithmic differentiation of the generated forward dynamics)."""
        return self._call("vgt_forward_dynamics_jac", [(q, "q"), (qd, "qd"), (F, "F")],
                          on_invalid, "forward_dynamics_jacobian", data, threads)
