"""Shared fixtures: the compiled model, random states inside the stroke box, the reference."""

from __future__ import annotations

import atexit
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

import vgt_sym

ROOT = Path(__file__).resolve().parent.parent
GEOMETRY = ROOT / "codegen" / "geometry.toml"


def _format2_generated() -> None:
    """The loader reads manifest format 2 only; while the checked-in generated/ is format 1,
    every test (and every subprocess it starts) loads a format-2 copy of it instead."""
    if os.environ.get("VGT_SYM_GENERATED"):
        return
    if json.loads((ROOT / "generated" / "manifest.json").read_text()).get("format") != 1:
        return
    from tests import gen_format2

    tmp = Path(tempfile.mkdtemp(prefix="vgt_sym-format2-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    os.environ["VGT_SYM_GENERATED"] = str(gen_format2.make(tmp / "generated"))


_format2_generated()


@pytest.fixture(scope="session")
def model() -> vgt_sym.Model:
    return vgt_sym.load()


@pytest.fixture(scope="session")
def ref_params() -> dict:
    from tests import reference_model

    return reference_model.load_params(GEOMETRY)


def random_q(model: vgt_sym.Model, n: int, seed: int = 0) -> np.ndarray:
    """n random strokes inside the stroke box (the paper's box assembles everywhere)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(model.params.s_min, model.params.s_max, size=(n, 3))
    return q[model.assembles(q)]


@pytest.fixture(scope="session")
def states(model):
    rng = np.random.default_rng(1)
    q = random_q(model, 400, seed=1)
    qd = rng.uniform(-0.5, 0.5, size=q.shape)
    return q, qd


@pytest.fixture(scope="session")
def regenerated(tmp_path_factory) -> vgt_sym.Model:
    """The baked model of tests/test_parametric.py's OTHER design: one codegen run (about
    10 s) for the whole session, shared by every test that compares the parametric family
    with a regenerated model; the serialized backend."""
    import subprocess
    import sys

    from tests.test_parametric import OTHER, _toml_with

    tmp = tmp_path_factory.mktemp("other")
    geo = tmp / "other.toml"
    geo.write_text(_toml_with(OTHER))
    out = tmp / "generated"
    proc = subprocess.run([sys.executable, "-m", "codegen", "--geometry", str(geo), "--out",
                           str(out)], cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    return vgt_sym.load(out, backend="serialized")
