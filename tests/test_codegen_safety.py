"""`python -m codegen` loses nothing and refuses bad input before the derivation (issue 7 rows 1,
2, 3, 11, 28, 29): OUT is written only if absent, empty or a generated directory; leftovers of a
killed run are removed (only vgt_sym's); geometry files are checked key by key, value by value,
size first; the geometry hash is of the parsed content.

None of these tests runs the derivation: every refusal must come before it (a test patches the
derivation to fail, so a refusal that came too late would show).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from codegen import outdir
from codegen.geometry import MAX_FILE_BYTES, GeometryError, canonical_sha256, load_geometry
from codegen.outdir import MARKER, OutDirError, prepare
from tests.conftest import GEOMETRY, ROOT

TEXT = GEOMETRY.read_text()


def run_codegen(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "codegen", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def listing(path: Path) -> dict[str, bytes | None]:
    """Every entry below ``path`` with the content of each file (None for directories)."""
    return {p.relative_to(path).as_posix(): (None if p.is_dir() else p.read_bytes())
            for p in sorted(path.rglob("*"))}


def staging_dirs(out: Path) -> list[Path]:
    return sorted(out.parent.glob(f".{out.name}.new-*"))


def assert_refused(proc: subprocess.CompletedProcess, out: Path, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr  # one line, no traceback
    assert lines[0].startswith("codegen: refused"), lines
    assert str(out.resolve()) in lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]


def generated_copy(dst: Path) -> Path:
    """A previous generated directory: the files of the repository's generated/."""
    src = ROOT / "generated"
    manifest = json.loads((src / "manifest.json").read_text())
    dst.mkdir(parents=True)
    (dst / "functions").mkdir()
    for rel in [*manifest["files"], "manifest.json"]:
        (dst / rel).write_bytes((src / rel).read_bytes())
    return dst


# --- row 1: --out . from the checkout ------------------------------------------------------------

def test_row1_out_dot_from_the_checkout_is_refused():
    before = sorted(os.listdir(ROOT))
    proc = run_codegen("--out", ".")
    assert_refused(proc, ROOT, "not a generated directory", "was left as it was")
    assert sorted(os.listdir(ROOT)) == before
    assert (ROOT / ".git").exists() and (ROOT / "src" / "vgt_sym").is_dir()
    assert not staging_dirs(ROOT)
    # The same through make, as the issue reports it.
    proc = subprocess.run(["make", "-s", "codegen", "OUT=."], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode != 0 and f"codegen: refused ({ROOT} was left" in proc.stderr
    assert sorted(os.listdir(ROOT)) == before


# --- row 2: a directory holding the user's files ------------------------------------------------

def test_row2_directory_with_user_files_is_refused_naming_the_file(tmp_path):
    plain = tmp_path / "mine"
    plain.mkdir()
    (plain / "thesis.tex").write_text("years of work")
    before = listing(plain)
    assert_refused(run_codegen("--out", str(plain)), plain, "'thesis.tex'")
    assert listing(plain) == before

    # A generated directory with one file of the user's added (at the top, in functions/).
    for rel in ("notes.txt", "functions/my_fit.casadi", "results/run1.csv"):
        gen = generated_copy(tmp_path / f"gen-{rel.replace('/', '_')}")
        (gen / rel).parent.mkdir(exist_ok=True)
        (gen / rel).write_text("the user's")
        before = listing(gen)
        top = rel.split("/")[0] if rel.startswith("results") else rel
        assert_refused(run_codegen("--out", str(gen)), gen, f"'{top}'",
                       "manifest.json does not list")
        assert listing(gen) == before
        assert not staging_dirs(gen)


# --- row 3: a regular file ----------------------------------------------------------------------

def test_row3_regular_file_is_refused_and_kept(tmp_path):
    target = tmp_path / "results.csv"
    target.write_text("a,b\n1,2\n")
    assert_refused(run_codegen("--out", str(target)), target, "is a regular file")
    assert target.read_text() == "a,b\n1,2\n"
    assert not staging_dirs(target)


# --- what is accepted, and every refusal comes before the derivation -----------------------------

def test_absent_empty_and_generated_directories_are_accepted(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    fmt1 = tmp_path / "fmt1"
    (fmt1 / "functions").mkdir(parents=True)
    for rel in ("vgt_model.c", "vgt_model.h", "geometry.toml", "derivation.json",
                "functions/vgt_fk.casadi"):
        (fmt1 / rel).write_text("x")
    (fmt1 / "manifest.json").write_text(json.dumps({
        "format": 1, "model": "vgt", "c_source": "vgt_model.c", "c_header": "vgt_model.h",
        "functions": [{"name": "vgt_fk", "serialized": "functions/vgt_fk.casadi"}]}))
    outs = [tmp_path / "absent" / "deeper", empty, generated_copy(tmp_path / "fmt2"), fmt1]
    for out in outs:
        before = listing(out) if out.exists() else None
        with prepare(out) as staging:
            assert staging.path.parent == out.parent and (staging.path / MARKER).is_file()
        assert (listing(out) if out.exists() else None) == before  # no commit: untouched
        assert not staging_dirs(out)


@pytest.mark.parametrize("manifest", [
    {"format": 2, "model": "other", "files": {}},
    {"format": 3, "model": "vgt", "files": {}},
    {"format": True, "model": "vgt", "files": {}},
    {"format": 2, "model": "vgt", "files": {"../outside.c": "0" * 64}},
    {"format": 2, "model": "vgt", "files": {"/etc/passwd": "0" * 64}},
    {"format": 2, "model": "vgt", "files": ["vgt_model.c"]},
    {"format": 1, "model": "vgt"},
    "not json {",
])
def test_a_manifest_that_is_not_vgt_syms_is_refused(tmp_path, manifest):
    out = tmp_path / "gen"
    out.mkdir()
    (out / "vgt_model.c").write_text("x")
    text = manifest if isinstance(manifest, str) else json.dumps(manifest)
    (out / "manifest.json").write_text(text)
    with pytest.raises(OutDirError, match=str(out)):
        prepare(out)
    assert not staging_dirs(out)


def _bad_outs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    afile = tmp_path / "afile"
    afile.write_text("mine")
    user = tmp_path / "user"
    user.mkdir()
    (user / "data.txt").write_text("mine")
    return {
        "file": (afile, "is a regular file"),
        "user dir": (user, "'data.txt'"),
        "checkout": (ROOT, "not a generated directory"),
        "parent is a file": (afile / "gen", "is not a directory"),
        "unwritable parent": (Path("/proc/sys/vgt_sym_gen"), "cannot be written"),
        "parent cannot be made": (Path("/proc/vgt_sym_no_such_dir/gen"), "cannot be created"),
    }


@pytest.mark.parametrize("case", ["file", "user dir", "checkout", "parent is a file",
                                  "unwritable parent", "parent cannot be made"])
def test_refusals_come_before_the_derivation(tmp_path, monkeypatch, capsys, case):
    """In process, with the derivation replaced by a failure: a refusal that came after the
    derivation had started would fail the test instead of exiting 2."""
    from codegen import __main__ as cli
    from codegen import build

    def no_derivation():
        pytest.fail("the derivation started before OUT was checked")

    monkeypatch.setattr(build, "derive_all", no_derivation)
    monkeypatch.setenv("PYTHONHASHSEED", "0")
    out, needle = _bad_outs(tmp_path)[case]
    assert cli.main(["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out.resolve()) in err and needle in err, err


def test_unwritable_out_is_refused_up_front_through_the_cli(tmp_path):
    """An OUT whose staging sibling cannot be created (here under /proc, unwritable even for
    root) is refused at once with the path, not after the derivation with a raw OSError."""
    bad = _bad_outs(tmp_path)
    for out, needle in (bad["unwritable parent"], bad["parent is a file"]):
        proc = run_codegen("--out", str(out))
        assert_refused(proc, out, needle, "pass a writable --out")
        assert "Traceback" not in proc.stderr


# --- leftovers of a killed run -------------------------------------------------------------------

def test_killed_run_leftover_is_removed_by_the_next_run_and_only_vgt_syms(tmp_path):
    out = tmp_path / "gen"
    proc = subprocess.Popen([sys.executable, "-m", "codegen", "--out", str(out)], cwd=ROOT,
                            env=dict(os.environ, PYTHONHASHSEED="0"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not [d for d in staging_dirs(out) if (d / MARKER).is_file()]:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.3)  # into the derivation
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    (leftover,) = staging_dirs(out)
    assert not out.exists() and (leftover / MARKER).is_file()

    # Not vgt_sym's: a directory of the same pattern without the marker, and a symlink to a
    # marked directory elsewhere. Both must survive.
    mine = tmp_path / f".{out.name}.new-mine"
    mine.mkdir()
    (mine / "keep.txt").write_text("mine")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / MARKER).write_text("")
    (elsewhere / "keep.txt").write_text("mine")
    (tmp_path / f".{out.name}.new-link").symlink_to(elsewhere)

    with prepare(out) as staging:
        assert staging.leftovers_removed == [leftover]
        assert not leftover.exists()
    assert (mine / "keep.txt").read_text() == "mine"
    assert (elsewhere / "keep.txt").read_text() == "mine" and (elsewhere / MARKER).exists()
    assert sorted(p.name for p in staging_dirs(out)) == [f".{out.name}.new-link",
                                                           f".{out.name}.new-mine"]


def test_a_live_runs_staging_is_not_removed(tmp_path):
    """Two runs at once: the second does not take the first's staging for a leftover."""
    out = tmp_path / "gen"
    with prepare(out) as first:
        with prepare(out) as second:
            assert second.leftovers_removed == [] and first.path.is_dir()
        assert first.path.is_dir()


def test_commit_replaces_a_generated_directory_and_leaves_no_marker(tmp_path):
    out = generated_copy(tmp_path / "gen")

    def writer(tmp: Path) -> None:
        (tmp / "manifest.json").write_text(json.dumps({"format": 2, "model": "vgt",
                                                       "files": {"new.txt": "0" * 64}}))
        (tmp / "new.txt").write_text("new")

    outdir.replace_dir_atomically(out, writer)
    assert sorted(os.listdir(out)) == ["manifest.json", "new.txt"]
    assert not staging_dirs(out)
    outdir.replace_dir_atomically(out, writer)  # the new one is a generated directory too
    assert sorted(os.listdir(out)) == ["manifest.json", "new.txt"]


# --- row 11: the geometry hash is of the parsed content ------------------------------------------

# (edit of the paper's geometry file, whether the canonical hash must stay the same)
CANONICAL_EDITS = [
    (lambda t: t.replace("# half of the base width", "# half the base width (edited)"), True),
    (lambda t: "# a new first line\n\n" + t.replace(" = ", "   =   ") + "\n\n", True),
    (lambda t: t.replace("[friction]\nc = 50.0", "[friction]\nc = 50.00000"), True),
    (lambda t: t.replace("b = 0.142 ", "b = 0.1420000000000000001 "), True),  # same double
    (lambda t: t.replace("[friction]\nc = 50.0         # viscous friction in each actuator, "
                         "generalized force -c * sdot_i\n", "") + "\n[friction]\nc = 50.0\n", True),
    (lambda t: t.replace("b = 0.142", "b = 0.143"), False),
    (lambda t: t.replace("m = 1.772", "m = 1.773"), False),
    (lambda t: t.replace("rho_c = 0.142", "rho_c = 0.141"), False),
]


def schema_sha256(text: str) -> str:
    """MANIFEST_SCHEMA.md's definition, written out independently of codegen's."""
    return hashlib.sha256(json.dumps(tomllib.loads(text), sort_keys=True, separators=(",", ":"),
                                     allow_nan=False).encode()).hexdigest()


def assert_canonical_hash(fn) -> None:
    """``fn(text) -> hex`` is the canonical geometry hash: the schema's value on the paper's file
    and on each edit, unchanged by comment/spacing edits, changed by any value edit. Reusable: the
    loader's own copy must pass it too (and agree with codegen's on every text)."""
    base = fn(TEXT)
    assert base == schema_sha256(TEXT) != hashlib.sha256(TEXT.encode()).hexdigest()
    for edit, same in CANONICAL_EDITS:
        text = edit(TEXT)
        assert text != TEXT
        assert fn(text) == schema_sha256(text) == canonical_sha256(text)
        assert (fn(text) == base) is same, text


def test_row11_comment_only_edit_keeps_the_geometry_hash(tmp_path):
    assert_canonical_hash(canonical_sha256)
    # load_geometry records it; a comment-only edit of the file keeps what it records.
    geo = tmp_path / "geometry.toml"
    geo.write_text(TEXT)
    first = load_geometry(geo)
    geo.write_text(CANONICAL_EDITS[0][0](TEXT))
    assert load_geometry(geo).sha256 == first.sha256 == canonical_sha256(TEXT)
    geo.write_text(CANONICAL_EDITS[-1][0](TEXT))
    assert load_geometry(geo).sha256 != first.sha256


# --- rows 28-29: unknown keys, implausible values, huge files ------------------------------------

UNKNOWN_KEYS = [
    ("m = 0.300", "mass = 0.300", r"unknown key 'bodies\.2\.mass'.*m \(mass, kg\)"),
    ("[friction]", "[unknown_table]\nx = 1\n\n[friction]", r"unknown table \[unknown_table\]"),
    ("c = 50.0", "c = 50.0\ncoulomb = 2.0", r"unknown key 'friction\.coulomb'.*allowed in "
     r"\[friction\]: c"),
    ("[geometry]", "coulomb = 2.0\n[geometry]", r"unknown key 'coulomb'"),
    ("b = 0.142", "b = 0.142\nbb = 0.1", r"unknown key 'geometry\.bb'; did you mean 'b'"),
    ("I = 0.82e-3", "I = 0.82e-3\n[bodies.2.extra]\nk = 1", r"unknown table \[bodies\.2\.extra\]"),
]


@pytest.mark.parametrize(("old", "new", "message"), UNKNOWN_KEYS)
def test_row28_unknown_keys_are_refused_naming_the_key(tmp_path, old, new, message):
    assert old in TEXT
    bad = tmp_path / "bad.toml"
    bad.write_text(TEXT.replace(old, new, 1))
    with pytest.raises(GeometryError, match=message):
        load_geometry(bad)


def test_row28_through_the_cli(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TEXT.replace("m = 0.300", "mass = 0.300", 1))
    out = tmp_path / "gen"
    assert_refused(run_codegen("--geometry", str(bad), "--out", str(out)), out,
                   "'bodies.2.mass'", "was not created")
    assert not out.exists() and not staging_dirs(out)


IMPLAUSIBLE = [
    ("rho_c = 0.0812", "rho_c = 50", r"'bodies\.2\.rho_c' = 50\.0 is implausible.*"
     r"rho_c <= geometry\.s1_max = 0\.342"),
    ("rho_c = 0.0946", "rho_c = 0.5", r"'bodies\.7\.rho_c'.*rho_c <= geometry\.s3_max = 0\.435"),
    ("rho_c = 0.142", "rho_c = 0.3", r"'bodies\.8\.rho_c' = 0\.3 .*rho_c <= 2 \* geometry\.d"),
    ("I = 18.42e-3", "I = 18.42", r"'bodies\.8\.I' = 18\.42 is implausible.*I <= m L\^2"),
    ("m = 0.456", "m = 4560", r"'bodies\.6\.m' = 4560\.0 .*at most 1000 kg"),
    ("b = 0.142", "b = 142", r"'geometry\.b' = 142\.0 .*at most 10 m"),
    ("s3_max = 0.435", "s3_max = 435", r"'geometry\.s3_max' = 435\.0 .*at most 10 m"),
    ("c = 50.0", "c = 5e7", r"'friction\.c' = 50000000\.0 .*at most 100000 N s/m"),
    ("c = 50.0", "c = nan", r"'friction\.c' = nan must be finite"),
]


@pytest.mark.parametrize(("old", "new", "message"), IMPLAUSIBLE)
def test_row29_implausible_values_are_refused_naming_key_and_rule(tmp_path, old, new, message):
    assert old in TEXT
    bad = tmp_path / "bad.toml"
    bad.write_text(TEXT.replace(old, new, 1))
    with pytest.raises(GeometryError, match=message):
        load_geometry(bad)


def test_row29_bounds_are_generous(tmp_path):
    """Not tuned to the paper's file: every mass and inertia ten times larger and every rho_c
    half as long again still pass."""
    import re

    def scale(match: re.Match) -> str:
        key, value = match.group(1), float(match.group(2))
        return f"{key} = {value * (1.5 if key == 'rho_c' else 10.0)!r}"

    big = tmp_path / "big.toml"
    big.write_text(re.sub(r"^(m|I|rho_c) = ([0-9.e-]+)", scale, TEXT, flags=re.M))
    geo, paper = load_geometry(big), load_geometry(GEOMETRY)
    assert geo.bodies["8"]["m"] == pytest.approx(10 * paper.bodies["8"]["m"])
    assert geo.bodies["6"]["rho_c"] == pytest.approx(1.5 * paper.bodies["6"]["rho_c"])


def test_row29_huge_geometry_file_is_refused_before_it_is_read(tmp_path, monkeypatch):
    huge = tmp_path / "huge.toml"
    with huge.open("wb") as fh:  # 200 MB, sparse: no disk is used
        fh.write(TEXT.encode())
        fh.truncate(200 * 1024 * 1024)
    out = tmp_path / "gen"
    assert_refused(run_codegen("--geometry", str(huge), "--out", str(out)), out,
                   f"at most {MAX_FILE_BYTES} bytes")
    assert not out.exists() and not staging_dirs(out)

    # Not read at all: the size is checked first.
    def no_open(*args, **kwargs):
        pytest.fail("the huge file was opened")

    monkeypatch.setattr(Path, "open", no_open)
    monkeypatch.setattr(Path, "read_bytes", no_open)
    with pytest.raises(GeometryError, match="too large"):
        load_geometry(huge)
