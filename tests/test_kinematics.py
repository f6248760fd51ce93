"""Kinematics of the generated model: closures, round trips, rates by finite differences."""

from __future__ import annotations

import numpy as np
import pytest

import vgt_sym
from tests import reference_model as ref
from tests.conftest import random_q


def test_loop_closure_residuals_vanish(model, states):
    q, _ = states
    res = model.loop_residual(q, model.passive(q))
    assert np.max(np.abs(res)) < 1e-12


def test_assembly_mode(model, states):
    q, _ = states
    alpha, beta, gamma, theta = model.passive(q).T
    assert np.all((beta > 0) & (beta < np.pi))
    assert np.all((alpha - beta > 0) & (alpha - beta < np.pi))


def test_fk_ik_round_trip(model, states):
    q, _ = states
    pose = model.fk(q)
    assert np.max(np.abs(model.ik(pose) - q)) < 1e-12
    assert np.max(np.abs(model.fk(model.ik(pose)) - pose)) < 1e-12


def test_fk_agrees_with_independent_reference(model, states, ref_params):
    q, _ = states
    x, y, th = ref.fk(q, ref_params)
    assert np.max(np.abs(model.fk(q) - np.c_[x, y, th])) < 1e-13
    assert np.max(np.abs(model.passive(q) - np.c_[ref.passive(q, ref_params)])) < 1e-12


def test_single_and_batched_calls_agree(model, states):
    q, qd = states
    batch_m, batch_c = model.mc(q, qd)
    for k in (0, 7, len(q) - 1):
        m1, c1 = model.mc(q[k], qd[k])
        assert m1.shape == (3, 3) and c1.shape == (3,)
        np.testing.assert_array_equal(m1, batch_m[k])
        np.testing.assert_array_equal(c1, batch_c[k])
    assert batch_m.shape == (len(q), 3, 3) and model.fk(q).shape == (len(q), 3)
    assert model.jacobian_det(q).shape == (len(q),)
    assert np.ndim(model.jacobian_det(q[0])) == 0


def _central(fun, q, h=1e-6):
    """Central differences of fun (N,3)->(N,k) with respect to each stroke: (N, k, 3)."""
    cols = []
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        cols.append((fun(q + dq) - fun(q - dq)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_passive_rates_match_finite_differences(model, states):
    q, _ = states
    fd = _central(model.passive, q)
    assert np.max(np.abs(model.passive_rates(q) - fd)) < 1e-6


def test_jacobian_matches_finite_differences(model, states):
    q, _ = states
    fd = _central(model.fk, q)
    jac = model.jacobian(q)
    assert np.max(np.abs(jac - fd)) < 1e-6
    np.testing.assert_allclose(model.jacobian_det(q), np.linalg.det(jac), rtol=1e-10)


def test_passive_acc_bias_matches_second_difference(model, states):
    q, qd = states
    h = 5e-4  # fourth-order stencil: truncation ~h^4 (checked to converge), round-off ~1e-16/h^2

    def phi(k):
        return model.passive(q + k * h * qd)

    second = (-phi(2) + 16 * phi(1) - 30 * phi(0) + 16 * phi(-1) - phi(-2)) / (12 * h**2)
    bias = model.passive_acc_bias(q, qd)
    assert np.max(np.abs(bias - second) / (1 + np.abs(bias))) < 1e-6


def test_nan_input_is_refused(model):
    with pytest.raises(vgt_sym.InvalidInputError, match="NaN"):
        model.fk([0.25, np.nan, 0.37])
    with pytest.raises(vgt_sym.InvalidInputError, match="shape"):
        model.mass_matrix(np.zeros((4, 2)))


def test_non_assembling_strokes_are_refused_or_masked(model):
    bad = np.array([0.25, 0.10, 0.50])  # |s3 - s2| = 0.40 > 2b: triangle A0 B0 B11 cannot close
    with pytest.raises(vgt_sym.NotAssembledError, match="A0, B0, B11"):
        model.fk(bad)
    with pytest.raises(vgt_sym.NotAssembledError, match="row 1"):
        model.mass_matrix(np.array([[0.25, 0.25, 0.37], bad]))
    out = model.fk(np.array([[0.25, 0.25, 0.37], bad, [0.25, np.nan, 0.37]]), on_invalid="mask")
    assert out.valid.tolist() == [True, False, False]
    assert np.all(np.isnan(out.value[1:])) and np.all(np.isfinite(out.value[0]))
    with pytest.raises(vgt_sym.InvalidInputError, match="real numbers"):
        model.fk(np.array(["a", "b", "c"]))


def test_ik_outside_strokes_or_mode_is_refused(model):
    with pytest.raises(vgt_sym.OutOfStrokesError, match=r"needs s1 = 0.40\d+ m, outside"):
        model.ik([0.0, 0.40, 0.0])
    with pytest.raises(vgt_sym.NotAssembledError, match="assembly mode"):
        model.ik([0.0, -0.25, 0.0])
    out = model.ik(np.array([[0.0, 0.25, 0.0], [0.0, 0.40, 0.0]]), on_invalid="mask")
    assert out.valid.tolist() == [True, False]


def test_in_strokes_and_box_corners(model):
    corners = np.array(np.meshgrid(*zip(model.params.s_min, model.params.s_max))).T.reshape(-1, 3)
    assert model.in_strokes(corners).all()
    assert model.assembles(corners).all()
    q = random_q(model, 50)
    assert model.in_strokes(q).all()
