"""Test fixture: a generated directory in manifest format 2 (MANIFEST_SCHEMA.md).

The loader reads format 2 only. Where the checked-in ``generated/`` is still format 1 (made by
the codegen before format 2), :func:`make` converts it into a format-2 copy: the serialized
functions are kept byte for byte, ``vgt_params`` (the manifest's parameters as a CasADi
function) is added, and the C source is regenerated from the serialized functions with
``casadi.CodeGenerator`` (the same numbers; only the text may differ). Where ``generated/`` is
already format 2, :func:`make` copies it. Either way the copy is laid out like any directory
made by ``make codegen OUT=...``: its geometry and codegen sources are given relative to it.

Usage: ``python -m tests.gen_format2 OUT`` (``OUT`` must not exist).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tomllib
from pathlib import Path

import casadi as ca

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated"
GEOMETRY = ROOT / "codegen" / "geometry.toml"
CODEGEN = ROOT / "codegen"
# The derivation sources hashed into "codegen.sha256" (codegen/emit.py's DERIVATION_SOURCES).
DERIVATION_SOURCES = ("geometry.py", "derive.py", "to_casadi.py", "build.py", "emit.py")
BODY_IDS = ("2", "3", "4", "5", "6", "7", "8")


def canonical_sha256(text: str) -> str:
    """The schema's canonical geometry hash (written independently of the loader's)."""
    data = tomllib.loads(text)
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":"),
                                     allow_nan=False).encode()).hexdigest()


def codegen_sha256(codegen_dir: Path, names=DERIVATION_SOURCES) -> str:
    h = hashlib.sha256()
    for name in names:
        h.update(name.encode())
        h.update((codegen_dir / name).read_bytes())
    return h.hexdigest()


def params_vector(params: dict) -> list[float]:
    """b, d, s1..3_min, s1..3_max, c, then m, I, rho_c of bodies 2..8 (the schema's order)."""
    out = [params["b"], params["d"], *params["s_min"], *params["s_max"], params["c"]]
    for bid in BODY_IDS:
        body = params["bodies"][bid]
        out += [body["m"], body["I"], body["rho_c"]]
    return [float(v) for v in out]


def _relative(target: Path, start: Path) -> str:
    try:
        return Path(os.path.relpath(target.resolve(), start.resolve())).as_posix()
    except ValueError:  # another drive
        return target.resolve().as_posix()


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_manifest(out: Path, manifest: dict) -> None:
    """Recompute "files" from what ``out`` holds and write manifest.json as codegen does."""
    manifest["files"] = {
        p.relative_to(out).as_posix(): _sha(p)
        for p in sorted(out.rglob("*")) if p.is_file() and p.name != "manifest.json"
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def convert(src: Path, out: Path, geometry: Path = GEOMETRY, codegen_dir: Path = CODEGEN) -> Path:
    """Write the format-2 form of the format-1 directory ``src`` into ``out`` (absent)."""
    old = json.loads((src / "manifest.json").read_text())
    assert old["format"] == 1, old["format"]
    out.mkdir(parents=True)
    (out / "functions").mkdir()
    functions = {}
    for entry in old["functions"]:
        functions[entry["name"]] = ca.Function.load(str(src / entry["serialized"]))
        shutil.copyfile(src / entry["serialized"], out / entry["serialized"])
    params = old["geometry"]["params"]
    vec = params_vector(params)
    vgt_params = ca.Function("vgt_params", [], [ca.SX(ca.DM(vec))], [], ["params"])
    vgt_params.save(str(out / "functions" / "vgt_params.casadi"))

    cg = ca.CodeGenerator(f"{Path(old['c_source']).stem}.c", {"with_header": True})
    for f in (*functions.values(), vgt_params):
        cg.add(f)
    for entry in old["functions"]:
        f = functions[entry["name"]]
        if "map" in entry:
            cg.add(f.map(entry["map"], "serial", old["map_chunk"], [], []))
        if "accumulated" in entry:
            cg.add(f.mapaccum(entry["accumulated"], old["sim_chunk"]))
    cg.generate(str(out) + os.sep)
    # The provenance block of the original C file (it names no path of this copy, so the
    # compiled library of every copy is the same cached file).
    text = (src / old["c_source"]).read_text()
    provenance = text[: text.index("*/\n") + 3]
    c_path = out / old["c_source"]
    c_path.write_text(provenance + c_path.read_text())
    for name in ("derivation.json", "geometry.toml"):
        shutil.copyfile(src / name, out / name)

    manifest = {k: v for k, v in old.items() if k not in ("c_sha256", "codegen_sha256")}
    manifest["format"] = 2
    manifest["geometry"] = {
        "source": _relative(geometry, out),
        "sha256": canonical_sha256(geometry.read_text()),
        "params": params,
    }
    manifest["codegen"] = {
        "source": _relative(codegen_dir, out),
        "files": list(DERIVATION_SOURCES),
        "sha256": codegen_sha256(codegen_dir),
    }
    manifest["functions"] = [*old["functions"], {
        "name": "vgt_params",
        "doc": "the parameters baked into the generated code: b, d, s1..s3_min, s1..s3_max, c, "
               "then m, I, rho_c of bodies 2..8",
        "inputs": [],
        "outputs": [{"name": "params", "shape": [len(vec), 1],
                     "doc": "[m, m, m x3, m x3, N s/m, (kg, kg m^2, m) x 7]"}],
        "serialized": "functions/vgt_params.casadi",
        "ops_cse": 0,
        "ops_tree": 0,
    }]
    write_manifest(out, manifest)
    return out


def relocate(src: Path, out: Path, geometry: Path = GEOMETRY, codegen_dir: Path = CODEGEN) -> Path:
    """Copy the format-2 directory ``src`` to ``out``, its sources given relative to ``out``."""
    shutil.copytree(src, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["geometry"]["source"] = _relative(geometry, out)
    manifest["codegen"]["source"] = _relative(codegen_dir, out)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return out


def make(out: Path, geometry: Path = GEOMETRY, codegen_dir: Path = CODEGEN) -> Path:
    """A format-2 generated directory at ``out`` (absent) made from the checked-in generated/."""
    out = Path(out)
    fmt = json.loads((GENERATED / "manifest.json").read_text()).get("format")
    if fmt == 1:
        return convert(GENERATED, out, geometry, codegen_dir)
    return relocate(GENERATED, out, geometry, codegen_dir)


def as_format2(out: Path, geometry: Path, codegen_dir: Path = CODEGEN) -> Path:
    """``out`` as written by ``python -m codegen``, in format 2 (converted into a sibling
    ``<out>-format2`` while codegen still writes format 1)."""
    out = Path(out)
    if json.loads((out / "manifest.json").read_text()).get("format") != 1:
        return out
    return convert(out, out.with_name(out.name + "-format2"), geometry, codegen_dir)


if __name__ == "__main__":
    print(make(Path(sys.argv[1])))
