"""The read-only VGT ``Model`` loaded from generated/, and :func:`load`.

A ``Model`` holds constants only (parameters, the compiled functions, the manifest), in the
spirit of Pinocchio's ``Model``; the buffers a call needs live in per-thread workspaces that the
methods create on first use, so one ``Model`` serves several threads.

Every method takes NumPy arrays in SI units, one state ``(3,)`` or a batch ``(N, 3)``, and
returns ``(3,)``/``(3, 3)`` or ``(N, 3)``/``(N, 3, 3)``. Batches run in compiled code.
Invalid inputs raise (see :mod:`vgt_sym.errors`); with ``on_invalid="mask"`` batched calls
instead return ``Masked(value, valid)`` with NaN rows where ``valid`` is False.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Literal, NamedTuple

import casadi as ca
import numpy as np

from .errors import (
    InvalidInputError,
    NotAssembledError,
    OutOfStrokesError,
)
from .evaluate import BatchEvaluator, FunctionBuffer

OnInvalid = Literal["raise", "mask"]
STROKE_TOL = 1e-12  # m: IK round-off allowed at a stroke limit
_ADD_REDUCE = np.add.reduce


class Masked(NamedTuple):
    """Result of a batched call with ``on_invalid="mask"``: NaN rows where ``valid`` is False."""

    value: np.ndarray
    valid: np.ndarray


def _frozen(a) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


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
        return _frozen((self.s_min + self.s_max) / 2)

    def stroke_grid(self, n: int) -> np.ndarray:
        """(n^3, 3) strokes on a regular n x n x n grid of the stroke box, corners included."""
        axes = [np.linspace(self.s_min[i], self.s_max[i], n) for i in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _as_rows(x, n: int, name: str, check_finite: bool = True) -> tuple[np.ndarray, bool]:
    """(N, n) C-ordered float64 array of x (no copy if x is one) and whether x was one state.

    ``check_finite=False`` where a NaN input is caught anyway as a non-finite output."""
    try:
        a = np.ascontiguousarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a numeric array of shape ({n},) or (N, {n})") \
            from exc
    single = a.ndim == 1
    if single:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != n:
        raise InvalidInputError(
            f"{name} has shape {np.shape(x)}; expected ({n},) or (N, {n}) in SI units"
        )
    if not check_finite:
        return a, single
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise InvalidInputError(
            f"{name} holds NaN or inf in {len(rows)} row(s), first at row {rows[0]}: {a[rows[0]]}"
        )
    return a, single


class Model:
    """The compiled VGT model. Build it with :func:`vgt_sym.load`; do not modify it."""

    FUNCTIONS = (
        "vgt_passive", "vgt_closure", "vgt_fk", "vgt_ik", "vgt_ik_mode", "vgt_loop_residual",
        "vgt_passive_rates", "vgt_passive_acc_bias", "vgt_jacobian", "vgt_jacobian_det",
        "vgt_mass_matrix", "vgt_bias", "vgt_mc", "vgt_forward_dynamics", "vgt_kinetic_energy",
    )

    def __init__(self, generated_dir: Path, manifest: dict, functions: dict[str, ca.Function],
                 backend: str, symbolic: dict[str, ca.Function] | None = None):
        """Built by :func:`vgt_sym.loader.load` from a checked manifest; ``symbolic``: the
        serialized functions it already deserialized and checked (else read on demand)."""
        g = manifest["geometry"]
        p = g["params"]
        params = Params(
            b=float(p["b"]),
            d=float(p["d"]),
            s_min=_frozen(p["s_min"]),
            s_max=_frozen(p["s_max"]),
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
        object.__setattr__(self, "_symbolic", dict(symbolic or {}))
        object.__setattr__(self, "_local", threading.local())

    def __setattr__(self, name, value):
        raise AttributeError("a vgt_sym Model is read-only; load another one instead")

    def __repr__(self) -> str:
        p = self.params
        return (f"<vgt_sym.Model b={p.b} d={p.d} strokes={p.s_min.tolist()}..{p.s_max.tolist()} "
                f"backend={self.backend} from {self.generated_dir}>")

    # --- access to the generated functions ---------------------------------------------------
    def function(self, name: str) -> ca.Function:
        """The loaded (compiled, or serialized fallback) CasADi function ``name``."""
        try:
            return self._functions[name]
        except KeyError:
            raise KeyError(f"no generated function {name!r}; have {sorted(self._functions)}") \
                from None

    def symbolic(self, name: str) -> ca.Function:
        """The serialized SX form of ``name``: differentiable, for building NLPs and new graphs."""
        if name not in self._symbolic:
            entry = next((f for f in self.manifest["functions"] if f["name"] == name), None)
            if entry is None:
                raise KeyError(f"no generated function {name!r}")
            self._symbolic[name] = ca.Function.load(str(self.generated_dir / entry["serialized"]))
        return self._symbolic[name]

    def buffer(self, name: str) -> FunctionBuffer:
        """A new low-overhead single-state evaluator of ``name``, owned by the caller."""
        return FunctionBuffer(self.function(name))

    def _batch(self, name: str) -> BatchEvaluator:
        cache = self._local.__dict__.setdefault("batch", {})
        if name not in cache:
            mapped = self._functions.get(f"{name}_map")
            chunk = int(self.manifest.get("map_chunk", 0)) if mapped is not None else 0
            cache[name] = (BatchEvaluator(self.function(name), mapped, chunk) if mapped
                           else BatchEvaluator(self.function(name)))
        return cache[name]

    def _single(self, name: str) -> FunctionBuffer:
        cache = self._local.__dict__.setdefault("single", {})
        if name not in cache:
            cache[name] = FunctionBuffer(self.function(name))
        return cache[name]

    def _eval(self, name: str, *rows: np.ndarray, single: bool) -> list[np.ndarray]:
        if single:
            buf = self._single(name)
            for dst, src in zip(buf.inputs, rows):
                dst[:] = src[0]
            buf()
            return [o.copy()[None] for o in buf.outputs]
        return self._batch(name)(*rows)

    # --- validity ------------------------------------------------------------------------------
    def closure(self, q) -> np.ndarray:
        """(cos beta, cos(alpha - beta)) of each state; it assembles where both are in (-1, 1)."""
        a, single = _as_rows(q, 3, "q")
        out = self._eval("vgt_closure", a, single=single)[0]
        return out[0] if single else out

    def assembles(self, q) -> np.ndarray:
        """True where both triangles of the mechanism close (non-degenerate)."""
        cos = np.atleast_2d(self.closure(q))
        ok = (np.abs(cos) < 1.0).all(axis=1)
        return ok[0] if np.ndim(q) == 1 else ok

    def in_strokes(self, q, tol: float = STROKE_TOL) -> np.ndarray:
        """True where every stroke lies in [s_min, s_max] (within ``tol`` metres)."""
        a = np.atleast_2d(np.asarray(q, dtype=float))
        ok = ((a >= self.params.s_min - tol) & (a <= self.params.s_max + tol)).all(axis=1)
        return ok[0] if np.ndim(q) == 1 else ok

    def _not_assembled_message(self, q_row: np.ndarray) -> str:
        cb, cab = self._eval("vgt_closure", q_row[None, :], single=True)[0][0]
        p = self.params
        parts = []
        if not abs(cb) < 1:
            parts.append(f"triangle (A0, B0, B11) needs |s3 - s2| < 2b = {2 * p.b} < s2 + s3 "
                         f"(cos beta = {cb:.6g})")
        if not abs(cab) < 1:
            parts.append(f"triangle (A0, B11, A11) needs |s3 - s1| < 2d = {2 * p.d} < s1 + s3 "
                         f"(cos(alpha - beta) = {cab:.6g})")
        why = "; ".join(parts) or "a singular configuration (beta = gamma or alpha = theta)"
        return f"q = {q_row.tolist()} m does not assemble: {why}"

    def _finish(self, outs, a, single, on_invalid, what):
        """Check outputs for NaN/inf (non-assembling q) and raise or mask."""
        # A row sum is NaN/inf exactly when the row holds one (no overflow at these magnitudes);
        # summing first is several times cheaper than isfinite on every element.
        total = sum(_ADD_REDUCE(o, axis=tuple(range(1, o.ndim))) if o.ndim > 1 else o
                    for o in outs)
        bad = ~np.isfinite(total)
        if bad.any():
            # (NaN inputs were refused before the call with on_invalid="raise"; with "mask"
            # their rows are masked like any other invalid row.)
            if on_invalid == "mask" and not single:
                for o in outs:
                    o[bad] = np.nan
                return [Masked(o, ~bad) for o in outs]
            row = int(np.flatnonzero(bad)[0])
            where = "" if single else f" (row {row} of {a.shape[0]}; {int(bad.sum())} bad rows)"
            raise NotAssembledError(f"{what}: {self._not_assembled_message(a[row])}{where}")
        if on_invalid == "mask" and not single:
            return [Masked(o, ~bad) for o in outs]
        return [o for o in outs] if not single else [o[0] for o in outs]

    def _call(self, name, args, on_invalid, what):
        if all(getattr(arg, "ndim", None) == 1 for arg, _ in args):
            # Single-state fast path (a few microseconds): a NaN input or a configuration that
            # does not assemble shows up as a non-finite output, and then the general path below
            # runs again to say which.
            buf = self._single(name)
            try:
                for dst, (arg, _) in zip(buf.inputs, args):
                    dst[:] = arg
            except (ValueError, TypeError):
                pass  # the general path below says what is wrong with the input
            else:
                buf()
                total = 0.0
                for o in buf.outputs:
                    total += _ADD_REDUCE(o, axis=None)
                if math.isfinite(total):
                    outs = [self._squeeze_scalar(o.copy()) for o in buf.outputs]
                    return outs[0] if len(outs) == 1 else outs
        rows, single = [], None
        n0 = None
        for arg, argname in args:
            a, s = _as_rows(arg, 3, argname, check_finite=on_invalid == "raise")
            if n0 is not None and a.shape[0] != n0:
                raise InvalidInputError(f"{argname} has {a.shape[0]} rows, but q has {n0}")
            n0 = a.shape[0]
            single = s if single is None else single
            rows.append(a)
        if on_invalid not in ("raise", "mask"):
            raise InvalidInputError(f"on_invalid must be 'raise' or 'mask', not {on_invalid!r}")
        outs = self._eval(name, *rows, single=single)
        res = self._finish(outs, rows[0], single, on_invalid, what)
        res = [self._squeeze_scalar(r) for r in res]
        return res if len(res) > 1 else res[0]

    @staticmethod
    def _squeeze_scalar(r):
        """Scalar outputs (1x1) come back as a float per state: () or (N,)."""
        if isinstance(r, Masked):
            v = r.value
            return Masked(v[:, 0], r.valid) if v.ndim == 2 and v.shape[1] == 1 else r
        if r.ndim == 1 and r.shape[0] == 1:
            return r[0]
        if r.ndim == 2 and r.shape[1] == 1:
            return r[:, 0]
        return r

    # --- kinematics (paper section 2.1) ---------------------------------------------------------
    def passive(self, q, on_invalid: OnInvalid = "raise"):
        """Passive angles (alpha, beta, gamma, theta) [rad] from strokes q (Eqs. 1-4)."""
        return self._call("vgt_passive", [(q, "q")], on_invalid, "passive")

    def fk(self, q, on_invalid: OnInvalid = "raise"):
        """Tool pose (x, y, theta) [m, m, rad] from strokes q (Eqs. 5-6)."""
        return self._call("vgt_fk", [(q, "q")], on_invalid, "fk")

    def ik(self, pose, on_invalid: OnInvalid = "raise"):
        """Strokes q [m] from the pose (x, y, theta), in MODEL.md's assembly mode.

        Raises :class:`NotAssembledError` for a pose of the other assembly mode and
        :class:`OutOfStrokesError` for one that needs a stroke outside its limits.
        """
        a, single = _as_rows(pose, 3, "pose")
        q2 = self._eval("vgt_ik", a, single=single)[0]
        s2 = self._eval("vgt_ik_mode", a, single=single)[0]
        mode_ok = (s2 > 0).all(axis=1)
        lo = q2 < self.params.s_min - STROKE_TOL
        hi = q2 > self.params.s_max + STROKE_TOL
        stroke_ok = ~(lo | hi).any(axis=1)
        valid = mode_ok & stroke_ok
        if on_invalid == "mask" and not single:
            q2 = q2.copy()
            q2[~valid] = np.nan
            return Masked(q2, valid)
        if not valid.all():
            row = int(np.flatnonzero(~valid)[0])
            where = "" if single else f" (row {row} of {len(valid)}; {int((~valid).sum())} bad)"
            if not mode_ok[row]:
                raise NotAssembledError(
                    f"pose {a[row].tolist()} is outside MODEL.md's assembly mode (needs B11 "
                    f"above the base and A11 left of the diagonal A0-B11){where}"
                )
            i = int(np.flatnonzero(lo[row] | hi[row])[0])
            raise OutOfStrokesError(
                f"pose {a[row].tolist()} needs s{i + 1} = {q2[row, i]:.6g} m, outside "
                f"[{self.params.s_min[i]}, {self.params.s_max[i]}] m{where}"
            )
        return q2[0] if single else q2

    def loop_residual(self, q, phi) -> np.ndarray:
        """Residuals of the loop closures, Eqs. 1-4, at strokes q and passive angles phi."""
        a, single = _as_rows(q, 3, "q")
        b, _ = _as_rows(phi, 4, "phi")
        out = self._eval("vgt_loop_residual", a, b, single=single)[0]
        return out[0] if single else out

    def passive_rates(self, q, on_invalid: OnInvalid = "raise"):
        """d(alpha, beta, gamma, theta)/dq (4x3), the paper's Appendix 1."""
        return self._call("vgt_passive_rates", [(q, "q")], on_invalid, "passive_rates")

    def jacobian(self, q, on_invalid: OnInvalid = "raise"):
        """Task Jacobian d(x, y, theta)/dq (3x3), Eq. 13."""
        return self._call("vgt_jacobian", [(q, "q")], on_invalid, "jacobian")

    def jacobian_det(self, q, on_invalid: OnInvalid = "raise"):
        """det J, Eq. 14 (the derived form, not the paper's printed one: see check-derivation)."""
        return self._call("vgt_jacobian_det", [(q, "q")], on_invalid, "jacobian_det")

    # --- dynamics (paper section 2.2) ------------------------------------------------------------
    def mass_matrix(self, q, on_invalid: OnInvalid = "raise"):
        """Inertia matrix M(q) (3x3) of Eq. 18."""
        return self._call("vgt_mass_matrix", [(q, "q")], on_invalid, "mass_matrix")

    def bias(self, q, qd, on_invalid: OnInvalid = "raise"):
        """C(q, qdot) of Eq. 18: velocity-product forces plus viscous friction c qdot [N]."""
        return self._call("vgt_bias", [(q, "q"), (qd, "qd")], on_invalid, "bias")

    def mc(self, q, qd, on_invalid: OnInvalid = "raise"):
        """(M(q), C(q, qdot)) in one compiled call."""
        return self._call("vgt_mc", [(q, "q"), (qd, "qd")], on_invalid, "mc")

    def passive_acc_bias(self, q, qd, on_invalid: OnInvalid = "raise"):
        """Passive angular accelerations at qddot = 0 [rad/s^2]."""
        return self._call("vgt_passive_acc_bias", [(q, "q"), (qd, "qd")], on_invalid,
                          "passive_acc_bias")

    def forward_dynamics(self, q, qd, F, on_invalid: OnInvalid = "raise"):
        """qddot = M^-1 (F - C) for the plant M qddot + C = F (add F_d to F yourself)."""
        return self._call("vgt_forward_dynamics", [(q, "q"), (qd, "qd"), (F, "F")], on_invalid,
                          "forward_dynamics")

    def kinetic_energy(self, q, qd, on_invalid: OnInvalid = "raise"):
        """Kinetic energy 0.5 qdot^T M qdot [J]."""
        return self._call("vgt_kinetic_energy", [(q, "q"), (qd, "qd")], on_invalid,
                          "kinetic_energy")
