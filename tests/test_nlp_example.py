"""CasADi NLPs with the model's functions (issue 9 item 3): ``model.casadi(name)`` is
differentiable to any order, and the README's NLP (examples/python/min_force_nlp.py) solved by
IPOPT gives the closed-form least-force solution."""

from __future__ import annotations

import runpy

import casadi as ca
import numpy as np
import pytest

import vgt_sym
from tests.conftest import ROOT, random_q

EXAMPLE = ROOT / "examples" / "python" / "min_force_nlp.py"


def test_readme_nlp_gives_the_closed_form_least_force(capfd):
    """min |M qdd + C|^2 subject to J_xy qdd + (Jdot qd)_xy = xdd_task: a least-squares
    problem with linear equality constraints, solved here from its KKT system."""
    ns = runpy.run_path(str(EXAMPLE), run_name="__main__")
    assert "Solve_Succeeded" in capfd.readouterr().out
    model, q, qd, target = ns["model"], ns["q"], ns["qd"], ns["xdd_task"]
    mass, bias = model.mc(q, qd)
    a = model.jacobian(q)[:2]
    b = target - model.task_acc_bias(q, qd)[:2]
    kkt = np.block([[2 * mass.T @ mass, a.T], [a, np.zeros((2, 2))]])
    qdd = np.linalg.solve(kkt, np.r_[-2 * mass.T @ bias, b])[:3]
    np.testing.assert_allclose(ns["qdd_opt"], qdd, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(ns["F_opt"], mass @ qdd + bias, rtol=1e-8, atol=1e-8)
    # the task acceleration is met; the free orientation takes what costs the least force
    xdd = model.jacobian(q) @ ns["qdd_opt"] + model.task_acc_bias(q, qd)
    np.testing.assert_allclose(xdd[:2], target, atol=1e-9)


@pytest.mark.parametrize("backend", ["compiled", "serialized"])
def test_casadi_functions_differentiate_like_the_generated_linearisation(backend):
    """CasADi's Jacobian of model.casadi("vgt_forward_dynamics") equals the generated
    vgt_forward_dynamics_jac; second derivatives exist (IPOPT's exact Hessian needs them)."""
    model = vgt_sym.load(backend=backend)
    q = random_q(model, 4, seed=21)
    rng = np.random.default_rng(22)
    qd, force = rng.uniform(-0.5, 0.5, q.shape), rng.uniform(-20, 20, q.shape)
    fd = model.casadi("vgt_forward_dynamics")
    assert fd is model.symbolic("vgt_forward_dynamics")
    xq, xqd, xf = ca.SX.sym("q", 3), ca.SX.sym("qd", 3), ca.SX.sym("F", 3)
    qdd = fd(xq, xqd, xf)
    jac = ca.Function("j", [xq, xqd, xf], [ca.jacobian(qdd, v) for v in (xq, xqd, xf)])
    hess = ca.Function("h", [xq, xqd, xf], [ca.hessian(qdd[0], xq)[0]])
    generated = model.forward_dynamics_jacobian(q, qd, force)
    for k in range(len(q)):
        for block, gen in zip(jac(q[k], qd[k], force[k]), generated):
            np.testing.assert_allclose(np.array(block), gen[k], rtol=1e-10, atol=1e-10)
        h = np.array(hess(q[k], qd[k], force[k]))
        assert np.isfinite(h).all() and np.allclose(h, h.T, rtol=1e-10, atol=1e-9)


def test_casadi_names_every_generated_function(model):
    names = [f["name"] for f in model.manifest["functions"]]
    assert {"vgt_inverse_dynamics", "vgt_task_acc_bias", "vgt_forward_dynamics_jac"} <= set(names)
    for name in names:
        assert model.casadi(name).name() == name
        assert model.casadi(name).is_a("SXFunction")
    with pytest.raises(KeyError, match="no generated function 'vgt_nothing'"):
        model.casadi("vgt_nothing")
