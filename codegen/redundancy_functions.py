"""The one-point functions of the redundancy resolution (paper section 2.3.1, Eq. 19).

The task fixes the tool point ``p = (x, y)``; the plate orientation ``theta`` is free. The
decision variable of a point is theta: the inverse kinematics ``q(theta, p)`` (the derivation's
``vgt_ik``) maps the pose to the strokes, so only the stroke limits and the assembly mode
(``vgt_ik_mode``) constrain it. Everything the runtime (``vgt_sym.redundancy``) evaluates per
point is generated here, with the stroke box of the geometry baked in (and, with the stroke box
and geometry as the input ``params``, as the parametric family ``vgt_p_joint_limit_cost``,
``vgt_p_red_*``: codegen/parametric_redundancy.py, the same :func:`one_point_specs`):

* ``vgt_joint_limit_cost``: Eq. 19 itself, ``Phi(q)``; the one definition of the cost;
* ``vgt_red_grid``: the cost on a grid of poses (inf where infeasible) and the signed distance
  into the feasible set;
* ``vgt_red_f``, ``vgt_red_g``, ``vgt_red_gf``, ``vgt_red_jg``, ``vgt_red_h``: the NLP's cost,
  stroke constraints, their derivatives and the Hessian of the Lagrangian (IPOPT's exact
  derivatives);
* ``vgt_red_eval``: what the KKT verification needs;
* ``vgt_red_newton``: Newton's polish on a point's optimality condition;
* ``vgt_red_rates``: qdot, qddot by implicit differentiation of that condition.

emit.py adds a C map over ``map_chunk`` points of each (all their inputs are vectors).
"""

from __future__ import annotations

import casadi as ca
import sympy as sp

from . import derive as D
from .build import OPTS, FunctionSpec

NEWTON_STEPS = 3  # Newton iterations of vgt_red_newton (quadratic convergence from IPOPT's tol)

_THETA = "plate orientation theta [rad]"
_P = "task point (x, y) of the tool point O2 [m]"
_Q = "actuator lengths (s1, s2, s3) [m]"
_W = ("which condition: (1, 0, 0, 0) dPhi/dtheta = 0 (no stroke at a limit), e_(i+1) "
      "s_i = target (stroke i at a limit) [-]")


def joint_limit_cost(q: ca.SX, s_min, s_max) -> ca.SX:
    """Eq. 19: ``Phi(q) = (1/n) sum_i ((q_i - q_i*) / (q_iM - q_im))^2``, ``q* = (q_iM + q_im)/2``
    (mid-stroke), n = 3; ``s_min``/``s_max`` are the stroke limits q_im, q_iM [m]: numbers (the
    baked functions: CasADi folds them in) or SX entries of the parameter vector (the
    parametric family, codegen/parametric_redundancy.py)."""
    n = 3
    if isinstance(s_min, ca.SX):
        mid = (s_min + s_max) / 2
        scale = 1.0 / (s_max - s_min)
    else:
        mid = ca.DM([(lo + hi) / 2 for lo, hi in zip(s_min, s_max)])
        scale = ca.DM([1.0 / (hi - lo) for lo, hi in zip(s_min, s_max)])
    return ca.sumsqr((q - mid) * scale) / n


def redundancy_specs(pose: ca.SX, ik: ca.SX, ik_mode: ca.SX,
                     values: dict[sp.Symbol, float]) -> list[FunctionSpec]:
    """The resolution's generated functions, from the derivation's inverse kinematics ``ik``
    and assembly-mode signs ``ik_mode`` (SX in ``pose``) and the stroke limits in ``values``."""
    s_min = [float(values[D.S_MIN[i]]) for i in range(3)]
    s_max = [float(values[D.S_MAX[i]]) for i in range(3)]
    return one_point_specs(pose, ik, ik_mode, s_min, s_max)


def one_point_specs(pose: ca.SX, ik: ca.SX, ik_mode: ca.SX, s_min, s_max, *,
                    prefix: str = "vgt_", p_in: ca.SX | None = None,
                    p_doc: str = "") -> list[FunctionSpec]:
    """The functions of the module docstring, named ``<prefix>joint_limit_cost``,
    ``<prefix>red_*``. Baked (``p_in`` None): ``s_min``, ``s_max`` are numbers. Parametric
    (codegen/parametric_redundancy.py): ``ik``, ``ik_mode`` and ``s_min``, ``s_max`` are SX in
    the parameter vector ``p_in``, which becomes every function's last input (``p_doc``)."""
    extra = [] if p_in is None else [p_in]
    # vgt_ik and vgt_ik_mode as built in build.py (with CSE), called on the pose (p, theta).
    ik_fn = ca.Function("vgt_ik", [pose, *extra], [ik], OPTS)
    mode_fn = ca.Function("vgt_ik_mode", [pose, *extra], [ik_mode], OPTS)
    th = ca.SX.sym("theta")
    p = ca.SX.sym("p", 2)
    z = ca.vertcat(p, th)
    q = ik_fn(z, *extra)
    s = mode_fn(z, *extra)
    q_in = ca.SX.sym("q", 3)
    phi = joint_limit_cost(q, s_min, s_max)  # Eq. 19
    g = ca.jacobian(phi, th)
    g_th = ca.jacobian(g, th)
    dq = ca.jacobian(q, th)
    lo_b = s_min if p_in is not None else ca.DM(s_min)
    hi_b = s_max if p_in is not None else ca.DM(s_max)
    margin = ca.mmin(ca.fmin(q - lo_b, hi_b - q))

    def fn(name, ins, outs, doc, in_docs, out_docs):
        name = prefix + name[len("vgt_"):]
        if p_in is not None:  # the parameters: the last input of every function
            ins, in_docs = {**ins, "params": p_in}, [*in_docs, p_doc]
            doc = f"{doc} (the parametric family: the parameters as the input params)"
        f = ca.Function(name, list(ins.values()), list(outs.values()), list(ins), list(outs),
                        OPTS)
        return FunctionSpec(f, doc, dict(zip(ins, in_docs)), dict(zip(outs, out_docs)))

    specs = [fn("vgt_joint_limit_cost", {"q": q_in},
                {"phi": joint_limit_cost(q_in, s_min, s_max)},
                "joint-limit-avoidance cost Phi(q) of Eq. 19 (mid-stroke q*, the stroke box)",
                [_Q], ["Phi [-]"])]

    # Grid evaluation (pose as one row): the cost where feasible (else inf) and the signed
    # distance into the feasible set (< 0 outside; the other assembly mode counts as outside).
    pose_in = ca.SX.sym("pose", 3)
    feas = ca.if_else(ca.mmin(s) > 0, margin, ca.fmin(margin, -1.0))
    grid = ca.substitute(ca.vertcat(ca.if_else(feas >= 0, phi, ca.inf), feas), z, pose_in)
    specs.append(fn("vgt_red_grid", {"pose": pose_in}, {"out": grid},
                    "Eq. 19 at a pose: (Phi, or inf where infeasible; signed distance of the "
                    "nearest stroke into its limits, <= -1 in the other assembly mode)",
                    ["(x, y, theta) [m, m, rad]"], ["(Phi [-], distance [m])"]))

    # NLP pieces (one point): f, g, grad f, jac g, Hessian of the Lagrangian.
    sig = ca.SX.sym("sigma")
    lam = ca.SX.sym("lam", 3)
    hess = ca.jacobian(ca.jacobian(sig * phi + ca.dot(lam, q), th), th)
    tp = {"theta": th, "p": p}
    tp_docs = [_THETA, _P]
    specs += [
        fn("vgt_red_f", tp, {"phi": phi}, "NLP cost of one point: Phi(q(theta, p)), Eq. 19",
           tp_docs, ["Phi [-]"]),
        fn("vgt_red_g", tp, {"q": q}, "NLP constraints of one point: the strokes q(theta, p)",
           tp_docs, [_Q]),
        fn("vgt_red_gf", tp, {"phi": phi, "g": g}, "NLP cost and its gradient dPhi/dtheta",
           tp_docs, ["Phi [-]", "dPhi/dtheta [1/rad]"]),
        fn("vgt_red_jg", tp, {"q": q, "dq_dtheta": dq},
           "NLP constraints and their Jacobian dq/dtheta", tp_docs, [_Q, "dq/dtheta [m/rad]"]),
        fn("vgt_red_h", {**tp, "sigma": sig, "lam": lam}, {"hess": hess},
           "Hessian of the Lagrangian sigma Phi + lam^T q in theta",
           [*tp_docs, "cost multiplier sigma [-]", "stroke multipliers lam [1/m]"],
           ["d2L/dtheta2 [1/rad^2]"]),
    ]

    # Verification: everything the KKT check needs.
    specs.append(fn("vgt_red_eval", tp,
                    {"q": q, "mode": s, "phi": phi, "g": g, "g_theta": g_th, "dq_dtheta": dq},
                    "a point's strokes, assembly-mode signs, cost and derivatives (KKT check)",
                    tp_docs, [_Q, "(B11_y [m], cross [m^2]), both > 0 in mode", "Phi [-]",
                              "dPhi/dtheta [1/rad]", "d2Phi/dtheta2 [1/rad^2]",
                              "dq/dtheta [m/rad]"]))

    # Residual of the point's optimality condition: w = (1, 0, 0, 0) -> g = dPhi/dtheta;
    # w = e_{i+1} -> s_i - target (a stroke at its limit).
    w = ca.SX.sym("w", 4)
    target = ca.SX.sym("target")
    c = w[0] * g + ca.dot(w[1:], q) - target
    c_fun = ca.Function("c", [th, p, w, target, *extra], [c, ca.jacobian(c, th)])
    x = th
    for _ in range(NEWTON_STEPS):
        cv, cd = c_fun(x, p, w, target, *extra)
        x = x - cv / cd
    cv, _ = c_fun(x, p, w, target, *extra)
    specs.append(fn("vgt_red_newton", {**tp, "w": w, "target": target},
                    {"theta_new": x, "residual": cv},
                    f"{NEWTON_STEPS} Newton steps on the optimality condition "
                    "w0 dPhi/dtheta + w[1:] . q - target = 0",
                    [*tp_docs, _W, "the limit of the active stroke (0 for a free point) [m]"],
                    ["theta after the steps [rad]", "residual there [1/rad or m]"]))

    # Rates by implicit differentiation of c(z(t)) = 0, z = (x, y, theta):
    #   theta_dot = -(c_p pdot) / c_theta, theta_ddot = -(c_p pddot + zdot^T c_zz zdot) / c_theta
    #   qdot = (dq/dz) zdot, qddot = (dq/dz) zddot + zdot^T (d2q/dz2) zdot
    pd = ca.SX.sym("pd", 2)
    pdd = ca.SX.sym("pdd", 2)
    c = w[0] * g + ca.dot(w[1:], q)
    cz = ca.jacobian(c, z)
    thd = -ca.mtimes(cz[:, :2], pd) / cz[2]
    zd = ca.vertcat(pd, thd)
    v = ca.SX.sym("v", 3)
    c2 = ca.substitute(ca.jtimes(ca.jtimes(c, z, v), z, v), v, zd)  # zd^T c_zz zd
    thdd = -(ca.mtimes(cz[:, :2], pdd) + c2) / cz[2]
    zdd = ca.vertcat(pdd, thdd)
    jq = ca.jacobian(q, z)
    q2 = ca.substitute(ca.jtimes(ca.jtimes(q, z, v), z, v), v, zd)  # zd^T q_zz zd
    specs.append(fn("vgt_red_rates", {**tp, "pd": pd, "pdd": pdd, "w": w},
                    {"q": q, "qd": ca.mtimes(jq, zd), "qdd": ca.mtimes(jq, zdd) + q2,
                     "theta_d": thd, "theta_dd": thdd},
                    "joint rates of the resolved trajectory by implicit differentiation of "
                    "the optimality condition (paper section 2.3.1)",
                    [*tp_docs, "task velocity (xdot, ydot) [m/s]",
                     "task acceleration (xddot, yddot) [m/s^2]", _W],
                    [_Q, "actuator rates [m/s]", "actuator accelerations [m/s^2]",
                     "theta_dot [rad/s]", "theta_ddot [rad/s^2]"]))
    return specs
