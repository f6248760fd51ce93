"""Shared fixtures: the compiled model, random states inside the stroke box, the reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import vgt_sym

ROOT = Path(__file__).resolve().parent.parent
GEOMETRY = ROOT / "codegen" / "geometry.toml"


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
