"""The redundancy resolution on the parametric model (issue 10): the generated vgt_p_red_* and
vgt_p_joint_limit_cost (codegen/parametric_redundancy.py) under vgt_sym.redundancy.

At the geometry file's parameters the parametric resolution equals the baked one to 1e-12
relative; at another design (tests/test_parametric.py's OTHER: geometry, strokes and masses
changed) it equals the resolution of the baked model regenerated for that design (one codegen
run in a module fixture, serialized backend) to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest

from codegen import parametric as cg_parametric
from codegen import parametric_redundancy as cg_red
from tests.test_parametric import OTHER
from vgt_sym import cases, parametric, redundancy, trajectories, workspace
from vgt_sym.errors import InfeasibleTaskError

FIELDS = ("q", "qd", "qdd", "theta", "theta_d", "theta_dd", "cost", "margin")


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to the largest entry of ``a`` (per column for 2-D)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.max(np.abs(a), axis=0)
    return float(np.max(np.abs(a - b) / scale))


def _same_resolution(want, got, tol):
    for name in FIELDS:
        assert _rel(getattr(want, name), getattr(got, name)) <= tol, name
    np.testing.assert_array_equal(want.active, got.active)
    np.testing.assert_array_equal(want.jumps, got.jumps)


def test_the_family_has_the_resolution_and_matches_codegen(model):
    assert cg_red.COVERED == parametric.REDUNDANCY
    assert set(parametric.REDUNDANCY) <= set(parametric.COVERED)
    assert parametric.COVERED[:len(cg_parametric.COVERED)] == cg_parametric.COVERED
    entries = {e["name"]: e for e in model.manifest["functions"]}
    for name in parametric.REDUNDANCY:
        pname = parametric.parametric_name(name)
        assert entries[pname]["map"] == f"{pname}_map"  # and the C map of each
        baked, param = model.function(name), model.function(pname)
        assert param.n_in() == baked.n_in() + 1 and param.name_in(baked.n_in()) == "params"


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_equals_the_baked_resolution_at_the_file_parameters(model, case):
    task = trajectories.CASES[case](2e-3)
    want = redundancy.resolve_trajectory(model, task)
    got = redundancy.resolve_trajectory(model.with_params(), task)
    _same_resolution(want, got, 1e-12)
    assert got.stats["ipopt_status"] == "Solve_Succeeded"
    # The path itself holds exactly at the parametric model's own design.
    assert np.abs(model.with_params().fk(got.q)[:, :2] - task.p).max() < 1e-12


@pytest.mark.parametrize("method", ["nlp", "nlp-constrained"])
def test_equals_the_regenerated_resolution_at_another_design(model, regenerated, method):
    pm = model.with_params(**OTHER)
    task = trajectories.case1(1e-2)
    want = redundancy.resolve_trajectory(regenerated, task, method=method)
    got = redundancy.resolve_trajectory(pm, task, method=method)
    _same_resolution(want, got, 1e-12)
    # ... and it is not the file's resolution (the design is really used).
    base = redundancy.resolve_trajectory(model, task, method=method)
    assert _rel(base.q, got.q) > 1e-3
    # Inside the parametric model's own strokes, which differ from the file's.
    assert (got.q >= pm.params.s_min).all() and (got.q <= pm.params.s_max).all()


def test_eq19_uses_the_designs_stroke_limits(model):
    pm = model.with_params(s1_min=0.2, s3_max=0.44)
    q = pm.params.stroke_grid(5)
    mid = (pm.params.s_min + pm.params.s_max) / 2
    want = np.mean(((q - mid) / (pm.params.s_max - pm.params.s_min)) ** 2, axis=1)
    np.testing.assert_allclose(redundancy.joint_limit_cost(pm, q), want, rtol=1e-14)
    assert not np.allclose(redundancy.joint_limit_cost(model, q), want, rtol=1e-6)


def test_a_design_whose_workspace_misses_the_path_is_refused_by_name(model):
    # A shorter s3: the reachable workspace shrinks and case 2's figure eight leaves it.
    pm = model.with_params(s3_max=0.38)
    task = trajectories.case2(1e-2)
    assert not workspace.contains(pm, task.p).all()
    with pytest.raises(InfeasibleTaskError, match="outside the reachable workspace"):
        cases.resolve_trajectory(pm, task)


def test_case_resolution_and_workspace_summary_on_the_parametric_model(model, regenerated):
    pm = model.with_params(**OTHER)
    task, res = cases.resolve_case(pm, "case1", 1e-2)
    want = redundancy.resolve_trajectory(regenerated, task)
    _same_resolution(want, res, 1e-12)
    got, ref = workspace.summary(pm), workspace.summary(regenerated)
    assert got["area_mm2"] == pytest.approx(ref["area_mm2"], rel=1e-12)
    assert (got["theta_min_deg"], got["theta_max_deg"]) == pytest.approx(
        (ref["theta_min_deg"], ref["theta_max_deg"]), rel=1e-9)


def test_a_whole_case_run_on_the_parametric_model(model, regenerated):
    """cases.run_case on a ParametricModel (the resolution here, the closed loop
    vgt_p_cfc_step_*): = the baked run at the file's parameters, = the regenerated model's run
    at OTHER: the states to 1e-12, the forces to 1e-11 (the design study's force column). The
    two resolutions agree to round-off (about 1e-16 m), and the force has Kp (q_d - q) in it
    with Kp = 1e4 1/s^2 and M of a few kg: that is about 1e-12 N against a max |F| of 6 N."""
    want = cases.run_case(model, "case1", "fixed")
    got = cases.run_case(model.with_params(), "case1", "fixed")
    assert _rel(want.resolution.q, got.resolution.q) <= 1e-12
    assert _rel(want.sim.q, got.sim.q) <= 1e-12 and _rel(want.sim.F, got.sim.F) <= 1e-11
    assert got.metrics["max_force_N"] == pytest.approx(want.metrics["max_force_N"], rel=1e-12)
    pm = model.with_params(**OTHER)
    want = cases.run_case(regenerated, "case1", "fixed", dt=2e-3)
    got = cases.run_case(pm, "case1", "fixed", dt=2e-3)
    assert _rel(want.sim.q, got.sim.q) <= 1e-12 and _rel(want.sim.F, got.sim.F) <= 1e-11
    assert got.metrics["max_error_mm"] == pytest.approx(want.metrics["max_error_mm"], rel=1e-9)
