"""Check the paper's printed formulas against the derivation, formula by formula.

The printed formulas are data (``data/paper_formulas.toml``, or a file of the same format).
Each is compared with the derivation twice:

* symbolically, with SymPy, against the derived form that ``make codegen`` stored in
  ``generated/derivation.json`` (``simplify(printed - derived) == 0``), where SymPy can decide;
* numerically, in every case, against the compiled model at many random configurations inside
  the strokes (random actuator rates too), which also checks the generated code.

A formula that disagrees is reported as a ``mismatch`` with the derived (correct) form; the
printed formulas are never adjusted. This module needs SymPy (the ``codegen`` or ``test``
extra); the rest of the runtime does not.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .model import Model

KIN_SYMBOLS = (
    "s1 s2 s3 sdot1 sdot2 sdot3 alpha beta gamma theta alpha_dot beta_dot gamma_dot theta_dot b d"
)
REL_TOL = 1e-9
ANGLES = ("alpha", "beta", "gamma", "theta")


@dataclass
class FormulaResult:
    id: str
    where: str
    quantity: str
    status: str  # "match" or "mismatch"
    symbolic: str  # "equal", "different" or "undecided"
    max_abs_dev: float
    max_rel_dev: float
    printed: str
    derived: str
    note: str = ""


def default_formulas_path() -> Path:
    return Path(str(resources.files("vgt_sym") / "data" / "paper_formulas.toml"))


def load_formulas(path: str | Path | None = None) -> list[dict]:
    path = Path(path) if path else default_formulas_path()
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    formulas = data.get("formula", [])
    for f in formulas:
        for key in ("id", "quantity", "printed"):
            if key not in f:
                raise ValueError(f"{path}: a [[formula]] lacks the key '{key}': {f}")
    return formulas


def _sympy():
    try:
        import sympy
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError(
            "check-derivation needs SymPy: pip install -e '.[codegen]' (or '.[test]')"
        ) from exc
    return sympy


def _samples(model: Model, n: int, seed: int) -> dict[str, np.ndarray]:
    """Random states inside the stroke box (only those that assemble), with rates."""
    rng = np.random.default_rng(seed)
    p = model.params
    q = rng.uniform(p.s_min, p.s_max, size=(4 * n, 3))
    q = q[model.assembles(q)][:n]
    qd = rng.uniform(-0.5, 0.5, size=q.shape)
    phi = model.passive(q)
    rates = model.passive_rates(q)
    phid = np.einsum("nij,nj->ni", rates, qd)
    env = {"s1": q[:, 0], "s2": q[:, 1], "s3": q[:, 2], "b": p.b, "d": p.d}
    env.update({f"sdot{k + 1}": qd[:, k] for k in range(3)})
    env.update({a: phi[:, k] for k, a in enumerate(ANGLES)})
    env.update({f"{a}_dot": phid[:, k] for k, a in enumerate(ANGLES)})
    # The compiled model's values of every kinematic quantity.
    vel = np.einsum("nij,nj->ni", model.jacobian(q), qd)
    pose = model.fk(q)
    values = {"tool_velocity.V_x": vel[:, 0], "tool_velocity.V_y": vel[:, 1],
              "jacobian_det": model.jacobian_det(q), "fk.x": pose[:, 0], "fk.y": pose[:, 1]}
    for k, a in enumerate(ANGLES):
        for j, c in enumerate("abc"):
            values[f"passive_rates.{c}_{a}"] = rates[:, k, j]
    return {"env": env, "values": values, "q": q}


def _derived_symbolic(record: dict, quantity: str, sp):
    group, _, key = quantity.partition(".")
    entry = record.get(group)
    if isinstance(entry, dict):
        entry = entry.get(key)
    return _parse_srepr(entry, sp) if isinstance(entry, str) else None


def _parse_srepr(s: str, sp):
    return sp.parse_expr(s, local_dict={n: getattr(sp, n) for n in dir(sp) if n[0].isupper()})


def _canonical(expr, sp):
    """Re-create symbols without assumptions, so printed and derived forms share symbols."""
    return expr.xreplace({s: sp.Symbol(s.name) for s in expr.free_symbols})


def _check_kinematic(f: dict, record: dict, data: dict, sp) -> FormulaResult:
    names = KIN_SYMBOLS.split()
    syms = {n: sp.Symbol(n) for n in names}
    printed = sp.sympify(f["printed"], locals=syms)
    derived = _derived_symbolic(record, f["quantity"], sp)
    symbolic = "undecided"
    if derived is not None:
        derived = _canonical(derived, sp)
        try:
            diff = sp.simplify(sp.expand_trig(printed - derived))
            symbolic = "equal" if diff == 0 else ("different" if diff.is_number else "undecided")
        except Exception:  # noqa: BLE001 - SymPy may give up; the numerical check decides
            symbolic = "undecided"
    fn = sp.lambdify([syms[n] for n in names], printed, "numpy")
    env = data["env"]
    got = np.broadcast_to(np.asarray(fn(*[env[n] for n in names]), dtype=float),
                          data["q"].shape[:1])
    want = data["values"][f["quantity"]]
    dev = np.abs(got - want)
    scale = max(float(np.max(np.abs(want))), 1e-300)
    max_abs = float(np.max(dev))
    max_rel = max_abs / scale
    status = "match" if max_rel < REL_TOL else "mismatch"
    if symbolic == "different" and status == "match":  # pragma: no cover - would be a bug
        status = "mismatch"
    derived_str = sp.sstr(_pretty(derived, sp)) if derived is not None else "(the compiled fk)"
    return FormulaResult(f["id"], f.get("where", ""), f["quantity"], status, symbolic, max_abs,
                         max_rel, f["printed"], derived_str, f.get("note", ""))


def _pretty(expr, sp):
    """A short form of a derived expression for the report (csc/cot of angle differences)."""
    if expr is None:
        return expr
    candidates = [expr]
    try:
        candidates.append(sp.trigsimp(sp.fu(expr)))
    except Exception:  # noqa: BLE001
        pass
    return min(candidates, key=sp.count_ops)


CONTROL_NAMES = ("M", "Kp", "Kv", "C", "e", "ed", "qdd_d", "F_d", "w", "edd", "F")


def _check_control(f: dict, model: Model, data: dict, sp, seed: int) -> FormulaResult:
    rng = np.random.default_rng(seed)
    mats = {n: sp.MatrixSymbol(n, 3, 3) for n in ("M", "Kp", "Kv")}
    vecs = {n: sp.MatrixSymbol(n, 3, 1) for n in CONTROL_NAMES if n not in mats}
    local = {**mats, **vecs}
    printed = sp.sympify(f["printed"], locals=local)
    derived = sp.sympify(f["derived"], locals=local)
    args = [local[n] for n in CONTROL_NAMES]
    fp = sp.lambdify(args, printed, "numpy")
    fd = sp.lambdify(args, derived, "numpy")
    devs, scales = [], []
    q = data["q"][:50]
    masses = model.mass_matrix(q)
    for M in masses:
        kp = rng.uniform(0, 1e4, (3, 3))
        kv = rng.uniform(0, 300, (3, 3))
        v = {n: rng.normal(size=(3, 1)) for n in ("C", "e", "ed", "qdd_d", "F_d")}
        # The closed loop vgt_sym implements: Eqs. 20-21 and the plant M qdd + C = F + F_d.
        force = M @ (v["qdd_d"] + kp @ v["e"] + kv @ v["ed"]) + v["C"]
        qdd = np.linalg.solve(M, force - v["C"] + v["F_d"])
        vals = dict(v, M=M, Kp=kp, Kv=kv, F=force, edd=v["qdd_d"] - qdd,
                    w=-np.linalg.solve(M, v["F_d"]))
        a = [vals[n] for n in CONTROL_NAMES]
        if f["quantity"] == "error_dynamics":
            got, want = np.asarray(fp(*a)), np.zeros((3, 1))
            own = np.asarray(fd(*a))
            scales.append(float(np.max(np.abs(kp @ v["e"] + kv @ v["ed"]))))
            if np.max(np.abs(own)) > 1e-6 * max(scales[-1], 1.0):
                raise AssertionError("vgt_sym's own error dynamics does not hold: a bug")
        else:
            got, want = np.asarray(fp(*a)), np.asarray(fd(*a))
            scales.append(float(np.max(np.abs(want))))
        devs.append(float(np.max(np.abs(got - want))))
    max_abs = max(devs)
    max_rel = max_abs / max(max(scales), 1e-300)
    status = "match" if max_rel < REL_TOL else "mismatch"
    return FormulaResult(f["id"], f.get("where", ""), f["quantity"], status, "n/a", max_abs,
                         max_rel, f["printed"], f["derived"], f.get("note", ""))


def check(model: Model, formulas_path: str | Path | None = None, n: int = 2000,
          seed: int = 0) -> list[FormulaResult]:
    """Compare every printed formula with the derivation; one result per formula."""
    sp = _sympy()
    record = json.loads((model.generated_dir / "derivation.json").read_text())
    data = _samples(model, n, seed)
    results = []
    for f in load_formulas(formulas_path):
        if f.get("kind") == "control":
            results.append(_check_control(f, model, data, sp, seed))
        else:
            results.append(_check_kinematic(f, record, data, sp))
    return results


def format_table(results: list[FormulaResult]) -> str:
    """The report as a Markdown table (also readable in a terminal)."""
    lines = [
        "| formula | where | result | symbolic | max abs dev | max rel dev | printed "
        "| derived (correct) form |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        derived = r.derived if r.status == "mismatch" else ""
        printed = r.printed + (f" ({r.note})" if r.note else "")
        lines.append(
            f"| {r.id} | {r.where} | {r.status} | {r.symbolic} | {r.max_abs_dev:.2e} | "
            f"{r.max_rel_dev:.2e} | `{printed}` | {f'`{derived}`' if derived else ''} |"
        )
    n_bad = sum(r.status == "mismatch" for r in results)
    lines.append("")
    lines.append(f"{len(results)} formulas: {len(results) - n_bad} match, {n_bad} mismatch "
                 f"(numerical tolerance: relative deviation < {REL_TOL:g}).")
    return "\n".join(lines)


def as_json(results: list[FormulaResult]) -> str:
    return json.dumps([asdict(r) for r in results], indent=1)
