"""How the redundancy is resolved: grid search, NLP blocks, polish, rates (:func:`resolve`).

The problem of :mod:`.formulation` is separable in the points, and three ways to solve it give
the same solution (``method``):

* ``"nlp"`` (default, fastest): one NLP for the whole trajectory in the N orientations, each
  bounded by the exact ends of its feasible interval, the thetas at which a stroke reaches its
  limit (found by bisection, then Newton on ``s_i(theta, p) = limit``). The stroke constraints
  are then exactly bounds on theta; IPOPT's KKT system is diagonal.
* ``"nlp-constrained"``: the same NLP with the 3 N stroke constraints written out, as in the
  paper's ``fmincon`` formulation (a 3 x 1 Jacobian block per point).
* ``"pointwise"``: one one-point solver (with the stroke constraints) called point by point,
  warm started from the previous point's solution and multipliers.

bench/bench_redundancy.py measures all three (case 2 at 1 ms: the one NLP is about 70 times
faster than the point-by-point solves, whose cost is IPOPT's per-call overhead). A trajectory
of more than ``MAX_BLOCK`` points is solved as several equal NLPs (IPOPT's time per point grows
beyond about ten thousand variables, and the problem is separable anyway).

1. **Global basin** (Eq. 19 need not be convex in theta). Each point's cost is evaluated on a
   grid of theta that covers every orientation of the stroke box
   (:func:`.formulation.theta_range`; step ``grid_step``, 2 deg by default); infeasible grid
   points (a stroke outside its limits, or the other assembly mode) are discarded. IPOPT starts
   from the best feasible grid point, kept inside that point's feasible run (so also in the
   right assembly mode). A point whose grid has several local minima gets a one-point solve
   from each, and the best is kept. A point with no feasible grid point gets a 100 times finer
   grid near its least infeasible theta, then a one-point IPOPT solve; if that finds nothing
   inside the strokes, :class:`~vgt_sym.errors.InfeasibleTaskError` names the time and point.
2. **Polish and verification.** IPOPT's solution is refined by Newton's method
   (``vgt_red_newton``), to round-off, on the optimality condition ``g = dPhi/dtheta = 0`` (no
   stroke at a limit) or on ``s_i(theta, p) = limit`` (the stroke IPOPT put at its limit;
   ``q_i`` is then set to the limit itself, a change of at most ``LIMIT_TOL``), and every point
   is verified (:mod:`.verification`), with a cost no higher than the best grid point's. A
   point that fails is solved again alone; if it fails again, :class:`SolverError` says what
   IPOPT returned. Nothing is clipped.
3. **Rates by implicit differentiation** (paper: "Taking the first and second time derivatives
   gives us the feasible qdot(t) and qddot(t)"). With ``z = (x, y, theta)`` and the residual
   ``c(z) = g`` (free point) or ``c(z) = s_i - limit`` (active stroke), ``c(z(t)) = 0`` gives::

       theta_dot  = -(c_p pdot) / c_theta
       theta_ddot = -(c_p pddot + zdot^T c_zz zdot) / c_theta
       qdot  = (dq/dz) zdot,   qddot = (dq/dz) zddot + zdot^T (d2q/dz2) zdot

   generated as ``vgt_red_rates`` (CasADi AD on the derivation's inverse kinematics, third
   derivatives of ``Phi(q(theta, p))`` for a free point) and evaluated over all points. Where a
   stroke reaches or leaves its limit the optimal theta(t) has a kink: qdot jumps there (qddot
   has an impulse the samples cannot show). That is the position-level optimum of Eq. 19
   itself, not round-off; ``Resolution.active`` tells where it happens.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..data import Data, data_for
from ..errors import InvalidInputError, SolverError
from ..model import Model
from ..validate import as_array, as_float, as_times, check_choice, frozen
from .formulation import FloatArray, Resolution, joint_limit_cost
from .resolver import Resolver, resolver
from .verification import (
    COST_TOL,
    LIMIT_TOL,
    check_strokes,
    free_optimum,
    infeasible_error,
    limit_optimum,
    where,
)

Method = Literal["nlp", "nlp-constrained", "pointwise"]
METHODS = ("nlp", "nlp-constrained", "pointwise")
GRID_STEP = math.radians(2.0)  #: default theta step of the global grid search [rad]
MAX_BLOCK = 8192  #: most points in one NLP (IPOPT scales linearly up to about there)


def resolve(model: Model, t: ArrayLike, p: ArrayLike, v: ArrayLike, a: ArrayLike, *,
            method: Method = "nlp", grid_step: float = GRID_STEP,
            data: Data | None = None) -> Resolution:
    """Resolve the redundancy of a planar task by minimizing Eq. 19 (paper section 2.3.1).

    Args:
        model: the loaded model.
        t: times (N,) [s], strictly increasing (to name points in errors and to detect jumps
            of theta).
        p, v, a: task position, velocity and acceleration of the tool point (N, 2)
            [m, m/s, m/s^2].
        method: ``"nlp"`` (default, fastest): one NLP in the N orientations, each bounded by
            the exact ends of its feasible interval (where a stroke reaches its limit);
            ``"nlp-constrained"``: one NLP with the 3 N stroke constraints
            ``s_min <= q(theta_k, p_k) <= s_max`` instead; ``"pointwise"``: one one-point
            IPOPT solver (with the stroke constraints) called point by point, warm started from
            the previous point. All give the same solution.
        grid_step: step of the global theta grid [rad], in (0, 10 deg].
        data: the :class:`~vgt_sym.data.Data` whose solvers and buffers are used (one per
            thread; default: the model's default data of the calling thread).

    Returns:
        A :class:`Resolution` with ``q``, ``qd``, ``qdd`` (N, 3) and the rest.

    Raises:
        InvalidInputError: bad shapes, NaN/inf, times that do not increase (naming the first
            bad sample), or a bad option.
        InfeasibleTaskError: a point that no orientation reaches with every stroke inside its
            limits (the message names the time and the point).
        SolverError: IPOPT did not solve a point (the message says what it returned).
    """
    t0 = time.perf_counter()
    data = data_for(model, data)
    check_choice(method, METHODS, "method")
    grid_step = as_float(grid_step, "grid_step", positive=True)
    if grid_step > math.radians(10):
        raise InvalidInputError(f"grid_step = {grid_step} rad must be in (0, 10 deg]")
    t = as_times(t, "t", min_samples=1)
    n = t.shape[0]
    p, v, a = (as_array(x, (n, 2), name) for x, name in ((p, "p"), (v, "v"), (a, "a")))
    return _resolve(resolver(data), t, p, v, a, method, grid_step, t0)


def resolve_trajectory(model: Model, traj, **kwargs) -> Resolution:
    """:func:`resolve` of a :class:`~vgt_sym.trajectories.TaskTrajectory` (``kwargs``:
    ``method``, ``grid_step``, ``data``)."""
    return resolve(model, traj.t, traj.p, traj.v, traj.a, **kwargs)


def _resolve(res: Resolver, t, p, v, a, method: str, grid_step: float,
             t0: float) -> Resolution:
    n = len(t)
    timings = {"setup": time.perf_counter() - t0}
    tic = time.perf_counter()
    grid = _grid_search(res, p, grid_step)
    stats: dict = {"backend": res.backend, "grid_points": len(res.grid(grid_step)),
                   "fine_grid_points": grid.n_fine,
                   "multi_start_points": len({e[0] for e in grid.extra})}

    # Points with no feasible grid orientation: a one-point IPOPT solve decides.
    infeasible = []
    for k in np.flatnonzero(~np.isfinite(grid.cost0)):
        th, _, _, status, _, success = _solve_one(res, p[k], grid.theta0[k], grid.lbx[k],
                                                  grid.ubx[k])
        pose = np.r_[p[k], th]
        q = res.model.symbolic("vgt_ik")(pose).full().ravel()
        mode = res.model.symbolic("vgt_ik_mode")(pose).full().ravel()
        if success and res.model.in_strokes(q, 0.0) and (mode > 0).all():
            grid.theta0[k], grid.cost0[k] = th, joint_limit_cost(res.model, q, data=res.data)
        else:
            infeasible.append((k, status))
    if infeasible:
        k, status = infeasible[0]
        raise infeasible_error(res.model, t, p, k, len(infeasible), grid.theta0[k], status)
    timings["grid"] = time.perf_counter() - tic

    tic = time.perf_counter()
    alone = np.zeros(n, dtype=bool)  # points solved alone after the NLP
    if method == "nlp":
        lo, hi, ok = _feasible_interval(res, p, grid)
        alone = ~ok
        stats["interval_fallback_points"] = int(alone.sum())
        lbx = np.where(ok, lo, grid.theta0)  # lbx == ubx: IPOPT treats it as a parameter
        ubx = np.where(ok, hi, grid.theta0)
        timings["interval"] = time.perf_counter() - tic
    if method in ("nlp", "nlp-constrained"):
        if method == "nlp":
            theta, statuses, iters = _solve_blocks(res, "bounds", grid.theta0, p, lbx, ubx)
        else:
            theta, statuses, iters = _solve_blocks(res, "constrained", grid.theta0, p,
                                                   grid.lbx, grid.ubx)
        worst = [st for st in statuses if st != "Solve_Succeeded"]
        stats.update(ipopt_status=worst[0] if worst else "Solve_Succeeded",
                     ipopt_iterations=iters, nlp_blocks=sum(statuses.values()))
    else:
        theta = np.empty(n)
        iters, statuses = 0, {}
        prev, lam_x, lam_g = None, 0.0, None
        lbx_all, ubx_all = grid.lbx, grid.ubx
        for k in range(n):
            lo_k, hi_k = lbx_all[k], ubx_all[k]
            warm = prev is not None and lo_k < prev < hi_k
            th, lam_g, lam_x, status, it, _ = _solve_one(
                res, p[k], prev if warm else grid.theta0[k], lo_k, hi_k,
                lam_x if warm else 0.0, lam_g if warm else None)
            theta[k] = prev = th
            iters += it
            statuses[status] = statuses.get(status, 0) + 1
        stats.update(ipopt_status=max(statuses, key=statuses.get), ipopt_iterations=iters)
    stats["ipopt_statuses"] = statuses
    timings["ipopt"] = time.perf_counter() - tic

    tic = time.perf_counter()
    theta, active, ok = _polish(res, p, theta)
    cost = _cost_at(res, p, theta)
    ok &= (cost <= grid.cost0 + COST_TOL) & ~alone  # the global basin of the grid search
    # Other grid local minima (several basins): each solved alone, the best kept.
    for k, th0, lo_k, hi_k in grid.extra:
        th = _solve_one(res, p[k], th0, lo_k, hi_k)[0]
        th_p, act_p, ok_p = _polish(res, p[k : k + 1], np.array([th]))
        c = _cost_at(res, p[k : k + 1], th_p)[0]
        if ok_p[0] and (c < cost[k] or not ok[k]):
            theta[k], active[k], cost[k], ok[k] = th_p[0], act_p[0], c, True
    # Points that are not verified yet: solved alone from the grid start.
    retried = np.flatnonzero(~ok)
    for k in retried:
        th, _, _, status, _, _ = _solve_one(res, p[k], grid.theta0[k], grid.lbx[k], grid.ubx[k])
        th_p, act_p, ok_p = _polish(res, p[k : k + 1], np.array([th]))
        c = _cost_at(res, p[k : k + 1], th_p)[0]
        if not (ok_p[0] and c <= grid.cost0[k] + COST_TOL):
            raise SolverError(
                f"IPOPT did not solve {where(t, p, k)}: the trajectory solve returned "
                f"{stats['ipopt_status']}, the one-point solve {status} (theta = "
                f"{math.degrees(th):.6g} deg, cost {c:.6g}, best grid cost "
                f"{grid.cost0[k]:.6g}); the KKT conditions of Eq. 19 do not hold there"
            )
        theta[k], active[k], cost[k] = th_p[0], act_p[0], c
    stats["retried_points"] = int(len(retried))
    timings["polish"] = time.perf_counter() - tic

    tic = time.perf_counter()
    q, qd, qdd, thd, thdd = _rates(res, theta, active, p, v, a)
    cost = joint_limit_cost(res.model, q, data=res.data)
    margin = check_strokes(res.model, t, p, q)
    jumps = np.zeros(0, dtype=np.int64)
    if n > 1:
        dth = np.abs(np.diff(theta))
        expect = np.maximum(np.abs(thd[:-1]), np.abs(thd[1:])) * np.diff(t)
        jumps = np.flatnonzero(dth > 10 * expect + 1e-6).astype(np.int64)
    timings["rates"] = time.perf_counter() - tic
    wall = time.perf_counter() - t0
    timings["total"] = wall
    stats["timings"] = timings
    return Resolution(
        t=frozen(t), p=frozen(p), v=frozen(v), a=frozen(a),
        theta=frozen(theta), theta_d=frozen(thd), theta_dd=frozen(thdd),
        q=frozen(q), qd=frozen(qd), qdd=frozen(qdd), cost=frozen(cost),
        margin=frozen(margin), active=frozen(active, np.int8),
        jumps=frozen(jumps, np.int64), method=method, stats=stats, wall_s=wall,
    )


# --- 1. the global grid search -----------------------------------------------------------------


@dataclass
class _Grid:
    """Grid search result per point: the start and the feasible run around it.

    ``inner_lo``/``inner_hi``: the first and last feasible theta of the run; ``outer_lo``/
    ``outer_hi``: the infeasible theta next to them (NaN if the run reaches the grid's end).
    """

    theta0: FloatArray
    cost0: FloatArray
    outer_lo: FloatArray
    inner_lo: FloatArray
    inner_hi: FloatArray
    outer_hi: FloatArray
    extra: list[tuple[int, float, float, float]]  # (k, theta0, lbx, ubx): other local minima
    n_fine: int  # points that needed the fine grid
    step: float  # grid step [rad]

    @property
    def lbx(self) -> FloatArray:
        """Bounds that keep IPOPT in the run (the bracketing infeasible grid thetas)."""
        return np.where(np.isnan(self.outer_lo), self.inner_lo - self.step, self.outer_lo)

    @property
    def ubx(self) -> FloatArray:
        return np.where(np.isnan(self.outer_hi), self.inner_hi + self.step, self.outer_hi)


def _grid_eval(res: Resolver, p: FloatArray, th: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cost (inf where infeasible) and signed distance into the feasible set on (N, G) poses;
    ``th`` is (G,) or (N, G)."""
    n, g = p.shape[0], th.shape[-1]
    pose = np.empty((n, g, 3))
    pose[:, :, :2] = p[:, None, :]
    pose[:, :, 2] = th
    out = res.batch["vgt_red_grid"](pose.reshape(-1, 3))[0].reshape(n, g, 2)
    return out[..., 0], out[..., 1]


def _runs(cost: FloatArray, th: FloatArray, k0: NDArray) -> tuple[FloatArray, ...]:
    """(outer_lo, inner_lo, inner_hi, outer_hi) of the feasible run containing column k0."""
    n, g = cost.shape
    idx = np.arange(g)
    bad = ~np.isfinite(cost)
    left = np.where(bad & (idx < k0[:, None]), idx, -1).max(axis=1)
    right = np.where(bad & (idx > k0[:, None]), idx, g).min(axis=1)
    outer_lo = np.where(left >= 0, th[np.clip(left, 0, g - 1)], np.nan)
    outer_hi = np.where(right < g, th[np.clip(right, 0, g - 1)], np.nan)
    return outer_lo, th[left + 1], th[right - 1], outer_hi


def _local_minima(cost: FloatArray) -> NDArray[np.bool_]:
    """Grid local minima of each row among the feasible (finite) entries."""
    pad = np.full((cost.shape[0], 1), np.inf)
    c = np.hstack([pad, cost, pad])
    mid = c[:, 1:-1]
    return np.isfinite(mid) & (mid < c[:, :-2]) & (mid <= c[:, 2:])


def _grid_search(res: Resolver, p: FloatArray, step: float) -> _Grid:
    """Eq. 19 on a theta grid over the orientation range of the stroke box, per point."""
    th = res.grid(step)
    h = th[1] - th[0]
    cost, feas = _grid_eval(res, p, th)
    k0 = np.argmin(cost, axis=1)
    n = len(p)
    cost0 = cost[np.arange(n), k0]
    theta0 = th[k0].copy()
    ends = [e.copy() for e in _runs(cost, th, k0)]
    extra: list[tuple[int, float, float, float]] = []
    loc = _local_minima(cost)
    for k in np.flatnonzero(loc.sum(axis=1) > 1):
        for j in np.flatnonzero(loc[k]):
            if j != k0[k]:
                olo, ilo, ihi, ohi = (e[0] for e in _runs(cost[k : k + 1], th, np.array([j])))
                extra.append((int(k), float(th[j]), float(ilo - h if np.isnan(olo) else olo),
                              float(ihi + h if np.isnan(ohi) else ohi)))
    none = np.flatnonzero(~np.isfinite(cost0))
    for k in none:
        # A feasible run narrower than the grid step, or none: a 100x finer grid there.
        j = int(np.argmax(feas[k]))
        fine = np.linspace(th[j] - h, th[j] + h, 201)
        c, f = _grid_eval(res, p[k : k + 1], fine)
        jf = int(np.argmin(c[0]))
        if np.isfinite(c[0, jf]):
            theta0[k], cost0[k] = fine[jf], c[0, jf]
            for e, v in zip(ends, _runs(c, fine, np.array([jf]))):
                e[k] = v[0]
        else:  # left to IPOPT (a one-point solve), from the least infeasible theta
            theta0[k] = fine[int(np.argmax(f[0]))]
            ends[0][k], ends[1][k], ends[2][k], ends[3][k] = fine[0], np.nan, np.nan, fine[-1]
    return _Grid(theta0, cost0, *ends, extra, len(none), float(h))


# --- the exact feasible interval (method "nlp") --------------------------------------------------


def _stroke_root(res: Resolver, p: FloatArray, out: FloatArray, inn: FloatArray,
                 bisections: int = 4, newton: int = 6, passes: int = 3
                 ) -> tuple[FloatArray, NDArray]:
    """Where each point's feasible set ends between ``inn`` (feasible) and ``out``: the theta
    with ``s_i(theta, p) = limit`` for the first stroke i that leaves its limits there.

    Bisection on feasibility narrows the bracket; then a safeguarded Newton iteration solves
    ``s_i = limit`` to round-off for the stroke most outside at the infeasible end; if another
    stroke is outside at that root, it crosses first and the root is sought for it instead
    (up to ``passes`` times). Returns (theta, ok); not ok where the set ends otherwise (the
    assembly mode) or the iteration did not converge.
    """
    par = res.model.params
    jg = res.batch["vgt_red_jg"]
    a, b = out.copy(), inn.copy()  # a infeasible, b feasible
    for _ in range(bisections):
        mid = 0.5 * (a + b)
        good = _grid_eval(res, p, mid[:, None])[1][:, 0] >= 0
        b = np.where(good, mid, b)
        a = np.where(good, a, mid)
    x = a.copy()
    ok = np.zeros(len(p), dtype=bool)
    k = np.arange(len(p))  # rows still to do
    for _ in range(passes):
        q = jg(x[k, None].copy(), p[k])[0]
        viol = np.concatenate([par.s_min - q, q - par.s_max], axis=1)  # (m, 6)
        j = np.argmax(viol, axis=1)
        rows = np.arange(len(k))
        outside = viol[rows, j] > LIMIT_TOL
        ok[k[~outside]] = True
        a[k[outside]] = x[k[outside]]  # a stroke is outside at x: x is infeasible
        k, j = k[outside], j[outside]
        if not len(k):
            break
        rows = np.arange(len(k))
        i, upper = j % 3, j >= 3
        limit = np.where(upper, par.s_max[i], par.s_min[i])
        sign = np.where(upper, -1.0, 1.0)  # sign * (s_i - limit) >= 0 inside
        lo_b, hi_b = a[k], b[k]
        xk = 0.5 * (lo_b + hi_b)
        pk = p[k]
        for _ in range(newton):
            q, dq = jg(xk[:, None].copy(), pk)
            r = q[rows, i] - limit
            inside = sign * r >= 0
            hi_b = np.where(inside, xk, hi_b)
            lo_b = np.where(inside, lo_b, xk)
            with np.errstate(divide="ignore", invalid="ignore"):
                xn = xk - r / dq[rows, i]
            lo, hi = np.minimum(lo_b, hi_b), np.maximum(lo_b, hi_b)
            xk = np.where((xn >= lo) & (xn <= hi), xn, 0.5 * (lo_b + hi_b))
        q = jg(xk[:, None].copy(), pk)[0]
        converged = np.abs(q[rows, i] - limit) <= LIMIT_TOL
        x[k] = xk
        k = k[converged]  # verified on the next pass; the rest stay not ok
    done = np.flatnonzero(ok)
    mode = res.batch["vgt_red_eval"](x[done, None].copy(), p[done])[1]
    ok[done] = (mode > 0).all(axis=1)
    return x, ok


def _feasible_interval(res: Resolver, p: FloatArray, grid: _Grid):
    """Exact ends [lo, hi] of each point's feasible run (``s_i(theta, p) = limit``), and ok."""
    n = len(p)
    known = ~(np.isnan(grid.outer_lo) | np.isnan(grid.outer_hi) | np.isnan(grid.inner_lo))
    k = np.flatnonzero(known)
    lo, hi = np.full(n, np.nan), np.full(n, np.nan)
    ok = np.zeros(n, dtype=bool)
    if len(k):
        x, good = _stroke_root(res, np.concatenate([p[k], p[k]]),
                               np.concatenate([grid.outer_lo[k], grid.outer_hi[k]]),
                               np.concatenate([grid.inner_lo[k], grid.inner_hi[k]]))
        m = len(k)
        lo[k], hi[k] = x[:m], x[m:]
        ok[k] = good[:m] & good[m:] & (lo[k] <= grid.theta0[k]) & (grid.theta0[k] <= hi[k])
    return lo, hi, ok


# --- IPOPT -------------------------------------------------------------------------------------


def _solve_one(res: Resolver, pk: FloatArray, x0: float, lbx: float, ubx: float,
               lam_x0: float = 0.0, lam_g0: FloatArray | None = None):
    """One-point IPOPT solve with the stroke constraints: (theta, lam_g (3,), lam_x, status,
    iterations, success)."""
    s = res.solver(1, "constrained")
    par = res.model.params
    sol = s(x0=x0, p=pk, lbx=lbx, ubx=ubx, lbg=par.s_min, ubg=par.s_max,
            lam_x0=lam_x0, lam_g0=np.zeros(3) if lam_g0 is None else lam_g0)
    st = s.stats()
    return (float(sol["x"]), np.asarray(sol["lam_g"]).ravel(), float(sol["lam_x"]),
            st["return_status"], int(st["iter_count"]), bool(st["success"]))


def _solve_blocks(res: Resolver, kind: str, x0: FloatArray, p: FloatArray, lbx: FloatArray,
                  ubx: FloatArray) -> tuple[FloatArray, dict[str, int], int]:
    """Solve the separable NLP in blocks of at most ``MAX_BLOCK`` points (equal sizes, the last
    padded with copies of its last point): IPOPT's time grows faster than linearly beyond a few
    thousand variables, while each block costs the same per point. Returns (theta, statuses
    with their counts, total iterations)."""
    par = res.model.params
    n = len(x0)
    nb = -(-n // MAX_BLOCK)
    size = -(-n // nb)
    theta = np.empty(n)
    statuses: dict[str, int] = {}
    iters = 0
    s = res.solver(size, kind)
    for start in range(0, n, size):
        idx = np.minimum(np.arange(start, start + size), n - 1)  # padding repeats the last
        kw = {}
        if kind == "constrained":
            kw = {"lbg": np.tile(par.s_min, size), "ubg": np.tile(par.s_max, size)}
        sol = s(x0=x0[idx], p=p[idx].ravel(), lbx=lbx[idx], ubx=ubx[idx], **kw)
        st = s.stats()
        stop = min(start + size, n)
        theta[start:stop] = np.asarray(sol["x"]).ravel()[: stop - start]
        statuses[st["return_status"]] = statuses.get(st["return_status"], 0) + 1
        iters += int(st["iter_count"])
    return theta, statuses, iters


# --- 2. polish ---------------------------------------------------------------------------------


def _cost_at(res: Resolver, p: FloatArray, theta: FloatArray) -> FloatArray:
    return joint_limit_cost(res.model, res.batch["vgt_red_eval"](theta[:, None].copy(), p)[0],
                            data=res.data)


def _polish(res: Resolver, p: FloatArray, theta: FloatArray):
    """Newton on each point's optimality condition from IPOPT's theta, then the verification.

    Returns (theta, active, ok): ``active`` codes as in :class:`Resolution`; ``ok`` False
    where neither the free nor the one-stroke-at-a-limit conditions hold after polishing
    (:mod:`.verification`).
    """
    par = res.model.params
    n = len(theta)
    ev = res.batch["vgt_red_eval"]
    nt = res.batch["vgt_red_newton"]
    th_col = theta[:, None].copy()
    q0 = ev(th_col, p)[0]
    # 1) no stroke at a limit: g = dPhi/dtheta = 0 and dg/dtheta > 0.
    w_free = np.zeros((n, 4))
    w_free[:, 0] = 1.0
    th_u, _ = nt(th_col, p, w_free, np.zeros((n, 1)))
    q, mode, _, g, g_th, _ = ev(th_u, p)
    free = free_optimum(par, q, mode, g[:, 0], g_th[:, 0], th_u[:, 0] - theta)
    active = np.zeros(n, dtype=np.int8)
    th_out = np.where(free, th_u[:, 0], theta)
    ok = free.copy()
    # 2) the stroke nearest to a limit at IPOPT's solution is at that limit: s_i = limit.
    rest = np.flatnonzero(~free)
    if len(rest):
        ar = np.arange(len(rest))
        qr = q0[rest]
        d_lo, d_hi = qr - par.s_min, par.s_max - qr
        i = np.argmin(np.minimum(d_lo, d_hi), axis=1)
        upper = d_hi[ar, i] < d_lo[ar, i]
        target = np.where(upper, par.s_max[i], par.s_min[i])
        w = np.zeros((len(rest), 4))
        w[ar, i + 1] = 1.0
        th_a, resid = nt(theta[rest][:, None].copy(), p[rest], w, target[:, None].copy())
        qa, ma, _, ga, _, dqa = ev(th_a, p[rest])
        good = limit_optimum(par, qa, ma, ga[:, 0], dqa[ar, i], i, upper, resid[:, 0],
                             th_a[:, 0] - theta[rest])
        th_out[rest] = np.where(good, th_a[:, 0], theta[rest])
        active[rest] = np.where(good, np.where(upper, i + 1, -(i + 1)), 0)
        ok[rest] = good
    return th_out, active, ok


# --- 3. rates ----------------------------------------------------------------------------------


def _rates(res: Resolver, theta, active, p, v, a):
    """q, qd, qdd, theta_d, theta_dd by implicit differentiation (module docstring)."""
    n = len(theta)
    w = np.zeros((n, 4))
    w[np.arange(n), np.abs(active.astype(int))] = 1.0  # 0: g = 0; i+1: s_i = limit
    q, qd, qdd, thd, thdd = res.batch["vgt_red_rates"](theta[:, None].copy(), p, v, a, w)
    par = res.model.params
    at = np.flatnonzero(active)
    if len(at):  # the limit itself (the polish put s_i there to LIMIT_TOL: round-off)
        i = np.abs(active[at]).astype(int) - 1
        q[at, i] = np.where(active[at] > 0, par.s_max[i], par.s_min[i])
    return q, qd, qdd, thd[:, 0], thdd[:, 0]
