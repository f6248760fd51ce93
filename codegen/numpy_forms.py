"""The derivation's SymPy expressions evaluated through ``sympy.lambdify`` to NumPy.

This is the second evaluator of the same derivation (the tests compare it with the compiled
code) and the baseline a user would otherwise write (the benchmark measures against it). It
reads the staged expressions that ``make codegen`` stored in ``generated/derivation.json``, so
nothing is re-derived; parameters are substituted as numbers before lambdify (as in the
generated code) and each stage is lambdified with ``cse=True``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import sympy as sp

from vgt_sym.safe_expr import parse_srepr

from . import derive as D


def _expr(s: str) -> sp.Expr:
    # derivation.json is read like any other input: whitelisted srepr, nothing evaluated.
    return parse_srepr(s, "derivation.json stages")


def _canonical(ex: sp.Expr, by_name: dict[str, sp.Symbol]) -> sp.Expr:
    """Map the symbols of a parsed expression onto derive's symbols (same names)."""
    return ex.xreplace({s: by_name[s.name] for s in ex.free_symbols if s.name in by_name})


class NumpyForms:
    """Vectorized NumPy evaluators of the staged derivation: inputs (N, 3), outputs batched."""

    def __init__(self, generated_dir: str | Path):
        gdir = Path(generated_dir)
        manifest = json.loads((gdir / "manifest.json").read_text())
        stages = json.loads((gdir / "derivation.json").read_text())["stages"]
        p = manifest["geometry"]["params"]
        values = {D.b: p["b"], D.d: p["d"], D.c_fric: p["c"]}
        for bid, body in p["bodies"].items():
            values[D.MASS[bid]] = body["m"]
            values[D.INERTIA[bid]] = body["I"]
            values[D.RHO[bid]] = body["rho_c"]
        syms = [*D.Q, *D.QD, *D.PHI, *D.PHID, *D.PHIB, *D.JPHI, *values]
        by_name = {s.name: s for s in syms}

        def parse(s):
            return _canonical(_expr(s), by_name).xreplace(values)

        def lam(args, rows):
            flat = [parse(e) for row in rows for e in row]
            shape = (len(rows), len(rows[0]))
            fn = sp.lambdify(args, flat, "numpy", cse=True)

            def call(*a):
                out = np.broadcast_arrays(*fn(*a), a[0])[:-1]
                return np.stack(out, axis=-1).reshape(*np.shape(a[0]), *shape)

            return call

        q, qd, phi, phid, phib = list(D.Q), list(D.QD), list(D.PHI), list(D.PHID), list(D.PHIB)
        jphi = list(D.JPHI)
        self._passive = {
            name: sp.lambdify(q + phi, parse(stages["passive"][name]), "numpy")
            for name in stages["passive_order"]
        }
        self._order = stages["passive_order"]
        self._rates = lam(q + phi, stages["passive_rates"])
        self._acc = lam(q + qd + phi + phid, stages["passive_acc_bias"])
        self._pose = lam(q + phi, stages["pose"])
        self._jac = lam(q + phi + jphi, stages["jacobian"])
        self._mass = lam(q + phi + jphi, stages["mass_matrix"])
        self._bias = lam(q + qd + phi + phid + phib + jphi, stages["bias"])

    def passive(self, q: np.ndarray) -> np.ndarray:
        """(N, 4) passive angles alpha, beta, gamma, theta."""
        s = [q[:, 0], q[:, 1], q[:, 2]]
        ang = {"alpha": 0 * s[0], "beta": 0 * s[0], "gamma": 0 * s[0], "theta": 0 * s[0]}
        for name in self._order:  # each angle may use the ones before it
            ang[name] = self._passive[name](*s, ang["alpha"], ang["beta"], ang["gamma"],
                                            ang["theta"]) + 0 * s[0]
        return np.stack([ang["alpha"], ang["beta"], ang["gamma"], ang["theta"]], axis=-1)

    def _chain(self, q: np.ndarray):
        phi = self.passive(q)
        s = [q[:, i] for i in range(3)]
        a = [phi[:, i] for i in range(4)]
        rates = self._rates(*s, *a)
        return s, a, rates

    def passive_rates(self, q: np.ndarray) -> np.ndarray:
        return self._chain(q)[2]

    def fk(self, q: np.ndarray) -> np.ndarray:
        s, a, _ = self._chain(q)
        return self._pose(*s, *a)[..., 0]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        s, a, rates = self._chain(q)
        return self._jac(*s, *a, *rates.reshape(len(q), 12).T)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        s, a, rates = self._chain(q)
        return self._mass(*s, *a, *rates.reshape(len(q), 12).T)

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        s, a, rates = self._chain(q)
        phid = np.einsum("nij,nj->ni", rates, qd)
        sd = [qd[:, i] for i in range(3)]
        pd = [phid[:, i] for i in range(4)]
        phib = self._acc(*s, *sd, *a, *pd)[..., 0]
        return self._bias(*s, *sd, *a, *pd, *phib.T, *rates.reshape(len(q), 12).T)[..., 0]

    def mc(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """M and C together, sharing the passive stage (the baseline of the benchmark)."""
        s, a, rates = self._chain(q)
        jflat = rates.reshape(len(q), 12).T
        phid = np.einsum("nij,nj->ni", rates, qd)
        sd = [qd[:, i] for i in range(3)]
        pd = [phid[:, i] for i in range(4)]
        phib = self._acc(*s, *sd, *a, *pd)[..., 0]
        return self._mass(*s, *a, *jflat), self._bias(*s, *sd, *a, *pd, *phib.T, *jflat)[..., 0]
