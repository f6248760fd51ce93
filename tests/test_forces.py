"""Issue 11, section 1: the whole-trajectory resolution by criteria, the start blend and the
forces study (src/vgt_sym/redundancy/criteria.py, start_blend.py, studies/forces.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from vgt_sym import cases, redundancy, start_blend, trajectories
from vgt_sym.errors import InvalidInputError
from vgt_sym.redundancy import criteria
from vgt_sym.studies import forces

DT = 0.005  # the NLP tests' sample step (the properties hold at any step; 1 ms is the bench's)


@pytest.fixture(scope="module")
def solved(model):
    """Eq. 19, force and singularity resolutions of both cases at DT."""
    out = {}
    for case in ("case1", "case2"):
        task = trajectories.CASES[case](DT)
        eq19 = redundancy.resolve_trajectory(model, task)
        out[case] = {"task": task, "eq19": eq19}
        for crit in ("force", "singularity"):
            out[case][crit] = criteria.resolve_criteria_trajectory(model, task, criterion=crit,
                                                                   warm=eq19)
    return out


def _rms_force(model, r):
    f = model.inverse_dynamics(r.q, r.qd, r.qdd)
    return float(np.sqrt((f ** 2).sum(axis=1).mean()))


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_force_resolution_follows_path_inside_strokes_and_lowers_rms(model, solved, case):
    s = solved[case]
    task, r = s["task"], s["force"]
    assert r.stats["ipopt_status"] == "Solve_Succeeded"
    assert np.abs(model.fk(r.q)[:, :2] - task.p).max() <= 1e-9
    par = model.params
    assert (r.q >= par.s_min + criteria.MARGIN - 1e-9).all()
    assert (r.q <= par.s_max - criteria.MARGIN + 1e-9).all()
    assert _rms_force(model, r) < _rms_force(model, s["eq19"])
    # the rates are those of the task path and of the spline theta(t): J qd = (v, theta_d),
    # J qdd + Jdot qd = (a, theta_dd) (public model functions against the generated motion)
    jac = model.jacobian(r.q)
    zd = np.einsum("nij,nj->ni", jac, r.qd)
    assert np.allclose(zd, np.column_stack([task.v, r.theta_d]), rtol=0, atol=1e-12)
    zdd = np.einsum("nij,nj->ni", jac, r.qdd) + model.task_acc_bias(r.q, r.qd)
    assert np.allclose(zdd, np.column_stack([task.a, r.theta_dd]), rtol=0, atol=1e-10)
    # and theta_d, theta_dd are the derivatives of theta (central differences, O(dt^2))
    assert np.abs((r.theta[2:] - r.theta[:-2]) / (2 * DT) - r.theta_d[1:-1]).max() < 1e-4
    f = model.inverse_dynamics(r.q, r.qd, r.qdd)
    assert np.isclose(np.sqrt((f ** 2).sum(axis=1).mean()), _rms_force(model, r))


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_force_resolution_ends_as_the_path(model, solved, case):
    # the ends are Eq. 19's (orientation and rates), so case 1 starts and stops at rest
    r, e = solved[case]["force"], solved[case]["eq19"]
    for name in ("theta", "theta_d", "theta_dd", "q", "qd", "qdd"):
        assert np.allclose(getattr(r, name)[[0, -1]], getattr(e, name)[[0, -1]], rtol=0,
                           atol=1e-7), name
    if case == "case1":
        assert np.abs(r.qd[[0, -1]]).max() < 1e-7


def test_force_resolution_rest_ends(model):
    task = trajectories.case1(0.01)
    r = criteria.resolve_criteria_trajectory(model, task, criterion="force", ends="rest")
    n = len(task)
    assert r.stats["fixed_ends"] == [(0, 1, 0.0), (n - 1, 1, 0.0)]  # a != 0 at the ends
    assert np.abs(r.qd[[0, -1]]).max() < 1e-7


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_force_never_below_the_per_sample_lower_bound(model, solved, case):
    s = solved[case]
    task, r = s["task"], s["force"]
    idx = np.linspace(0, len(task) - 1, 25).round().astype(int)
    bound = forces.pointwise_lower_bound(model, task.p[idx], task.v[idx], task.a[idx])
    f = np.linalg.norm(model.inverse_dynamics(r.q[idx], r.qd[idx], r.qdd[idx]), axis=1)
    assert (f >= bound - 1e-9).all()
    # the bound is a real minimum: Eq. 19's force at those samples is above it too, and the
    # bound is attained closely somewhere (not a trivially low number)
    f19 = np.linalg.norm(model.inverse_dynamics(s["eq19"].q[idx], s["eq19"].qd[idx],
                                                s["eq19"].qdd[idx]), axis=1)
    assert (f19 >= bound - 1e-9).all()
    assert (bound > 0.5 * f).mean() > 0.5


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_singularity_criterion_lowers_the_largest_det_j(model, solved, case):
    s = solved[case]
    m19 = criteria.force_metrics(model, s["eq19"])
    ms = criteria.force_metrics(model, s["singularity"])
    assert ms["max_det_j"] < m19["max_det_j"] - 1e-3
    assert np.abs(model.fk(s["singularity"].q)[:, :2] - s["task"].p).max() <= 1e-9


def test_weighted_combination_is_optimal_for_its_own_cost(model, solved):
    task, eq19, rf = (solved["case2"][k] for k in ("task", "eq19", "force"))
    w = {"force": 1.0, "joint-limits": 1.0}
    rc = criteria.resolve_criteria_trajectory(model, task, weights=w, warm=eq19)
    nrm = rc.stats["normalisers"]

    def cost(r):
        f = model.inverse_dynamics(r.q, r.qd, r.qdd)
        return (f ** 2).sum(axis=1).mean() / nrm["force"] + r.cost.mean() / nrm["joint-limits"]

    assert cost(rc) <= cost(rf) + 1e-9
    assert rc.method == "weights"
    # between the two pure criteria in each of them
    assert _rms_force(model, rf) <= _rms_force(model, rc) <= _rms_force(model, eq19)
    assert rc.cost.mean() < rf.cost.mean()


def test_joint_limits_default_is_eq19_bitwise(model):
    task = trajectories.case2(0.01)
    a = redundancy.resolve_trajectory(model, task)
    b = criteria.resolve_criteria_trajectory(model, task)
    for name in ("theta", "q", "qd", "qdd", "cost", "margin"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert b.method == "nlp"


def test_bspline_basis_derivatives_and_partition_of_unity():
    t = np.linspace(0.0, 1.3, 1301)
    b0, b1, b2 = criteria.bspline_basis(t, 0.1)
    assert np.allclose(b0.sum(axis=1), 1.0) and np.allclose(b1.sum(axis=1), 0.0, atol=1e-9)
    c = np.random.default_rng(0).normal(size=b0.shape[1])
    y, yd, ydd = b0 @ c, b1 @ c, b2 @ c
    h = t[1] - t[0]
    assert np.abs((y[2:] - y[:-2]) / (2 * h) - yd[1:-1]).max() < 1e-3 * np.abs(yd).max()
    assert np.abs((yd[2:] - yd[:-2]) / (2 * h) - ydd[1:-1]).max() < 1e-2 * np.abs(ydd).max()
    # C2: no jump of the second derivative at the knots
    assert np.abs(np.diff(ydd)).max() < 0.05 * np.abs(ydd).max()


def test_criteria_input_errors(model):
    task = trajectories.case2(0.01)
    with pytest.raises(InvalidInputError, match="criterion"):
        criteria.resolve_criteria_trajectory(model, task, criterion="energy")
    with pytest.raises(InvalidInputError, match="all zero"):
        criteria.resolve_criteria_trajectory(model, task, weights={"force": 0.0})
    with pytest.raises(InvalidInputError, match="weight"):
        criteria.resolve_criteria_trajectory(model, task, weights={"force": -1.0})
    with pytest.raises(InvalidInputError, match="knot_step"):
        criteria.resolve_criteria_trajectory(model, task, criterion="force", knot_step=0.001)


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "vgt_sym.cli", *argv], capture_output=True,
                          text=True)


def test_cli_resolve_criterion_force_writes_force_columns(tmp_path, model):
    p = _cli("resolve", "case2", "--dt", "0.01", "--criterion", "force", "--out",
             str(tmp_path), "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    for key in ("max_force_N", "rms_force_N", "min_margin_mm", "max_det_j"):
        assert np.isfinite(info[key])
    assert info["criterion"] == "force" and info["min_margin_mm"] >= 1.0 - 1e-6
    path = tmp_path / "case2_resolution.csv"
    lines = path.read_text().splitlines()
    assert lines[1].split(",") == list(redundancy.COLUMNS) + ["F1", "F2", "F3"]
    table = np.loadtxt(path, delimiter=",", skiprows=2)
    f = model.inverse_dynamics(table[:, 4:7], table[:, 7:10], table[:, 10:13])
    assert np.allclose(table[:, 13:16], f, rtol=0, atol=1e-12)
    assert np.isclose(np.sqrt((f ** 2).sum(axis=1).mean()), info["rms_force_N"])
    # the task path is exact in the file
    assert np.abs(model.fk(table[:, 4:7])[:, :2] - table[:, 1:3]).max() <= 1e-9


def test_cli_resolve_default_file_is_todays(tmp_path, model):
    p = _cli("resolve", "case1", "--dt", "0.01", "--out", str(tmp_path / "a"))
    assert p.returncode == 0, p.stderr
    (tmp_path / "b").mkdir()
    r = redundancy.resolve_trajectory(model, trajectories.case1(0.01))
    redundancy.save(r, tmp_path / "b" / "case1_resolution.csv")
    assert ((tmp_path / "a" / "case1_resolution.csv").read_bytes()
            == (tmp_path / "b" / "case1_resolution.csv").read_bytes())


@pytest.mark.parametrize("argv, text", [
    (["--weights", "force=1,energy=2"], "NAME=W"),
    (["--weights", "force=0"], "every weight is 0"),
    (["--weights", "force=1", "--criterion", "force"], "not both"),
    (["--margin", "-1"], "--margin"),
    (["--margin", "2"], "apply with --criterion force|singularity or --weights only"),
    (["--criterion", "joint-limits", "--ends", "rest"], "apply with --criterion"),
])
def test_cli_resolve_refuses_bad_criteria_arguments(argv, text):
    p = _cli("resolve", "case2", "--dt", "0.01", *argv)
    assert p.returncode == 2
    assert text in p.stderr and "Traceback" not in p.stderr


# --- the start blend -------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_blend_keeps_the_path_and_starts_at_rest(case):
    dt, tb = 1e-3, 0.2
    base = trajectories.CASES[case](dt)
    b = start_blend.blended_case(case, tb, dt)
    m = round(tb / (2 * dt))
    assert len(b) == len(base) + m
    assert np.array_equal(b.p[-len(base) + m:], base.p[m:])  # after the blend: the case, later
    assert np.abs(b.v[0]).max() == 0 and np.abs(b.a[0]).max() == 0
    # the velocity and acceleration are the derivatives of the blended positions
    vd = (b.p[2:] - b.p[:-2]) / (2 * dt)
    assert np.abs(vd - b.v[1:-1]).max() < 1e-4
    ad = (b.v[2:] - b.v[:-2]) / (2 * dt)
    inside = slice(1, round(tb / dt) - 1)
    assert np.abs(ad[inside] - b.a[1:-1][inside]).max() < 1e-3
    # during the blend the points are the case's at the warped times (the path is unchanged)
    s, _, _ = start_blend.time_warp(b.t[:round(tb / dt)], tb)
    fn = start_blend.CASE_EVAL[case][0]
    assert np.array_equal(fn(s)[0], b.p[:round(tb / dt)])
    assert np.all(np.diff(s) > 0)


def test_blend_removes_the_case2_start_peak(model):
    plain = cases.run_case(model, "case2")
    blended = cases.run_case(model, "case2", blend=0.2)
    assert np.abs(plain.sim.F[0]).max() > 100
    assert np.abs(blended.sim.F).max() < 0.1 * np.abs(plain.sim.F).max()
    # blend 0 is the paper's run, bitwise
    again = cases.run_case(model, "case2", blend=0.0)
    assert np.array_equal(again.sim.F, plain.sim.F) and np.array_equal(again.sim.q, plain.sim.q)


def test_blend_input_errors(model):
    with pytest.raises(InvalidInputError, match="whole number of 2 dt"):
        start_blend.blended_case("case2", 0.0015, 1e-3)
    with pytest.raises(InvalidInputError, match="blend"):
        cases.run_case(model, trajectories.case2(), blend=0.2)
    with pytest.raises(InvalidInputError, match="blend"):
        start_blend.blended_case("case3", 0.2)


def test_cli_run_blend(tmp_path):
    p = _cli("run", "case2", "--blend", "0.2", "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["blend_s"] == 0.2 and info["max_force_N"] < 20
    p = _cli("run", "case2", "--blend", "-1")
    assert p.returncode == 2 and "blend" in p.stderr
    csv = tmp_path / "path.csv"
    csv.write_text("t,x,y\n0,0,0.27\n0.001,0.0001,0.27\n0.002,0.0002,0.27\n0.003,0.0003,0.27\n")
    p = _cli("run", "--trajectory", str(csv), "--blend", "0.2")
    assert p.returncode == 2 and "--blend applies to case1 and case2" in p.stderr


# --- the study -------------------------------------------------------------------------------


def test_closed_loop_split_sums_to_the_applied_force(model):
    task, res = cases.resolve_case(model, "case2")
    parts = forces.closed_loop_split(model, "case2", "fixed", (task, res))
    run = cases.run_case(model, "case2", resolved=(task, res))
    assert np.array_equal(parts["total"], run.sim.F)
    total = parts["feedforward"] + parts["feedback"] + parts["disturbance"]
    assert np.allclose(total, run.sim.F, rtol=0, atol=1e-12)
    # the start peak is feedback, not feedforward or disturbance
    assert np.abs(parts["feedback"][0]).max() > 100
    assert np.abs(parts["disturbance"]).max() <= 2 * np.sqrt(3) * 2.0
    split = forces.desired_split(model, res)
    assert np.allclose(split["inertial"] + split["friction"] + split["velocity"],
                       model.inverse_dynamics(res.q, res.qd, res.qdd), rtol=0, atol=1e-12)


def test_study_quick_form_case1(model, tmp_path):
    r = forces.compute(model, cases=("case1",))  # case 1: no GA in the quick form (seconds)
    json.dumps(r)  # JSON values only
    c = r["cases"]["case1"]
    assert c["desired"]["friction_share"] > 0.9
    rows = {row["criterion"]: row for row in c["criteria"]["rows"]}
    assert rows["force"]["rms_force_N"] < rows["joint-limits (Eq. 19)"]["rms_force_N"]
    assert rows["singularity"]["max_det_j"] < rows["joint-limits (Eq. 19)"]["max_det_j"]
    par = c["criteria"]["pareto"]
    rms = [p["rms_force_N"] for p in par]
    assert all(b >= a - 1e-6 * a for a, b in zip(rms, rms[1:]))  # more margin, no less force
    assert all(p["min_margin_mm"] >= p["margin_bound_mm"] - 1e-6 for p in par)
    assert c["criteria"]["bound"]["min_gap_N"] >= -1e-9
    loop = c["closed_loop"]["fixed"]
    assert loop["feedback"]["peak_N"] < 0.1 < loop["disturbance"]["peak_N"]  # starts at rest
    rem = {x["remedy"]: x for x in c["remedies"]}
    assert rem["blend 0.2 s, fixed gains"]["duration_s"] == pytest.approx(6.1)
    # remedies over seeds: the median and the worst of the runs themselves
    r0 = rem["paper's start, fixed gains"]
    assert r0["seeds"] == list(forces.REMEDY_SEEDS) and len(r0["seeds"]) >= 3
    direct = [cases.run_case(model, "case1", "fixed", seed=s).metrics["max_error_mm"]
              for s in forces.REMEDY_SEEDS]
    assert r0["max_error_mm"] == float(np.median(direct))
    assert r0["max_error_mm_worst"] == max(direct)
    both = {"full": False, "cases": {"case1": c, "case2": c}}
    text = forces.section(both)
    assert text.startswith("### ") and f"{rows['force']['rms_force_N']:.4f}" in text
    paths = forces.figures(both, tmp_path)
    assert [p.name for p in paths] == ["forces_split.png", "forces_pareto.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_strided_stroke_bounds_fall_back_to_every_sample(model, monkeypatch):
    # with every 50th sample bounded and no pad, case 2's active 1 mm margin is crossed between
    # bounded samples: the check at every sample catches it and the NLP is solved again
    task = trajectories.case2(DT)
    eq19 = redundancy.resolve_trajectory(model, task)
    ok = criteria.resolve_criteria_trajectory(model, task, criterion="force", warm=eq19)
    assert ok.stats["stroke_stride"] == criteria.STROKE_STRIDE
    monkeypatch.setattr(criteria, "STROKE_STRIDE", 50)
    monkeypatch.setattr(criteria, "STROKE_PAD", 0.0)
    r = criteria.resolve_criteria_trajectory(model, task, criterion="force", warm=eq19)
    assert r.stats["stroke_stride"] == 1
    assert redundancy.stroke_margin(model, r.q).min() >= criteria.MARGIN - 1e-9
