"""Issue 7 rows 7-18 and issue 8 items 6-7: what load() refuses, repairs and falls back from.

Each test works on its own copy of generated/ (format 2, tests/gen_format2.py) and, where a
compiled library is involved, its own VGT_SYM_CACHE; nothing here touches the session's.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import vgt_sym
from tests import gen_format2
from tests.conftest import GEOMETRY, ROOT
from vgt_sym import compiled, loader
from vgt_sym import manifest as mf
from vgt_sym.errors import BuildError, GeneratedCodeError

Q = np.array([[0.25, 0.25, 0.37], [0.3, 0.22, 0.4]])


# --- helpers -----------------------------------------------------------------------------------
@pytest.fixture
def gen(tmp_path) -> Path:
    """A format-2 generated directory made from its own geometry file tmp/codegen/geometry.toml
    (derivation sources: the checkout's codegen/)."""
    (tmp_path / "codegen").mkdir()
    shutil.copy(GEOMETRY, tmp_path / "codegen" / "geometry.toml")
    return gen_format2.make(tmp_path / "generated", geometry=tmp_path / "codegen" / "geometry.toml")


@pytest.fixture(scope="module")
def primed_cache(tmp_path_factory) -> Path:
    """A cache holding the verified library of the format-2 copy (built once per module)."""
    cache = tmp_path_factory.mktemp("cache")
    gdir = gen_format2.make(tmp_path_factory.mktemp("g") / "generated")
    old = os.environ.get("VGT_SYM_CACHE")
    os.environ["VGT_SYM_CACHE"] = str(cache)
    try:
        assert vgt_sym.load(gdir).backend == "compiled"
    finally:
        if old is None:
            del os.environ["VGT_SYM_CACHE"]
        else:
            os.environ["VGT_SYM_CACHE"] = old
    return cache


@pytest.fixture
def cache(tmp_path, primed_cache, monkeypatch) -> Path:
    """A private copy of the primed cache, as VGT_SYM_CACHE."""
    d = tmp_path / "cache"
    shutil.copytree(primed_cache, d)
    monkeypatch.setenv("VGT_SYM_CACHE", str(d))
    return d


def model_library(cache: Path) -> Path:
    (lib,) = cache.glob("vgt_model-*.so")
    return lib


def read_m(gdir: Path) -> dict:
    return json.loads((gdir / "manifest.json").read_text())


def write_m(gdir: Path, m: dict) -> None:
    (gdir / "manifest.json").write_text(json.dumps(m, indent=1, sort_keys=True) + "\n")


def rehash(gdir: Path, *rels: str) -> None:
    """Make the manifest list the current sha256 of ``rels`` (a consistent tampering)."""
    m = read_m(gdir)
    for rel in rels:
        m["files"][rel] = hashlib.sha256((gdir / rel).read_bytes()).hexdigest()
    write_m(gdir, m)


TINY_C = "int vgt_tiny(void) { return 42; }\n"


def run_py(code: str, env_extra: dict, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("VGT_SYM_CACHE",)}
    env.update(env_extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "src")])
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                          capture_output=True, text=True, timeout=timeout)


# --- row 7: every path stays inside the directory -----------------------------------------------
def _outside_c(tmp_path: Path) -> tuple[str, str]:
    """An outside C file whose constructor would leave a marker if it were ever compiled and
    loaded; returns (its path relative to the generated dir, its sha256)."""
    evil = tmp_path / "outside" / "evil.c"
    evil.parent.mkdir()
    marker = tmp_path / "ran"
    evil.write_text(f'#include <stdio.h>\n__attribute__((constructor)) static void x(void) '
                    f'{{ fopen("{marker}", "w"); }}\n')
    return "../outside/evil.c", hashlib.sha256(evil.read_bytes()).hexdigest()


@pytest.mark.parametrize("case", ["c_source_dotdot", "c_source_absolute", "serialized_dotdot",
                                  "serialized_absolute", "symlink_out", "backslash"])
def test_row7_manifest_paths_stay_inside_the_directory(gen, tmp_path, cache, case):
    m = read_m(gen)
    if case == "c_source_dotdot":
        rel, sha = _outside_c(tmp_path)
        m["files"][rel] = sha
        m["c_source"] = rel
        field = "files.../outside/evil.c"
    elif case == "c_source_absolute":
        m["files"]["/etc/passwd"] = hashlib.sha256(b"").hexdigest()
        m["c_source"] = "/etc/passwd"
        field = "files./etc/passwd"
    elif case == "serialized_dotdot":
        outside = tmp_path / "x.casadi"
        shutil.copy(gen / "functions" / "vgt_fk.casadi", outside)
        m["files"]["../x.casadi"] = hashlib.sha256(outside.read_bytes()).hexdigest()
        m["functions"][2]["serialized"] = "../x.casadi"
        field = "files.../x.casadi"
    elif case == "serialized_absolute":
        m["functions"][2]["serialized"] = "/etc/passwd"
        field = "functions[2] (vgt_fk).serialized"
    elif case == "backslash":
        m["files"]["functions\\vgt_fk.casadi"] = m["files"]["functions/vgt_fk.casadi"]
        field = "files.functions\\vgt_fk.casadi"
    else:  # a listed file that is a symlink to a file outside, with the outside file's hash
        outside = tmp_path / "outside.casadi"
        shutil.copy(gen / "functions" / "vgt_fk.casadi", outside)
        (gen / "functions" / "vgt_fk.casadi").unlink()
        (gen / "functions" / "vgt_fk.casadi").symlink_to(outside)
        field = None
    write_m(gen, m)
    before = sorted(p.name for p in cache.iterdir())
    with pytest.raises(GeneratedCodeError) as err:
        vgt_sym.load(gen)
    msg = str(err.value)
    if field is not None:
        assert f"field '{field}'" in msg and "relative posix path" in msg, msg
    else:
        assert "outside" in msg and str(gen) in msg, msg
    assert not (tmp_path / "ran").exists()  # nothing outside was compiled or run
    assert sorted(p.name for p in cache.iterdir()) == before  # nothing was compiled at all


def test_row7_symlinks_inside_the_directory_are_followed(gen, cache):
    real = gen / "functions" / "real_fk.casadi"
    (gen / "functions" / "vgt_fk.casadi").rename(real)
    (gen / "functions" / "vgt_fk.casadi").symlink_to("real_fk.casadi")
    assert vgt_sym.load(gen).fk(Q[0]).shape == (3,)


# --- row 8 / 15: the cached library is checked before it is loaded ------------------------------
def test_row8_replaced_cached_library_is_rebuilt_not_loaded(gen, cache, tmp_path, model):
    lib = model_library(cache)
    sidecar = lib.with_name(lib.name + ".json")
    assert compiled.verify(lib, json.loads(sidecar.read_text())["key"])
    # Another library of the same name, whose constructor leaves a marker when loaded.
    marker = tmp_path / "foreign-ran"
    src = tmp_path / "foreign.c"
    src.write_text(f'#include <stdio.h>\n__attribute__((constructor)) static void x(void) '
                   f'{{ fopen("{marker}", "w"); }}\nint vgt_fk(void) {{ return 0; }}\n')
    subprocess.run(["cc", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    foreign = lib.read_bytes()
    loaded = vgt_sym.load(gen)
    assert not marker.exists()
    assert loaded.backend == "compiled"
    np.testing.assert_array_equal(loaded.fk(Q), model.fk(Q))
    assert lib.read_bytes() != foreign
    assert json.loads(sidecar.read_text())["sha256"] == hashlib.sha256(lib.read_bytes()).hexdigest()


def test_row8_a_library_without_a_valid_sidecar_is_never_trusted(gen, cache):
    lib = model_library(cache)
    sidecar = lib.with_name(lib.name + ".json")
    meta = json.loads(sidecar.read_text())
    assert compiled.verify(lib, meta["key"])
    assert not compiled.verify(lib, "another-key")
    for damaged in ("{not json", "[]", json.dumps({**meta, "sha256": "0" * 64}),
                    json.dumps({**meta, "size": meta["size"] + 1})):
        sidecar.write_text(damaged)
        assert not compiled.verify(lib, meta["key"])
    sidecar.unlink()
    assert not compiled.verify(lib, meta["key"])
    assert vgt_sym.load(gen).backend == "compiled"  # rebuilt, with a new sidecar
    assert compiled.verify(lib, meta["key"])


def test_row15_truncated_cached_library_is_rebuilt_in_a_fresh_process(gen, cache, model):
    lib = model_library(cache)
    key = json.loads(lib.with_name(lib.name + ".json").read_text())["key"]
    good = lib.read_bytes()
    for size in (0, 4096, 200000):
        lib.write_bytes(good[:size])
        assert not compiled.verify(lib, key)
    with open(lib, "r+b") as fh:  # truncated in place, as a full disk or a killed copy would
        fh.truncate(100000)
    code = f"""
        import warnings, numpy as np, vgt_sym
        warnings.simplefilter("error")
        m = vgt_sym.load({str(gen)!r})
        assert m.backend == "compiled", m.backend
        print(m.fk(np.array([0.25, 0.25, 0.37])).tolist())
    """
    proc = run_py(code, {"VGT_SYM_CACHE": str(cache), "VGT_SYM_GENERATED": str(gen)})
    assert proc.returncode == 0, (proc.returncode, proc.stderr)  # was -7 / 135: SIGBUS
    assert json.loads(proc.stdout) == model.fk(Q[0]).tolist()
    assert lib.stat().st_size > 200000


# --- rows 9-11: staleness against the source, found relative to the directory -----------------
def test_row9_stale_geometry_is_refused_with_the_exact_command(tmp_path, cache):
    geo = tmp_path / "codegen" / "geometry.toml"
    geo.parent.mkdir()
    shutil.copy(GEOMETRY, geo)
    out = tmp_path / "elsewhere" / "deep" / "gen"  # OUT's parent is not the geometry's
    gen_format2.make(out, geometry=geo)
    assert read_m(out)["geometry"]["source"] == "../../../codegen/geometry.toml"
    vgt_sym.load(out)
    geo.write_text(geo.read_text().replace("b = 0.142", "b = 0.150"))
    with pytest.raises(GeneratedCodeError, match="is stale") as err:
        vgt_sym.load(out)
    assert f"`make codegen GEOMETRY={geo.resolve()} OUT={out.resolve()}`" in str(err.value)


def test_row10_missing_sources_warn_naming_the_path(gen, tmp_path, cache, model):
    geo = tmp_path / "codegen" / "geometry.toml"
    geo.rename(tmp_path / "moved.toml")
    with pytest.warns(RuntimeWarning, match="cannot check whether") as caught:
        loaded = vgt_sym.load(gen)
    assert len(caught) == 1
    assert str(geo) in str(caught[0].message)
    assert caught[0].filename == __file__  # at the caller's line: shown once per location
    np.testing.assert_array_equal(loaded.fk(Q), model.fk(Q))
    # The same for the derivation sources: a directory made by a codegen/ that is gone.
    m = read_m(gen)
    m["codegen"]["source"] = "../no-codegen-here"
    write_m(gen, m)
    with pytest.warns(RuntimeWarning) as caught:
        vgt_sym.load(gen)
    assert len(caught) == 1 and str(tmp_path / "no-codegen-here") in str(caught[0].message)
    # An installed copy is marked: its sources were checked when it was built.
    (gen / mf.INSTALLED_MARKER).write_text("")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vgt_sym.load(gen)


def test_row11_comment_only_edit_is_not_stale_a_value_edit_is(gen, tmp_path, cache):
    geo = tmp_path / "codegen" / "geometry.toml"
    text = geo.read_text()
    geo.write_text("# a new comment\n\n" + text.replace("b = 0.142 ", "b   =   0.1420 "))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vgt_sym.load(gen)
    geo.write_text(text.replace("m = 1.772", "m = 1.773"))
    with pytest.raises(GeneratedCodeError, match="is stale"):
        vgt_sym.load(gen)


def test_canonical_hash_agrees_with_the_fixture_and_ignores_layout():
    text = GEOMETRY.read_text()
    assert mf.canonical_geometry_sha256(text) == gen_format2.canonical_sha256(text)
    assert (mf.canonical_geometry_sha256(text) ==
            mf.canonical_geometry_sha256("#x\n" + text.replace(" = ", "=")))
    assert mf.canonical_geometry_sha256(text) != mf.canonical_geometry_sha256(
        text.replace("c = 50.0", "c = 50.5"))


def test_issue8_stale_codegen_sources_are_refused(tmp_path, cache):
    cg = tmp_path / "codegen"
    shutil.copytree(ROOT / "codegen", cg, ignore=shutil.ignore_patterns("__pycache__"))
    out = gen_format2.make(tmp_path / "gen", geometry=cg / "geometry.toml", codegen_dir=cg)
    assert read_m(out)["codegen"]["source"] == "../codegen"
    vgt_sym.load(out)
    (cg / "derive.py").write_text((cg / "derive.py").read_text() + "\n# changed\n")
    with pytest.raises(GeneratedCodeError, match="derivation") as err:
        vgt_sym.load(out)
    assert "is stale" in str(err.value) and str(cg) in str(err.value)
    assert f"make codegen GEOMETRY={cg / 'geometry.toml'} OUT={out}" in str(err.value)


# --- row 12: the map chunk is the compiled map's own -------------------------------------------
@pytest.mark.parametrize(("field", "value"), [("map_chunk", 2048), ("sim_chunk", 400)])
def test_row12_chunk_sizes_are_checked_against_the_compiled_maps(gen, cache, field, value):
    m = read_m(gen)
    m[field] = value
    write_m(gen, m)
    with pytest.raises(GeneratedCodeError, match=f"field '{field}' = {value}.*own sparsity"):
        vgt_sym.load(gen)


def test_row12_batch_evaluator_refuses_a_map_of_another_chunk(model):
    from vgt_sym.evaluate import BatchEvaluator

    f = model.function("vgt_fk")
    with pytest.raises(ValueError, match="not a map of vgt_fk over 2048"):
        BatchEvaluator(f, model.function("vgt_fk_map"), 2048)
    q = np.random.default_rng(0).uniform(model.params.s_min, model.params.s_max, (3000, 3))
    np.testing.assert_array_equal(BatchEvaluator(f, model.function("vgt_fk_map"), 1024)(q)[0],
                                  BatchEvaluator(f)(q)[0])


# --- row 13: each function is the one the manifest names ----------------------------------------
@pytest.mark.parametrize("backend", ["compiled", "serialized"])
def test_row13_swapped_serialized_function_is_refused(gen, cache, backend):
    shutil.copy(gen / "functions" / "vgt_ik.casadi", gen / "functions" / "vgt_fk.casadi")
    with pytest.raises(GeneratedCodeError, match=r"vgt_fk\.casadi: sha256 .* does not match"):
        vgt_sym.load(gen, backend=backend)
    rehash(gen, "functions/vgt_fk.casadi")  # the manifest made to agree: the name still differs
    with pytest.raises(GeneratedCodeError, match=r"vgt_fk\.casadi holds the function 'vgt_ik', "
                                                 r"not 'vgt_fk'"):
        vgt_sym.load(gen, backend=backend)


def test_row13_signature_is_checked_against_the_manifest(gen, cache):
    m = read_m(gen)
    m["functions"][2]["inputs"][0]["shape"] = [4, 1]
    write_m(gen, m)
    with pytest.raises(GeneratedCodeError, match=r"input 0 of vgt_fk is 'q' \(3, 1\), the "
                                                 r"manifest says 'q' \(4, 1\)"):
        vgt_sym.load(gen)


def test_row13_symbolic_is_the_named_function(model):
    for name in ("vgt_fk", "vgt_ik", "vgt_mc"):
        assert model.symbolic(name).name() == name


# --- row 14: params are those of the geometry and of the compiled code -------------------------
@pytest.mark.parametrize(("edit", "field"), [(("b",), "geometry.params.b"),
                                            (("s_max",), "geometry.params.s_max[1]")])
def test_row14_edited_params_are_refused(gen, cache, edit, field):
    m = read_m(gen)
    if edit == ("b",):
        m["geometry"]["params"]["b"] = 1.0
    else:
        m["geometry"]["params"]["s_max"][1] = 0.5
    write_m(gen, m)
    with pytest.raises(GeneratedCodeError, match=rf"field '{re.escape(field)}' = .* but .*"
                                                 rf"geometry\.toml"):
        vgt_sym.load(gen)


@pytest.mark.parametrize("backend", ["compiled", "serialized"])
def test_row14_params_are_checked_against_the_code(gen, tmp_path, cache, backend):
    """Geometry copy, its hash, the source and the params all edited consistently: the numbers
    baked into the code (vgt_params) still give it away."""
    for geo in (gen / "geometry.toml", tmp_path / "codegen" / "geometry.toml"):
        geo.write_text(geo.read_text().replace("b = 0.142", "b = 1.0"))
    m = read_m(gen)
    m["geometry"]["params"]["b"] = 1.0
    m["geometry"]["sha256"] = mf.canonical_geometry_sha256((gen / "geometry.toml").read_text())
    write_m(gen, m)
    rehash(gen, "geometry.toml")
    with pytest.raises(GeneratedCodeError, match=r"'geometry.params.b' = 1.0, but .*"
                                                 r"vgt_params.casadi has 0.142"):
        vgt_sym.load(gen, backend=backend)
    # ... and with a vgt_params.casadi forged to agree, the compiled vgt_params() does not.
    vec = mf.params_vector(m["geometry"]["params"])
    ca.Function("vgt_params", [], [ca.SX(ca.DM(vec))], [], ["params"]).save(
        str(gen / "functions" / "vgt_params.casadi"))
    rehash(gen, "functions/vgt_params.casadi")
    if backend == "compiled":
        with pytest.raises(GeneratedCodeError, match=r"'geometry.params.b' = 1.0, but "
                                                     r"vgt_params\(\) of .*\.so"):
            vgt_sym.load(gen)


# --- row 16: an unusable cache falls back, with one warning -------------------------------------
@pytest.mark.parametrize("kind", ["proc", "file"])
def test_row16_unusable_cache_falls_back_to_a_private_directory(tmp_path, monkeypatch, kind,
                                                                model, primed_cache):
    bad = Path("/proc/x") if kind == "proc" else tmp_path / "a-file"
    if kind == "file":
        bad.write_text("not a directory")
    monkeypatch.setenv("VGT_SYM_CACHE", str(bad / "cache") if kind == "file" else str(bad))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    private = compiled.private_cache_dir()
    assert private.parent == tmp_path
    if kind == "file":  # a private directory left by an earlier fallback is reused
        shutil.copytree(primed_cache, private)
        private.chmod(0o700)
    with pytest.warns(RuntimeWarning, match="is unusable") as caught:
        loaded = vgt_sym.load()
    assert len(caught) == 1 and str(bad) in str(caught[0].message)
    assert loaded.backend == "compiled"
    assert list(private.glob("vgt_model-*.so"))
    assert private.stat().st_mode & 0o077 == 0  # created private
    np.testing.assert_array_equal(loaded.fk(Q), model.fk(Q))


def test_row16_no_usable_cache_at_all_falls_back_to_serialized(tmp_path, monkeypatch, model):
    monkeypatch.setenv("VGT_SYM_CACHE", "/proc/x")
    monkeypatch.setattr(tempfile, "tempdir", "/proc/y")
    with pytest.warns(RuntimeWarning, match="serialized") as caught:
        fallback = vgt_sym.load()
    assert len(caught) == 1
    msg = str(caught[0].message)
    assert "/proc/x" in msg and "/proc/y" in msg
    assert fallback.backend == "serialized"
    np.testing.assert_allclose(fallback.fk(Q), model.fk(Q), rtol=1e-14, atol=1e-15)
    # The serialized backend is complete: the closed loop runs (accumulated steps built by
    # CasADi from the serialized step) and agrees with the compiled one.
    from vgt_sym import closed_loop, controllers

    t = np.linspace(0, 0.01, 11)
    qd = np.tile(Q[0], (11, 1))
    z = np.zeros_like(qd)
    problem = closed_loop.Problem(t, qd, z, z)
    gains = controllers.FixedGains(100.0 * np.eye(3), 20.0 * np.eye(3))
    a = closed_loop.simulate(fallback, problem, gains)
    b = closed_loop.simulate(model, problem, gains)
    np.testing.assert_allclose(a.q, b.q, rtol=1e-12, atol=1e-15)
    with pytest.raises(BuildError, match="VGT_SYM_CACHE"):  # the GA library needs a cache
        compiled.compile_library(ROOT / "generated" / "vgt_model.c")


# --- row 17 and concurrency: temporaries and locks ----------------------------------------------
def test_row17_a_killed_compile_leaves_a_temporary_the_next_compile_removes(tmp_path,
                                                                             monkeypatch):
    cache = tmp_path / "cache"
    src = tmp_path / "tiny.c"
    src.write_text(TINY_C)
    hang = tmp_path / "hang-cc"
    hang.write_text("#!/bin/sh\nexec sleep 60\n")
    hang.chmod(0o755)
    proc = subprocess.Popen(
        [sys.executable, "-c", f"from vgt_sym import compiled; compiled.compile_library("
                               f"__import__('pathlib').Path({str(src)!r}))"],
        env={**os.environ, "VGT_SYM_CACHE": str(cache), "CC": str(hang),
             "PYTHONPATH": str(ROOT / "src")},
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 30
        while not list(cache.glob(f"{compiled.TMP_PREFIX}*")) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the compile and its compiler, mid-way
        proc.wait()
    (left,) = cache.glob(f"{compiled.TMP_PREFIX}*")
    foreign = [cache / "tmpabcd.so", cache / "notes.txt"]
    for f in foreign:
        f.write_text("not vgt_sym's")
    monkeypatch.setenv("VGT_SYM_CACHE", str(cache))
    lib = compiled.compile_library(src)
    assert lib is not None and lib.parent == cache
    assert not left.exists()
    assert not list(cache.glob(f"{compiled.TMP_PREFIX}*"))
    assert all(f.read_text() == "not vgt_sym's" for f in foreign)


def test_concurrent_compiles_build_once_and_never_expose_a_partial_library(tmp_path):
    cache = tmp_path / "cache"
    src = tmp_path / "tiny.c"
    src.write_text(TINY_C)
    log = tmp_path / "compiles.log"
    slow_cc = tmp_path / "slow-cc"
    slow_cc.write_text(f"#!/bin/sh\necho run >> {log}\nsleep 2\nexec cc \"$@\"\n")
    slow_cc.chmod(0o755)
    code = f"""
        import ctypes, pathlib
        from vgt_sym import compiled
        lib = compiled.compile_library(pathlib.Path({str(src)!r}))
        assert ctypes.CDLL(str(lib)).vgt_tiny() == 42
    """
    env = {**os.environ, "VGT_SYM_CACHE": str(cache), "CC": str(slow_cc),
           "PYTHONPATH": str(ROOT / "src")}
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env,
                              stderr=subprocess.PIPE, text=True) for _ in range(3)]
    for p in procs:
        assert p.wait(timeout=60) == 0, p.stderr.read()
    assert log.read_text().count("run") == 1  # the others waited on the lock, then reused it
    (lib,) = cache.glob("tiny-*.so")
    assert compiled.verify(lib, json.loads(lib.with_name(lib.name + ".json").read_text())["key"])
    assert not list(cache.glob(f"{compiled.TMP_PREFIX}*"))


def test_no_hidden_module_state():
    """issue 8: no module-level caches or flags in the loading modules."""
    for mod in (compiled, loader, mf):
        for name, value in vars(mod).items():
            if name.startswith("__"):
                continue
            assert not isinstance(value, (dict, list, set, bytearray)), (mod.__name__, name)
    assert not hasattr(compiled, "_warned")


# --- row 18: a damaged directory is a GeneratedCodeError naming the file and the fault ---------
def _truncate(text):
    return text[: len(text) // 2]


DAMAGED_MANIFESTS = [
    ("truncated", lambda t: _truncate(t), r"manifest\.json: not valid JSON .* line \d+"),
    ("empty", lambda t: "", r"manifest\.json: not valid JSON"),
    ("not an object", lambda t: "[1, 2]", r"top level must be a JSON object"),
    ("nan", lambda t: t.replace('"map_chunk": 1024', '"map_chunk": NaN'), r"NaN"),
    ("duplicate key", lambda t: t.replace('"map_chunk": 1024', '"map_chunk": 1, "map_chunk": 2'),
     r"duplicate key 'map_chunk'"),
    ("not utf-8", lambda t: "\udcff", r"not UTF-8"),
]

WRONG_FIELDS = [
    (lambda m: m.update(format="2"), r"field 'format' = \"2\" must be a JSON integer"),
    (lambda m: m.update(format=1), r"field 'format' = 1 is not 2"),
    (lambda m: m.update(model="other"), r"field 'model'"),
    (lambda m: m.update(map_chunk="1024"), r"field 'map_chunk' = \"1024\" must be a JSON int"),
    (lambda m: m.update(map_chunk=0), r"field 'map_chunk' = 0 must be an int in \[1, "),
    (lambda m: m.update(sim_chunk=True), r"field 'sim_chunk' = true must be a JSON integer"),
    (lambda m: m.update(functions={}), r"field 'functions' = \{\} must be a JSON array"),
    (lambda m: m.update(files=[]), r"field 'files' = \[\] must be a JSON object"),
    (lambda m: m.pop("codegen"), r"field 'codegen' is missing"),
    (lambda m: m["files"].update({"vgt_model.c": "abc"}), r"field 'files.vgt_model.c' = "
                                                          r"\"abc\" must be a sha256"),
    (lambda m: m["geometry"]["params"].update(b="0.142"),
     r"field 'geometry.params.b' = \"0.142\" must be a JSON number"),
    (lambda m: m["geometry"]["params"].update(d=-1.0), r"'geometry.params.d' = -1.0 must be"),
    (lambda m: m["geometry"]["params"]["bodies"].pop("8"), r"'geometry.params.bodies' has "
                                                           r"bodies"),
    (lambda m: m["geometry"]["params"].update(s_min=[0.21, 0.21]), r"'geometry.params.s_min'"),
    (lambda m: m["functions"][2]["inputs"][0].update(shape=[3]),
     r"'functions\[2\] \(vgt_fk\).inputs\[0\].shape' = \[3\] must be \[rows, cols\]"),
    (lambda m: m["functions"][2].update(name="vgt fk; rm"), r"'functions\[2\].name' = "),
    (lambda m: m["functions"][2].update(serialized="functions/none.casadi"),
     r"'functions\[2\] \(vgt_fk\).serialized' = .* is not listed in 'files'"),
    (lambda m: m["functions"].pop(2), r"field 'functions' lacks \['vgt_fk'\]"),
    (lambda m: m["functions"].append(dict(m["functions"][0])), r"is listed twice"),
    (lambda m: m.update(c_source="vgt_model.h.c"), r"'c_source' = .* is not listed"),
]


@pytest.mark.parametrize(("name", "damage", "message"), DAMAGED_MANIFESTS,
                         ids=[d[0] for d in DAMAGED_MANIFESTS])
def test_row18_damaged_manifest_is_refused_naming_the_fault(gen, name, damage, message):
    mpath = gen / "manifest.json"
    text = damage(mpath.read_text())
    mpath.write_bytes(text.encode("utf-8", "surrogateescape"))
    with pytest.raises(GeneratedCodeError, match=message) as err:
        vgt_sym.load(gen)
    assert str(mpath) in str(err.value) and "make codegen" in str(err.value)


@pytest.mark.parametrize(("damage", "message"), WRONG_FIELDS)
def test_row18_wrongly_typed_field_is_refused_naming_the_field(gen, damage, message):
    m = read_m(gen)
    damage(m)
    write_m(gen, m)
    with pytest.raises(GeneratedCodeError, match=message) as err:
        vgt_sym.load(gen)
    assert str(gen / "manifest.json") in str(err.value)


@pytest.mark.parametrize("what", ["flipped", "deleted", "truncated_c", "header", "derivation"])
def test_row18_damaged_file_is_refused_naming_the_file(gen, cache, what):
    rel = {"flipped": "functions/vgt_mc.casadi", "deleted": "functions/vgt_jacobian.casadi",
           "truncated_c": "vgt_model.c", "header": "vgt_model.h",
           "derivation": "derivation.json"}[what]
    path = gen / rel
    if what == "deleted":
        path.unlink()
        fault = "is missing"
    elif what == "truncated_c":
        path.write_bytes(path.read_bytes()[:1000])
        fault = "does not match manifest.json"
    else:
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0x01
        path.write_bytes(bytes(data))
        fault = "does not match manifest.json"
    before = sorted(p.name for p in cache.iterdir())
    for backend in ("compiled", "serialized"):
        with pytest.raises(GeneratedCodeError, match=fault) as err:
            vgt_sym.load(gen, backend=backend)
        assert str(path) in str(err.value)
    assert sorted(p.name for p in cache.iterdir()) == before  # refused before any compile


def test_row18_consistently_rehashed_garbage_is_not_deserialized(gen, cache):
    (gen / "functions" / "vgt_mc.casadi").write_bytes(b"\x00\xffnot casadi")
    rehash(gen, "functions/vgt_mc.casadi")
    with pytest.raises(GeneratedCodeError, match=r"vgt_mc\.casadi: not a serialized CasADi"):
        vgt_sym.load(gen)


def test_load_is_exported():
    assert vgt_sym.load is loader.load
    assert loader.read_manifest(loader.default_generated_dir())["format"] == mf.FORMAT
    with pytest.raises(vgt_sym.InvalidInputError, match="backend must be one of"):
        vgt_sym.load(backend="fast")


# --- issue 8 item 7: installable -----------------------------------------------------------------
def _project_copy(dst: Path) -> Path:
    """What a wheel is built from (as in a fresh clone), with a format-2 generated/."""
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc")
    for name in ("src", "codegen"):
        shutil.copytree(ROOT / name, dst / name, ignore=skip)
    for name in ("setup.py", "MANIFEST.in", "pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dst / name)
    gen_format2.make(dst / "generated", geometry=dst / "codegen" / "geometry.toml",
                     codegen_dir=dst / "codegen")
    return dst


def _build_wheel(project: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps",
                           "--no-build-isolation", "-q", "-w", str(out)], cwd=project,
                          capture_output=True, text=True, timeout=300)


def test_issue8_wheel_install_loads_the_packaged_generated_dir(tmp_path, cache, model):
    project = _project_copy(tmp_path / "project")
    proc = _build_wheel(project, tmp_path / "wheel")
    assert proc.returncode == 0, proc.stderr
    (wheel,) = (tmp_path / "wheel").glob("vgt_sym-*.whl")
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(site), str(wheel)], check=True, capture_output=True, timeout=300)
    assert (site / "vgt_sym" / "_generated" / "manifest.json").is_file()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "VGT_SYM_GENERATED"}
    env.update(PYTHONPATH=str(site), VGT_SYM_CACHE=str(cache))
    code = textwrap.dedent("""
        import json, warnings, numpy as np
        warnings.simplefilter("error")  # no warning: the installed copy is marked
        import vgt_sym
        m = vgt_sym.load()
        print(json.dumps([vgt_sym.__file__, str(m.generated_dir), m.backend,
                          m.fk(np.array([0.25, 0.25, 0.37])).tolist()]))
    """)
    run = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    file, gdir, backend, pose = json.loads(run.stdout)
    assert Path(file).is_relative_to(site) and Path(gdir) == site / "vgt_sym" / "_generated"
    assert backend == "compiled" and pose == model.fk(Q[0]).tolist()


def test_issue8_wheel_build_refuses_a_stale_generated_dir(tmp_path):
    project = _project_copy(tmp_path / "project")
    geo = project / "codegen" / "geometry.toml"
    geo.write_text(geo.read_text().replace("d = 0.128", "d = 0.130"))
    proc = _build_wheel(project, tmp_path / "wheel")
    assert proc.returncode != 0
    assert "refusing to package" in proc.stderr and "is stale" in proc.stderr
    assert not list((tmp_path / "wheel").glob("*.whl"))
