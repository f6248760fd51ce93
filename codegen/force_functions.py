"""The one-point functions of the whole-trajectory redundancy resolution by criteria (issue 11).

The resolution of ``vgt_sym.redundancy.criteria`` chooses a C2 spline theta(t) of the plate
orientation along a task path p(t); at each sample it needs the motion that theta(t) gives and
the actuator force of that motion along the desired path (paper Eq. 18 solved for F). With the
pose ``z = (x, y, theta)``, its rates ``zd = (pd, theta_d)``, ``zdd = (pdd, theta_dd)`` and the
derivation's inverse kinematics ``q(z)``::

    qd  = (dq/dz) zd,   qdd = (dq/dz) zdd + zd^T (d2q/dz2) zd
    F   = M(q) qdd + C(q, qd)                       (Eq. 18; C includes the friction c qd)

(the same implicit form as ``vgt_red_rates``, with theta's rates given instead of derived from
Eq. 19's optimality condition). Generated here, the derivatives by CasADi's AD of the same
expressions, the stroke box and every parameter baked in:

* ``vgt_red_motion``: q, qd, qdd and F of one sample (the resolved trajectory, its force);
* ``vgt_red_force_jac``: F and its Jacobian in ``u = (theta, theta_d, theta_dd)``, from which
  the runtime assembles the gradient of ``|F|^2`` and its Gauss-Newton Hessian (the exact
  Hessian, second derivatives of M and C through the inverse kinematics, doubled the C file's
  compile time for a convergence IPOPT does not need here);
* ``vgt_red_det``: ``det J(q(theta, p))`` (Eq. 14; J = d(x, y, theta)/dq, which grows without
  bound at a parallel singularity) and its first and second derivatives in theta.

emit.py adds a C map over ``map_chunk`` samples of each (all their inputs are vectors).
"""

from __future__ import annotations

import casadi as ca

from .build import OPTS, FunctionSpec

_U = "(theta [rad], theta_dot [rad/s], theta_ddot [rad/s^2]) of the plate orientation"
_P = "task point (x, y) of the tool point O2 [m]"
_PD = "task velocity (xdot, ydot) [m/s]"
_PDD = "task acceleration (xddot, yddot) [m/s^2]"


def force_specs(pose: ca.SX, ik: ca.SX, mc: ca.Function, det_j: ca.Function) -> list[FunctionSpec]:
    """The functions of this module from the derivation's inverse kinematics ``ik`` (SX in
    ``pose``), ``mc(q, qd) -> (M, C)`` of Eq. 18 and ``det_j(q) -> det J`` of Eq. 14."""
    ik_fn = ca.Function("vgt_ik", [pose], [ik], OPTS)
    u = ca.SX.sym("u", 3)
    p = ca.SX.sym("p", 2)
    pd = ca.SX.sym("pd", 2)
    pdd = ca.SX.sym("pdd", 2)
    z = ca.vertcat(p, u[0])
    zd = ca.vertcat(pd, u[1])
    zdd = ca.vertcat(pdd, u[2])
    q = ik_fn(z)
    jq = ca.jacobian(q, z)
    v = ca.SX.sym("v", 3)
    q2 = ca.substitute(ca.jtimes(ca.jtimes(q, z, v), z, v), v, zd)  # zd^T q_zz zd
    qd = ca.mtimes(jq, zd)
    qdd = ca.mtimes(jq, zdd) + q2
    mass, bias = mc(q, qd)
    force = ca.mtimes(mass, qdd) + bias  # Eq. 18
    th = ca.SX.sym("theta")
    det = ca.substitute(det_j(q), u[0], th)
    ddet = ca.jacobian(det, th)

    def fn(name, ins, outs, doc, in_docs, out_docs):
        f = ca.Function(name, list(ins.values()), list(outs.values()), list(ins), list(outs),
                        OPTS)
        return FunctionSpec(f, doc, dict(zip(ins, in_docs)), dict(zip(outs, out_docs)))

    ins = {"u": u, "p": p, "pd": pd, "pdd": pdd}
    in_docs = [_U, _P, _PD, _PDD]
    return [
        fn("vgt_red_motion", ins, {"q": q, "qd": qd, "qdd": qdd, "F": force},
           "strokes, their rates and the inverse-dynamics force F = M qdd + C (Eq. 18) of the "
           "motion given by the task point's and the orientation's rates",
           in_docs, ["actuator lengths (s1, s2, s3) [m]", "actuator rates [m/s]",
                     "actuator accelerations [m/s^2]", "actuator forces F [N]"]),
        fn("vgt_red_force_jac", ins, {"F": force, "dF_du": ca.jacobian(force, u)},
           "the force F of the motion (vgt_red_motion) and its Jacobian in (theta, theta_d, "
           "theta_dd): the gradient 2 dF/du^T F of |F|^2 and its Gauss-Newton Hessian "
           "2 dF/du^T dF/du", in_docs, ["actuator forces F [N]", "dF/du (3x3)"]),
        fn("vgt_red_det", {"theta": th, "p": p},
           {"det": det, "ddet": ddet, "d2det": ca.jacobian(ddet, th)},
           "det J(q(theta, p)) of Eq. 14 (J = d(x, y, theta)/dq) and its first and second "
           "derivatives in theta", ["plate orientation theta [rad]", _P],
           ["det J [rad/m]", "d det J/dtheta [rad/(m rad)]", "d2 det J/dtheta2"]),
    ]
