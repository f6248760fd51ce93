"""generated/: the three evaluators agree, stale or damaged code is refused, codegen is
deterministic and atomic, bad geometry files are refused with a message naming key and rule."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vgt_sym
from codegen.emit import replace_dir_atomically
from codegen.geometry import GeometryError, load_geometry
from codegen.numpy_forms import NumpyForms
from tests import gen_format2
from tests.conftest import GEOMETRY, ROOT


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


def test_codegen_refusal_and_failure_leave_generated_intact(tmp_path):
    out = tmp_path / "gen"
    out.mkdir()
    (out / "keep.txt").write_text("previous")
    bad = tmp_path / "bad.toml"
    bad.write_text(GEOMETRY.read_text().replace("d = 0.128", "d = 0"))
    proc = subprocess.run([sys.executable, "-m", "codegen", "--geometry", str(bad), "--out",
                           str(out)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2
    assert "'geometry.d' = 0.0 must be > 0" in proc.stderr
    assert (out / "keep.txt").read_text() == "previous"

    def failing_writer(tmp: Path) -> None:
        (tmp / "manifest.json").write_text("half")
        raise KeyboardInterrupt  # as if interrupted halfway

    with pytest.raises(KeyboardInterrupt):
        replace_dir_atomically(out, failing_writer)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert not list(tmp_path.glob(".gen.new-*"))  # the half-written directory is gone


def test_codegen_is_deterministic_and_generated_is_current(tmp_path):
    """A fresh `python -m codegen` reproduces the checked-in generated/ byte for byte."""
    out = tmp_path / "gen"
    proc = subprocess.run([sys.executable, "-m", "codegen", "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    committed = sorted(p.relative_to(ROOT / "generated") for p in (ROOT / "generated").rglob("*")
                       if p.is_file())
    fresh = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert committed == fresh
    for rel in committed:
        assert (out / rel).read_bytes() == (ROOT / "generated" / rel).read_bytes(), rel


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
