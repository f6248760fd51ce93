"""generated/: the three evaluators agree, stale or damaged code is refused, codegen is
deterministic (from any clone location) and atomic, its manifest (format 2) lists and hashes
every file, each generated C function carries its provenance block, bad geometry files are
refused with a message naming key and rule."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import vgt_sym
from codegen.geometry import GeometryError, canonical_sha256, load_geometry
from codegen.numpy_forms import NumpyForms
from codegen.outdir import replace_dir_atomically
from codegen.to_casadi import operation_counts
from tests import gen_format2
from tests.conftest import GEOMETRY, ROOT
from vgt_sym.loader import CARRIED


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Path:
    """One `python -m codegen` run (about 10 s) in a copy of the repository's layout at another
    location, as from another clone: clone/codegen (the package, geometry.toml) ->
    clone/generated, with the default arguments."""
    clone = tmp_path_factory.mktemp("clone")
    (clone / "codegen").mkdir()
    for p in (ROOT / "codegen").iterdir():
        if p.suffix in (".py", ".toml"):
            shutil.copy(p, clone / "codegen" / p.name)
    proc = subprocess.run([sys.executable, "-m", "codegen"], cwd=clone, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return clone / "generated"


def test_compiled_serialized_and_sympy_forms_agree(model, states):
    q, qd = states
    serialized = vgt_sym.load(backend="serialized")
    assert model.backend == "compiled" and serialized.backend == "serialized"
    forms = NumpyForms(ROOT / "generated")
    m_c, c_c = model.mc(q, qd)
    m_s, c_s = serialized.mc(q, qd)
    m_y, c_y = forms.mc(q, qd)
    for a, b in ((m_c, m_s), (c_c, c_s), (m_c, m_y), (c_c, c_y)):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(model.jacobian(q), forms.jacobian(q), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(model.passive(q), forms.passive(q), atol=1e-14)


def test_model_is_read_only(model):
    with pytest.raises(AttributeError, match="read-only"):
        model.params = None
    with pytest.raises(ValueError):
        model.params.s_min[0] = 0.0
    with pytest.raises(TypeError):
        model.params.bodies["2"]["m"] = 1.0


def _copy_tree(tmp_path: Path) -> Path:
    """A copy of the repository's generated/ and its geometry file, laid out as in the repo."""
    (tmp_path / "codegen").mkdir()
    shutil.copy(GEOMETRY, tmp_path / "codegen" / "geometry.toml")
    return gen_format2.make(tmp_path / "generated", geometry=tmp_path / "codegen" / "geometry.toml")


def test_stale_manifest_is_refused(tmp_path):
    gdir = _copy_tree(tmp_path)
    vgt_sym.load(gdir)  # the copy is consistent
    geo = tmp_path / "codegen" / "geometry.toml"
    geo.write_text(geo.read_text().replace("b = 0.142", "b = 0.150"))
    with pytest.raises(vgt_sym.GeneratedCodeError, match="stale.*make codegen"):
        vgt_sym.load(gdir)


def test_damaged_generated_code_is_refused(tmp_path):
    gdir = _copy_tree(tmp_path)
    c_file = gdir / "vgt_model.c"
    c_file.write_text(c_file.read_text() + "\n/* edited */\n")
    with pytest.raises(vgt_sym.GeneratedCodeError, match="does not match manifest"):
        vgt_sym.load(gdir)
    with pytest.raises(vgt_sym.GeneratedCodeError, match="make codegen"):
        vgt_sym.load(tmp_path / "nowhere")


BAD_GEOMETRIES = [
    ("b = 0.142", "", r"missing key 'geometry.b'"),
    ("d = 0.128", "d = -0.128", r"'geometry.d' = -0.128 must be > 0"),
    ("s2_min = 0.210", "s2_min = 0.400", r"'geometry.s2_min' = 0.4 must be smaller"),
    ("m = 0.300", 'm = "heavy"', r"'bodies.2.m' = 'heavy' must be a number"),
    ("[bodies.8]", "[bodies.9]", r"unknown bodies \['9'\]"),
    ("s3_min = 0.341", "s3_min = 0.90", r"s3_min' = 0.9 must be smaller"),
    ("s3_max = 0.435", "s3_max = 1.5", r"cannot be assembled anywhere.*\|s3 - s2\| < 2b"),
]


@pytest.mark.parametrize(("old", "new", "message"), BAD_GEOMETRIES)
def test_bad_geometry_is_refused(tmp_path, old, new, message):
    text = GEOMETRY.read_text()
    assert old in text
    if "s3_max = 1.5" in new:  # strokes far beyond what the triangles can close
        text = text.replace("s3_min = 0.341", "s3_min = 1.2")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(GeometryError, match=message):
        load_geometry(bad)


def test_codegen_refusal_and_failure_leave_generated_intact(tmp_path, fresh):
    out = tmp_path / "gen"
    shutil.copytree(fresh, out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    bad = tmp_path / "bad.toml"
    bad.write_text(GEOMETRY.read_text().replace("d = 0.128", "d = 0"))
    proc = subprocess.run([sys.executable, "-m", "codegen", "--geometry", str(bad), "--out",
                           str(out)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2
    assert "'geometry.d' = 0.0 must be > 0" in proc.stderr
    assert f"({out} was left as it was)" in proc.stderr

    def failing_writer(tmp: Path) -> None:
        (tmp / "manifest.json").write_text("half")
        raise KeyboardInterrupt  # as if interrupted halfway

    with pytest.raises(KeyboardInterrupt):
        replace_dir_atomically(out, failing_writer)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert not list(tmp_path.glob(".gen.new-*"))  # the half-written directory is gone


def _files(directory: Path) -> dict[str, bytes]:
    return {p.relative_to(directory).as_posix(): p.read_bytes()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def test_codegen_is_deterministic_and_generated_is_current(fresh):
    """A fresh run in another location reproduces the checked-in generated/ byte for byte: the
    output holds no date, no absolute path, nothing of the checkout's location."""
    committed, new = _files(ROOT / "generated"), _files(fresh)
    assert sorted(committed) == sorted(new)
    for rel in committed:
        assert new[rel] == committed[rel], rel
    assert str(ROOT) not in committed["manifest.json"].decode()
    assert str(fresh.parent) not in new["vgt_model.c"].decode()


def test_manifest_format_2_lists_and_hashes_every_file(fresh):
    text = (fresh / "manifest.json").read_text()
    m = json.loads(text)
    assert text == json.dumps(m, indent=1, sort_keys=True) + "\n"
    assert set(m) == {"format", "model", "files", "geometry", "codegen", "c_source", "c_header",
                      "map_chunk", "sim_chunk", "tools", "functions"}
    assert m["format"] == 2 and m["model"] == "vgt"
    on_disk = _files(fresh)
    assert set(m["files"]) == set(on_disk) - {"manifest.json"}
    for rel, sha in m["files"].items():
        assert not rel.startswith("/") and ".." not in rel.split("/") and "\\" not in rel
        assert hashlib.sha256(on_disk[rel]).hexdigest() == sha, rel
    assert {m["c_source"], m["c_header"]} <= set(m["files"])
    assert all(f["serialized"] in m["files"] for f in m["functions"])

    # Sources relative to the generated directory; the codegen hash recomputable from them.
    geo, cg = m["geometry"], m["codegen"]
    assert (geo["source"], cg["source"]) == ("../codegen/geometry.toml", "../codegen")
    source = (fresh / geo["source"]).resolve()
    assert source == fresh.parent / "codegen" / "geometry.toml"
    assert geo["sha256"] == canonical_sha256(source.read_text())
    assert on_disk["geometry.toml"] == source.read_bytes()  # a copy of the (small) file
    assert geo["params"] == load_geometry(source).as_dict()
    h = hashlib.sha256()
    for name in cg["files"]:
        h.update(name.encode())
        h.update((fresh / cg["source"] / name).read_bytes())
    assert cg["sha256"] == h.hexdigest()
    # Every module of the derivation is hashed (a new one left out would never make generated/
    # stale); only the CLI, the output-directory handling and the lambdify reader are not.
    not_derivation = {"__init__.py", "__main__.py", "outdir.py", "numpy_forms.py"}
    modules = {p.name for p in (ROOT / "codegen").glob("*.py")} - not_derivation
    assert set(cg["files"]) == modules and len(cg["files"]) == len(modules)


def _param_vector(params: dict) -> list[float]:
    """MANIFEST_SCHEMA.md's order of vgt_params, written out independently of codegen."""
    v = [params["b"], params["d"], *params["s_min"], *params["s_max"], params["c"]]
    for bid in ("2", "3", "4", "5", "6", "7", "8"):
        v += [params["bodies"][bid][k] for k in ("m", "I", "rho_c")]
    return v


def test_vgt_params_holds_the_manifest_params_in_c_and_serialized(fresh, tmp_path):
    m = json.loads((fresh / "manifest.json").read_text())
    entry = next(f for f in m["functions"] if f["name"] == "vgt_params")
    assert entry["inputs"] == [] and [o["shape"] for o in entry["outputs"]] == [[30, 1]]
    assert "map" not in entry and entry["serialized"] in m["files"]
    expected = np.array(_param_vector(m["geometry"]["params"]))
    serialized = ca.Function.load(str(fresh / entry["serialized"]))
    assert np.array_equal(np.array(serialized()["params"]).ravel(), expected)
    # The compiled C (with the header, provenance blocks and all, included by a caller).
    driver = tmp_path / "driver.c"
    driver.write_text('#include "vgt_model.h"\nint call_params(const casadi_real** a, '
                      'casadi_real** r) { return vgt_params(a, r, 0, 0, 0); }\n')
    lib = tmp_path / "libvgt.so"
    subprocess.run([shutil.which("cc") or "gcc", "-O0", "-shared", "-fPIC", "-I", str(fresh),
                    str(fresh / "vgt_model.c"), str(driver), "-o", str(lib), "-lm"], check=True)
    compiled = ca.external("vgt_params", str(lib))
    assert np.array_equal(np.array(compiled()["params"]).ravel(), expected)


BLOCK = re.compile(r"/\*\n \* -{20,}\n \* (\w+): (.*?)\n \*/\n(.*)\n", re.S)


def _blocks(text: str) -> dict[str, tuple[str, str]]:
    """name -> (provenance block, the line after it) for every block in a C file."""
    found: dict[str, tuple[str, str]] = {}
    pos = 0
    while (mt := BLOCK.search(text, pos)) is not None:
        name = mt.group(1)
        assert name not in found, f"two blocks for {name}"
        found[name] = (mt.group(2), mt.group(3).split("\n", 1)[0])
        pos = mt.end(2)
    return found


def _parse_block(block: str) -> dict:
    """The numbers and names of a block: args (name, rows, cols), op counts, hashes, tools."""
    ins, _, rest = block.partition("\n * outputs:")
    args = [re.findall(r"^ \*   (\w+) +(\d+)x(\d+) ", part, re.M) for part in (ins, rest)]
    ops = re.search(r"operations: (\d+) before CSE .*?, (\d+) after CSE", block)
    tools = re.search(r"tools: (.*)", block).group(1)
    return {
        "inputs": [(n, int(r), int(c)) for n, r, c in args[0]],
        "outputs": [(n, int(r), int(c)) for n, r, c in args[1]],
        "ops": None if ops is None else (int(ops.group(1)), int(ops.group(2))),
        "geometry": re.search(r"geometry sha256: ([0-9a-f]{64})", block).group(1),
        "codegen": re.search(r"codegen sha256: ([0-9a-f]{64})", block).group(1),
        "tools": dict(t.split(" ", 1) for t in tools.split(", ")),
    }


def test_every_generated_function_has_its_provenance_block(fresh):
    """Above each function in vgt_model.c and each prototype in vgt_model.h: its inputs and
    outputs (names, shapes), operation counts before/after CSE equal to the manifest's and to
    a recount of the serialized function, the geometry and codegen hashes and tool versions."""
    m = json.loads((fresh / "manifest.json").read_text())
    expected = {}
    for f in m["functions"]:
        args = {k: [(a["name"], *a["shape"]) for a in f[k]] for k in ("inputs", "outputs")}
        fn = ca.Function.load(str(fresh / f["serialized"]))
        assert operation_counts(fn) == {"ops_tree": f["ops_tree"], "ops_cse": f["ops_cse"]}
        expected[f["name"]] = {**args, "ops": (f["ops_tree"], f["ops_cse"])}
        for key, n in (("map", m["map_chunk"]), ("accumulated", m["sim_chunk"])):
            if key in f:
                batched = {k: [(a, r, c * n) for a, r, c in v] for k, v in args.items()}
                if key == "accumulated":  # the states are carried, not batched (x; qm of
                    # the parametric steps, the encoder's reading)
                    for i, a in enumerate(args["inputs"]):
                        if i == 0 or a[0] in CARRIED:
                            batched["inputs"][i] = a
                expected[f[key]] = {**batched, "ops": None}
    # every function, its generated C map and its accumulated closed-loop form
    assert len(expected) > len(m["functions"])
    for fname, prefix in ((m["c_source"], "/* {}:("), (m["c_header"], "int {}(")):
        blocks = _blocks((fresh / fname).read_text())
        assert set(blocks) == set(expected), fname
        for name, want in expected.items():
            block, after = blocks[name]
            assert after.startswith(prefix.format(name)), (fname, name, after)
            got = _parse_block(block)
            assert got["geometry"] == m["geometry"]["sha256"]
            assert got["codegen"] == m["codegen"]["sha256"]
            assert got["tools"] == m["tools"]
            assert {k: got[k] for k in ("inputs", "outputs", "ops")} == want, (fname, name)


def test_no_compiler_falls_back_to_serialized_with_one_warning(monkeypatch, tmp_path, states):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.warns(RuntimeWarning, match="no C compiler found") as caught:
        fallback = vgt_sym.load()
    assert len(caught) == 1  # one warning per load, not one per function
    assert fallback.backend == "serialized"
    q, qd = states
    monkeypatch.delenv("CC")
    np.testing.assert_allclose(fallback.mc(q[:5], qd[:5])[0], vgt_sym.load().mc(q[:5], qd[:5])[0],
                               rtol=1e-12)


def test_another_geometry_regenerates_and_matches_the_reference(tmp_path):
    """`make codegen GEOMETRY=...`: a different geometry (and a box that does not assemble
    everywhere) gives a model that agrees with the independent reference for that geometry."""
    from tests import reference_model as ref

    text = GEOMETRY.read_text()
    for old, new in (("b = 0.142", "b = 0.160"), ("d = 0.128", "d = 0.110"),
                     ("s3_max = 0.435", "s3_max = 0.450"), ("rho_c = 0.142", "rho_c = 0.100"),
                     ("c = 50.0", "c = 20.0"), ("m = 1.772", "m = 2.5")):
        assert old in text
        text = text.replace(old, new)
    geo = tmp_path / "other.toml"
    geo.write_text(text)
    out = tmp_path / "gen"
    proc = subprocess.run([sys.executable, "-m", "codegen", "--geometry", str(geo), "--out",
                           str(out)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    other = vgt_sym.load(gen_format2.as_format2(out, geo))
    assert other.params.b == 0.160 and other.params.c == 20.0
    params = ref.load_params(geo)
    rng = np.random.default_rng(3)
    q = rng.uniform(other.params.s_min, other.params.s_max, size=(400, 3))
    ok = other.assembles(q)
    assert 0 < ok.mean() < 1  # part of this box does not assemble
    q = q[ok][:8]
    qd = rng.uniform(-0.5, 0.5, size=q.shape)
    for qk, qdk in zip(q, qd):
        m, c = other.mc(qk, qdk)
        np.testing.assert_allclose(m, ref.mass_matrix(qk, params), rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(c, ref.bias(qk, qdk, params), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(other.fk(q), np.c_[ref.fk(q, params)], atol=1e-13)
    # The studies run on it too: the workspace falls back from R1-R6 (not valid when part of
    # the box does not assemble) to a grid estimate, and the orientation extremes are feasible.
    from vgt_sym import workspace

    info = workspace.summary(other)
    assert "grid estimate" in info["area_method"] and info["area_mm2"] > 1e4
    for key in ("q_theta_min", "q_theta_max"):
        qx = np.array(info[key])
        assert other.assembles(qx) and other.in_strokes(qx)
    with pytest.raises(workspace.BoundaryStructureError, match="whole stroke box assembles"):
        workspace.reachable_boundary(other)
