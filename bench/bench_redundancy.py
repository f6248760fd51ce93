"""Issue 3's benchmark: whole-trajectory redundancy resolution (paper section 2.3.1, Eq. 19).

Case 2 at 1 ms (6284 points). ``vgt_sym.redundancy.resolve`` (IPOPT through CasADi, one NLP
for the whole trajectory) against the baseline a Python user would write: SciPy's
``minimize(method="SLSQP")`` point by point, warm started from the previous solution, with the
strokes q (3) as variables, the equality constraint ``fk(q)[:2] = p`` and the stroke bounds
(the paper's ``fmincon`` formulation), cost and Jacobians analytic (``model.fk``,
``model.jacobian``). Its ``ftol = 1e-10`` is the loosest that gives the same cost to 1e-8
(``ftol = 1e-8`` leaves cost errors of a few 1e-8). Both run in the same process.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

import vgt_sym
from vgt_sym import redundancy
from vgt_sym.trajectories import case2

from .common import best_time, line

SLSQP_FTOL = 1e-10


def slsqp_baseline(model: vgt_sym.Model, p: np.ndarray, ftol: float = SLSQP_FTOL):
    """Point-by-point SLSQP on q with fk(q)[:2] = p; returns (q (N, 3), iterations, failures)."""
    par = model.params
    mid, w = par.s_mid, 1.0 / (par.s_max - par.s_min)
    w2 = 2.0 * w * w / 3.0

    def cost(q):
        r = (q - mid) * w
        return r @ r / 3.0

    def grad(q):
        return w2 * (q - mid)

    def jac(q):
        return model.jacobian(q)[:2]

    bounds = list(zip(par.s_min, par.s_max))
    q = mid.copy()
    out = np.empty((len(p), 3))
    iters = fails = 0
    for k, pk in enumerate(p):
        cons = {"type": "eq", "fun": lambda q, pk=pk: model.fk(q)[:2] - pk, "jac": jac}
        r = minimize(cost, q, jac=grad, bounds=bounds, constraints=[cons], method="SLSQP",
                     options={"ftol": ftol, "maxiter": 100})
        iters += r.nit
        fails += not r.success
        q = r.x
        out[k] = q
    return out, iters, fails


def run() -> list[str]:
    out = ["## Redundancy resolution: case 2 at 1 ms, Eq. 19 (baseline: SciPy SLSQP per point)"]
    model = vgt_sym.load()
    traj = case2(1e-3)
    n = len(traj)

    t0 = time.perf_counter()
    res = redundancy.resolve_trajectory(model, traj)
    first = time.perf_counter() - t0
    t_nlp = best_time(lambda: redundancy.resolve_trajectory(model, traj), repeat=5)
    res = redundancy.resolve_trajectory(model, traj)
    tm = res.stats["timings"]
    t_con = best_time(lambda: redundancy.resolve_trajectory(model, traj,
                                                            method="nlp-constrained"), repeat=3)
    res_con = redundancy.resolve_trajectory(model, traj, method="nlp-constrained")
    t0 = time.perf_counter()
    res_pt = redundancy.resolve_trajectory(model, traj, method="pointwise")
    t_pt = time.perf_counter() - t0

    t0 = time.perf_counter()
    q_b, it_b, fails_b = slsqp_baseline(model, traj.p)
    t_base = time.perf_counter() - t0
    cost_b = redundancy.joint_limit_cost(model, q_b)
    dcost = np.abs(cost_b - res.cost).max()
    viol_b = np.abs(model.fk(q_b)[:, :2] - traj.p).max()

    out.append(line(f"resolve (method='nlp'), N={n}, steady state (best of 5)",
                    f"{t_nlp * 1e3:.1f} ms", f"{t_base / t_nlp:.0f}x SLSQP"))
    out.append(line("  of which grid / interval / IPOPT / polish / rates (one run)",
                    "/".join(f"{tm[k] * 1e3:.0f}" for k in
                             ("grid", "interval", "ipopt", "polish", "rates")) + " ms",
                    f"IPOPT {res.stats['ipopt_status']}, {res.stats['ipopt_iterations']} it"))
    out.append(line("resolve, first call in the process (builds the solver)",
                    f"{first * 1e3:.0f} ms", f"{t_base / first:.0f}x SLSQP"))
    out.append(line("resolve (method='nlp-constrained', 3N stroke constraints)",
                    f"{t_con * 1e3:.1f} ms", f"{t_base / t_con:.0f}x SLSQP"))
    out.append(line("resolve (method='pointwise', warm-started one-point IPOPT)",
                    f"{t_pt:.2f} s", f"{t_pt / t_nlp:.0f}x slower than one NLP"))
    out.append(line(f"baseline SLSQP per point (ftol {SLSQP_FTOL:g}, warm started)",
                    f"{t_base:.2f} s",
                    f"{it_b / n:.1f} it/point, {fails_b} not converged"))
    out.append(line("max |cost - cost SLSQP| (Eq. 19)", f"{dcost:.2e}",
                    f"SLSQP |fk(q)-p| up to {viol_b:.1e} m"))
    d_methods = max(np.abs(res_con.cost - res.cost).max(), np.abs(res_pt.cost - res.cost).max())
    out.append(line("max |cost| difference between the three methods", f"{d_methods:.1e}"))
    out.append(line("max |fk(q_d) - p| (resolve)",
                    f"{np.abs(model.fk(res.q)[:, :2] - traj.p).max():.1e} m"))
    big = case2(1e-4)
    redundancy.resolve_trajectory(model, big)
    t_big = best_time(lambda: redundancy.resolve_trajectory(model, big), repeat=2)
    out.append(line(f"resolve (method='nlp'), case 2 at 0.1 ms, N={len(big)}",
                    f"{t_big * 1e3:.0f} ms", f"{t_big / len(big) * 1e6:.1f} us/point"))
    # The parametric family's resolution (vgt_p_red_*): at the file's parameters, and at
    # another design (the one-point functions with p bound once, the same code path).
    pm = model.with_params()
    res_p = redundancy.resolve_trajectory(pm, traj)
    t_par = best_time(lambda: redundancy.resolve_trajectory(pm, traj), repeat=5)
    d_par = np.abs(res_p.q - res.q).max()
    out.append(line(f"resolve on model.with_params() (vgt_p_red_*), N={n}, steady",
                    f"{t_par * 1e3:.1f} ms", f"{t_par / t_nlp:.2f}x baked, max |dq| {d_par:.1e} m"))
    other = model.with_params(b=0.15, d=0.125)
    redundancy.resolve_trajectory(other, traj)
    t_oth = best_time(lambda: redundancy.resolve_trajectory(other, traj), repeat=3)
    out.append(line(f"resolve on model.with_params(b=0.15, d=0.125), N={n}",
                    f"{t_oth * 1e3:.1f} ms", f"{t_oth / t_nlp:.2f}x baked (another design)"))
    goal = t_nlp < 1.0 and t_base / t_nlp >= 20 and dcost <= 1e-8
    out.append(line("goal: < 1 s, >= 20x SLSQP, same cost to 1e-8",
                    "met" if goal else "NOT met"))
    return out
