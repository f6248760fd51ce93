"""Design metrics of one (b, d) design and a gradient-based design optimisation, on the
parametric model (issue 10, section 3; :mod:`vgt_sym.studies.design` sweeps them).

:func:`design_metrics` evaluates one design ``model.with_params(b=..., d=...)`` (the other 28
parameters those of ``model``) with the non-smooth, verified metrics of the toolkit:

* the orientation range ``theta_max - theta_min`` over the stroke box
  (:func:`vgt_sym.workspace.orientation_range`, section 2.1: the paper's 63.1 deg);
* the reachable-workspace area (R1-R6, Eqs. 7-9, :func:`vgt_sym.workspace.area_mm2`);
* the largest and smallest ``|det J|``, ``J = d(x, y, theta)/dq`` (Eqs. 13-14), on a
  ``BOX_N^3`` grid of the stroke box (its vertices included): ``|det J|`` grows without bound
  near a parallel singularity (for the paper's design it lies in [4.70, 10.58] 1/m);
* the largest condition number of the orientation-scaled Jacobian ``diag(1, 1, L) J`` on the
  same grid, with the fixed length ``L`` = :data:`ORIENTATION_LENGTH` (the paper's plate
  half-length d: a plate rotation of dtheta moves the plate's ends by L dtheta), so that the
  three rows have the same unit and the numbers of different designs compare;
* whether the case paths (Eqs. 25-26) lie in the design's workspace, and the peak actuator
  force and the tracking error of case 1 with the paper's fixed gains
  (:func:`vgt_sym.cases.run_case` on the parametric model).

Where a metric cannot be computed (the design is refused: nothing assembles; the stroke box
does not assemble everywhere, so a parallel singularity lies inside it and |det J| is unbounded;
a case path outside the workspace; a closed loop the parametric model cannot run) its value is
None and ``errors[metric]`` says why, in one line: a design is marked, never a crash.

:func:`optimise` is one smooth NLP for IPOPT through CasADi on the parametric family's SX
functions (``vgt_p_fk``, ``vgt_p_jacobian_det``, differentiable in the parameters): the largest
orientation range at no less workspace area and no larger |det J| than a reference design
(module docstring of :func:`optimise`).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from . import cases, trajectories, workspace
from .errors import InvalidInputError, VgtError
from .model import Model
from .param_rules import PARAM_NAMES
from .parametric import ParametricModel

BOX_N = 21  #: grid points per stroke of the |det J| and condition-number search
ORIENTATION_LENGTH = 0.128  #: m, the length L that scales the orientation row of J
CASES = ("case1", "case2")
BOUNDARY_N = 60  #: samples per boundary edge of the smooth area in :func:`optimise`
DETJ_N = 5  #: grid points per stroke of the sampled |det J| constraints of :func:`optimise`
ASSEMBLY_MARGIN = 1e-3  #: m: the triangle inequalities hold by this much on the whole box


def _one_line(exc: BaseException) -> str:
    text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    return f"{type(exc).__name__}: {' '.join(text.split())}"


def design_metrics(model: Model, b: float, d: float, *, box_n: int = BOX_N,
                   force: bool = True) -> dict:
    """The metrics of the design (b, d) [m] (module docstring) as a JSON dict: ``b``, ``d``
    [m], ``theta_min_deg``, ``theta_max_deg``, ``theta_range_deg``, ``area_mm2``,
    ``max_abs_det_j``, ``min_abs_det_j`` [1/m], ``max_cond_scaled`` [-], ``fully_assembled``,
    ``inside`` ({case: bool}), ``case1_max_force_N``, ``case1_max_error_mm``, ``wall_s`` and
    ``errors`` ({metric: one line}); a metric that failed is None. ``force=False`` skips the
    closed loop of case 1."""
    t0 = time.perf_counter()
    row: dict = {"b": float(b), "d": float(d), "theta_min_deg": None, "theta_max_deg": None,
                 "theta_range_deg": None, "area_mm2": None, "max_abs_det_j": None,
                 "min_abs_det_j": None, "max_cond_scaled": None, "fully_assembled": None,
                 "inside": {}, "case1_max_force_N": None, "case1_max_error_mm": None,
                 "errors": {}}
    err = row["errors"]
    try:
        pm = model.with_params(b=b, d=d)
    except InvalidInputError as exc:
        err["design"] = _one_line(exc)
        row["wall_s"] = time.perf_counter() - t0
        return row
    try:
        rng = workspace.orientation_range(pm)
        row["theta_min_deg"] = float(np.degrees(rng.theta_min))
        row["theta_max_deg"] = float(np.degrees(rng.theta_max))
        row["theta_range_deg"] = row["theta_max_deg"] - row["theta_min_deg"]
    except VgtError as exc:
        err["theta_range_deg"] = _one_line(exc)
    q = pm.params.stroke_grid(box_n)
    full = bool(pm.assembles(q).all())
    row["fully_assembled"] = full
    if full:
        row["area_mm2"] = workspace.area_mm2(pm)
        det = np.abs(pm.jacobian_det(q))
        row["max_abs_det_j"], row["min_abs_det_j"] = float(det.max()), float(det.min())
        scaled = pm.jacobian(q) * np.array([1.0, 1.0, ORIENTATION_LENGTH])[None, :, None]
        row["max_cond_scaled"] = float(np.linalg.cond(scaled).max())
    else:
        share = 100 * (1 - pm.assembles(q).mean())
        why = (f"the stroke box does not assemble everywhere ({share:.1f}% of a {box_n}^3 "
               "grid does not): a parallel singularity lies inside it")
        err["area_mm2"] = why + " (no R1-R6 boundary)"
        for key in ("max_abs_det_j", "min_abs_det_j", "max_cond_scaled"):
            err[key] = why + " (|det J| unbounded)"
    for case in CASES:
        task = trajectories.CASES[case](1e-2)
        try:
            row["inside"][case] = bool(workspace.contains(pm, task.p, tol=1e-9).all())
        except workspace.BoundaryStructureError as exc:
            row["inside"][case] = None
            err[f"inside_{case}"] = _one_line(exc)
    if force and not row["inside"].get("case1"):
        err["case1_max_force_N"] = "case 1's path is not inside the design's workspace (R1-R6)"
    elif force:
        try:
            run = cases.run_case(pm, "case1", "fixed")
            row["case1_max_force_N"] = run.metrics["max_force_N"]
            row["case1_max_error_mm"] = run.metrics["max_error_mm"]
        except (VgtError, KeyError) as exc:  # KeyError: a function outside the family
            err["case1_max_force_N"] = _one_line(exc)
    row["wall_s"] = time.perf_counter() - t0
    return row


def _param_vector(model: Model, b: ca.SX, d: ca.SX) -> ca.SX:
    """The 30 parameters of ``model`` (a Model or ParametricModel) with b, d symbolic."""
    base = model.with_params().p
    values = [b if n == "b" else d if n == "d" else float(base[i])
              for i, n in enumerate(PARAM_NAMES)]
    return ca.vertcat(*values)


def optimise(model: Model, *, span: float = 0.15, ref: tuple[float, float] | None = None
             ) -> dict:
    """The largest orientation range at no less area and no larger |det J| than ``ref``.

    Decision variables ``x = (b, d, q_hi, q_lo)``: the design and two stroke vectors. The
    orientation range ``max_box theta - min_box theta`` is not smooth in (b, d) as written (a
    max over the box), but lifted it is: maximising ``theta(q_hi; b, d) - theta(q_lo; b, d)``
    over (b, d, q_hi, q_lo) with ``s_min <= q_hi, q_lo <= s_max`` has the same optimum as
    maximising the range over (b, d), and every term is smooth (``vgt_p_fk``). IPOPT:

    * maximise ``theta(q_hi) - theta(q_lo)`` [rad], ``theta`` = ``vgt_p_fk(q, p(b, d))[2]``;
    * ``area(b, d) >= area(ref)``: the shoelace area of the reachable boundary R1-R6 sampled at
      :data:`BOUNDARY_N` strokes per box edge (the edges are fixed in stroke space, only their
      image under ``vgt_p_fk`` moves with the design, so the area is smooth in (b, d); the
      reference's area is sampled alike, so the discretisation error cancels to first order);
    * ``|det J(q_k; b, d)| <= max |det J|`` of ``ref`` at the :data:`DETJ_N`^3 grid points q_k
      of the stroke box (``vgt_p_jacobian_det``): no nearer a parallel singularity than the
      reference, sampled;
    * the whole stroke box assembles with :data:`ASSEMBLY_MARGIN` (the four triangle
      inequalities at the box's extremes, linear in b, d), so the R1-R6 boundary holds;
    * ``(1 - span) ref <= (b, d) <= (1 + span) ref``: the design box of the study.

    Started from ``ref`` and its orientation extremes. Returns the optimum, IPOPT's status and
    iterations, which constraints are active, the wall time, and the optimum checked with the
    non-smooth metrics (:func:`design_metrics`, the case-1 run included). ``ref``: (b, d) [m],
    default ``model``'s.
    """
    t0 = time.perf_counter()
    b0, d0 = (model.params.b, model.params.d) if ref is None else ref
    pm0 = model.with_params(b=b0, d=d0)
    par = pm0.params
    base = model.base if isinstance(model, ParametricModel) else model  # the SX family
    fk = base.casadi("vgt_p_fk")
    det_f = base.casadi("vgt_p_jacobian_det")
    x = ca.SX.sym("x", 8)
    b, d, q_hi, q_lo = x[0], x[1], x[2:5], x[5:8]
    p = _param_vector(model, b, d)
    objective = fk(q_hi, p)[2] - fk(q_lo, p)[2]

    edges = workspace.boundary_strokes(pm0, BOUNDARY_N)
    qb = np.concatenate([e[:-1] for e in edges.values()])  # closed, counter-clockwise
    xy = fk.map(len(qb))(qb.T, ca.repmat(p, 1, len(qb)))[:2, :]
    xs, ys = xy[0, :], xy[1, :]
    area = 0.5 * ca.sum2(xs * ca.horzcat(ys[1:], ys[0]) - ca.horzcat(xs[1:], xs[0]) * ys)
    area_ref = float(ca.Function("area", [x], [area])(np.r_[b0, d0, np.zeros(6)]))
    qs = par.stroke_grid(DETJ_N)
    det = ca.vec(det_f.map(len(qs))(qs.T, ca.repmat(p, 1, len(qs))))
    det_ref = float(np.abs(pm0.jacobian_det(par.stroke_grid(BOX_N))).max())
    lo, hi = par.s_min, par.s_max
    # |s3 - s2| < 2b < s2 + s3 and |s3 - s1| < 2d < s1 + s3 on the whole box.
    assembly = ca.vertcat(2 * b - max(hi[2] - lo[1], hi[1] - lo[2]), lo[1] + lo[2] - 2 * b,
                          2 * d - max(hi[2] - lo[0], hi[0] - lo[2]), lo[0] + lo[2] - 2 * d)
    g = ca.vertcat(area, det, assembly)
    lbg = np.r_[area_ref, -det_ref * np.ones(len(qs)), ASSEMBLY_MARGIN * np.ones(4)]
    ubg = np.r_[np.inf, det_ref * np.ones(len(qs)), np.inf * np.ones(4)]
    lbx = np.r_[(1 - span) * b0, (1 - span) * d0, lo, lo]
    ubx = np.r_[(1 + span) * b0, (1 + span) * d0, hi, hi]
    solver = ca.nlpsol("vgt_design", "ipopt", {"x": x, "f": -objective, "g": g},
                       {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                        "ipopt.tol": 1e-10, "ipopt.bound_relax_factor": 0.0,
                        "ipopt.honor_original_bounds": "yes"})
    rng0 = workspace.orientation_range(pm0)
    sol = solver(x0=np.r_[b0, d0, rng0.q_max, rng0.q_min], lbx=lbx, ubx=ubx, lbg=lbg,
                 ubg=ubg)
    stats = solver.stats()
    xo = np.asarray(sol["x"], float).ravel()
    go = np.asarray(sol["g"], float).ravel()
    tol = 1e-7
    active = []
    if go[0] <= area_ref * (1 + tol):
        active.append("area")
    if np.abs(go[1:1 + len(qs)]).max() >= det_ref * (1 - tol):
        active.append("|det J|")
    if (go[-4:] <= ASSEMBLY_MARGIN + tol).any():
        active.append("assembly")
    for i, name in enumerate(("b", "d")):
        if xo[i] <= lbx[i] * (1 + tol):
            active.append(f"{name} >= {lbx[i]:.6g}")
        if xo[i] >= ubx[i] * (1 - tol):
            active.append(f"{name} <= {ubx[i]:.6g}")
    wall = time.perf_counter() - t0
    check = design_metrics(model, xo[0], xo[1])
    return {
        "b": float(xo[0]), "d": float(xo[1]), "ref_b": float(b0), "ref_d": float(d0),
        "span": span, "q_theta_max": xo[2:5].tolist(), "q_theta_min": xo[5:8].tolist(),
        "theta_range_deg": float(np.degrees(-float(sol["f"]))),
        "area_mm2_sampled": float(go[0] * 1e6), "area_ref_mm2_sampled": area_ref * 1e6,
        "max_abs_det_j_sampled": float(np.abs(go[1:1 + len(qs)]).max()),
        "det_ref": det_ref, "status": stats["return_status"],
        "success": bool(stats["success"]), "iterations": int(stats["iter_count"]),
        "active": active, "wall_s": wall, "check": check,
        "settings": {"boundary_n": BOUNDARY_N, "detj_n": DETJ_N,
                     "assembly_margin_m": ASSEMBLY_MARGIN},
    }


__all__ = ("BOX_N", "ORIENTATION_LENGTH", "design_metrics", "optimise")
