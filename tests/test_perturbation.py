"""A real loop (issue 11 section 4): a payload the controller does not know, a controller model
off by a fraction, an encoder, actuator limits (vgt_sym.perturbation, through the parametric
closed-loop step). Each is checked against its definition, the plant and the control law
recomputed from the model's own M, C at the parameters each side should have."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from vgt_sym import InvalidInputError, cases
from vgt_sym.closed_loop import Problem, disturbance, simulate
from vgt_sym.controllers import FixedGains, StateFeedback
from vgt_sym.perturbation import Perturbation, quantise

KP, KV = cases.FIXED_GAINS["case1"]


@pytest.fixture(scope="module")
def case1(model):
    return cases.resolve_case(model, "case1")


@pytest.fixture(scope="module")
def short(model, case1):
    """The first 1200 samples of case 1 (the line and a bit more), the conventions'
    disturbance."""
    task, res = case1
    n = 1200
    return Problem(task.t[:n], res.q[:n], res.qd[:n], res.qdd[:n], p_task=task.p[:n],
                   fd=disturbance(n - 1, 3))


def _scaled(model, frac):
    """The model with every mass and inertia times (1 + frac): what model_error gives the
    controller."""
    v = model.with_params().values()
    return model.with_params(**{k: x * (1 + frac) for k, x in v.items()
                                if k[0] in "mI" and k[1:].isdigit()})


def _law(ctrl_model, pr, q, qd, force_limit=np.inf):
    """Eqs. 20-21 on ``ctrl_model`` at the state (q, qd) the controller sees, limited."""
    m = len(q)
    mass, bias = ctrl_model.mc(q, qd)
    acc = pr.qdd_d[:m] + (pr.q_d[:m] - q) @ KP.T + (pr.qd_d[:m] - qd) @ KV.T
    return np.clip(np.einsum("kij,kj->ki", mass, acc) + bias, -force_limit, force_limit)


def _plant_residual(plant_model, pr, r):
    """Eq. 24 for explicit Euler: M qdd + C - (F + F_d) with qdd = (qd_{k+1} - qd_k) / dt,
    relative to the size of the force terms."""
    q, qd = r.q[:-1], r.qd[:-1]
    qdd = np.diff(r.qd, axis=0) / pr.dt
    mass, bias = plant_model.mc(q, qd)
    res = np.einsum("kij,kj->ki", mass, qdd) + bias - (r.F + r.fd)
    np.testing.assert_allclose(r.q[1:], q + pr.dt * qd, rtol=0, atol=1e-15)
    return float(np.abs(res).max() / np.abs(r.F).max())


def test_nothing_perturbed_is_the_exact_run_bitwise(model, case1):
    exact = cases.run_case(model, "case1", resolved=case1)
    zero = cases.run_case(model, "case1", resolved=case1, payload=0.0, model_error=0.0,
                          encoder_resolution=None, force_limit=None)
    for field in ("q", "qd", "F"):
        np.testing.assert_array_equal(getattr(zero.sim, field), getattr(exact.sim, field))
    assert zero.metrics["max_error_mm"] == exact.metrics["max_error_mm"]
    assert zero.metrics["rms_error_mm"] == exact.metrics["rms_error_mm"]
    assert not zero.sim.extra
    # The parametric path with nothing active (a limit no force reaches) agrees to 1e-12.
    para = cases.run_case(model, "case1", resolved=case1, force_limit=1e12)
    assert para.sim.extra["perturbation"]["force_limit"] == 1e12
    for field in ("q", "qd", "F"):
        a, b = getattr(exact.sim, field), getattr(para.sim, field)
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max(), field


def test_payload_is_in_the_plant_and_not_in_the_controller(model, short):
    r = simulate(model, short, FixedGains(KP, KV), perturbation=Perturbation(payload=1.5))
    m8 = model.params.bodies["8"]["m"]
    plant = model.with_params(m8=m8 + 1.5)
    assert _plant_residual(plant, short, r) < 1e-10
    assert _plant_residual(model, short, r) > 1e-4  # the nominal plant does not fit
    np.testing.assert_allclose(r.F, _law(model, short, r.q[:-1], r.qd[:-1]), rtol=0,
                               atol=1e-11 * np.abs(r.F).max())
    exact = simulate(model, short, FixedGains(KP, KV))
    assert not np.array_equal(exact.q, r.q)


def test_model_error_scales_the_controllers_masses_and_inertias(model, short):
    r = simulate(model, short, FixedGains(KP, KV), perturbation=Perturbation(model_error=-0.2))
    assert _plant_residual(model, short, r) < 1e-10  # the plant is exact
    q, qd = r.q[:-1], r.qd[:-1]
    want = _law(_scaled(model, -0.2), short, q, qd)
    np.testing.assert_allclose(r.F, want, rtol=0, atol=1e-11 * np.abs(want).max())
    assert np.abs(r.F - _law(model, short, q, qd)).max() > 1e-3 * np.abs(want).max()


def test_the_encoder_quantises_q_and_differences_the_readings(model, short):
    res = 1e-5
    r = simulate(model, short, FixedGains(KP, KV),
                 perturbation=Perturbation(encoder_resolution=res))
    qm = quantise(r.q[:-1], res)
    assert np.allclose(qm / res, np.round(qm / res), rtol=0, atol=1e-6)  # whole counts
    assert np.abs(qm - r.q[:-1]).max() <= res / 2 * (1 + 1e-9)
    prev = np.vstack([qm[:1], qm[:-1]])  # at rest at the start: the first reading twice
    want = _law(model, short, qm, (qm - prev) / short.dt)
    np.testing.assert_allclose(r.F, want, rtol=0, atol=1e-11 * np.abs(want).max())
    assert _plant_residual(model, short, r) < 1e-10  # the plant integrates the true state


def test_the_force_limit_saturates_the_applied_force(model, short):
    lim = 3.0
    r = simulate(model, short, FixedGains(KP, KV), perturbation=Perturbation(force_limit=lim))
    assert np.abs(r.F).max() == lim  # reached, never passed
    np.testing.assert_allclose(r.F, _law(model, short, r.q[:-1], r.qd[:-1], lim), rtol=0,
                               atol=1e-12 * lim)
    assert _plant_residual(model, short, r) < 1e-10


def test_step_by_step_and_chunked_runs_equal_one_call(model, short):
    """The encoder's reading is carried across the 500-step C chunks, progress chunks and
    single generated steps (a StateFeedback controller sees the encoder's state)."""
    pert = Perturbation(payload=0.7, model_error=0.1, encoder_resolution=2e-6, force_limit=5.0)
    seen = []

    class Held(StateFeedback):
        name = "held"

        def gains(self, plant, k, x):
            seen.append(x)
            return KP, KV

    one = simulate(model, short, FixedGains(KP, KV), perturbation=pert)
    chunked = simulate(model, short, FixedGains(KP, KV), perturbation=pert,
                       progress=lambda k, n: None, chunk=137)
    held = simulate(model, short, Held(), perturbation=pert, progress=lambda k, n: None,
                    chunk=99)
    for r in (chunked, held):
        np.testing.assert_array_equal(r.q, one.q)
        np.testing.assert_array_equal(r.F, one.F)
    qm = quantise(one.q[:-1], 2e-6)
    prev = np.vstack([qm[:1], qm[:-1]])
    np.testing.assert_array_equal(np.array(seen), np.hstack([qm, (qm - prev) / short.dt]))


def test_refused_where_it_cannot_apply(model, case1, short):
    with pytest.raises(InvalidInputError, match="not 'ga-causal'.*baked model"):
        cases.run_case(model, "case1", "ga-causal", resolved=case1, payload=0.5)
    with pytest.raises(InvalidInputError, match="sampled integrator.*rk4"):
        simulate(model, short, FixedGains(KP, KV), "rk4",
                 perturbation=Perturbation(encoder_resolution=1e-6))
    for kw, msg in (({"payload": -0.1}, "payload = -0.1 must be >= 0"),
                    ({"model_error": -1.0}, r"model_error = -1.0: a fraction in \(-1, 10\]"),
                    ({"encoder_resolution": 0.0}, "encoder_resolution = 0.0 must be > 0"),
                    ({"force_limit": float("inf")}, "force_limit = inf must be finite"),
                    ({"payload": True}, "must be a real number")):
        with pytest.raises(InvalidInputError, match=msg):
            Perturbation(**kw)
    with pytest.raises(InvalidInputError, match="perturbation must be"):
        simulate(model, short, FixedGains(KP, KV), perturbation={"payload": 1.0})


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "vgt_sym.cli", "run", "case1", "--json", *args],
                          capture_output=True, text=True, timeout=120)


def test_cli_options():
    plain, zero, load = _cli(), _cli("--payload", "0", "--model-error", "0"), \
        _cli("--payload", "1", "--force-limit", "50")
    assert plain.returncode == zero.returncode == load.returncode == 0, plain.stderr
    a, b, c = (json.loads(p.stdout) for p in (plain, zero, load))
    for key in ("max_error_mm", "rms_error_mm", "max_force_N", "max_theta_error_deg"):
        assert a[key] == b[key]  # the exact-model run, bitwise
    assert "perturbation" not in b and c["perturbation"]["payload"] == 1.0
    assert c["max_error_mm"] != a["max_error_mm"]
    for args, msg in ((("--payload", "-1"), "is not a payload"),
                      (("--model-error", "nan"), "is not a model error"),
                      (("--encoder-resolution", "0"), "is not an encoder resolution"),
                      (("--payload", "1", "--controller", "ga-oracle"), "apply to --controller")):
        bad = _cli(*args)
        assert bad.returncode == 2 and msg in bad.stderr, bad.stderr
        assert json.loads(bad.stdout)["kind"] in ("UsageError", "InvalidInputError")


def test_lqr_and_semi_implicit_take_the_perturbations_too(model, case1, short):
    exact = cases.run_case(model, "case1", "lqr", resolved=case1)
    loaded = cases.run_case(model, "case1", "lqr", resolved=case1, payload=1.0)
    assert loaded.sim.extra["perturbation"]["payload"] == 1.0
    assert loaded.metrics["rms_error_mm"] > exact.metrics["rms_error_mm"]
    pert = Perturbation(encoder_resolution=1e-5, force_limit=4.0)
    a = simulate(model, short, FixedGains(KP, KV), "semi_implicit", perturbation=pert)
    b = simulate(model, short, FixedGains(KP, KV), "semi_implicit", perturbation=pert,
                 progress=lambda k, n: None, chunk=77)
    np.testing.assert_array_equal(a.q, b.q)
    assert np.abs(a.F).max() == 4.0
    # semi-implicit Euler: q+ = q + dt qd+ (the plant integrates the true state)
    np.testing.assert_allclose(a.q[1:], a.q[:-1] + short.dt * a.qd[1:], rtol=0, atol=1e-15)
