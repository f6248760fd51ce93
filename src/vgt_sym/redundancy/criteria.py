"""Whole-trajectory redundancy resolution by criteria (issue 11; paper section 2.3.1 names
"torque limit avoidance, singularity avoidance, energy minimization" as other criteria).

Eq. 19 (:func:`.methods.resolve`) is separable: each sample's orientation minimises its own
joint-limit cost. The criteria here couple the samples through the motion, so they are one NLP
over the whole trajectory:

* the orientation is a uniform cubic B-spline ``theta(t) = sum_j c_j B_j(t)`` (knot step
  ``knot_step``), so theta, theta_dot and theta_ddot are linear in the control points c and
  theta(t) is C2; the task path itself is exact at every sample (the inverse kinematics maps
  ``(x_k, y_k, theta(t_k))`` to the strokes, ``vgt_red_motion`` gives their rates and the
  inverse-dynamics force ``F = M(q) qdd + C(q, qd)`` of Eq. 18 along the desired motion);
* the constraints are the strokes at every sample, ``s_min + margin <= q_k <= s_max - margin``,
  and the ends as the path's are today: theta, theta_dot, theta_ddot at t = 0 and t = T are
  Eq. 19's there (``ends="eq19"``, the default), so the resolution starts and stops as the path
  does (at rest where it rests) and joins what comes before and after as Eq. 19's does. (With
  the ends left free, ``ends="rest"``, the force criterion of case 2 swings the orientation at
  the start, theta_ddot about 14 rad/s^2 against Eq. 19's 0.08, for a little less friction:
  optimal for the criterion, not a motion one wants.)
* the cost is a weighted sum of normalised criteria (each divided by its value at Eq. 19's
  solution, so weights are dimensionless and 1 means "as much as Eq. 19 has"):

  - ``force``: the mean of |F_k|^2 over the samples (the integral of |F|^2 dt / T);
  - ``joint-limits``: the mean of Eq. 19's Phi(q_k) (Eq. 19 integrated along the path);
  - ``singularity``: the largest det J(q_k) along the path (J = d(x, y, theta)/dq grows
    without bound at a parallel singularity, so keeping it small keeps away from one),
    written with an epigraph variable s, ``det J_k <= s`` (at every :data:`DET_STRIDE`-th
    sample; the metric reported is over all of them);
  - ``smoothness``: the mean of theta_ddot^2 (a regulariser, :data:`CRITERION_WEIGHTS`).

IPOPT solves it with the generated one-point functions mapped over the samples
(``vgt_red_force_jac``: F and dF/du, the gradient and a Gauss-Newton Hessian of |F|^2;
``vgt_red_f/_gf/_h``: Eq. 19 and the strokes' curvature; ``vgt_red_jg``: the strokes and
dq/dtheta; ``vgt_red_det``: det J and its derivatives), warm started from Eq. 19's solution
(least-squares spline fit). Nothing is generated or compiled here.

``criterion="joint-limits"`` without weights is Eq. 19 itself (:func:`.methods.resolve`), bit for
bit: the default of ``vgt-sym resolve``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from types import MappingProxyType

import casadi as ca
import numpy as np
import scipy.sparse as sps
from numpy.typing import ArrayLike

from ..data import Data, data_for
from ..errors import InvalidInputError, SolverError
from ..model import Model
from ..validate import as_array, as_float, as_times, check_choice, frozen
from .formulation import FloatArray, Resolution, joint_limit_cost, stroke_margin
from .methods import resolve
from .resolver import _batch

CRITERIA = ("joint-limits", "force", "singularity")
#: What a weight can be put on: the criteria and ``smoothness``, the mean theta_ddot^2.
WEIGHT_KEYS = (*CRITERIA, "smoothness")
ENDS = ("eq19", "rest")
#: The weights of each named criterion. A 1 % weight on the smoothness (mean theta_ddot^2, as
#: a fraction of Eq. 19's) keeps the orientation from swinging where the criterion does not
#: care: the inertial force is a tenth of the friction, so without it the force criterion of
#: case 2 turns the plate at up to 3.3 rad/s^2 in its first knot interval (Eq. 19: 0.45) for
#: 0.08 % of RMS force; with it, 1.0 rad/s^2. ``singularity``: a 1e-3 force weight also breaks
#: the ties of the min-max, whose cost sees only the worst sample.
CRITERION_WEIGHTS = MappingProxyType({
    "joint-limits": MappingProxyType({"joint-limits": 1.0}),
    "force": MappingProxyType({"force": 1.0, "smoothness": 0.01}),
    "singularity": MappingProxyType({"singularity": 1.0, "force": 1e-3, "smoothness": 0.01}),
})
MARGIN = 1e-3  #: default stroke margin of the spline criteria [m]
KNOT_STEP = 0.05  #: default knot step of the orientation spline [s]
IPOPT_TOL = 1e-8
#: det J is bounded at every DET_STRIDE-th sample (and the last): one dense column of the
#: epigraph variable over all N samples makes IPOPT's linear algebra several times slower, and
#: det J varies over hundreds of samples (the reported max is over every sample).
DET_STRIDE = 10
#: The strokes are bounded at every STROKE_STRIDE-th sample (and the last), STROKE_PAD further
#: inside: between two bounded samples h = 5 ms apart a stroke can dip below their chord by at
#: most max|qdd| h^2 / 8 (about 1.3 um at the cases' 0.42 m/s^2), less than half the pad. The
#: margin is then checked at every sample; where it fails (or IPOPT fails), the NLP is solved
#: again with every sample bounded and no pad. IPOPT's linear algebra grows with the
#: constraints: this makes an NLP at 1 ms about twice as fast.
STROKE_STRIDE = 5
STROKE_PAD = 3e-6
REST_TOL = 1e-12  #: |v|, |a| below this at an end: the path rests there
PATH_TOL = 1e-9  #: |fk(q) - p| accepted [m]
FUNCTIONS = ("vgt_red_motion", "vgt_red_force_jac", "vgt_red_det", "vgt_red_gf", "vgt_red_h",
             "vgt_red_jg", "vgt_ik_mode")


def check_weights(weights: Mapping[str, float]) -> dict[str, float]:
    """The weights as a dict of finite numbers >= 0 over :data:`CRITERIA`, not all zero."""
    if not isinstance(weights, Mapping) or not weights:
        raise InvalidInputError(f"weights must be a non-empty dict over {CRITERIA}, not "
                                f"{weights!r}")
    out = {}
    for k, v in weights.items():
        check_choice(k, WEIGHT_KEYS, "a weight's criterion")
        out[k] = as_float(v, f"weight of {k}", nonnegative=True)
    if not any(out.values()):
        raise InvalidInputError("weights are all zero: give at least one criterion a weight > 0")
    return out


def bspline_basis(t: FloatArray, knot_step: float) -> tuple[sps.csr_matrix, ...]:
    """Uniform cubic B-spline over [t_0, t_end] with knot step about ``knot_step`` (the span
    divided into whole intervals): the (N, n_c) matrices B0, B1, B2 whose products with the
    control points are the spline and its first two time derivatives at the times t."""
    t0, span = float(t[0]), float(t[-1] - t[0])
    n = max(1, math.ceil(span / knot_step - 1e-9))
    h = span / n
    s = (t - t0) / h
    i = np.clip(np.floor(s).astype(int), 0, n - 1)
    u = s - i
    b = np.stack([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1,
                  u ** 3], axis=1) / 6
    db = np.stack([-(1 - u) ** 2 / 2, 1.5 * u ** 2 - 2 * u, -1.5 * u ** 2 + u + 0.5,
                   u ** 2 / 2], axis=1) / h
    ddb = np.stack([1 - u, 3 * u - 2, 1 - 3 * u, u], axis=1) / h ** 2
    rows = np.repeat(np.arange(len(t)), 4)
    cols = (i[:, None] + np.arange(4)).ravel()
    shape = (len(t), n + 3)
    return tuple(sps.csr_matrix((m.ravel(), (rows, cols)), shape=shape) for m in (b, db, ddb))


def _dm(m: sps.spmatrix) -> ca.DM:
    m = sps.csc_matrix(m)
    m.sort_indices()
    sp = ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist())
    return ca.DM(sp, m.data.tolist())


class _Problem:
    """The NLP of one trajectory and one set of weights (see the module docstring)."""

    def __init__(self, model: Model, data: Data, t, p, v, a, weights, margin, knot_step,
                 ref: Resolution, ends: str):
        self.model, self.data = model, data
        self.t, self.p, self.v, self.a = t, p, v, a
        self.w = weights
        self.margin = margin
        n = len(t)
        self.n = n
        self.B = bspline_basis(t, knot_step)
        self.nc = self.B[0].shape[1]
        self.f = {name: model.function(name) for name in FUNCTIONS}
        self.batch = {name: _batch(model, name) for name in
                      ("vgt_red_motion", "vgt_red_det", "vgt_ik_mode")}
        # normalisers: the criteria at Eq. 19's solution
        F0 = model.inverse_dynamics(ref.q, ref.qd, ref.qdd, data=data)
        self.norm = {"force": float((F0 ** 2).sum(axis=1).mean()),
                     "joint-limits": float(ref.cost.mean()),
                     "singularity": float(self.det(ref.theta).max()),
                     "smoothness": max(float((ref.theta_dd ** 2).mean()), 1e-12)}
        # the ends: (sample, derivative order, value) of theta that are fixed
        if ends == "eq19":  # Eq. 19's orientation and its rates at both ends
            self.ends = [(k, j, float(x[k])) for k in (0, n - 1)
                         for j, x in enumerate((ref.theta, ref.theta_d, ref.theta_dd))]
        else:  # "rest": theta_dot = 0 where the path rests (v = 0), theta_ddot = 0 also
            # where it does not accelerate (a = 0)
            self.ends = [(k, j, 0.0) for k in (0, n - 1) for j, cond in
                         ((1, np.abs(v[k]).max() <= REST_TOL),
                          (2, max(np.abs(v[k]).max(), np.abs(a[k]).max()) <= REST_TOL)) if cond]

    def det(self, theta: FloatArray) -> FloatArray:
        return self.batch["vgt_red_det"](theta[:, None].copy(), self.p)[0][:, 0]

    def u(self, c: FloatArray) -> FloatArray:
        """(N, 3) theta, theta_dot, theta_ddot of the spline with control points c."""
        return np.column_stack([b @ c for b in self.B])

    def fit(self, theta: FloatArray) -> FloatArray:
        """Least-squares control points of a spline through ``theta`` (with the rest ends)."""
        b0, b1, b2 = self.B
        a = b0.T @ b0 + 1e-12 * sps.eye(self.nc)
        c = sps.linalg.spsolve(sps.csc_matrix(a), b0.T @ theta)
        return np.asarray(c)

    def solver(self, stride: int = 1, pad: float = 0.0):
        """IPOPT over the control points (and s, the det J bound, with a singularity weight);
        the strokes bounded at every ``stride``-th sample (and the last), ``pad`` [m] further
        inside (see :data:`STROKE_STRIDE`)."""
        n, nc, w, nrm = self.n, self.nc, self.w, self.norm
        b0, b1, b2 = (_dm(b) for b in self.B)
        sing = w.get("singularity", 0.0) > 0
        nx = nc + int(sing)
        x = ca.MX.sym("c", nx)
        c = x[:nc]
        P, PD, PDD = (ca.DM(np.ascontiguousarray(m.T)) for m in (self.p, self.v, self.a))
        th = ca.mtimes(b0, c)
        u = ca.vertcat(th.T, ca.mtimes(b1, c).T, ca.mtimes(b2, c).T)  # 3 x N
        wf = w.get("force", 0.0) / (nrm["force"] * n)
        wj = w.get("joint-limits", 0.0) / (nrm["joint-limits"] * n)
        ws = w.get("singularity", 0.0) / nrm["singularity"]
        f_val = 0
        grad = ca.MX.zeros(nc, 1)
        terms_h = []  # (per-sample 3x3 GN blocks for the force) handled below
        if wf > 0:
            F, dF = self.f["vgt_red_force_jac"].map(n)(u, P, PD, PDD)  # 3xN, 3x3N
            f_val = f_val + wf * ca.sumsqr(F)
            dF3 = [dF[:, j::3] for j in range(3)]  # dF/du_j, 3 x N each
            for j, bj in enumerate((b0, b1, b2)):
                g_j = 2 * wf * ca.sum1(F * dF3[j])  # 1 x N: d(wf |F_k|^2)/du_jk
                grad = grad + ca.mtimes(bj.T, g_j.T)
            rows_a = []
            for i in range(3):  # A_i = sum_j diag(dF_i/du_j) B_j, (N x nc)
                a_i = 0
                for j, bj in enumerate((b0, b1, b2)):
                    a_i = a_i + ca.mtimes(ca.diag(dF3[j][i, :].T), bj)
                rows_a.append(a_i)
            terms_h = rows_a
        if wj > 0:
            phi, gphi = self.f["vgt_red_gf"].map(n)(th.T, P)
            f_val = f_val + wj * ca.sum2(phi)
            grad = grad + ca.mtimes(b0.T, wj * gphi.T)
        wq = w.get("smoothness", 0.0) / (nrm["smoothness"] * n)
        thdd = ca.mtimes(b2, c)
        if wq > 0:  # a quadratic in c: exact gradient and Hessian
            f_val = f_val + wq * ca.sumsqr(thdd)
            grad = grad + 2 * wq * ca.mtimes(b2.T, thdd)
        if sing:
            f_val = f_val + ws * x[nc]
        g_parts, jac_parts, lbg, ubg = [], [], [], []
        kq = np.unique(np.r_[np.arange(0, n, stride), n - 1])
        nq = len(kq)
        b0q = _dm(self.B[0][kq])
        th_q = ca.mtimes(b0q, c)
        q, dq = self.f["vgt_red_jg"].map(nq)(th_q.T, P[:, kq.tolist()])  # 3 x nq each
        par = self.model.params
        for i in range(3):
            g_parts.append(q[i, :].T)
            jac_parts.append(ca.mtimes(ca.diag(dq[i, :].T), b0q))
            lbg.append(np.full(nq, par.s_min[i] + self.margin + pad))
            ubg.append(np.full(nq, par.s_max[i] - self.margin - pad))
        if sing:  # det J_k <= s at every DET_STRIDE-th sample (and the last)
            ks = np.unique(np.r_[np.arange(0, n, DET_STRIDE), n - 1])
            nd = len(ks)
            b0s = _dm(self.B[0][ks])
            th_s = ca.mtimes(b0s, c)
            det, ddet, d2det = self.f["vgt_red_det"].map(nd)(th_s.T, P[:, ks.tolist()])
            g_parts.append(det.T - x[nc])
            jac_parts.append(ca.mtimes(ca.diag(ddet.T), b0s))
            lbg.append(np.full(nd, -np.inf))
            ubg.append(np.zeros(nd))
        for k, j, value in self.ends:
            bj = (b0, b1, b2)[j]
            g_parts.append(ca.mtimes(bj[k, :], c))
            jac_parts.append(bj[k, :])
            lbg.append(np.full(1, value))
            ubg.append(np.full(1, value))
        g = ca.vertcat(*g_parts)
        jac = ca.vertcat(*jac_parts)
        if sing:
            col = np.zeros(jac.shape[0])
            col[3 * nq:3 * nq + nd] = -1.0
            jac = ca.horzcat(jac, ca.DM(col))
            grad = ca.vertcat(grad, ws)
        ng = jac.shape[0]
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", ng)
        # Hessian of the Lagrangian: the force's Gauss-Newton term 2 wf sum_i A_i^T A_i plus,
        # in theta only, Eq. 19's and the strokes' curvature (vgt_red_h) and det J's.
        lam3 = ca.reshape(lam_g[:3 * nq], nq, 3).T
        h_q = self.f["vgt_red_h"].map(nq)(th_q.T, P[:, kq.tolist()], 0.0, lam3)  # 1 x nq
        hess = ca.mtimes(b0q.T, ca.mtimes(ca.diag(h_q.T), b0q))
        if wj > 0:
            h_th = self.f["vgt_red_h"].map(n)(th.T, P, lam_f * wj, ca.DM.zeros(3, n))
            hess = hess + ca.mtimes(b0.T, ca.mtimes(ca.diag(h_th.T), b0))
        if sing:
            h_det = lam_g[3 * nq:3 * nq + nd] * d2det.T
            hess = hess + ca.mtimes(b0s.T, ca.mtimes(ca.diag(h_det), b0s))
        if wq > 0:
            hess = hess + 2 * wq * lam_f * ca.mtimes(b2.T, b2)
        for a_i in terms_h:
            hess = hess + 2 * wf * lam_f * ca.mtimes(a_i.T, a_i)
        if sing:
            hess = ca.diagcat(hess, ca.MX(1, 1))
        hess = ca.triu(hess)
        opts = {
            "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
            "ipopt.tol": IPOPT_TOL, "ipopt.max_iter": 300,
            "ipopt.bound_relax_factor": 0.0, "ipopt.honor_original_bounds": "yes",
            "grad_f": ca.Function("crit_grad_f", [x, ca.MX.sym("p", 0)], [f_val, grad]),
            "jac_g": ca.Function("crit_jac_g", [x, ca.MX.sym("p", 0)], [g, jac]),
            "hess_lag": ca.Function("crit_hess_l", [x, ca.MX.sym("p", 0), lam_f, lam_g],
                                    [hess]),
            "calc_lam_p": False, "calc_lam_x": False, "no_nlp_grad": True,
        }
        nlp = {"x": x, "f": f_val, "g": g}
        return ca.nlpsol("vgt_red_criteria", "ipopt", nlp, opts), np.concatenate(lbg), \
            np.concatenate(ubg)


def resolve_criteria(model: Model, t: ArrayLike, p: ArrayLike, v: ArrayLike, a: ArrayLike, *,
                     criterion: str = "joint-limits", weights: Mapping[str, float] | None = None,
                     margin: float = MARGIN, knot_step: float = KNOT_STEP,
                     min_margin: float | None = None, warm: Resolution | None = None,
                     ends: str = "eq19", data: Data | None = None) -> Resolution:
    """Resolve the redundancy of a planar task along the whole trajectory by a criterion.

    Args:
        model: the loaded model.
        t, p, v, a: times (N,) [s], task position, velocity, acceleration (N, 2) [SI].
        criterion: ``"joint-limits"`` (Eq. 19, the default: without ``weights`` this *is*
            :func:`~vgt_sym.redundancy.resolve`, bit for bit), ``"force"`` (least mean |F|^2
            of the desired motion, F = M qdd + C by Eq. 18) or ``"singularity"`` (least largest
            det J along the path); see :data:`CRITERION_WEIGHTS`.
        weights: instead of ``criterion``, a weighted sum ``{name: w}`` over :data:`CRITERIA`
            of the criteria normalised by their Eq. 19 values (always the spline NLP).
        margin: every stroke stays at least this far inside its limits [m] (default 1 mm).
        knot_step: knot step of the C2 orientation spline [s] (default 0.05).
        min_margin: the same as ``margin`` (an alias the Pareto sweep reads better with).
        warm: Eq. 19's Resolution of the same task, if the caller has it (the warm start,
            the normalisers and the ends); computed otherwise.
        ends: ``"eq19"`` (default): theta, theta_dot and theta_ddot at both ends are Eq. 19's
            there, so the resolution joins what comes before and after as Eq. 19's does (and
            starts at rest where the path does); ``"rest"``: only theta_dot = 0 where the
            path is at rest at an end (and theta_ddot = 0 where it does not accelerate there
            either), the orientation otherwise free at the ends.
        data: the :class:`~vgt_sym.data.Data` to evaluate in.

    Returns:
        A :class:`Resolution` whose ``method`` names the criterion (``"force"``,
        ``"singularity"``, ``"joint-limits"`` or ``"weights"``), ``theta`` the spline at the
        samples, ``q``, ``qd``, ``qdd`` its motion; ``stats`` holds IPOPT's status and
        iterations, the weights, the margin, the knot step and the criteria's normalisers.

    Raises:
        InvalidInputError: bad inputs (shapes, times, an unknown criterion, weights).
        SolverError: IPOPT did not converge, or its solution leaves the strokes, the assembly
            mode or the path (nothing is clipped).
    """
    tic = time.perf_counter()
    data = data_for(model, data)
    check_choice(criterion, CRITERIA, "criterion")
    check_choice(ends, ENDS, "ends")
    t = as_times(t, "t", min_samples=4)
    n = t.shape[0]
    p, v, a = (as_array(x, (n, 2), name) for x, name in ((p, "p"), (v, "v"), (a, "a")))
    if weights is None and criterion == "joint-limits":
        return resolve(model, t, p, v, a, data=data)
    w = check_weights(weights if weights is not None else CRITERION_WEIGHTS[criterion])
    margin = as_float(margin if min_margin is None else min_margin, "margin", nonnegative=True)
    knot_step = as_float(knot_step, "knot_step", positive=True)
    if knot_step < 2 * float(np.max(np.diff(t))):
        raise InvalidInputError(f"knot_step = {knot_step} s must be at least two sample steps")
    ref = warm if warm is not None else resolve(model, t, p, v, a, data=data)
    if len(ref) != n or not np.array_equal(ref.t, t):
        raise InvalidInputError("warm is the resolution of another trajectory")
    prob = _Problem(model, data, t, p, v, a, w, margin, knot_step, ref, ends)
    c0 = prob.fit(ref.theta)
    x0 = c0 if "singularity" not in w or w["singularity"] == 0 else np.r_[
        c0, prob.det(prob.B[0] @ c0).max()]
    t_build = time.perf_counter()
    solver, lbg, ubg = prob.solver(STROKE_STRIDE, STROKE_PAD)
    t_solve = time.perf_counter()
    sol = solver(x0=x0, lbg=lbg, ubg=ubg)
    st = solver.stats()
    status = st["return_status"]
    strided = _ok(status)
    if strided:  # the margin between the bounded samples
        c = np.asarray(sol["x"]).ravel()[:prob.nc]
        q = prob.batch["vgt_red_motion"](prob.u(c), p, v, a)[0]
        strided = stroke_margin(model, q).min() >= margin - 1e-12
        x0 = np.asarray(sol["x"]).ravel()
    if not strided:  # every sample bounded, no pad
        solver, lbg, ubg = prob.solver()
        sol = solver(x0=x0, lbg=lbg, ubg=ubg)
        st = solver.stats()
        status = st["return_status"]
    t_done = time.perf_counter()
    if not _ok(status):
        raise SolverError(f"IPOPT did not solve the {criterion if weights is None else 'weighted'}"
                          f" resolution: {status} after {st['iter_count']} iterations (a "
                          f"smaller margin ({margin * 1e3:g} mm) or a larger knot step may help)")
    c = np.asarray(sol["x"]).ravel()[:prob.nc]
    res = _result(prob, c, criterion if weights is None else "weights")
    stats = {"ipopt_status": status, "ipopt_iterations": int(st["iter_count"]),
             "stroke_stride": STROKE_STRIDE if strided else 1,
             "weights": w, "margin_m": margin, "knot_step_s": knot_step,
             "n_controls": prob.nc, "ends": ends, "fixed_ends": prob.ends, "normalisers": prob.norm,
             "timings": {"eq19": t_build - tic if warm is None else 0.0,
                         "build": t_solve - t_build, "ipopt": t_done - t_solve,
                         "total": time.perf_counter() - tic}}
    object.__setattr__(res, "stats", stats)
    object.__setattr__(res, "wall_s", time.perf_counter() - tic)
    return res


def _ok(status: str) -> bool:
    return status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _result(prob: _Problem, c: FloatArray, method: str) -> Resolution:
    model, t, p = prob.model, prob.t, prob.p
    u = prob.u(c)
    theta, thd, thdd = u.T
    q, qd, qdd, _ = prob.batch["vgt_red_motion"](u, p, prob.v, prob.a)
    mode = prob.batch["vgt_ik_mode"](np.column_stack([p, theta]))[0]
    margin = stroke_margin(model, q)
    if (margin < -1e-12).any() or not (mode > 0).all():
        k = int(np.argmin(np.where(margin < 0, margin, np.inf))) if (margin < 0).any() else \
            int(np.flatnonzero(~(mode > 0).all(axis=1))[0])
        raise SolverError(f"the {method} resolution leaves the strokes or the assembly mode at "
                          f"t = {t[k]:.6g} s (margin {margin[k] * 1e3:.3g} mm)")
    err = np.abs(model.fk(q, data=prob.data)[:, :2] - p).max()
    if err > PATH_TOL:
        raise SolverError(f"the {method} resolution leaves the path by {err:.3g} m")
    cost = joint_limit_cost(model, q, data=prob.data)
    return Resolution(
        t=frozen(t), p=frozen(p), v=frozen(prob.v), a=frozen(prob.a),
        theta=frozen(theta), theta_d=frozen(thd), theta_dd=frozen(thdd),
        q=frozen(q), qd=frozen(qd), qdd=frozen(qdd), cost=frozen(cost),
        margin=frozen(np.maximum(margin, 0.0)), active=frozen(np.zeros(len(t)), np.int8),
        jumps=frozen(np.zeros(0), np.int64), method=method, stats={}, wall_s=0.0)


def resolve_criteria_trajectory(model: Model, traj, **kwargs) -> Resolution:
    """:func:`resolve_criteria` of a :class:`~vgt_sym.trajectories.TaskTrajectory`."""
    return resolve_criteria(model, traj.t, traj.p, traj.v, traj.a, **kwargs)


def force_metrics(model: Model, res: Resolution, *, data: Data | None = None) -> dict:
    """The inverse-dynamics force of a resolved trajectory along its desired motion (Eq. 18,
    F = M qdd + C): ``max_force_N`` (largest |F_i|), ``rms_force_N`` (sqrt of the mean of
    |F|^2 over the samples), ``min_margin_mm``, ``max_det_j`` (largest det J [rad/m])."""
    F = model.inverse_dynamics(res.q, res.qd, res.qdd, data=data)
    det = _det_q(model, res.q)
    return {"max_force_N": float(np.abs(F).max()),
            "rms_force_N": float(math.sqrt((F ** 2).sum(axis=1).mean())),
            "min_margin_mm": float(stroke_margin(model, res.q).min() * 1e3),
            "max_det_j": float(np.abs(det).max())}


def _det_q(model: Model, q: FloatArray) -> FloatArray:
    return _batch(model, "vgt_jacobian_det")(np.ascontiguousarray(q))[0][:, 0]


__all__ = ("CRITERIA", "CRITERION_WEIGHTS", "KNOT_STEP", "MARGIN", "bspline_basis",
           "check_weights", "force_metrics", "resolve_criteria", "resolve_criteria_trajectory")
