"""Write ``generated/``: C source, serialized CasADi functions, derivation record, manifest.

Output is deterministic (no dates, sorted keys, fixed function order; run with a fixed
PYTHONHASHSEED, as the Makefile does) and atomic: everything is written into a fresh sibling
directory, which then replaces ``generated/`` in one rename-exchange, so a failed or interrupted
run leaves the previous ``generated/`` as it was.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import hashlib
import json
import os
import platform
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import sympy as sp

from . import derive as D
from .build import Derivation, FunctionSpec
from .geometry import Geometry
from .to_casadi import operation_counts

C_BASENAME = "vgt_model"
MAP_CHUNK = 1024  # states per call of each generated <name>_map function
SIM_CHUNK = 500  # closed-loop steps per call of each generated vgt_cfc_step_<integrator>_acc
FORMAT_VERSION = 1
CODEGEN_DIR = Path(__file__).resolve().parent
# The files whose content decides what generated/ holds (not numpy_forms.py, a reader of it).
DERIVATION_SOURCES = ("geometry.py", "derive.py", "to_casadi.py", "build.py", "emit.py",
                      "ga_functions.py")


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


def _provenance(geo: Geometry, rel_source: str) -> str:
    return (
        "/* vgt_sym generated code: VGT planar manipulator (paper Eqs. 1-18, MODEL.md).\n"
        f" * geometry: {rel_source} sha256 {geo.sha256}\n"
        f" * derivation sources sha256 {codegen_sha256()}\n"
        f" * made by: sympy {sp.__version__}, casadi {ca.__version__}\n"
        " * Do not edit: run `make codegen`. Functions and their inputs: manifest.json.\n */\n"
    )


def write_tree(
    target: Path, specs: list[FunctionSpec], der: Derivation, geo: Geometry, rel_source: str
) -> None:
    """Write every file of generated/ into ``target`` (an empty directory)."""
    (target / "functions").mkdir()
    cg = ca.CodeGenerator(f"{C_BASENAME}.c", {"with_header": True})
    for spec in specs:
        cg.add(spec.function)
    for spec in specs:
        # A C loop over MAP_CHUNK states per call: batches run without CasADi's per-element
        # virtual-machine overhead (about 1.3x the throughput of a runtime map). Only for the
        # functions of states (vector inputs), which the Model evaluates in batches.
        f = spec.function
        if all(f.sparsity_in(i).size2() == 1 for i in range(f.n_in())):
            cg.add(f.map(f"{f.name()}_map", "serial", MAP_CHUNK, [], []))
        elif f.name().startswith("vgt_cfc_step_"):
            # SIM_CHUNK closed-loop steps in one C loop (the state carried from step to step).
            cg.add(f.mapaccum(f"{f.name()}_acc", SIM_CHUNK))
    cwd = os.getcwd()
    try:
        os.chdir(target)  # CasADi writes into the working directory
        cg.generate()
    finally:
        os.chdir(cwd)
    c_path = target / f"{C_BASENAME}.c"
    c_path.write_text(_provenance(geo, rel_source) + c_path.read_text())

    functions = []
    for spec in specs:
        f = spec.function
        ser = f"functions/{f.name()}.casadi"
        f.save(str(target / ser))
        functions.append(
            {
                "name": f.name(),
                "doc": spec.doc,
                "inputs": [
                    {"name": f.name_in(i), "shape": _shape(f.sparsity_in(i)),
                     "doc": spec.inputs[f.name_in(i)]}
                    for i in range(f.n_in())
                ],
                "outputs": [
                    {"name": f.name_out(i), "shape": _shape(f.sparsity_out(i)),
                     "doc": spec.outputs[f.name_out(i)]}
                    for i in range(f.n_out())
                ],
                "serialized": ser,
                **({"map": f"{f.name()}_map"} if all(
                    f.sparsity_in(i).size2() == 1 for i in range(f.n_in())) else {}),
                **({"accumulated": f"{f.name()}_acc"}
                   if f.name().startswith("vgt_cfc_step_") else {}),
                **operation_counts(f),
            }
        )
    shutil.copyfile(geo.source, target / "geometry.toml")
    (target / "derivation.json").write_text(
        json.dumps(derivation_record(der), indent=1, sort_keys=True) + "\n"
    )
    manifest = {
        "format": FORMAT_VERSION,
        "model": "vgt",
        "geometry": {"source": rel_source, "sha256": geo.sha256, "params": geo.as_dict()},
        "codegen_sha256": codegen_sha256(),
        "tools": {
            "python": ".".join(platform.python_version_tuple()[:2]),
            "sympy": sp.__version__,
            "casadi": ca.__version__,
        },
        "c_source": f"{C_BASENAME}.c",
        "c_header": f"{C_BASENAME}.h",
        "c_sha256": hashlib.sha256(c_path.read_bytes()).hexdigest(),
        "map_chunk": MAP_CHUNK,
        "sim_chunk": SIM_CHUNK,
        "functions": functions,
        "op_counts_note": "ops_tree: arithmetic operations if every output were written as an "
        "expression tree with no shared subexpressions; ops_cse: operations CasADi executes "
        "after common-subexpression elimination",
    }
    (target / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two directories (Linux renameat2 RENAME_EXCHANGE); False if unsupported."""
    libc_name = ctypes.util.find_library("c")
    if not libc_name:
        return False
    libc = ctypes.CDLL(libc_name, use_errno=True)
    if not hasattr(libc, "renameat2"):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = libc.renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    return rc == 0


def replace_dir_atomically(out: Path, writer) -> None:
    """Run ``writer(tmpdir)`` and, only if it succeeds, make tmpdir the new ``out``."""
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; generated/ is a normal checked-in folder
    try:
        writer(tmp)
        if out.exists():
            if not _exchange(tmp, out):
                old = out.with_name(f".{out.name}.old")
                shutil.rmtree(old, ignore_errors=True)
                os.rename(out, old)
                os.rename(tmp, out)
                tmp = old
        else:
            os.rename(tmp, out)
            return
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
