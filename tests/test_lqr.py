"""The LQR controller (issue 11 section 2): gains that solve their Riccati equation, a stable
closed loop, the same run as fixed gains, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg

from vgt_sym import cases
from vgt_sym.cli import main
from vgt_sym.controllers import LQR, FixedGains, lqr_gains
from vgt_sym.errors import InvalidInputError

WEIGHTS = [(1e8, 2e4, 1.0), (1e8, 0.0, 1.0), (3.7e6, 5e3, 0.02), (1.0, 1.0, 1.0),
           (1e10, 1e2, 7.0)]
A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])
B = np.vstack([np.zeros((3, 3)), np.eye(3)])  # v = edd = -u (u: the commanded correction)


def _qr(q_pos, q_vel, r):
    return np.diag([q_pos] * 3 + [q_vel] * 3), r * np.eye(3)


@pytest.mark.parametrize("w", WEIGHTS)
def test_lqr_gains_solve_riccati(w):
    ctrl = LQR(*w)
    Q, R = _qr(*w)
    P = ctrl.P
    res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    scale = max(np.abs(A.T @ P).max(), np.abs(Q).max(), 1.0)
    assert np.abs(res).max() <= 1e-9 * scale
    # K = R^-1 B^T P, with Kp, Kv its blocks; P symmetric positive definite
    np.testing.assert_allclose(ctrl.K, np.linalg.solve(R, B.T @ P), rtol=1e-12)
    np.testing.assert_array_equal(ctrl.K, np.hstack([ctrl.Kp, ctrl.Kv]))
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0


@pytest.mark.parametrize("w", WEIGHTS)
def test_lqr_closed_form_matches_scipy_care(w):
    ctrl = LQR(*w)
    Q, R = _qr(*w)
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(ctrl.P, P, rtol=1e-8, atol=1e-8 * np.abs(P).max())
    np.testing.assert_allclose(ctrl.K, np.linalg.solve(R, B.T @ P), rtol=1e-8)


@pytest.mark.parametrize("w", WEIGHTS)
def test_lqr_closed_loop_hurwitz_and_poles(w):
    ctrl = LQR(*w)
    eig = np.linalg.eigvals(A - B @ ctrl.K)
    assert eig.real.max() < 0
    # the exposed poles are those eigenvalues (the double pole of critical damping is
    # defective, so compare with a loose tolerance there)
    key = lambda z: (round(z.real, 3), round(z.imag, 3))  # noqa: E731
    got = sorted(np.asarray(ctrl.poles, complex), key=key)
    want = sorted(eig, key=key)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * abs(eig).max())


def test_lqr_defaults():
    ctrl = LQR()
    np.testing.assert_allclose(ctrl.Kp, 1e4 * np.eye(3), rtol=1e-15)
    np.testing.assert_allclose(ctrl.Kv, 200 * np.eye(3), rtol=1e-15)
    np.testing.assert_allclose(ctrl.poles, -100.0, rtol=1e-12)
    assert ctrl.name == "lqr"
    kp, kv, _ = lqr_gains(1e8, 0.0, 1.0)
    assert kv == pytest.approx(np.sqrt(2 * kp))  # q_vel = 0: damping ratio 1/sqrt(2)


@pytest.mark.parametrize("bad", [dict(q_pos=0.0), dict(q_pos=-1.0), dict(r=0.0),
                                 dict(q_vel=-1.0), dict(r=float("nan")),
                                 dict(q_pos=float("inf")), dict(q_pos=True), dict(r="1")])
def test_lqr_refuses_bad_weights(bad):
    with pytest.raises(InvalidInputError):
        LQR(**bad)


def test_lqr_run_equals_fixed_gains_bitwise(model):
    res = cases.resolve_case(model, "case2")
    w = dict(q_pos=3.7e6, q_vel=5e3, r=0.02)
    ctrl = LQR(**w)
    lqr = cases.run_case(model, "case2", "lqr", "semi_implicit", 1, resolved=res, lqr=w)
    fixed = cases.run_case(model, "case2", "fixed", "semi_implicit", 1, resolved=res,
                           kp=ctrl.Kp, kv=ctrl.Kv)
    assert lqr.controller == "lqr"
    for field in ("q", "qd", "F"):
        np.testing.assert_array_equal(getattr(lqr.sim, field), getattr(fixed.sim, field))
    assert lqr.metrics["max_error_mm"] == fixed.metrics["max_error_mm"]
    assert not lqr.sim.gains_vary
    np.testing.assert_array_equal(lqr.sim.Kp[0], ctrl.Kp)
    # the same through simulate() directly
    from vgt_sym.closed_loop import Problem, disturbance, simulate

    task, r = res
    pr = Problem(task.t, r.q, r.qd, r.qdd, p_task=task.p, fd=disturbance(len(task.t) - 1, 0))
    a = simulate(model, pr, ctrl)
    b = simulate(model, pr, FixedGains(ctrl.Kp, ctrl.Kv))
    np.testing.assert_array_equal(a.q, b.q)


def test_lqr_weights_only_for_lqr(model):
    with pytest.raises(InvalidInputError, match="lqr"):
        cases.run_case(model, "case1", "fixed", lqr={"r": 2.0})
    with pytest.raises(InvalidInputError, match="fixed gains"):
        cases.run_case(model, "case1", "lqr", kp=1e4)
    with pytest.raises(InvalidInputError, match="keys"):
        cases.run_case(model, "case1", "lqr", lqr={"q": 2.0})


def test_cli_run_lqr(capsys):
    assert main(["run", "case2", "--controller", "lqr", "--q-pos", "4e8", "--r", "4",
                 "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["controller"] == "lqr"
    ctrl = LQR(q_pos=4e8, r=4.0)
    np.testing.assert_allclose(info["Kp"], ctrl.Kp)
    np.testing.assert_allclose(info["Kv"], ctrl.Kv)
    assert info["lqr"]["q_vel"] == 2e4 and max(info["lqr"]["poles_re"]) < 0
    assert info["max_error_mm"] > 0 and np.isfinite(info["max_force_N"])


@pytest.mark.parametrize("argv", [["--q-pos", "0"], ["--q-pos", "nan"], ["--r", "-1"],
                                  ["--r", "inf"], ["--q-vel", "-2"], ["--q-pos", "abc"]])
def test_cli_run_lqr_bad_weights(argv, capsys):
    assert main(["run", "case1", "--controller", "lqr", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "LQR weight" in err


def test_cli_weights_need_lqr(capsys):
    assert main(["run", "case1", "--q-pos", "1e8"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--controller lqr" in err
    assert main(["run", "case1", "--controller", "lqr", "--kp", "100"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_report_controllers_unchanged():
    # the report compares the paper's three controllers; the LQR is not in it
    assert cases.REPORT_CONTROLLERS == ("fixed", "ga-oracle", "ga-causal")
    assert "lqr" in cases.CONTROLLERS


def test_lqr_run_trajectory_equals_case(model):
    from vgt_sym import trajectories

    task, res = cases.resolve_case(model, "case1")
    a = cases.run_trajectory(model, trajectories.CASES["case1"](1e-3), "lqr", resolved=res,
                             lqr={"q_vel": 0.0})
    b = cases.run_case(model, "case1", "lqr", resolved=(task, res), lqr={"q_vel": 0.0})
    np.testing.assert_array_equal(a.sim.q, b.sim.q)
    np.testing.assert_allclose(a.sim.Kv[0], np.sqrt(2e4) * np.eye(3), rtol=1e-15)
