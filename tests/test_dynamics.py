"""Dynamics of the generated model: structure, power balance, and an independent reference."""

from __future__ import annotations

import numpy as np

from tests import reference_model as ref
from tests.conftest import random_q


def test_mass_matrix_symmetric_positive_definite(model):
    grid = np.stack(np.meshgrid(*[np.linspace(lo, hi, 9) for lo, hi in
                                  zip(model.params.s_min, model.params.s_max)]), -1)
    q = grid.reshape(-1, 3)
    mass = model.mass_matrix(q)
    assert np.max(np.abs(mass - mass.transpose(0, 2, 1))) < 1e-14
    assert np.linalg.eigvalsh(mass).min() > 0.1  # kg; well away from singular


def test_mass_and_bias_match_numerical_virtual_work(model, ref_params):
    """A second formulation: Jacobians and CoM accelerations by finite differences of the body
    positions (tests/reference_model.py, written from conventions.md without the derivation)."""
    rng = np.random.default_rng(5)
    q = random_q(model, 12, seed=5)
    qd = rng.uniform(-0.5, 0.5, size=q.shape)
    for qk, qdk in zip(q, qd):
        m_ref = ref.mass_matrix(qk, ref_params)
        c_ref = ref.bias(qk, qdk, ref_params)
        m, c = model.mc(qk, qdk)
        np.testing.assert_allclose(m, m_ref, rtol=1e-9, atol=1e-11)
        # the velocity-product part separately, so the friction term cannot hide an error
        vp, vp_ref = c - model.params.c * qdk, c_ref - ref_params["friction"]["c"] * qdk
        np.testing.assert_allclose(vp, vp_ref, rtol=1e-7, atol=1e-9)


def test_bias_is_quadratic_in_rates_plus_friction(model, states):
    q, qd = states
    c = model.params.c
    vp1 = model.bias(q, qd) - c * qd
    vp2 = model.bias(q, 2 * qd) - 2 * c * qd
    np.testing.assert_allclose(vp2, 4 * vp1, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(model.bias(q, 0 * qd), 0 * qd, atol=1e-15)


def test_power_identity(model, states):
    """qdot^T (0.5 dM/dt qdot - (C - c qdot)) = 0: the velocity-product forces do no work
    beyond the change of kinetic energy (dM/dt by central differences along qdot)."""
    q, qd = states
    h = 1e-6
    mdot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
    vp = model.bias(q, qd) - model.params.c * qd
    lhs = np.einsum("ni,nij,nj->n", qd, 0.5 * mdot, qd) - np.einsum("ni,ni->n", qd, vp)
    scale = np.einsum("ni,ni->n", qd, vp) + 1e-3
    assert np.max(np.abs(lhs) / np.abs(scale)) < 1e-6


def test_kinetic_energy_and_forward_dynamics(model, states):
    q, qd = states
    mass, bias = model.mc(q, qd)
    np.testing.assert_allclose(model.kinetic_energy(q, qd),
                               0.5 * np.einsum("ni,nij,nj->n", qd, mass, qd), rtol=1e-12)
    force = np.random.default_rng(2).normal(size=q.shape) * 10
    qdd = model.forward_dynamics(q, qd, force)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", mass, qdd) + bias, force,
                               rtol=1e-9, atol=1e-9)


def _rk4_free_motion(model, q, qd, dt, steps, friction: bool):
    """Integrate M qdd + C = 0 (optionally without friction) and the dissipated energy."""
    c = model.params.c

    def f(x):
        q_, qd_ = x[:3], x[3:6]
        mass, bias = model.mc(q_, qd_)
        if not friction:
            bias = bias - c * qd_
        qdd = np.linalg.solve(mass, -bias)
        dissipation = c * qd_ @ qd_ if friction else 0.0
        return np.r_[qd_, qdd, dissipation]

    x = np.r_[q, qd, 0.0]
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_energy_conserved_without_friction_and_dissipated_with_it(model):
    q0, qd0 = np.array([0.27, 0.26, 0.38]), np.array([0.2, -0.3, 0.1])
    t0 = model.kinetic_energy(q0, qd0)
    x = _rk4_free_motion(model, q0, qd0, dt=1e-4, steps=400, friction=False)
    assert abs(model.kinetic_energy(x[:3], x[3:6]) - t0) < 1e-9 * t0
    x = _rk4_free_motion(model, q0, qd0, dt=1e-4, steps=400, friction=True)
    t1 = model.kinetic_energy(x[:3], x[3:6])
    assert t1 < 0.5 * t0  # friction c = 50 N s/m does remove energy
    # dT/dt = -c |qdot|^2 exactly: the energy lost equals the dissipation integral
    assert abs((t0 - t1) - x[6]) < 1e-8 * t0
