"""The generated functions for control and optimisation (codegen/user_functions.py, issue 9
item 3): inverse dynamics against the independent reference, the task acceleration bias and
the linearisation of the forward dynamics against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

import vgt_sym
from tests import reference_model as ref
from tests.conftest import random_q

# 8th-order central second-difference stencil on offsets -4..4 (coefficients for step 1).
_OFFSETS = np.arange(-4, 5)
_D2 = np.array([-1 / 560, 8 / 315, -1 / 5, 8 / 5, -205 / 72, 8 / 5, -1 / 5, 8 / 315, -1 / 560])


def _rates(model, n, seed):
    rng = np.random.default_rng(seed)
    q = random_q(model, n, seed=seed)
    return q, rng.uniform(-0.5, 0.5, size=q.shape), rng.uniform(-3.0, 3.0, size=q.shape)


def test_inverse_dynamics_matches_the_reference(model, ref_params):
    """F = M qdd + C with M and C of the numerical virtual-work reference (written without the
    derivation); the velocity-product part compared separately, as in test_dynamics."""
    q, qd, qdd = _rates(model, 12, seed=11)
    c = ref_params["friction"]["c"]
    for qk, qdk, qddk in zip(q, qd, qdd):
        m_ref = ref.mass_matrix(qk, ref_params)
        c_ref = ref.bias(qk, qdk, ref_params)
        f = model.inverse_dynamics(qk, qdk, qddk)
        f_inertial = model.inverse_dynamics(qk, np.zeros(3), qddk)  # C(q, 0) = 0
        np.testing.assert_allclose(f_inertial, m_ref @ qddk, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(f - f_inertial - c * qdk, c_ref - c * qdk, rtol=1e-7,
                                   atol=1e-9)


def test_inverse_dynamics_inverts_forward_dynamics_batched(model, states):
    q, qd = states
    qdd = np.random.default_rng(3).uniform(-3.0, 3.0, size=q.shape)
    force = model.inverse_dynamics(q, qd, qdd)
    assert force.shape == q.shape
    mass, bias = model.mc(q, qd)
    np.testing.assert_allclose(force, np.einsum("nij,nj->ni", mass, qdd) + bias, rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(model.forward_dynamics(q, qd, force), qdd, rtol=1e-9, atol=1e-10)
    # the single-state path gives the batch's row
    np.testing.assert_allclose(model.inverse_dynamics(q[7], qd[7], qdd[7]), force[7],
                               rtol=1e-15, atol=0)


def test_task_acc_bias_is_the_second_derivative_of_the_reference_fk(model, ref_params):
    """Along q(t) = q + t qdot (qddot = 0) the pose's second derivative is J qddot + Jdot qdot
    = Jdot qdot: 8th-order central differences of the reference's forward kinematics."""
    q, qd, _ = _rates(model, 20, seed=12)
    h = 1e-3  # s
    for qk, qdk in zip(q, qd):
        pts = qk + h * _OFFSETS[:, None] * qdk
        pose = np.stack(ref.fk(pts, ref_params), axis=-1)  # (9, 3)
        fd = _D2 @ pose / h**2
        np.testing.assert_allclose(model.task_acc_bias(qk, qdk), fd, rtol=1e-7, atol=1e-8)


def test_task_acc_bias_is_the_time_derivative_of_the_jacobian(model, states):
    """d/dt J(q + t qdot) qdot at t = 0 by 4th-order central differences of the Jacobian; the
    bias is quadratic in the rates."""
    q, qd = states
    h = 1e-4
    jac = [model.jacobian(q + k * h * qd) for k in (-2, -1, 1, 2)]
    jdot = (jac[0] - 8 * jac[1] + 8 * jac[2] - jac[3]) / (12 * h)
    bias = model.task_acc_bias(q, qd)
    np.testing.assert_allclose(bias, np.einsum("nij,nj->ni", jdot, qd), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(model.task_acc_bias(q, 2 * qd), 4 * bias, rtol=1e-12,
                               atol=1e-14)
    assert not np.any(model.task_acc_bias(q, 0 * qd))


def test_forward_dynamics_jacobian_matches_central_differences(model):
    q, qd, _ = _rates(model, 30, seed=13)
    force = np.random.default_rng(14).uniform(-50, 50, size=q.shape)
    d_q, d_qd, d_f = model.forward_dynamics_jacobian(q, qd, force)
    assert d_q.shape == d_qd.shape == d_f.shape == (len(q), 3, 3)
    for block, k, h in ((d_q, 0, 1e-6), (d_qd, 1, 1e-5), (d_f, 2, 1e-3)):
        for j in range(3):
            plus = [q, qd, force]
            minus = [q, qd, force]
            plus[k] = plus[k] + h * np.eye(3)[j]
            minus[k] = minus[k] - h * np.eye(3)[j]
            fd = (model.forward_dynamics(*plus) - model.forward_dynamics(*minus)) / (2 * h)
            scale = np.abs(block).max(axis=(1, 2))[:, None]
            dev = np.abs(block[:, :, j] - fd) / (scale + 1e-3)
            assert dev.max() < 1e-7, (k, j, dev.max())
    mass = model.mass_matrix(q)
    np.testing.assert_allclose(d_f @ mass, np.broadcast_to(np.eye(3), mass.shape), atol=1e-12)


def test_new_methods_refuse_and_mask_bad_states(model):
    bad_q = np.array([0.25, 0.25, 0.9])  # triangle (A0, B0, B11) does not close
    with pytest.raises(vgt_sym.NotAssembledError, match="does not assemble"):
        model.inverse_dynamics(bad_q, np.zeros(3), np.zeros(3))
    with pytest.raises(vgt_sym.InvalidInputError, match="qdd = .* m/s\\^2"):
        model.inverse_dynamics(np.array([0.25, 0.25, 0.37]), np.zeros(3), np.full(3, 1e308))
    with pytest.raises(vgt_sym.InvalidInputError, match="qdd"):
        model.inverse_dynamics(np.array([0.25, 0.25, 0.37]), np.zeros(3), np.ones(2))
    q = np.array([[0.25, 0.25, 0.37], bad_q])
    masked = model.task_acc_bias(q, np.ones((2, 3)) * 0.1, on_invalid="mask")
    assert masked.valid.tolist() == [True, False]
    assert np.isfinite(masked.value[0]).all() and np.isnan(masked.value[1]).all()
    value, valid = model.forward_dynamics_jacobian(q, np.zeros((2, 3)), np.zeros((2, 3)),
                                                   on_invalid="mask")
    assert valid.tolist() == [True, False] and len(value) == 3
    assert all(np.isnan(v[1]).all() and np.isfinite(v[0]).all() for v in value)
