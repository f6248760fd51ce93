"""Tests of the redundancy resolution (paper section 2.3.1, Eq. 19; vgt_sym.redundancy)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import vgt_sym
from vgt_sym import redundancy as rd
from vgt_sym import trajectories as tr
from vgt_sym.errors import InfeasibleTaskError, InvalidInputError, SolverError
from vgt_sym.redundancy import methods as rd_methods

DT = 1e-3


def border_task(dt: float = DT, t_end: float = 2.0, w: float = 2.0):
    """A task near the top of the workspace: it enters and leaves the region where s1 is at
    s_max at the optimum (x = 3 sin(wt) mm, y = 318 + 12 sin(wt) mm)."""
    t = np.arange(0.0, t_end + dt / 2, dt)
    s, c = np.sin(w * t), np.cos(w * t)
    amp = np.array([0.003, 0.012])
    p = np.column_stack([amp[0] * s, 0.318 + amp[1] * s])
    v = np.column_stack([amp[0] * w * c, amp[1] * w * c])
    a = np.column_stack([-amp[0] * w * w * s, -amp[1] * w * w * s])
    return t, p, v, a


@pytest.fixture(scope="module")
def case2_res(model) -> rd.Resolution:
    return rd.resolve_trajectory(model, tr.case2(DT))


@pytest.fixture(scope="module")
def case1_res(model) -> rd.Resolution:
    return rd.resolve_trajectory(model, tr.case1(DT))


@pytest.fixture(scope="module")
def border_res(model) -> rd.Resolution:
    return rd.resolve(model, *border_task())


def fine_grid_min(model, p: np.ndarray, step_deg: float = 0.01) -> tuple[np.ndarray, ...]:
    """Smallest Eq. 19 cost over feasible theta on a fine grid at each point (x, y)."""
    from vgt_sym.workspace import orientation_range

    rng = orientation_range(model)
    th = np.arange(rng.theta_min - 0.01, rng.theta_max + 0.01, math.radians(step_deg))
    pose = np.empty((len(p), len(th), 3))
    pose[:, :, :2] = p[:, None, :]
    pose[:, :, 2] = th
    r = model.ik(pose.reshape(-1, 3), on_invalid="mask")
    cost = rd.joint_limit_cost(model, r.value).reshape(len(p), len(th))
    cost[~r.valid.reshape(len(p), len(th))] = np.inf
    return cost.min(axis=1), th[np.argmin(cost, axis=1)]


# --- the solution is the minimum --------------------------------------------------------------


@pytest.mark.parametrize("which", ["case1", "case2", "border"])
def test_solution_is_the_minimum_over_a_fine_grid(model, which, request):
    res = request.getfixturevalue(f"{which}_res")
    k = np.arange(0, len(res), 25)
    best, _ = fine_grid_min(model, res.p[k])
    assert np.all(np.isfinite(best))
    # No feasible theta on a 0.01 deg grid is better (to solver tolerance) ...
    assert np.all(res.cost[k] <= best + 1e-12)
    # ... and the grid gets within its resolution of it (at a stroke limit the cost has a slope,
    # so a grid of 1.7e-4 rad misses the limit by up to ~1e-5).
    free = res.active[k] == 0
    assert np.all((best - res.cost[k])[free] < 1e-7)
    assert np.all(best - res.cost[k] < 1e-4)


@pytest.mark.parametrize("which", ["case1", "case2", "border"])
def test_strokes_inside_limits_and_task_reproduced(model, which, request):
    res = request.getfixturevalue(f"{which}_res")
    par = model.params
    assert np.all(res.q >= par.s_min) and np.all(res.q <= par.s_max)  # no tolerance
    assert np.all(model.in_strokes(res.q, tol=0.0))
    np.testing.assert_allclose(res.margin, np.minimum(res.q - par.s_min,
                                                      par.s_max - res.q).min(axis=1))
    assert res.min_margin >= 0.0
    assert np.abs(model.fk(res.q)[:, :2] - res.p).max() <= 1e-9
    np.testing.assert_allclose(model.fk(res.q)[:, 2], res.theta, atol=1e-12)
    np.testing.assert_allclose(res.cost, rd.joint_limit_cost(model, res.q), rtol=0, atol=1e-15)
    assert len(res.jumps) == 0


def test_theta_grid_covers_the_orientation_range(model):
    from vgt_sym.workspace import orientation_range

    rng = orientation_range(model)  # IPOPT over the stroke box, KKT-checked
    lo, hi = rd._theta_range(model)
    assert lo < rng.theta_min and rng.theta_max < hi
    assert hi - lo < (rng.theta_max - rng.theta_min) + math.radians(15)


def test_joint_limit_cost_is_eq19(model):
    par = model.params
    assert rd.joint_limit_cost(model, par.s_mid) == 0.0
    assert rd.joint_limit_cost(model, par.s_max) == pytest.approx(0.25)
    q = np.array([par.s_min[0], par.s_mid[1], par.s_max[2]])
    assert rd.joint_limit_cost(model, q) == pytest.approx(0.5 / 3)
    assert rd.joint_limit_cost(model, np.stack([q, q])).shape == (2,)


# --- rates ---------------------------------------------------------------------------------------


def _check_rates(model, res, keep: np.ndarray, tol_qd: float, tol_qdd: float):
    dt = np.diff(res.t)[0]
    qd_fd = (res.q[2:] - res.q[:-2]) / (2 * dt)
    qdd_fd = (res.qd[2:] - res.qd[:-2]) / (2 * dt)
    inner = keep[1:-1] & keep[2:] & keep[:-2]
    assert np.abs(qd_fd - res.qd[1:-1])[inner].max() < tol_qd
    assert np.abs(qdd_fd - res.qdd[1:-1])[inner].max() < tol_qdd
    thd_fd = (res.theta[2:] - res.theta[:-2]) / (2 * dt)
    assert np.abs(thd_fd - res.theta_d[1:-1])[inner].max() < tol_qd
    # The task velocity: J(q_d) qdot_d = (v, theta_dot), everywhere.
    vel = np.einsum("nij,nj->ni", model.jacobian(res.q), res.qd)
    np.testing.assert_allclose(vel[:, :2], res.v, atol=1e-12)
    np.testing.assert_allclose(vel[:, 2], res.theta_d, atol=1e-12)


def test_rates_case2(model, case2_res):
    assert case2_res.n_active == 0
    _check_rates(model, case2_res, np.ones(len(case2_res), bool), 1e-6, 1e-6)


def test_rates_case1(model, case1_res):
    # The task acceleration jumps at the piece boundaries t = 2 s and 4 s (cubic time laws):
    # differences across them are not derivatives.
    t = case1_res.t
    keep = (np.abs(t - 2.0) > 1.5 * DT) & (np.abs(t - 4.0) > 1.5 * DT)
    _check_rates(model, case1_res, keep, 1e-6, 1e-6)


def test_rates_with_an_active_stroke(model, border_res):
    res = border_res
    par = model.params
    act = res.active
    assert 0.2 * len(res) < res.n_active < 0.8 * len(res)  # it enters and leaves the limit
    assert set(np.unique(act)) == {0, 1}  # s1 at s_max
    at = act == 1
    assert np.all(res.q[at, 0] == par.s_max[0])
    # s1 stays at its limit: its rates are zero there, and theta follows s1 = s_max.
    np.testing.assert_allclose(res.qd[at, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(res.qdd[at, 0], 0.0, atol=1e-10)
    # Away from the switches (where qdot has a kink), the rates are derivatives.
    keep = np.ones(len(res), bool)
    switch = np.flatnonzero(np.diff(act) != 0)
    for k in switch:
        keep[max(k - 2, 0) : k + 4] = False
    assert len(switch) >= 2
    _check_rates(model, res, keep, 1e-6, 1e-6)


def test_all_points_on_a_limit(model):
    """A short task inside the region where s1 is at s_max: every point is active."""
    t = np.arange(0.0, 0.2 + DT / 2, DT)
    p = np.column_stack([0.002 * np.sin(3 * t), 0.333 + 0.002 * np.cos(3 * t)])
    v = np.column_stack([0.006 * np.cos(3 * t), -0.006 * np.sin(3 * t)])
    a = np.column_stack([-0.018 * np.sin(3 * t), -0.018 * np.cos(3 * t)])
    res = rd.resolve(model, t, p, v, a)
    assert np.all(res.active == 1)
    _check_rates(model, res, np.ones(len(t), bool), 1e-6, 1e-6)
    best, _ = fine_grid_min(model, p[::20])
    assert np.all(res.cost[::20] <= best + 1e-12)


# --- methods, options, edge cases -------------------------------------------------------------


def test_methods_agree(model):
    t, p, v, a = border_task(dt=0.02)
    ref = rd.resolve(model, t, p, v, a)
    for method in ("nlp-constrained", "pointwise"):
        other = rd.resolve(model, t, p, v, a, method=method)
        assert other.method == method
        np.testing.assert_allclose(other.theta, ref.theta, atol=1e-12)
        np.testing.assert_allclose(other.qdd, ref.qdd, atol=1e-9)
        np.testing.assert_array_equal(other.active, ref.active)
    coarse = rd.resolve(model, t, p, v, a, grid_step=math.radians(10))
    np.testing.assert_allclose(coarse.theta, ref.theta, atol=1e-12)


def test_blocks_give_the_same_solution(model, monkeypatch):
    traj = tr.case2(0.05)
    ref = rd.resolve_trajectory(model, traj)
    monkeypatch.setattr(rd_methods, "MAX_BLOCK", 50)  # 126 points: 3 NLPs of 42
    for method in ("nlp", "nlp-constrained"):
        res = rd.resolve_trajectory(model, traj, method=method)
        assert res.stats["nlp_blocks"] == 3
        np.testing.assert_allclose(res.theta, ref.theta, atol=1e-12)


def test_near_the_workspace_border(model):
    """10 nm inside the top of the workspace (s1 = s3 = s_max there): the feasible interval is
    far narrower than the grid step, and still the point resolves."""
    par = model.params
    y_border = math.sqrt((par.s_max[0] ** 2 + par.s_max[2] ** 2) / 2 - par.d**2 - par.b**2)
    z = np.zeros((1, 2))
    res = rd.resolve(model, [0.0], [[0.0, y_border - 1e-8]], z, z)
    assert res.stats["fine_grid_points"] == 1
    assert res.active[0] in (1, 3)
    assert model.in_strokes(res.q[0], tol=0.0)
    assert res.margin[0] == 0.0
    with pytest.raises(InfeasibleTaskError):
        rd.resolve(model, [0.0], [[0.0, y_border + 1e-6]], z, z)


def test_infeasible_point_names_time_and_point(model):
    t = [0.0, 0.25, 0.5]
    p = [[0.0, 0.30], [0.0, 0.30], [0.0, 0.50]]
    z = np.zeros((3, 2))
    with pytest.raises(InfeasibleTaskError) as info:
        rd.resolve(model, t, p, z, z)
    msg = str(info.value)
    assert "task point 2" in msg and "t = 0.5 s" in msg and "(0, 500) mm" in msg
    assert "outside" in msg


def test_solver_failure_is_an_error(model, monkeypatch):
    def never(res, p, theta):
        return theta, np.zeros(len(theta), np.int8), np.zeros(len(theta), bool)

    monkeypatch.setattr(rd_methods, "_polish", never)
    z = np.zeros((2, 2))
    with pytest.raises(SolverError) as info:
        rd.resolve(model, [0.0, 0.1], [[0.0, 0.27], [0.01, 0.27]], z, z)
    msg = str(info.value)
    assert "IPOPT" in msg and "Solve_Succeeded" in msg and "t = 0 s" in msg


@pytest.mark.parametrize("bad", [
    dict(p=np.zeros((3, 3))),
    dict(v=np.zeros((2, 2))),
    dict(t=np.zeros((3, 1))),
    dict(a=np.full((3, 2), np.nan)),
    dict(method="fmincon"),
    dict(grid_step=0.0),
])
def test_invalid_inputs(model, bad):
    args = dict(t=np.arange(3.0), p=np.tile([0.0, 0.27], (3, 1)), v=np.zeros((3, 2)),
                a=np.zeros((3, 2)))
    kw = {k: bad.pop(k) for k in ("method", "grid_step") if k in bad}
    args.update(bad)
    with pytest.raises(InvalidInputError):
        rd.resolve(model, args["t"], args["p"], args["v"], args["a"], **kw)


def test_grid_local_minima():
    inf = np.inf
    cost = np.array([[inf, 3.0, 2.0, 3.0, 1.0, 2.0, inf],
                     [inf, inf, 1.0, inf, 0.5, 0.7, 0.9]])
    np.testing.assert_array_equal(rd._local_minima(cost),
                                  [[0, 0, 1, 0, 1, 0, 0], [0, 0, 1, 0, 1, 0, 0]])


def test_resolution_object(case2_res):
    res = case2_res
    n = len(res)
    assert n == 6284
    for name in ("q", "qd", "qdd"):
        assert getattr(res, name).shape == (n, 3)
        assert not getattr(res, name).flags.writeable
    for name in ("theta", "theta_d", "theta_dd", "cost", "margin", "active"):
        assert getattr(res, name).shape == (n,)
    s = res.summary()
    assert s["max_cost"] == res.max_cost == res.cost.max()
    assert s["min_margin_mm"] == pytest.approx(res.min_margin * 1e3)
    assert s["ipopt_status"] == "Solve_Succeeded"
    assert res.wall_s > 0 and res.stats["timings"]["total"] == res.wall_s


# --- output and CLI ----------------------------------------------------------------------------


def test_save_csv_and_npz(tmp_path, model):
    res = rd.resolve_trajectory(model, tr.case2(0.05))
    path = rd.save(res, tmp_path / "q.csv")
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# units: s,m,m,rad,m")
    assert lines[1] == ",".join(rd.COLUMNS)
    data = np.loadtxt(path, delimiter=",", skiprows=2)
    np.testing.assert_array_equal(data[:, 4:7], res.q)
    np.testing.assert_array_equal(data[:, 10:13], res.qdd)
    npz = np.load(rd.save(res, tmp_path / "q.npz"))
    np.testing.assert_array_equal(npz["sd2"], res.qd[:, 1])
    np.testing.assert_array_equal(npz["theta"], res.theta)
    with pytest.raises(InvalidInputError):
        rd.save(res, tmp_path / "q.txt")


def test_other_model_instance_gets_its_own_resolver(model):
    other = vgt_sym.load()
    r = rd.resolve_trajectory(other, tr.case2(0.1))
    ref = rd.resolve_trajectory(model, tr.case2(0.1))
    np.testing.assert_array_equal(r.q, ref.q)
    mine, theirs = model.default_data(), other.default_data()
    assert rd._resolver(theirs) is not rd._resolver(mine)
    assert rd._resolver(mine) is rd._resolver(mine)  # kept in the Data: made once
    with pytest.raises(InvalidInputError, match="another model"):
        rd.resolve_trajectory(model, tr.case2(0.1), data=theirs)
