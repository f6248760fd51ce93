"""Check the paper's printed formulas against the derivation, formula by formula.

The printed formulas are data (``data/paper_formulas.toml``, or a user's file of the same
format, see that file's header). Every string of such a file, and every expression of
``generated/derivation.json``, is parsed by :mod:`vgt_sym.safe_expr` (a whitelist walk over the
syntax tree; nothing is evaluated), and the file is validated key by key: a bad file raises
:class:`~vgt_sym.errors.FormulaFileError` naming the file, the formula and the fault, a
damaged ``derivation.json`` :class:`~vgt_sym.errors.GeneratedCodeError`, both before any
formula is checked. A file without formulas is refused too: a check of nothing is no check.

Kinematic formulas are compared with the derivation twice:

* symbolically, with SymPy, against the derived form that ``make codegen`` stored in
  ``generated/derivation.json`` (``simplify(printed - derived) == 0``), where SymPy can decide
  within :data:`SYMBOLIC_TIME_LIMIT_S` ("undecided" otherwise);
* numerically, in every case, against the compiled model at many random configurations inside
  the strokes (random actuator rates too), which also checks the generated code.

Control formulas (Eqs. 22-23) are compared numerically with the control law vgt_sym implements,
not with any string: at random states and gains, the force of the generated closed-loop step
(``vgt_cfc_step_euler``, Eqs. 20-21, what :func:`vgt_sym.closed_loop.simulate` runs) and the
accelerations of the compiled plant ``M qdd + C = F + F_d`` under that force. A control row's
``derived`` string documents the correct form (shown for a mismatch); it never decides.

A formula that disagrees is reported as a ``mismatch`` with the derived (correct) form; the
printed formulas are never adjusted. This module needs SymPy (the ``codegen`` or ``test``
extra); the rest of the runtime does not.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import signal
import threading
import tomllib
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .errors import FormulaFileError, GeneratedCodeError
from .model import Model
from .validate import as_int

KIN_SYMBOLS = (
    "s1 s2 s3 sdot1 sdot2 sdot3 alpha beta gamma theta alpha_dot beta_dot gamma_dot theta_dot b d"
)
CONTROL_NAMES = ("M", "Kp", "Kv", "C", "e", "ed", "qdd_d", "F_d", "w", "edd", "F")
CONTROL_MATRICES = ("M", "Kp", "Kv")  # 3x3; the other control names are 3x1
REL_TOL = 1e-9
ANGLES = ("alpha", "beta", "gamma", "theta")
KIN_QUANTITIES = (
    "fk.x", "fk.y", "tool_velocity.V_x", "tool_velocity.V_y", "jacobian_det",
    *(f"passive_rates.{c}_{a}" for a in ANGLES for c in "abc"),
)
# The control law vgt_sym implements, written in the control names (shown when a user's
# `derived` disagrees with the implementation; tests check these against the implementation).
IMPLEMENTED_LAW = MappingProxyType({
    "computed_force": "M*(qdd_d + Kp*e + Kv*ed) + C",  # Eqs. 20-21
    "error_dynamics": "edd + Kv*ed + Kp*e + M**-1*F_d",  # vanishes along the closed loop
})
KINDS = ("kinematic", "control")
FORMULA_KEYS = ("id", "where", "kind", "quantity", "printed", "derived", "note")
MAX_FILE_BYTES = 1 << 20  # a formula file is a page of text; anything larger is not one
N_CONTROL_SAMPLES = 50
SYMBOLIC_TIME_LIMIT_S = 10.0  # per SymPy step; the shipped formulas take < 2 s each
_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}\Z")
_CONTROL_CHARS = re.compile(r"[\x00-\x1f\x7f|`]")  # they would break the one-line table
_NEWLINES = re.compile(r"[\x00-\x1f\x7f]")


@dataclass
class FormulaResult:
    id: str
    where: str
    quantity: str
    status: str  # "match" or "mismatch"
    symbolic: str  # "equal", "different", "undecided" or "n/a" (control formulas)
    max_abs_dev: float
    max_rel_dev: float
    printed: str
    derived: str
    note: str = ""


@dataclass(frozen=True)
class Formula:
    """One validated row of a formula file, its strings parsed (safely) into SymPy."""

    id: str
    where: str
    kind: str  # "kinematic" or "control"
    quantity: str
    printed: str
    derived: str | None
    note: str
    printed_expr: object
    derived_expr: object | None
    file: str = ""  # the formula file, for messages


def default_formulas_path() -> Path:
    return Path(str(resources.files("vgt_sym") / "data" / "paper_formulas.toml"))


def _sympy():
    try:
        import sympy
    except ImportError as exc:  # depends on the installation (an optional dependency)
        # name="sympy": the CLI reports a missing optional dependency in one line, exit 2.
        raise ModuleNotFoundError(
            "check-derivation needs SymPy: pip install 'vgt_sym[codegen]'", name="sympy"
        ) from exc
    return sympy


def _symbols(sp) -> dict[str, dict]:
    """The names a formula of each kind may use, as SymPy objects."""
    kin = {n: sp.Symbol(n) for n in KIN_SYMBOLS.split()}
    control = {n: sp.MatrixSymbol(n, 3, 3 if n in CONTROL_MATRICES else 1)
               for n in CONTROL_NAMES}
    return {"kinematic": kin, "control": control}


# --- the formula file ---------------------------------------------------------------------------

def _read_toml(path: Path) -> dict:
    try:
        if not path.is_file():
            what = "is not a regular file" if path.exists() else "does not exist"
            raise FormulaFileError(f"{path}: {what} (--formulas takes a TOML file of "
                                   "[[formula]] tables)")
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise FormulaFileError(f"{path}: {size} bytes is too large for a formula file "
                                   f"(at most {MAX_FILE_BYTES})")
        raw = path.read_bytes()
    except OSError as exc:
        raise FormulaFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise FormulaFileError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") \
            from None
    except tomllib.TOMLDecodeError as exc:
        raise FormulaFileError(f"{path}: not valid TOML: {exc}") from None


def _no_formulas(path: Path, why: str) -> FormulaFileError:
    return FormulaFileError(
        f"{path}: no formulas found ({why}): a formula file must contain [[formula]] tables, "
        "each with id, quantity and printed (and kind = \"control\" and derived for a control "
        f"formula); see {default_formulas_path()}")


def _field(entry: dict, key: str, label: str, required: bool) -> str | None:
    value = entry.get(key)
    if value is None:
        if required:
            raise FormulaFileError(f"{label} lacks the key '{key}'")
        return None
    if not isinstance(value, str):
        raise FormulaFileError(f"{label}: '{key}' must be a string, not "
                               f"{type(value).__name__} {value!r}"[:300])
    if key != "id" and (_NEWLINES.search(value) or (key not in ("printed", "derived")
                                                    and _CONTROL_CHARS.search(value))):
        raise FormulaFileError(f"{label}: '{key}' must be one line without | or ` "
                               "(it goes into a table)")
    return value


def _formula(entry, index: int, path: Path, symbols: dict, sp) -> Formula:
    from .safe_expr import parse_formula

    label = f"{path}: [[formula]] number {index + 1}"
    if not isinstance(entry, dict):
        raise FormulaFileError(f"{label} is a {type(entry).__name__}, not a table")
    fid = _field(entry, "id", label, required=True)
    if not _ID.match(fid):
        raise FormulaFileError(f"{label}: id {fid!r} must be 1-64 letters, digits, _ . -, "
                               "starting with a letter or digit")
    label = f"{path}: formula {fid!r}"
    unknown = [k for k in entry if k not in FORMULA_KEYS]
    if unknown:
        hint = difflib.get_close_matches(unknown[0], FORMULA_KEYS, n=1)
        raise FormulaFileError(
            f"{label}: unknown key '{unknown[0]}'" + (f" (did you mean '{hint[0]}'?)" if hint
                                                       else "")
            + f"; the keys are {', '.join(FORMULA_KEYS)}")
    kind = _field(entry, "kind", label, required=False) or "kinematic"
    if kind not in KINDS:
        raise FormulaFileError(f"{label}: kind {kind!r} must be one of {', '.join(KINDS)}")
    quantity = _field(entry, "quantity", label, required=True)
    known = KIN_QUANTITIES if kind == "kinematic" else tuple(IMPLEMENTED_LAW)
    if quantity not in known:
        other = tuple(IMPLEMENTED_LAW) if kind == "kinematic" else KIN_QUANTITIES
        if quantity in other:
            need = 'kind = "control"' if kind == "kinematic" else "no kind (kinematic)"
            raise FormulaFileError(f"{label}: quantity '{quantity}' needs {need}")
        raise FormulaFileError(f"{label}: unknown quantity '{quantity}' for a {kind} formula; "
                               f"the quantities are {', '.join(known)}")
    printed = _field(entry, "printed", label, required=True)
    derived = _field(entry, "derived", label, required=kind == "control")
    if kind == "kinematic" and derived is not None:
        raise FormulaFileError(f"{label}: 'derived' is only for kind = \"control\" formulas "
                               "(a kinematic formula is compared with derivation.json)")
    exprs = {}
    for key, text in (("printed", printed), ("derived", derived)):
        if text is None:
            continue
        expr = parse_formula(text, symbols[kind], f"{label} ({key})")
        if expr.has(sp.zoo, sp.oo, sp.nan):  # e.g. 1/(s1 - s1): no formula of a quantity
            raise FormulaFileError(f"{label} ({key}): is infinite or undefined "
                                   f"({sp.sstr(expr)[:60]})")
        if kind == "control" and getattr(expr, "shape", None) != (3, 1):
            shape = "x".join(map(str, expr.shape)) if hasattr(expr, "shape") else "a scalar"
            raise FormulaFileError(f"{label} ({key}): is {shape}; {quantity} is a 3x1 vector "
                                   "expression")
        exprs[key] = expr
    return Formula(fid, _field(entry, "where", label, False) or "", kind, quantity, printed,
                   derived, _field(entry, "note", label, False) or "", exprs["printed"],
                   exprs.get("derived"), str(path))


def load_formulas(path: str | Path | None = None) -> list[Formula]:
    """The validated formulas of a formula file (default: the paper's, shipped).

    Raises :class:`FormulaFileError` (or its :class:`UnsafeExpressionError`) naming the file,
    the formula and what is wrong; also for a file that holds no formula.
    """
    sp = _sympy()
    path = Path(path) if path is not None else default_formulas_path()
    data = _read_toml(path)
    unknown = [k for k in data if k != "formula"]
    if unknown:
        hint = " (the tables are [[formula]])" if difflib.get_close_matches(
            unknown[0], ["formula"], n=1, cutoff=0.6) else ""
        if "formula" not in data:
            raise _no_formulas(path, f"unknown top-level key '{unknown[0]}'{hint}")
        raise FormulaFileError(f"{path}: unknown top-level key '{unknown[0]}'{hint}; a formula "
                               "file holds only [[formula]] tables")
    entries = data.get("formula", [])
    if isinstance(entries, dict):
        raise FormulaFileError(f"{path}: write [[formula]] (one table per formula), not "
                               "[formula]")
    if not isinstance(entries, list):
        raise FormulaFileError(f"{path}: 'formula' must be [[formula]] tables, not "
                               f"{type(entries).__name__}")
    if not entries:
        raise _no_formulas(path, "0 [[formula]] tables")
    symbols = _symbols(sp)
    formulas, seen = [], set()
    for i, entry in enumerate(entries):
        f = _formula(entry, i, path, symbols, sp)
        if f.id in seen:
            raise FormulaFileError(f"{path}: formula id {f.id!r} appears twice")
        seen.add(f.id)
        formulas.append(f)
    return formulas


# --- generated/derivation.json ------------------------------------------------------------------

TEXT_KEYS = ("symbols", "stages.passive_order", "stages.placeholders")  # prose, not srepr


def read_derivation(generated_dir: str | Path) -> dict:
    """``derivation.json`` of ``generated_dir`` with every expression parsed safely.

    The file holds ``sympy.srepr`` strings (and a few prose fields, :data:`TEXT_KEYS`); each
    expression string is built by :func:`vgt_sym.safe_expr.parse_srepr`, never evaluated.
    Anything else raises :class:`GeneratedCodeError` naming the key.
    """
    from .safe_expr import parse_srepr

    path = Path(generated_dir) / "derivation.json"
    fix = f"regenerate it (make codegen OUT={Path(generated_dir)})"
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GeneratedCodeError(f"{path} not found: {fix}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise GeneratedCodeError(f"{path}: not readable JSON ({exc}): {fix}") from None
    if not isinstance(record, dict):
        raise GeneratedCodeError(f"{path}: not a JSON object: {fix}")

    def walk(value, key: str):
        if any(key == t or key.startswith(t + ".") or key.startswith(t + "[")
               for t in TEXT_KEYS):
            return value
        if isinstance(value, str):
            try:
                return parse_srepr(value, f"{path}: key '{key}'", error=GeneratedCodeError)
            except GeneratedCodeError as exc:
                raise GeneratedCodeError(f"{exc}; this is not what make codegen writes: "
                                         f"{fix}") from None
        if isinstance(value, dict):
            return {k: walk(v, f"{key}.{k}" if key else k) for k, v in value.items()}
        if isinstance(value, list):
            return [walk(v, f"{key}[{i}]") for i, v in enumerate(value)]
        raise GeneratedCodeError(f"{path}: key '{key}' holds a {type(value).__name__}, not an "
                                 f"expression string: {fix}")

    return walk(record, "")


# --- the checks ---------------------------------------------------------------------------------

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


def _derived_symbolic(record: dict, quantity: str):
    group, _, key = quantity.partition(".")
    entry = record.get(group)
    if isinstance(entry, dict):
        entry = entry.get(key)
    return None if entry is None or isinstance(entry, dict | list) else entry


def _canonical(expr, sp):
    """Re-create symbols without assumptions, so printed and derived forms share symbols."""
    return expr.xreplace({s: sp.Symbol(s.name) for s in expr.free_symbols})


class _OutOfTime(Exception):
    pass


@contextmanager
def _time_limit(seconds: float):
    """Interrupt the block with :class:`_OutOfTime` after ``seconds``.

    SymPy's ``simplify`` has no bound of its own: ``sin(alpha + beta + gamma + theta)**4*s1``
    runs for minutes. A SIGALRM timer bounds it; where there is none (Windows, a thread other
    than the main one, or a caller's timer already running) the block runs unbounded.
    """
    usable = (hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
              and signal.getitimer(signal.ITIMER_REAL)[0] == 0)
    if not usable:
        yield
        return

    def on_alarm(signum, frame):
        raise _OutOfTime(f"more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@contextmanager
def _numeric(f: Formula, key: str):
    """A formula that parses but has no real numerical value (e.g. ``sqrt(-1)*s1``, a
    singular matrix inverse) is the file's fault: a FormulaFileError, not a traceback."""
    try:
        yield
    except (TypeError, ValueError, KeyError, ArithmeticError, np.linalg.LinAlgError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise FormulaFileError(f"{f.file}: formula {f.id!r} ({key}): cannot be evaluated as "
                               f"a real number: {msg}") from None


def _real(value) -> np.ndarray:
    """A formula's numbers as float64; complex values (``sqrt(-1)``) are refused."""
    a = np.asarray(value)
    if np.iscomplexobj(a):
        if np.any(a.imag != 0):
            raise ValueError("it has complex values")
        a = a.real
    return np.asarray(a, dtype=float)


def _check_kinematic(f: Formula, record: dict, data: dict, sp) -> FormulaResult:
    names = KIN_SYMBOLS.split()
    syms = {n: sp.Symbol(n) for n in names}
    printed = f.printed_expr
    derived = _derived_symbolic(record, f.quantity)
    symbolic = "undecided"
    if derived is not None:
        derived = _canonical(derived, sp)
        try:
            with _time_limit(SYMBOLIC_TIME_LIMIT_S):
                diff = sp.simplify(sp.expand_trig(printed - derived))
            symbolic = "equal" if diff == 0 else ("different" if diff.is_number else "undecided")
        except Exception:  # noqa: BLE001 - SymPy gave up or ran out of time: the numbers decide
            symbolic = "undecided"
    env = data["env"]
    with _numeric(f, "printed"), np.errstate(all="ignore"):  # NaN/inf: a mismatch, no noise
        fn = sp.lambdify([syms[n] for n in names], printed, "numpy")
        got = np.broadcast_to(_real(fn(*[env[n] for n in names])), data["q"].shape[:1])
    want = data["values"][f.quantity]
    dev = np.abs(got - want)
    scale = max(float(np.max(np.abs(want))), 1e-300)
    max_abs = float(np.max(dev))
    max_rel = max_abs / scale
    status = "match" if max_rel < REL_TOL else "mismatch"
    if symbolic == "different" and status == "match":  # pragma: no cover - would be a bug
        status = "mismatch"
    derived_str = sp.sstr(_pretty(derived, sp)) if derived is not None else "(the compiled fk)"
    return FormulaResult(f.id, f.where, f.quantity, status, symbolic, max_abs, max_rel,
                         f.printed, derived_str, f.note)


def _pretty(expr, sp):
    """A short form of a derived expression for the report (csc/cot of angle differences)."""
    if expr is None:
        return expr
    candidates = [expr]
    try:
        with _time_limit(SYMBOLIC_TIME_LIMIT_S):
            candidates.append(sp.trigsimp(sp.fu(expr)))
    except Exception:  # noqa: BLE001 - keep the form as derived
        pass
    return min(candidates, key=sp.count_ops)


def _control_samples(model: Model, data: dict, seed: int) -> list[dict[str, np.ndarray]]:
    """vgt_sym's own values of every control name at random closed-loop states.

    States: the first configurations of ``data`` (inside the strokes), random rates, reference
    (q_d, qd_d, qdd_d), full gain matrices Kp, Kv and disturbance F_d. ``F`` is the force of
    the generated closed-loop step (Eqs. 20-21 with the compiled M and C), ``edd`` =
    qdd_d - qdd with qdd of the compiled plant ``M qdd + C = F + F_d`` (conventions.md, Eq. 24),
    ``w`` = -M^-1 F_d; ``M``, ``C`` are the compiled model's at the state.
    """
    try:
        step = model.function("vgt_cfc_step_euler")
    except KeyError as exc:
        raise GeneratedCodeError(f"{model.generated_dir}: {exc.args[0]}; the control check "
                                 "needs the closed-loop step: rerun `make codegen`") from None
    rng = np.random.default_rng(seed)
    q = data["q"][:N_CONTROL_SAMPLES]
    n = len(q)
    kp, kv = np.empty((n, 3, 3)), np.empty((n, 3, 3))
    qd, e, ed, qdd_d, fd = (np.empty((n, 3)) for _ in range(5))
    for i in range(n):  # the draw order of earlier versions, so results stay comparable
        kp[i] = rng.uniform(0, 1e4, (3, 3))
        kv[i] = rng.uniform(0, 300, (3, 3))
        qd[i], e[i], ed[i], qdd_d[i], fd[i] = (rng.normal(size=3) for _ in range(5))
    q_d, qd_d = q + e, qd + ed
    e, ed = q_d - q, qd_d - qd  # exactly the errors the step computes from (x, ref)
    force = np.empty((n, 3))
    for i in range(n):
        out = step(x=np.r_[q[i], qd[i]], ref=np.r_[q_d[i], qd_d[i], qdd_d[i]], Kp=kp[i],
                   Kv=kv[i], Fd=fd[i], dt=1e-3)
        force[i] = np.asarray(out["F"]).ravel()
    qdd = model.forward_dynamics(q, qd, force + fd)
    masses, bias = model.mass_matrix(q), model.bias(q, qd)
    col = lambda a: a[:, None]  # noqa: E731 - (3,) -> (3, 1) as the MatrixSymbols are
    return [dict(M=masses[i], Kp=kp[i], Kv=kv[i], C=col(bias[i]), e=col(e[i]), ed=col(ed[i]),
                 qdd_d=col(qdd_d[i]), F_d=col(fd[i]), F=col(force[i]),
                 edd=col(qdd_d[i] - qdd[i]), w=-np.linalg.solve(masses[i], col(fd[i])))
            for i in range(n)]


def _control_devs(f: Formula, key: str, samples: list[dict], sp) -> tuple[float, float]:
    """(max abs, max rel) deviation of the control expression ``key`` of ``f`` ("printed" or
    "derived") from vgt_sym's implementation."""
    quantity = f.quantity
    args = [sp.MatrixSymbol(n, 3, 3 if n in CONTROL_MATRICES else 1) for n in CONTROL_NAMES]
    with _numeric(f, key):
        fn = sp.lambdify(args, getattr(f, f"{key}_expr"), "numpy")
    devs, scales = [], []
    for s in samples:
        with _numeric(f, key), np.errstate(all="ignore"):
            got = _real(fn(*[s[n] for n in CONTROL_NAMES]))
        if quantity == "error_dynamics":  # must vanish along the closed loop
            want = np.zeros((3, 1))
            scales.append(float(np.max(np.abs(s["Kp"] @ s["e"] + s["Kv"] @ s["ed"]))))
        else:
            want = s["F"]
            scales.append(float(np.max(np.abs(want))))
        devs.append(float(np.max(np.abs(got - want))))
    max_abs = max(devs)
    return max_abs, max_abs / max(max(scales), 1e-300)


def _check_control(f: Formula, samples: list[dict], sp) -> FormulaResult:
    max_abs, max_rel = _control_devs(f, "printed", samples, sp)
    status = "match" if max_rel < REL_TOL else "mismatch"
    derived, note = f.derived, f.note
    _, derived_rel = _control_devs(f, "derived", samples, sp)
    if not derived_rel < REL_TOL:
        # the file's "correct form" is not vgt_sym's law: show the law, say so
        derived = IMPLEMENTED_LAW[f.quantity]
        note = "; ".join(filter(None, [note, f"the file's derived form `{f.derived}` is not "
                                       f"vgt_sym's law (rel dev {derived_rel:.2e}): ignored"]))
    return FormulaResult(f.id, f.where, f.quantity, status, "n/a", max_abs, max_rel, f.printed,
                         derived, note)


def check(model: Model, formulas_path: str | Path | None = None, n: int = 2000,
          seed: int = 0) -> list[FormulaResult]:
    """Compare every printed formula with the derivation; one result per formula.

    The formula file and ``derivation.json`` are validated completely first
    (:class:`FormulaFileError`, :class:`GeneratedCodeError`).
    """
    sp = _sympy()
    n = as_int(n, "n", minimum=1)
    seed = as_int(seed, "seed", minimum=0)
    formulas = load_formulas(formulas_path)
    record = read_derivation(model.generated_dir)
    data = _samples(model, n, seed)
    control = (_control_samples(model, data, seed) if any(f.kind == "control" for f in formulas)
               else [])
    return [_check_control(f, control, sp) if f.kind == "control"
            else _check_kinematic(f, record, data, sp) for f in formulas]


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
    """The results as a JSON list (a deviation that is not finite is null: strict JSON)."""
    rows = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
             for k, v in asdict(r).items()} for r in results]
    return json.dumps(rows, indent=1, allow_nan=False)
