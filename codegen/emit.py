"""Write ``generated/``: C source, serialized CasADi functions, derivation record, manifest.

Output is deterministic (no dates, no absolute paths for the repository's layout, sorted keys,
fixed function order; run with a fixed PYTHONHASHSEED, as the Makefile does), so the repository's
``generated/`` is byte-identical from any clone location. It is written into a staging directory
that :mod:`codegen.outdir` then exchanges with OUT atomically.

``manifest.json`` has format 2, the contract with the runtime loader: the sha256 of every file,
the geometry source and the codegen directory as paths relative to OUT, the geometry's canonical
content hash, the codegen hash, and ``vgt_params`` among the functions (the baked-in numbers).
Every generated C function (in ``vgt_model.c`` and its prototype in ``vgt_model.h``) carries a
comment block with its inputs and outputs, its operation counts before and after CSE, the
geometry and codegen hashes and the tool versions (issue 8 item 6).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from pathlib import Path

import casadi as ca
import sympy as sp

from . import derive as D
from .build import Derivation, FunctionSpec
from .geometry import Geometry
from .outdir import MARKER
from .to_casadi import operation_counts

C_BASENAME = "vgt_model"
MAP_CHUNK = 1024  # states per call of each generated <name>_map function
SIM_CHUNK = 500  # closed-loop steps per call of each generated vgt_cfc_step_<integrator>_acc
FORMAT_VERSION = 2
CODEGEN_DIR = Path(__file__).resolve().parent
# The files whose content decides what generated/ holds (not numpy_forms.py, a reader of it).
DERIVATION_SOURCES = ("geometry.py", "derive.py", "to_casadi.py", "build.py", "emit.py",
                      "redundancy_functions.py", "ga_functions.py",
                      "user_functions.py", "parametric.py", "force_functions.py",
                      "parametric_closed_loop.py", "parametric_redundancy.py")


def codegen_sha256() -> str:
    """Hash of the derivation's own source files: a change to them makes generated/ stale."""
    h = hashlib.sha256()
    for name in DERIVATION_SOURCES:
        p = CODEGEN_DIR / name
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def _shape(sparsity: ca.Sparsity) -> list[int]:
    return [int(sparsity.size1()), int(sparsity.size2())]


def derivation_record(der: Derivation) -> dict:
    """The derived symbolic forms the derivation check compares with the paper (srepr strings).

    ``tool_velocity`` is (V_x, V_y) in the passive rates (alpha_dot, theta_dot), the form of the
    paper's Eqs. 10-11; ``jacobian_det`` is Eq. 14's quantity with the passive rates substituted.
    """
    rates_sub = {D.JPHI[i, j]: der.rates[i, j] for i in range(4) for j in range(3)}
    jac_full = der.jacobian.xreplace(rates_sub)
    det = sp.simplify(jac_full.det())
    pose = der.pose
    vel = pose.jacobian(D.Q) * sp.Matrix(D.QD) + pose.jacobian(D.PHI) * sp.Matrix(D.PHID)
    names = ["alpha", "beta", "gamma", "theta"]
    rates = {
        f"{'abc'[j]}_{names[i]}": sp.srepr(der.rates[i, j]) for i in range(4) for j in range(3)
    }
    dyn = der.dyn

    def mat(m: sp.MatrixBase) -> list[list[str]]:
        return [[sp.srepr(m[i, j]) for j in range(m.cols)] for i in range(m.rows)]

    # Every stage of the chain, symbolic in the parameters, for the SymPy-side evaluators
    # (tests, the lambdify baseline of the benchmark) without re-deriving.
    stages = {
        "passive": {str(k): sp.srepr(v) for k, v in der.passive.items()},
        "passive_order": ["beta", "alpha", "gamma", "theta"],
        "passive_rates": mat(der.rates),
        "passive_acc_bias": mat(der.acc_bias),
        "pose": mat(der.pose),
        "jacobian": mat(der.jacobian),
        "mass_matrix": mat(dyn.mass_matrix),
        "bias": mat(dyn.bias),
        "placeholders": {
            "passive_rates": "Jphi_ij = d(phi_i)/d(q_j)",
            "phi_dot": "alpha_dot beta_dot gamma_dot theta_dot = Jphi qdot",
            "phi_b": "alpha_b beta_b gamma_b theta_b = passive_acc_bias",
        },
    }
    return {
        "stages": stages,
        "symbols": "s1 s2 s3 sdot1 sdot2 sdot3 alpha beta gamma theta alpha_dot beta_dot "
        "gamma_dot theta_dot b d",
        "passive_rates": rates,
        "tool_velocity": {"V_x": sp.srepr(vel[0]), "V_y": sp.srepr(vel[1])},
        "fk": {"x": sp.srepr(pose[0]), "y": sp.srepr(pose[1])},
        "jacobian_det": sp.srepr(det),
        "jacobian": [[sp.srepr(jac_full[i, j]) for j in range(3)] for i in range(3)],
    }


OPS_NOTE = (
    "operations before CSE: arithmetic operations if every output were written as an expression "
    "tree with no shared subexpressions; after CSE: the operations CasADi executes after "
    "common-subexpression elimination"
)


def relative_to(path: Path, directory: Path) -> str:
    """``path`` relative to ``directory`` (both resolved), posix; absolute where no relative
    path exists (another drive)."""
    try:
        return Path(os.path.relpath(path, directory)).as_posix()
    except ValueError:
        return path.as_posix()


def _comment(text: str) -> str:
    """Text safe inside a C block comment (one line, no comment terminator)."""
    return " ".join(str(text).split()).replace("*/", "* /")


def _shape_text(shape: list[int]) -> str:
    return f"{shape[0]}x{shape[1]}"


def _wrap(line: str, width: int, indent: str) -> list[str]:
    """``line`` broken at spaces into pieces of at most ``width`` characters (a word longer than
    that stays whole); continuation lines start with ``indent``. Spacing inside is kept."""
    out = []
    while len(line) > width:
        cut = line.rfind(" ", len(indent) + 1, width + 1)
        if cut <= len(indent):
            break
        out.append(line[:cut].rstrip())
        line = indent + line[cut + 1:].lstrip()
    return [*out, line]


def _block(lines: list[str]) -> str:
    """A C block comment of ``lines``, each wrapped to the project's line length."""
    body = []
    for line in lines:
        lead = len(line) - len(line.lstrip())
        body += _wrap(line, 96, " " * (lead + 4)) if line.strip() else [""]
    return "/*" + "".join(f"\n * {ln}".rstrip() for ln in body) + "\n */\n"


def _provenance(prov: dict) -> str:
    """The header at the top of vgt_model.c and vgt_model.h."""
    return _block([
        "vgt_sym generated code: VGT planar manipulator (paper Eqs. 1-24, docs/conventions.md).",
        f"geometry: {prov['geometry_source']}",
        f"  canonical sha256 {prov['geometry_sha256']}",
        f"codegen: {prov['codegen_source']} ({', '.join(DERIVATION_SOURCES)})",
        f"  sha256 {prov['codegen_sha256']}",
        f"made by: {prov['tools_text']}",
        "Do not edit: run `make codegen`. Each function below has a block with its inputs, "
        "outputs and operation counts (also in manifest.json); " + OPS_NOTE + ".",
    ])


def function_block(entry: dict, prov: dict, kind: str = "function", of: str = "",
                   count: int = 0) -> str:
    """The provenance comment above one generated C function (robsynth/HybrDyn's headers).

    ``entry`` is the function's manifest entry (name, doc, inputs, outputs, shapes, operation
    counts); ``kind`` is "function", or "map"/"accumulated" for the batched forms of ``of``.
    """
    name = entry["name"]
    if kind == "map":
        doc = f"{of} for {count} states per call, state k in column (block) k of every argument"
    elif kind == "accumulated":
        doc = (f"{count} steps of {of} in one call (mapaccum): step k's arguments in column "
               f"(block) k, x the start state, x_next of step k the x of step k+1")
    else:
        doc = entry["doc"]
    width = max([len(a["name"]) for a in entry["inputs"] + entry["outputs"]] + [1])
    lines = ["-" * 92, f"{name}: {_comment(doc)}"]
    for title, args in (("inputs", entry["inputs"]), ("outputs", entry["outputs"])):
        lines.append(f"{title}:" + ("" if args else " none"))
        for a in args:
            shape = _shape_text(a["shape"])
            lines.append(f"  {a['name']:<{width}}  {shape:<9} {_comment(a['doc'])}")
    if kind == "function":
        lines.append(f"operations: {entry['ops_tree']} before CSE (as expression trees), "
                     f"{entry['ops_cse']} after CSE (as executed)")
        for key, what in (("map", f"{MAP_CHUNK} states per call"),
                          ("accumulated", f"{SIM_CHUNK} steps per call")):
            if key in entry:
                lines.append(f"batched form: {entry[key]} ({what})")
    else:
        lines.append(f"operations: those of {of} for each column (block)")
    lines += [
        f"geometry sha256: {prov['geometry_sha256']}",
        f"  (canonical content of {prov['geometry_source']})",
        f"codegen sha256: {prov['codegen_sha256']}",
        f"  ({prov['codegen_source']}: {', '.join(DERIVATION_SOURCES)})",
        f"tools: {prov['tools_text']}",
    ]
    return _block(lines)


def _insert_before(text: str, anchor: str, block: str, what: str) -> str:
    """Insert ``block`` before the one line of ``text`` that starts with ``anchor``."""
    key = "\n" + anchor
    if text.count(key) != 1:
        raise RuntimeError(f"{what}: expected one line starting {anchor!r}, found "
                           f"{text.count(key)} (CasADi's output changed?)")
    return text.replace(key, "\n" + block + anchor, 1)


def _arg_entries(f: ca.Function, docs_in: dict, docs_out: dict) -> tuple[list, list]:
    ins = [{"name": f.name_in(i), "shape": _shape(f.sparsity_in(i)),
            "doc": docs_in[f.name_in(i)]} for i in range(f.n_in())]
    outs = [{"name": f.name_out(i), "shape": _shape(f.sparsity_out(i)),
             "doc": docs_out[f.name_out(i)]} for i in range(f.n_out())]
    return ins, outs


def write_tree(
    target: Path, out: Path, specs: list[FunctionSpec], der: Derivation, geo: Geometry
) -> dict:
    """Write every file of the generated directory into ``target`` (the staging directory of
    ``out``, which is where the relative paths in the manifest start); return the manifest."""
    out = Path(out).resolve()
    (target / "functions").mkdir()
    tools = {
        "python": ".".join(platform.python_version_tuple()[:2]),
        "sympy": sp.__version__,
        "casadi": ca.__version__,
    }
    geometry_source = relative_to(Path(geo.source).resolve(), out)
    codegen_source = relative_to(CODEGEN_DIR, out)
    prov = {
        "geometry_source": geometry_source,
        "geometry_sha256": geo.sha256,
        "codegen_source": codegen_source,
        "codegen_sha256": codegen_sha256(),
        "tools_text": ", ".join(f"{k} {v}" for k, v in sorted(tools.items())),
    }

    cg = ca.CodeGenerator(f"{C_BASENAME}.c", {"with_header": True})
    for spec in specs:
        cg.add(spec.function)
    batched = []  # (kind, batched Function, spec it batches)
    for spec in specs:
        # A C loop over MAP_CHUNK states per call: batches run without CasADi's per-element
        # virtual-machine overhead (about 1.3x the throughput of a runtime map). Only for the
        # functions of states (vector inputs), which the Model evaluates in batches.
        f = spec.function
        if _is_mapped(f):
            batched.append(("map", f.map(f"{f.name()}_map", "serial", MAP_CHUNK, [], []), spec))
        elif _is_step(f):
            # SIM_CHUNK closed-loop steps in one C loop (the state carried from step to step:
            # x, and the encoder's reading qm of the parametric steps).
            batched.append(("accumulated", _accumulated(f), spec))
    for _, g, _ in batched:
        cg.add(g)
    cwd = os.getcwd()
    try:
        os.chdir(target)  # CasADi writes into the working directory
        cg.generate()
    finally:
        os.chdir(cwd)

    functions = []
    for spec in specs:
        f = spec.function
        ser = f"functions/{f.name()}.casadi"
        f.save(str(target / ser))
        ins, outs = _arg_entries(f, spec.inputs, spec.outputs)
        functions.append(
            {
                "name": f.name(),
                "doc": spec.doc,
                "inputs": ins,
                "outputs": outs,
                "serialized": ser,
                **({"map": f"{f.name()}_map"} if _is_mapped(f) else {}),
                **({"accumulated": f"{f.name()}_acc"} if _is_step(f) else {}),
                **operation_counts(f),
            }
        )

    # A provenance block above each function in the C source and each prototype in the header.
    blocks = [(e["name"], function_block(e, prov)) for e in functions]
    for kind, g, spec in batched:
        ins, outs = _arg_entries(g, spec.inputs, spec.outputs)
        entry = {"name": g.name(), "inputs": ins, "outputs": outs}
        count = MAP_CHUNK if kind == "map" else SIM_CHUNK
        blocks.append((g.name(), function_block(entry, prov, kind, spec.function.name(), count)))
    c_path, h_path = target / f"{C_BASENAME}.c", target / f"{C_BASENAME}.h"
    c_text, h_text = c_path.read_text(), h_path.read_text()
    for name, block in blocks:
        c_text = _insert_before(c_text, f"/* {name}:(", block, c_path.name)
        h_text = _insert_before(h_text, f"int {name}(const casadi_real** arg", block, h_path.name)
    c_path.write_text(_provenance(prov) + c_text)
    h_path.write_text(_provenance(prov) + h_text)

    # The bytes that were validated, not a second read of the source (which may have changed).
    (target / "geometry.toml").write_bytes(geo.content)
    (target / "derivation.json").write_text(
        json.dumps(derivation_record(der), indent=1, sort_keys=True) + "\n"
    )
    files = {
        p.relative_to(target).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(target.rglob("*"))
        if p.is_file() and p.name != MARKER and p.relative_to(target).as_posix() != "manifest.json"
    }
    manifest = {
        "format": FORMAT_VERSION,
        "model": "vgt",
        "files": files,
        "geometry": {"source": geometry_source, "sha256": geo.sha256, "params": geo.as_dict()},
        "codegen": {
            "source": codegen_source,
            "files": list(DERIVATION_SOURCES),
            "sha256": prov["codegen_sha256"],
        },
        "tools": tools,
        "c_source": c_path.name,
        "c_header": h_path.name,
        "map_chunk": MAP_CHUNK,
        "sim_chunk": SIM_CHUNK,
        "functions": functions,
    }
    (target / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


def _is_mapped(f: ca.Function) -> bool:
    """A function of states (vector inputs only) gets a ``_map`` form; constants do not."""
    return f.n_in() > 0 and all(f.sparsity_in(i).size2() == 1 for i in range(f.n_in()))


STEP_PREFIXES = ("vgt_cfc_step_", "vgt_p_cfc_step_")
# The carried states of a step: input name -> output name (mapaccum's accumulated pairs).
CARRIED = {"x": "x_next", "qm": "qm_next"}


def _is_step(f: ca.Function) -> bool:
    """A closed-loop step (baked or parametric): it gets a ``_acc`` C loop."""
    return f.name().startswith(STEP_PREFIXES)


def _accumulated(f: ca.Function) -> ca.Function:
    """``<name>_acc``: SIM_CHUNK steps of ``f`` in one call, its carried states (CARRIED) fed
    from one step to the next."""
    ins = [f.name_in(i) for i in range(f.n_in())]
    outs = [f.name_out(i) for i in range(f.n_out())]
    acc_in = [ins.index(k) for k in CARRIED if k in ins]
    acc_out = [outs.index(CARRIED[k]) for k in CARRIED if k in ins]
    if acc_in == [0] and acc_out == [0]:
        return f.mapaccum(f"{f.name()}_acc", SIM_CHUNK)  # the baked steps' form, as before
    return f.mapaccum(f"{f.name()}_acc", SIM_CHUNK, acc_in, acc_out, {})
