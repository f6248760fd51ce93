"""The SDRE controller and the Riccati solver (issue 11 section 2): the CARE solved, the exact
factorisation of C, the SDRE equal to the LQR where the model is linear, its force law, both
cases without diverging, the CLI; the force weight of the LQR."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

from vgt_sym import cases, sdre
from vgt_sym.closed_loop import Problem, disturbance, simulate
from vgt_sym.controllers import LQR, SDRE, FixedGains, lqr_gains_weighted
from vgt_sym.errors import InvalidInputError
from vgt_sym.riccati import care, care_residual

Z3, I3 = np.zeros((3, 3)), np.eye(3)
A0 = np.block([[Z3, I3], [Z3, Z3]])
B_ACC = np.vstack([Z3, -I3])  # the SDRE's input: w, edd = ... - w


def _states(model, n, seed=3):
    rng = np.random.default_rng(seed)
    lo, hi = model.params.s_min, model.params.s_max
    out = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        if model.assembles(q):
            out.append((q, rng.uniform(-0.4, 0.4, 3)))
    return out


def _sdre_problem(model, q, qd):
    mass, c_mat = sdre.exact_factors(model)(q, qd)
    a = np.block([[Z3, I3], [Z3, -np.linalg.solve(mass, c_mat)]])
    return mass, c_mat, a


# --- the Riccati solver --------------------------------------------------------------------

@pytest.mark.parametrize("weights", [(1e8, 2e4, 1.0, 0.0), (1e10, 2e5, 1e-2, 1e-3),
                                     (1e4, 0.0, 1e2, 1.0), (1e8, 2e4, 1e-4, 1e-2)])
def test_care_solves_riccati_and_matches_scipy(model, weights):
    q_pos, q_vel, r, r_force = weights
    Q = np.diag([q_pos] * 3 + [q_vel] * 3)
    for q, qd in _states(model, 6):
        mass, _, a = _sdre_problem(model, q, qd)
        R = sdre.weights_matrix(mass, r, r_force)
        P = care(a, B_ACC, Q, R)
        assert care_residual(a, B_ACC, Q, R, P) < 1e-9
        ref = scipy.linalg.solve_continuous_are(a, B_ACC, Q, R)
        np.testing.assert_allclose(P, ref, rtol=1e-8, atol=1e-9 * np.abs(ref).max())
        # stabilising: A - B R^-1 B^T P is Hurwitz
        closed = a - B_ACC @ np.linalg.solve(R, B_ACC.T @ P)
        assert np.linalg.eigvals(closed).real.max() < 0


def test_care_at_the_defective_double_pole():
    # critical damping: the Hamiltonian has Jordan blocks (the eigenvector method fails there)
    Q = np.diag([1e8] * 3 + [2e4] * 3)
    P = care(A0, B_ACC, Q, I3)
    assert care_residual(A0, B_ACC, Q, I3, P) < 1e-12
    np.testing.assert_allclose(P, scipy.linalg.solve_continuous_are(A0, B_ACC, Q, I3),
                               rtol=1e-10)


def test_care_not_finite_gives_nan_and_residual_refuses():
    P = care(np.full((6, 6), np.nan), B_ACC, np.eye(6), I3)
    assert P.shape == (6, 6) and np.isnan(P).all()
    with pytest.raises(InvalidInputError):
        care_residual(A0, B_ACC, np.eye(6), I3, np.full((6, 6), np.inf))
    with pytest.raises(InvalidInputError, match="stabilisable"):
        care(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((2, 2)), np.eye(1))


# --- the LQR's force weight ----------------------------------------------------------------

@pytest.mark.parametrize("r_force", [1e-4, 1e-2, 1.0])
def test_lqr_force_weight_solves_riccati(model, r_force):
    mass = model.mass_matrix(np.array([0.25, 0.25, 0.37]))
    ctrl = LQR(1e8, 2e4, 1.0, r_force=r_force, mass=mass)
    R = I3 + r_force * mass.T @ mass
    np.testing.assert_allclose(ctrl.R, R, rtol=1e-15)
    Q = np.diag([1e8] * 3 + [2e4] * 3)
    B = np.vstack([Z3, I3])
    assert care_residual(A0, B, Q, R, ctrl.P) < 1e-12
    np.testing.assert_allclose(ctrl.K, np.linalg.solve(R, B.T @ ctrl.P), rtol=1e-9,
                               atol=1e-9 * np.abs(ctrl.K).max())
    eig = np.linalg.eigvals(A0 - B @ ctrl.K)
    assert eig.real.max() < 0
    key = lambda z: (round(z.real, 2), round(z.imag, 2))  # noqa: E731
    np.testing.assert_allclose(sorted(np.asarray(ctrl.poles, complex), key=key),
                               sorted(eig, key=key), rtol=1e-5)
    # the force weight softens the gains in the heavy directions: lower gains than r_force = 0
    assert np.linalg.eigvalsh(ctrl.Kp).max() <= 1e4 * (1 + 1e-12)
    assert np.linalg.eigvalsh(ctrl.Kp).min() < 1e4 * 0.999


def test_lqr_force_weight_needs_mass_and_zero_is_unchanged(model):
    with pytest.raises(InvalidInputError, match="mass"):
        LQR(r_force=1e-2)
    with pytest.raises(InvalidInputError, match="positive definite"):
        LQR(r_force=1e-2, mass=-np.eye(3))
    with pytest.raises(InvalidInputError):
        LQR(r_force=-1.0)
    plain, zero = LQR(), LQR(r_force=0.0, mass=np.eye(3))
    np.testing.assert_array_equal(plain.Kp, zero.Kp)
    np.testing.assert_array_equal(plain.Kv, zero.Kv)
    kp, kv, p, eig = lqr_gains_weighted(1e8, 2e4, 4.0 * I3)
    np.testing.assert_allclose(kp, LQR(r=4.0).Kp, rtol=1e-14)
    np.testing.assert_allclose(p, LQR(r=4.0).P, rtol=1e-14)


def test_lqr_force_weight_lowers_the_case2_start_peak(model):
    res = cases.resolve_case(model, "case2")
    base = cases.run_case(model, "case2", "lqr", resolved=res)
    soft = cases.run_case(model, "case2", "lqr", resolved=res, lqr={"r_force": 1e-2})
    assert soft.metrics["max_force_N"] < base.metrics["max_force_N"]
    expect = cases.lqr_for(model, res[1].q[0], {"r_force": 1e-2})
    np.testing.assert_array_equal(soft.sim.Kp[0], expect.Kp)


# --- the factorisation ---------------------------------------------------------------------

def test_exact_factors(model):
    factors = sdre.exact_factors(model)
    c = model.params.c
    for q, qd in _states(model, 8):
        mass, c_mat = factors(q, qd)
        m_ref, c_ref = model.mc(q, qd)
        np.testing.assert_array_equal(mass, m_ref)
        # exact: Cm qd = C(q, qd)
        np.testing.assert_allclose(c_mat @ qd, c_ref, rtol=1e-12, atol=1e-12 * c)
        # affine in qd, at rest the viscous friction c I
        _, c0 = factors(q, np.zeros(3))
        np.testing.assert_allclose(c0, c * I3, rtol=1e-12, atol=1e-12 * c)
        _, c2 = factors(q, 2.0 * qd)
        np.testing.assert_allclose(c2 - c0, 2.0 * (c_mat - c0), rtol=1e-9, atol=1e-10 * c)
        # half the sum of dC/dqd at qd and at 0 (from the generated forward-dynamics Jacobian)
        _, dqd, _ = model.forward_dynamics_jacobian(q, qd, np.zeros(3))
        _, dqd0, _ = model.forward_dynamics_jacobian(q, np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(np.linalg.solve(mass, c_mat), -0.5 * (dqd + dqd0),
                                   rtol=1e-10, atol=1e-10 * c)


# --- SDRE = LQR where the model is linear --------------------------------------------------

@pytest.mark.parametrize("r_force", [0.0, 1e-2])
def test_sdre_equals_lqr_where_the_state_dependence_vanishes(model, r_force):
    # Without friction (c = 0) and at rest, Cm(q, 0) = 0: A(x) is the LQR's double integrator,
    # so the SDRE's gains are the LQR's designed at M(q) (any M for r_force = 0)
    frictionless = model.with_params(c=0.0)
    factors = sdre.exact_factors(frictionless)
    for q, _ in _states(model, 5):
        mass, c_mat = factors(q, np.zeros(3))
        assert np.abs(c_mat).max() < 1e-12
        ctrl = SDRE(3.7e6, 5e3, 0.02, r_force=r_force)
        kp_w, kv_w, p = ctrl.gains_at(mass, c_mat)
        kp, kv = sdre.force_law_gains(kp_w, kv_w, mass, c_mat)
        lqr = LQR(3.7e6, 5e3, 0.02, r_force=r_force, mass=mass if r_force else None)
        np.testing.assert_allclose(kp, lqr.Kp, rtol=1e-9, atol=1e-9 * np.abs(lqr.Kp).max())
        np.testing.assert_allclose(kv, lqr.Kv, rtol=1e-9, atol=1e-9 * np.abs(lqr.Kv).max())
        np.testing.assert_allclose(p, lqr.P, rtol=1e-9, atol=1e-9 * np.abs(lqr.P).max())
    # with friction the state dependence is there: the SDRE counts the friction as damping
    mass, c_mat = sdre.exact_factors(model)(q, np.zeros(3))
    kp_w, kv_w, _ = SDRE().gains_at(mass, c_mat)
    assert np.abs(kv_w - LQR().Kv).max() > 1.0


def test_sdre_run_on_a_linear_model_equals_the_lqr_run(model):
    # a linear model (M constant, Cm = 0) as the SDRE's factorisation: its closed loop through
    # the same plant is the LQR's run (gains equal to rounding, so the states to ~1e-12)
    task, res = cases.resolve_case(model, "case1", dt=4e-3)
    pr = Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p,
                 fd=disturbance(len(task.t) - 1, 2))
    m0 = model.mass_matrix(res.q[0])
    lin = SDRE(r_force=1e-3, factors=lambda q, qd: (m0, np.zeros((3, 3))))
    lqr = LQR(r_force=1e-3, mass=m0)
    a = simulate(model, pr, lin)
    b = simulate(model, pr, FixedGains(lqr.Kp, lqr.Kv))
    np.testing.assert_allclose(a.Kp, np.broadcast_to(lqr.Kp, a.Kp.shape), rtol=1e-9,
                               atol=1e-9 * 1e4)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.F, b.F, rtol=0, atol=1e-7)
    assert a.extra["care_solves"] == pr.n_steps and a.gains_vary


def test_sdre_force_is_its_law(model):
    # the force the plant applied is F = M qdd_d + Cm qd_d + M (Kp_w e + Kv_w ed), by an
    # independent evaluation at the recorded states
    task, res = cases.resolve_case(model, "case2", dt=2e-3)
    pr = Problem(task.t[:200], res.q[:200], res.qd[:200], res.qdd[:200],
                 fd=disturbance(199, 0))
    ctrl = SDRE(r_force=1e-3)
    sim = simulate(model, pr, ctrl)
    factors = sdre.exact_factors(model, model.data())
    for k in (0, 1, 57, 198):
        q, qd = sim.q[k], sim.qd[k]
        mass, c_mat = factors(q, qd)
        kp_w, kv_w, _ = ctrl.gains_at(mass, c_mat)
        e, ed = res.q[k] - q, res.qd[k] - qd
        force = mass @ res.qdd[k] + c_mat @ res.qd[k] + mass @ (kp_w @ e + kv_w @ ed)
        np.testing.assert_allclose(sim.F[k], force, rtol=1e-9, atol=1e-9)


# --- the cases, every n steps, the CLI ------------------------------------------------------

@pytest.mark.parametrize("case", ["case1", "case2"])
def test_sdre_runs_both_cases(model, case):
    res = cases.resolve_case(model, case)
    run = cases.run_case(model, case, "sdre", resolved=res)
    lqr = cases.run_case(model, case, "lqr", resolved=res)
    assert run.controller == "sdre" and np.isfinite(run.sim.q).all()
    assert not run.sim.left_strokes
    # the same weights: the SDRE tracks within a factor 2 of the LQR (it is not the LQR)
    assert run.metrics["max_error_mm"] < 2 * lqr.metrics["max_error_mm"]
    assert run.metrics["max_error_mm"] != lqr.metrics["max_error_mm"]
    cs = run.sim.extra["compute_s"]
    assert cs.shape == (len(res[0].t) - 1,) and np.isfinite(cs).all() and (cs > 0).all()
    assert run.sim.extra["care_solves"] == len(cs)


def test_sdre_every_n_steps(model):
    task, res = cases.resolve_case(model, "case1", dt=4e-3)
    one = cases.run_case(model, "case1", "sdre", resolved=(task, res))
    ten = cases.run_case(model, "case1", "sdre", resolved=(task, res), sdre={"every": 10})
    n = len(task.t) - 1
    assert ten.sim.extra["care_solves"] == -(-n // 10)
    # held CARE gains: Kp changes only at the solves, Kv (its M^-1 Cm part) at every step
    kp = ten.sim.Kp
    assert np.array_equal(kp[1], kp[9]) and not np.array_equal(kp[9], kp[10])
    np.testing.assert_array_equal(kp[0], one.sim.Kp[0])
    assert not np.array_equal(ten.sim.Kv[1], ten.sim.Kv[2])
    assert abs(ten.metrics["max_error_mm"] / one.metrics["max_error_mm"] - 1) < 0.2


def test_sdre_refuses(model):
    for bad in (dict(every=0), dict(every=1.5), dict(r=0.0), dict(r_force=-1.0),
                dict(factors=3)):
        with pytest.raises(InvalidInputError):
            SDRE(**bad)
    with pytest.raises(InvalidInputError, match="keys"):
        cases.run_case(model, "case1", "sdre", sdre={"mass": 1.0})
    with pytest.raises(InvalidInputError, match="sdre"):
        cases.run_case(model, "case1", "lqr", sdre={"r": 2.0})


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "vgt_sym.cli", *argv], capture_output=True,
                          text=True, timeout=120)


def test_cli_run_sdre():
    p = _cli("run", "case1", "--controller", "sdre", "--dt", "0.004", "--r-force", "1e-3",
             "--every", "2", "--q-vel", "1e4", "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["controller"] == "sdre"
    s = info["sdre"]
    assert (s["r_force"], s["every"], s["q_vel"], s["q_pos"]) == (1e-3, 2, 1e4, 1e8)
    assert s["care_solves"] == 750 and 0 < s["compute_median_us"] <= s["compute_p99_us"]
    assert 0 < info["max_error_mm"] < 1 and info["max_force_N"] > 0


def test_cli_sdre_divergence_is_one_line():
    # dt^2 Kp = 4: the sampled loop is unstable; reported as the one divergence error
    p = _cli("run", "case1", "--controller", "sdre", "--dt", "0.02")
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "diverged" in err[0] and "sdre controller" in err[0]


@pytest.mark.parametrize("argv", [["--controller", "fixed", "--every", "3"],
                                  ["--controller", "lqr", "--every", "3"],
                                  ["--controller", "sdre", "--every", "0"],
                                  ["--controller", "ga-causal", "--r-force", "1"],
                                  ["--controller", "sdre", "--r-force", "-1"],
                                  ["--controller", "sdre", "--kp", "100"]])
def test_cli_run_sdre_refused(argv):
    p = _cli("run", "case1", *argv)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vgt-sym run: error:")


def test_sdre_run_trajectory_equals_case(model):
    from vgt_sym import trajectories

    task, res = cases.resolve_case(model, "case1", dt=4e-3)
    w = {"r_force": 1e-2, "every": 3}
    a = cases.run_trajectory(model, trajectories.CASES["case1"](4e-3), "sdre", resolved=res,
                             sdre=w)
    b = cases.run_case(model, "case1", "sdre", resolved=(task, res), sdre=w)
    np.testing.assert_array_equal(a.sim.q, b.sim.q)
    np.testing.assert_array_equal(a.sim.F, b.sim.F)
