"""Where the actuator forces come from, and what each remedy does (issue 11, section 1).

The paper ends with "the excessive actuator forces are present for both methods" and "the
redundancy resolution of the manipulator can be used to minimize the actuator forces". This
study measures, for cases 1 and 2:

1. **The split.** Along the desired motion (the Eq. 19 joint reference) the inverse-dynamics
   force ``F = M(q) qdd + C(q, qd)`` (Eq. 18) split into the inertial part ``M qdd``, the
   viscous friction ``c qd`` and the rest of C (velocity products). In the closed loop (fixed
   gains and the GA) the applied force of Eq. 20 split into the feedforward part (the inverse
   dynamics of the desired motion at that step), the feedback part (what the same controller
   applies beyond it without a disturbance: the start transient and the tracking) and the
   disturbance response (the run with the disturbance minus the run without it); the three
   parts sum to the applied force exactly.
2. **Redundancy resolution by criteria** (:mod:`vgt_sym.redundancy.criteria`): Eq. 19 against
   ``force``, ``singularity`` and a weighted combination, and the Pareto front between the
   stroke margin and the RMS force (the force criterion with the margin as a constraint, from
   0 to Eq. 19's own margin); with the per-sample lower bound of |F| (each sample's least |F|
   over its own orientation and orientation rates, :func:`pointwise_lower_bound`), which says
   how much any resolution could gain at all.
3. **The start.** The closed-loop peak of case 2 is the start from rest into a moving path;
   a time-law blend from rest (:mod:`vgt_sym.start_blend`) and the LQR's weight on the
   commanded correction (:class:`~vgt_sym.controllers.LQR`) against the paper's start, peak and
   RMS force and tracking error, and actuator force limits (saturation in the plant,
   ``run_case(..., force_limit=N)``).

Force norms: RMS is ``sqrt(mean_k |F_k|^2)`` over the samples (|.| the Euclidean norm of the
three actuator forces), peak is the largest ``|F_i|`` of any actuator. Every number is
recomputable from saved runs: ``vgt-sym resolve CASE --criterion C --out DIR`` writes the
force columns F1..F3, ``vgt-sym run CASE [--blend S] --out DIR`` the applied forces.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import closed_loop, redundancy, trajectories
from ..cases import FIXED_GAINS, run_case
from ..controllers import GA, FixedGains
from ..model import Model
from ..redundancy.criteria import force_metrics, resolve_criteria_trajectory

CASES = ("case1", "case2")
#: The closed-loop remedies of the start.
REMEDIES = (  # (label, controller, blend [s], LQR weights as (name, value) pairs, F limit [N])
    ("paper's start, fixed gains", "fixed", 0.0, None, None),
    ("blend 0.2 s, fixed gains", "fixed", 0.2, None, None),
    ("blend 0.5 s, fixed gains", "fixed", 0.5, None, None),
    ("paper's start, LQR (r = 1)", "lqr", 0.0, None, None),
    ("paper's start, LQR (r = 100)", "lqr", 0.0, (("r", 100.0),), None),
    ("blend 0.2 s, LQR (r = 1)", "lqr", 0.2, None, None),
    ("paper's start, fixed gains, force limit 40 N", "fixed", 0.0, None, 40.0),
    ("paper's start, fixed gains, force limit 10 N", "fixed", 0.0, None, 10.0),
)
PARETO_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)  # of Eq. 19's own smallest margin (full)
PARETO_QUICK = (0.0, 0.5, 1.0)
QUICK_REMEDIES = (0, 1, 3, 5, 7)
REMEDY_SEEDS = (0, 1, 2)  # disturbance seeds of each remedy (quick form)
REMEDY_SEEDS_FULL = tuple(range(10))  # the rows of REMEDIES in the quick form (full: all)
QUICK_DT = 0.01  # s: the NLPs' sample step in the quick form (full: 1 ms)
BOUND_SAMPLES = 60  # samples of the per-sample lower bound (evenly spread)


def _mw(row: dict, key: str, fmt: str) -> str:
    """'median (worst)' of a remedy's metric over its seeds ('value' for one seed)."""
    worst = row.get(f"{key}_worst")
    if worst is None or len(row.get("seeds", ())) <= 1:
        return format(row[key], fmt)
    return f"{format(row[key], fmt)} ({format(worst, fmt)})"


def _seed_span(cs: dict) -> str:
    seeds = cs[CASES[0]]["remedies"][0].get("seeds", [0])
    return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"{seeds[0]}"


def _limit_error(rows: dict, limit: float) -> str:
    """'x.xxxx mm' of the fixed-gain run with force limit ``limit``, or 'not run'."""
    r = rows.get(f"paper's start, fixed gains, force limit {limit:g} N")
    return "not run" if r is None else f"{r['max_error_mm']:.4f} mm (median over the seeds)"


def _norm_stats(f: np.ndarray) -> dict:
    """RMS of |F_k| and peak |F_i| of an (N, 3) force series [N]."""
    return {"rms_N": float(math.sqrt((f ** 2).sum(axis=1).mean())),
            "peak_N": float(np.abs(f).max())}


def desired_split(model: Model, res) -> dict[str, np.ndarray]:
    """The inverse-dynamics force of a resolution's desired motion (Eq. 18) in parts (N, 3)
    each [N]: ``inertial`` M(q) qdd, ``friction`` c qd, ``velocity`` C - c qd, ``total``."""
    m, c = model.mc(res.q, res.qd)
    inertial = np.einsum("nij,nj->ni", m, res.qdd)
    friction = model.params.c * np.asarray(res.qd)
    return {"inertial": inertial, "friction": friction, "velocity": c - friction,
            "total": inertial + c}


def closed_loop_split(model: Model, case: str, controller: str, resolved,
                      seed: int = 0) -> dict[str, np.ndarray]:
    """The applied force of a closed-loop run (Eq. 20, explicit Euler, the conventions'
    disturbance of ``seed``) in parts (N - 1, 3) each [N] that sum to it exactly:
    ``feedforward`` (the inverse dynamics of the desired motion at the step), ``feedback``
    (the run without the disturbance, less the feedforward) and ``disturbance`` (the run with
    it less the run without it); ``total``, the applied force."""
    task, res = resolved
    n = len(task.t)

    def controller_obj():
        if controller == "fixed":
            return FixedGains(*FIXED_GAINS[case])
        return GA(fitness=controller.removeprefix("ga-"), seed=seed)

    runs = {}
    for name, fd in (("with", closed_loop.disturbance(n - 1, seed)), ("without", None)):
        prob = closed_loop.Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p, fd=fd)
        runs[name] = closed_loop.simulate(model, prob, controller_obj()).F
    ff = model.inverse_dynamics(res.q[:-1], res.qd[:-1], res.qdd[:-1])
    return {"feedforward": ff, "feedback": runs["without"] - ff,
            "disturbance": runs["with"] - runs["without"], "total": np.array(runs["with"])}


def pointwise_lower_bound(model: Model, p: np.ndarray, v: np.ndarray, a: np.ndarray, *,
                          n_theta: int = 121, n_rate: int = 41, rate_span: float = 2.0,
                          zooms: int = 8) -> np.ndarray:
    """Each sample's least |F| on its own (N,) [N]: the minimum over the orientation theta
    (strokes inside their limits, the assembly mode), its rate theta_dot and its acceleration
    theta_ddot of the inverse-dynamics force, with nothing coupling the samples. No resolution
    of the path (whatever its smoothness) can have a smaller |F| at any sample.

    Computed independently of the NLP's generated functions, with the public model methods:
    q = ik(p, theta), qd = J^-1 (v, theta_dot), qdd = J^-1 ((a, theta_ddot) - Jdot qd);
    F is affine in theta_ddot (F = F0 + b theta_ddot, b = M J^-1 e3), so its least norm over
    theta_ddot is closed-form; over (theta, theta_dot): a grid (``n_theta`` x ``n_rate``,
    theta_dot in [-rate_span, rate_span] rad/s) refined ``zooms`` times by a 9 x 9 grid of a
    quarter of the previous cell around the best point, all samples in one batch.
    """
    p, v, a = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (p, v, a))
    n = len(p)
    lo, hi = redundancy.theta_range(model)

    def fmin2(idx, th, thd):
        """Least |F|^2 over theta_ddot at rows (sample idx, theta, theta_dot); inf where the
        pose is infeasible."""
        pose = np.column_stack([p[idx], th])
        res = model.ik(pose, on_invalid="mask")
        out = np.full(len(th), np.inf)
        ok = res.valid
        if not ok.any():
            return out
        q = res.value[ok]
        jac = model.jacobian(q)
        zd = np.column_stack([v[idx][ok], thd[ok]])
        qd = np.linalg.solve(jac, zd[..., None])[..., 0]
        bias = model.task_acc_bias(q, qd)
        zdd = np.column_stack([a[idx][ok], np.zeros(len(q))]) - bias
        qdd0 = np.linalg.solve(jac, zdd[..., None])[..., 0]
        e3 = np.linalg.solve(jac, np.broadcast_to([0.0, 0.0, 1.0], (len(q), 3))[..., None])
        f0 = model.inverse_dynamics(q, qd, qdd0)
        m, _ = model.mc(q, qd)
        b = (m @ e3)[..., 0]
        out[ok] = (f0 ** 2).sum(1) - (f0 * b).sum(1) ** 2 / (b ** 2).sum(1)
        return out

    def best(th, thd, m):
        """Per sample, the best of its m rows (rows sample-major)."""
        idx = np.repeat(np.arange(n), m)
        vals = fmin2(idx, th, thd).reshape(n, m)
        j = vals.argmin(axis=1)
        r = np.arange(n)
        return vals[r, j], th.reshape(n, m)[r, j], thd.reshape(n, m)[r, j]

    tg, rg = np.meshgrid(np.linspace(lo, hi, n_theta), np.linspace(-rate_span, rate_span,
                                                                     n_rate), indexing="ij")
    m = tg.size
    val, th_b, rd_b = best(np.tile(tg.ravel(), n), np.tile(rg.ravel(), n), m)
    h_th, h_rd = (hi - lo) / (n_theta - 1), 2 * rate_span / (n_rate - 1)
    off = np.linspace(-1.0, 1.0, 9)
    ot, orr = (x.ravel() for x in np.meshgrid(off, off, indexing="ij"))
    for _ in range(zooms):
        th = (th_b[:, None] + h_th * ot[None, :]).ravel()
        rd = (rd_b[:, None] + h_rd * orr[None, :]).ravel()
        v2, t2, r2 = best(th, rd, len(ot))
        better = v2 < val
        val, th_b, rd_b = (np.where(better, x2, x1) for x1, x2 in
                           ((val, v2), (th_b, t2), (rd_b, r2)))
        h_th, h_rd = h_th / 4, h_rd / 4
    return np.sqrt(np.maximum(val, 0.0))


def _criteria(model: Model, case: str, dt: float, full: bool) -> dict:
    task = trajectories.CASES[case](dt)
    eq19 = redundancy.resolve_trajectory(model, task)
    rows = [{"criterion": "joint-limits (Eq. 19)", **force_metrics(model, eq19),
             "wall_s": eq19.wall_s, "iterations": eq19.stats.get("ipopt_iterations")}]
    runs = [("force", None), ("singularity", None),
            ("force=1,joint-limits=1", {"force": 1.0, "joint-limits": 1.0})]
    if full:
        runs.append(("force=1,singularity=1", {"force": 1.0, "singularity": 1.0}))
    best = None
    for label, w in runs:
        r = resolve_criteria_trajectory(model, task, criterion=label if w is None else "force",
                                        weights=w, warm=eq19)
        rows.append({"criterion": label, **force_metrics(model, r), "wall_s": r.wall_s,
                     "iterations": r.stats["ipopt_iterations"]})
        if label == "force":
            best = r
    pareto = []
    m19 = eq19.min_margin
    for frac in PARETO_FRACTIONS if full else PARETO_QUICK:
        r = resolve_criteria_trajectory(model, task, criterion="force", margin=frac * m19,
                                        warm=eq19, ends="rest")
        pareto.append({"margin_bound_mm": frac * m19 * 1e3, **force_metrics(model, r)})
    idx = np.linspace(0, len(task) - 1, BOUND_SAMPLES).round().astype(int)
    bound = pointwise_lower_bound(model, task.p[idx], task.v[idx], task.a[idx])
    f_best = np.linalg.norm(model.inverse_dynamics(best.q[idx], best.qd[idx], best.qdd[idx]),
                            axis=1)
    f_eq19 = np.linalg.norm(model.inverse_dynamics(eq19.q[idx], eq19.qd[idx], eq19.qdd[idx]),
                            axis=1)
    return {"dt": dt, "rows": rows, "pareto": pareto,
            "eq19_margin_mm": m19 * 1e3,
            "bound": {"n_samples": len(idx), "rms_bound_N": float(np.sqrt(np.mean(bound ** 2))),
                      "rms_force_N": float(np.sqrt(np.mean(f_best ** 2))),
                      "rms_eq19_N": float(np.sqrt(np.mean(f_eq19 ** 2))),
                      "min_gap_N": float((f_best - bound).min())}}


def compute(model: Model, *, full: bool = False,
            progress: Callable[[str], object] | None = None,
            cases: tuple[str, ...] = CASES) -> dict:
    """The study (module docstring). Quick form: the NLPs at 10 ms samples, the GA split on
    case 2 only; ``full``: the NLPs at 1 ms, the GA split (ga-oracle, ga-causal) on both.
    ``cases``: a subset of :data:`CASES` (a smaller study for tests; :func:`section` and
    :func:`figures` need both)."""
    say = progress or (lambda _msg: None)
    tic = time.perf_counter()
    out: dict = {"full": full, "cases": {}}
    for case in cases:
        res_case: dict = {}
        task = trajectories.CASES[case](1e-3)
        eq19 = redundancy.resolve_trajectory(model, task)
        split = desired_split(model, eq19)
        res_case["desired"] = {k: _norm_stats(f) for k, f in split.items()}
        res_case["desired"]["friction_share"] = float(
            (split["friction"] ** 2).sum() / (split["total"] ** 2).sum())
        say(f"forces: {case} closed-loop split")
        controllers = ["fixed"] + (["ga-oracle", "ga-causal"] if full else
                                   (["ga-oracle"] if case == "case2" else []))
        loop = {}
        for ctl in controllers:
            parts = closed_loop_split(model, case, ctl, (task, eq19))
            st = {k: _norm_stats(f) for k, f in parts.items()}
            k_peak = int(np.abs(parts["total"]).max(axis=1).argmax())
            st["peak_time_s"] = float(task.t[k_peak])
            st["after_start"] = {k: _norm_stats(f[100:]) for k, f in parts.items()}
            loop[ctl] = st
            if ctl == "fixed":
                res_case["series"] = _series(task.t, split, parts)
        res_case["closed_loop"] = loop
        say(f"forces: {case} criteria")
        res_case["criteria"] = _criteria(model, case, 1e-3 if full else QUICK_DT, full)
        say(f"forces: {case} start remedies")
        rem = []
        chosen = REMEDIES if full else [REMEDIES[i] for i in QUICK_REMEDIES]
        seeds = REMEDY_SEEDS_FULL if full else REMEDY_SEEDS
        for label, ctl, blend, lqr, limit in chosen:
            per_seed = []
            for seed in seeds:  # the peaks are the start's; the errors depend on the seed
                r = run_case(model, case, ctl, seed=seed, blend=blend, force_limit=limit,
                             lqr=dict(lqr) if lqr is not None else None)
                f = np.asarray(r.sim.F)
                per_seed.append({**_norm_stats(f),
                                 "peak_after_01s_N": float(np.abs(f[100:]).max()),
                                 "max_error_mm": r.metrics["max_error_mm"],
                                 "rms_error_mm": r.metrics["rms_error_mm"]})
            row = {"remedy": label, "seeds": list(seeds), "duration_s": float(r.task.t[-1])}
            for key in per_seed[0]:
                values = [m[key] for m in per_seed]
                row[key] = float(np.median(values))  # the median over the seeds
                row[f"{key}_worst"] = float(max(values))
            rem.append(row)
        res_case["remedies"] = rem
        out["cases"][case] = res_case
    out["wall_s"] = time.perf_counter() - tic
    return out


def _series(t, split, parts, step: int = 10) -> dict:
    """Decimated |part|(t) series for the figure (every ``step``-th sample, and the first 100
    samples in full: the start)."""
    idx = np.unique(np.r_[np.arange(0, 100), np.arange(0, len(t) - 1, step)])
    ser = {"t": t[idx].tolist()}
    for k, f in split.items():
        ser["desired_" + k] = np.linalg.norm(f[idx], axis=1).tolist()
    for k, f in parts.items():
        ser["loop_" + k] = np.linalg.norm(f[idx], axis=1).tolist()
    return ser


def _f(x: float, nd: int = 2) -> str:
    return f"{x:.{nd}f}"


def section(results: dict) -> str:
    """The Markdown subsection ``### Where the forces come from`` (numbers from results)."""
    cs = results["cases"]
    lines = ["### Where the actuator forces come from, and redundancy resolution by criteria",
             ""]
    c1, c2 = cs["case1"]["desired"], cs["case2"]["desired"]
    lines += [
        "Along the desired motion (Eq. 19's joint reference at 1 ms) the inverse-dynamics force "
        f"F = M qdd + C (Eq. 18) is small: RMS {_f(c1['total']['rms_N'])} N (case 1) and "
        f"{_f(c2['total']['rms_N'])} N (case 2), and almost all of it is the viscous friction "
        f"c qd ({100 * c1['friction_share']:.1f} % and {100 * c2['friction_share']:.1f} % of "
        "the mean |F|^2; the velocity-product terms are negligible).",
        "",
        "| case | part | RMS [N] | peak [N] |", "|---|---|---|---|"]
    for case in CASES:
        d = cs[case]["desired"]
        for k, name in (("inertial", "inertial M qdd"), ("friction", "friction c qd"),
                        ("velocity", "rest of C (velocity products)"), ("total", "total F")):
            lines.append(f"| {case} | {name} | {d[k]['rms_N']:.4f} | {d[k]['peak_N']:.4f} |")
    lines += ["", "In the closed loop (explicit Euler, disturbance seed 0) the applied force "
              "splits exactly into the feedforward (the desired motion's inverse dynamics), the "
              "feedback without a disturbance (the start and the tracking) and the response to "
              "the disturbance (the run with it less the run without):", "",
              "| case | controller | part | peak [N] | RMS [N] | peak after 0.1 s [N] |",
              "|---|---|---|---|---|---|"]
    for case in CASES:
        for ctl, st in cs[case]["closed_loop"].items():
            for k in ("feedforward", "feedback", "disturbance", "total"):
                lines.append(f"| {case} | {ctl} | {k} | {st[k]['peak_N']:.2f} | "
                             f"{st[k]['rms_N']:.2f} | {st['after_start'][k]['peak_N']:.2f} |")
    f2 = cs["case2"]["closed_loop"]["fixed"]
    lines += ["", f"The closed-loop peak of case 2 ({f2['total']['peak_N']:.1f} N with fixed "
              f"gains, at t = {f2['peak_time_s']:g} s) is the feedback at the start: the robot "
              "is at rest while the figure eight starts moving, so the first step asks for "
              f"M (qdd_d + Kv qd_d(0)); after 0.1 s the applied force is at most "
              f"{f2['after_start']['total']['peak_N']:.1f} N, and what is not feedforward there "
              "is mostly the response to the disturbance.", ""]
    # criteria
    dt = cs["case1"]["criteria"]["dt"]
    lines += [f"**Redundancy resolution by criteria** (one IPOPT NLP over the whole trajectory, "
              f"theta(t) a C2 cubic spline with 0.05 s knots, samples every {dt * 1e3:g} ms, "
              "strokes at least 1 mm inside their limits, the ends as the path's; "
              "`vgt-sym resolve CASE --criterion force|singularity` or `--weights`):", "",
              "| case | criterion | max abs F [N] | RMS F [N] | RMS vs Eq. 19 | min margin [mm] | "
              "max det J [rad/m] | IPOPT it. | wall [s] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for case in CASES:
        rows = cs[case]["criteria"]["rows"]
        r0 = rows[0]["rms_force_N"]
        for r in rows:
            lines.append(f"| {case} | {r['criterion']} | {r['max_force_N']:.3f} | "
                         f"{r['rms_force_N']:.4f} | {100 * (r['rms_force_N'] / r0 - 1):+.2f} % | "
                         f"{r['min_margin_mm']:.3f} | {r['max_det_j']:.4f} | "
                         f"{r['iterations']} | {r['wall_s']:.2f} |")
    b1, b2 = cs["case1"]["criteria"]["bound"], cs["case2"]["criteria"]["bound"]
    lines += ["", "The force criterion gains little, as expected: "
              f"the RMS force falls by {_gain(cs, 'case1'):.2f} % (case 1) and "
              f"{_gain(cs, 'case2'):.2f} % (case 2). The reason is friction: c qd is fixed by "
              "the path's own velocity, the orientation only redistributes it over the three "
              "strokes. Even the per-sample lower bound (each sample's least |F| over its own "
              "theta, theta_dot, theta_ddot, nothing coupling the samples; "
              f"{b1['n_samples']} evenly spread samples) has an RMS of "
              f"{b1['rms_bound_N']:.3f} N (case 1) and {b2['rms_bound_N']:.3f} N (case 2), "
              f"against {b1['rms_force_N']:.3f} N and {b2['rms_force_N']:.3f} N for the "
              f"force-optimal resolution and {b1['rms_eq19_N']:.3f} N and "
              f"{b2['rms_eq19_N']:.3f} N for Eq. 19 at the same samples; no sample goes below "
              f"its bound (smallest gap {min(b1['min_gap_N'], b2['min_gap_N']):.2e} N). "
              "The singularity criterion lowers the largest det J (farther from a parallel "
              f"singularity) from {_row(cs, 'case1', 0)['max_det_j']:.3f} to "
              f"{_row(cs, 'case1', 'singularity')['max_det_j']:.3f} rad/m (case 1) and from "
              f"{_row(cs, 'case2', 0)['max_det_j']:.3f} to "
              f"{_row(cs, 'case2', 'singularity')['max_det_j']:.3f} rad/m (case 2; over the "
              "stroke box det J lies in [4.70, 10.58] rad/m), for "
              f"{_change(cs, 'case1', 'singularity'):+.1f} % and "
              f"{_change(cs, 'case2', 'singularity'):+.1f} % of RMS force. "
              "The Pareto front is nearly flat: keeping Eq. 19's own smallest margin changes "
              f"the least RMS force by {_front(cs, 'case1'):+.2f} % (case 1) and "
              f"{_front(cs, 'case2'):+.2f} % (case 2) against no margin at all, so the force "
              "criterion need not give up the strokes' margin.", "",
              "Pareto front (force criterion with the stroke margin as a constraint, from 0 to "
              "Eq. 19's own smallest margin, the orientation at the ends free (`ends=\"rest\"`: "
              "case 1's smallest Eq. 19 margin is at its ends, which the default keeps)):", "",
              "| case | margin bound [mm] | min margin [mm] | RMS F [N] | max abs F [N] |",
              "|---|---|---|---|---|"]
    for case in CASES:
        for r in cs[case]["criteria"]["pareto"]:
            lines.append(f"| {case} | {r['margin_bound_mm']:.3f} | {r['min_margin_mm']:.3f} | "
                         f"{r['rms_force_N']:.4f} | {r['max_force_N']:.3f} |")
    lines += ["", "**The start.** A time-law blend from rest (`vgt-sym run CASE --blend "
              "SECONDS`, `run_case(..., blend=...)`: the same geometric path, the speed ramped "
              "from 0 by a C2 smoothstep, the motion then the case's delayed by half the blend) "
              "removes the start peak; the LQR's weight r on the commanded correction lowers "
              "it by lowering Kv. Errors are against the path each run is asked to follow "
              f"(explicit Euler; median (worst) over the disturbance seeds "
              f"{_seed_span(cs)}):", "",
              "| case | remedy | peak F [N] | RMS F [N] | peak after 0.1 s [N] | max error [mm] "
              "| RMS error [mm] | duration [s] |", "|---|---|---|---|---|---|---|---|"]
    for case in CASES:
        for r in cs[case]["remedies"]:
            lines.append(f"| {case} | {r['remedy']} | {_mw(r, 'peak_N', '.2f')} | "
                         f"{_mw(r, 'rms_N', '.3f')} | {_mw(r, 'peak_after_01s_N', '.2f')} | "
                         f"{_mw(r, 'max_error_mm', '.4f')} | {_mw(r, 'rms_error_mm', '.5f')} | "
                         f"{r['duration_s']:.3f} |")
    rem2 = {r["remedy"]: r for r in cs["case2"]["remedies"]}
    p0, pb = rem2["paper's start, fixed gains"], rem2["blend 0.2 s, fixed gains"]
    lines += ["", f"With a 0.2 s blend the case-2 peak falls from {p0['peak_N']:.1f} N to "
              f"{pb['peak_N']:.1f} N and the tracking error does not grow (max "
              f"{p0['max_error_mm']:.4f} -> {pb['max_error_mm']:.4f} mm): the start transient "
              "was part of the error. Its cost is time: the motion ends half the blend later. "
              f"A force limit caps the peak by saturating the actuators instead (case 2, "
              f"a 10 N limit: max error {_limit_error(rem2, 10.0)}), which costs tracking "
              "error at the start.", ""]
    lines += ["Every number here is recomputable from saved runs: `vgt-sym resolve CASE "
              "[--dt 0.01] --criterion force|singularity --out DIR` (or no `--criterion` for "
              "Eq. 19's, `--weights ...`, `--margin MM --ends rest` for a front point) writes "
              "the resolution with the desired motion's force F1..F3 [N]: RMS = sqrt(mean("
              "F1^2 + F2^2 + F3^2)), max = max |Fi|, the margin from s1..s3 and the stroke "
              "limits; `vgt-sym run CASE [--controller lqr] [--blend S] --out DIR` writes the "
              "applied forces F1..F3 and the error (the last row has no force); the split of "
              "the applied force is the difference of two such runs (`closed_loop_split`: the "
              "same run without the disturbance).", ""]
    if not results.get("full"):
        lines += ["(Quick form: the NLPs at 10 ms samples, 3 points of the front, the GA split "
                  f"on case 2 only, {len(QUICK_REMEDIES)} remedies; the full study "
                  "(`vgt-sym studies --only forces --full`) runs the NLPs at 1 ms, 5 front "
                  f"points, both GAs on both cases and all {len(REMEDIES)} remedies.)", ""]
    return "\n".join(lines)


def _front(cs: dict, case: str) -> float:
    par = cs[case]["criteria"]["pareto"]
    return 100 * (par[-1]["rms_force_N"] / par[0]["rms_force_N"] - 1)


def _row(cs: dict, case: str, which) -> dict:
    rows = cs[case]["criteria"]["rows"]
    return rows[which] if isinstance(which, int) else {r["criterion"]: r for r in rows}[which]


def _change(cs: dict, case: str, crit: str) -> float:
    return 100 * (_row(cs, case, crit)["rms_force_N"] / _row(cs, case, 0)["rms_force_N"] - 1)


def _gain(cs: dict, case: str) -> float:
    rows = {r["criterion"]: r for r in cs[case]["criteria"]["rows"]}
    return 100 * (1 - rows["force"]["rms_force_N"] / rows["joint-limits (Eq. 19)"]["rms_force_N"])


def figures(results: dict, out_dir) -> list[Path]:
    """``forces_split.png`` (the force split, desired motion and closed loop, both cases) and
    ``forces_pareto.png`` (stroke margin against RMS force, the criteria marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    for row, case in enumerate(CASES):
        s = results["cases"][case]["series"]
        t = np.asarray(s["t"])
        ax = axes[row, 0]
        for k, lab in (("inertial", "inertial M qdd"), ("friction", "friction c qd"),
                       ("velocity", "rest of C"), ("total", "total F")):
            ax.plot(t, s["desired_" + k], label=lab, lw=1.6 if k == "total" else 1.0)
        ax.set_title(f"{case}: desired motion (Eq. 19), F = M qdd + C")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|F| [N]")
        ax.legend(fontsize=8)
        ax = axes[row, 1]
        for k in ("feedforward", "feedback", "disturbance", "total"):
            y = np.maximum(np.asarray(s["loop_" + k]), 1e-4)
            ax.semilogy(t[:len(y)], y, label=k, lw=1.4 if k == "total" else 0.9)
        ax.set_title(f"{case}: closed loop, fixed gains, split of the applied force")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|F| [N] (log)")
        ax.legend(fontsize=8)
    p = out_dir / "forces_split.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, case in zip(axes, CASES):
        cr = results["cases"][case]["criteria"]
        par = cr["pareto"]
        ax.plot([r["min_margin_mm"] for r in par], [r["rms_force_N"] for r in par], "o-",
                label="force criterion, margin constrained")
        for r, mk in zip(cr["rows"], ("s", "^", "v", "D", "P")):
            ax.plot(r["min_margin_mm"], r["rms_force_N"], mk, ms=8, label=r["criterion"])
        ax.axhline(cr["bound"]["rms_bound_N"], ls=":", c="gray",
                   label="per-sample lower bound (RMS at its samples)")
        ax.set_xlabel("smallest stroke margin [mm]")
        ax.set_ylabel("RMS |F| of the desired motion [N]")
        ax.set_title(f"{case}: stroke margin against RMS force")
        ax.legend(fontsize=7)
    p = out_dir / "forces_pareto.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
