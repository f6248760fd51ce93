"""Compose the staged SymPy derivation into CasADi functions with the geometry baked in.

Parameters are baked in as numbers (not an input vector): CasADi folds them into the
instruction list, which makes the compiled M and C shorter, and ties every generated file to one
geometry file by its hash. The same composition (:func:`compose`) with the parameters left as
an input vector gives the parametric family ``vgt_p_*`` (codegen/parametric.py), which a design
study binds at run time (``model.with_params``) instead of regenerating.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import sympy as sp

from . import derive as D
from . import ga_functions
from .geometry import BODY_IDS, BODY_KEYS, Geometry
from .to_casadi import SympyToCasadi


@dataclass(frozen=True)
class FunctionSpec:
    """One generated function: its CasADi object and a line describing each input and output."""

    function: ca.Function
    doc: str
    inputs: dict[str, str]
    outputs: dict[str, str]


@dataclass
class Derivation:
    """The SymPy derivation, computed once (the expensive part of ``make codegen``)."""

    passive: dict[sp.Symbol, sp.Expr]
    closure: sp.Matrix
    rates: sp.Matrix
    acc_bias: sp.Matrix
    pose: sp.Matrix
    jacobian: sp.Matrix
    ik: sp.Matrix
    ik_mode: sp.Matrix
    loop: sp.Matrix
    dyn: D.Dynamics


def derive_all() -> Derivation:
    return Derivation(
        passive=D.passive_closed_form(),
        closure=D.closure_cosines(),
        rates=D.passive_rates(),
        acc_bias=D.passive_acc_bias(),
        pose=D.tool_pose(),
        jacobian=D.task_jacobian(),
        ik=D.inverse_kinematics(),
        ik_mode=D.inverse_kinematics_mode(),
        loop=D.loop_closure(),
        dyn=D.dynamics(),
    )


OPTS = {"cse": True}


# The order of vgt_params' output (MANIFEST_SCHEMA.md): the loader compares it with "params".
PARAM_NAMES = ("b", "d", "s1_min", "s2_min", "s3_min", "s1_max", "s2_max", "s3_max", "c",
               *(f"{k}{bid}" for bid in BODY_IDS for k in BODY_KEYS))


def param_vector(geo: Geometry) -> list[float]:
    """Every parameter of ``geo`` in the order of :data:`PARAM_NAMES`."""
    values = [geo.b, geo.d, *geo.s_min, *geo.s_max, geo.c]
    values += [geo.bodies[bid][k] for bid in BODY_IDS for k in BODY_KEYS]
    return values


def params_function(geo: Geometry) -> FunctionSpec:
    """``vgt_params``: the parameters baked into the generated code, as one constant vector, so
    that a reader can check the manifest's "params" against the compiled numbers."""
    values = param_vector(geo)
    f = ca.Function("vgt_params", [], [ca.SX(ca.DM(values))], [], ["params"], OPTS)
    return FunctionSpec(
        f, "the geometry and mass parameters baked into this code (section 2.1, Appendix 2)",
        {}, {"params": f"({', '.join(PARAM_NAMES)}) [m, kg, kg m^2, N s/m]"})


def build_functions(der: Derivation, geo: Geometry) -> list[FunctionSpec]:
    """All generated functions, in a fixed order (the order of the C file and the manifest)."""
    values = D.parameter_values(geo)
    q = ca.SX.sym("q", 3)
    qd = ca.SX.sym("qd", 3)
    force = ca.SX.sym("F", 3)
    pose_in = ca.SX.sym("pose", 3)
    phi_in = ca.SX.sym("phi", 4)

    ex = compose(der, values, q, qd, force, pose_in, phi_in)
    phi_vec, cosines, pose, ik, ik_mode = ex["phi"], ex["cosines"], ex["pose"], ex["ik"], \
        ex["ik_mode"]
    loop_res, jphi, phib, jac = ex["loop"], ex["jphi"], ex["phib"], ex["jac"]
    mass, bias, qdd, ke = ex["mass"], ex["bias"], ex["qdd"], ex["ke"]

    steps = closed_loop_steps(ca.Function("mc", [q, qd], [mass, bias]))
    from .force_functions import force_specs  # here: it imports FunctionSpec (issue 11)
    from .parametric import parametric_specs  # here: it imports FunctionSpec (issue 10)
    from .parametric_closed_loop import parametric_closed_loop_specs  # here: the same
    from .redundancy_functions import redundancy_specs  # here: it imports FunctionSpec
    from .user_functions import user_specs  # here: it imports FunctionSpec (issue 9)

    q_doc = "actuator lengths (s1, s2, s3) [m]"
    qd_doc = "actuator rates (sdot1, sdot2, sdot3) [m/s]"

    def fn(name, ins, outs, doc, in_docs, out_docs):
        f = ca.Function(name, list(ins.values()), list(outs.values()),
                        list(ins), list(outs), OPTS)
        return FunctionSpec(f, doc, dict(zip(ins, in_docs)), dict(zip(outs, out_docs)))

    return [
        fn("vgt_passive", {"q": q}, {"phi": phi_vec},
           "passive angles (alpha, beta, gamma, theta), Eqs. 1-4, conventions.md's assembly mode",
           [q_doc], ["(alpha, beta, gamma, theta) [rad]"]),
        fn("vgt_closure", {"q": q}, {"cosines": cosines},
           "cos(beta) and cos(alpha - beta); the mechanism assembles where both are in (-1, 1)",
           [q_doc], ["(cos beta, cos(alpha - beta)) [-]"]),
        fn("vgt_fk", {"q": q}, {"pose": pose},
           "forward kinematics, Eqs. 5-6: tool point O2 and plate angle",
           [q_doc], ["(x, y, theta) [m, m, rad]"]),
        fn("vgt_ik", {"pose": pose_in}, {"q": ik},
           "inverse kinematics: strokes from the pose",
           ["(x, y, theta) [m, m, rad]"], [q_doc]),
        fn("vgt_ik_mode", {"pose": pose_in}, {"signs": ik_mode},
           "assembly-mode signs of a pose: (B11_y, (B11 - A0) x (A11 - A0)), both > 0 in mode",
           ["(x, y, theta) [m, m, rad]"], ["(B11_y [m], cross [m^2])"]),
        *redundancy_specs(pose_in, ik, ik_mode, values),  # Eq. 19 and its resolution
        *force_specs(pose_in, ik, ca.Function("mc", [q, qd], [mass, bias]),
                     ca.Function("det_j", [q], [ca.det(jac)])),  # resolution by criteria
        fn("vgt_loop_residual", {"q": q, "phi": phi_in}, {"residual": loop_res},
           "loop-closure residuals, Eqs. 1-4 (zero on the mechanism)",
           [q_doc, "(alpha, beta, gamma, theta) [rad]"], ["residuals of Eqs. 1-4 [m]"]),
        fn("vgt_passive_rates", {"q": q}, {"Jphi": jphi},
           "d(alpha, beta, gamma, theta)/dq, the paper's Appendix 1 (4x3)",
           [q_doc], ["4x3 [rad/m]"]),
        fn("vgt_passive_acc_bias", {"q": q, "qd": qd}, {"phib": phib},
           "passive angular accelerations at qddot = 0",
           [q_doc, qd_doc], ["(4,) [rad/s^2]"]),
        fn("vgt_jacobian", {"q": q}, {"J": jac},
           "task Jacobian d(x, y, theta)/dq, Eq. 13 (3x3)",
           [q_doc], ["3x3 [-, -, rad/m]"]),
        fn("vgt_jacobian_det", {"q": q}, {"detJ": ca.det(jac)},
           "determinant of the task Jacobian, Eq. 14",
           [q_doc], ["det J [rad/m]"]),
        fn("vgt_mass_matrix", {"q": q}, {"M": mass},
           "inertia matrix M(q) of Eq. 18 by virtual work over bodies 2-8",
           [q_doc], ["3x3 [kg]"]),
        fn("vgt_bias", {"q": q, "qd": qd}, {"C": bias},
           "C(q, qdot) of Eq. 18: velocity-product forces plus viscous friction c qdot",
           [q_doc, qd_doc], ["(3,) [N]"]),
        fn("vgt_mc", {"q": q, "qd": qd}, {"M": mass, "C": bias},
           "M(q) and C(q, qdot) in one call (the control-loop hot path)",
           [q_doc, qd_doc], ["3x3 [kg]", "(3,) [N]"]),
        fn("vgt_forward_dynamics", {"q": q, "qd": qd, "F": force}, {"qdd": qdd},
           "qddot = M^-1 (F - C), Eq. 18 solved for the accelerations (F includes F_d)",
           [q_doc, qd_doc, "actuator forces [N]"], ["(3,) [m/s^2]"]),
        *user_specs(q, qd, force, jac, mass, bias, qdd),  # inverse dynamics, Jdot qd, d qdd
        fn("vgt_kinetic_energy", {"q": q, "qd": qd}, {"T": ke},
           "kinetic energy 0.5 qdot^T M qdot",
           [q_doc, qd_doc], ["[J]"]),
        *steps,
        params_function(geo),
        *ga_functions.build(ca.Function("fk", [q], [pose]),
                            ca.Function("mc", [q, qd], [mass, bias]), steps),
        *parametric_specs(der),  # vgt_p_*: the same derivation, parameters as an input
        *parametric_closed_loop_specs(der),  # vgt_p_cfc_step_*: controller and plant models
    ]


def compose(der: Derivation, values: dict, q: ca.SX, qd: ca.SX, force: ca.SX, pose_in: ca.SX,
            phi_in: ca.SX) -> dict[str, ca.SX]:
    """The staged derivation as CasADi expressions of the inputs, with each parameter symbol
    replaced by ``values[symbol]``: numbers (the baked functions) or entries of the parameter
    vector ``p`` (the parametric family, codegen/parametric.py). One composition for both, so
    the two are the same derivation."""
    def env() -> SympyToCasadi:
        base: dict = dict(values)
        base.update({D.Q[i]: q[i] for i in range(3)})
        base.update({D.QD[i]: qd[i] for i in range(3)})
        base.update({D.X: pose_in[0], D.Y: pose_in[1], D.TH: pose_in[2]})
        return SympyToCasadi(base)

    conv = env()
    # Stage 1: passive angles, in dependency order (beta, alpha first; gamma, theta use them).
    phi = {}
    for sym in (D.beta, D.alpha, D.gamma, D.theta):
        phi[sym] = conv(der.passive[sym])
        conv.bind(sym, phi[sym])
    phi_vec = ca.vertcat(*[phi[s] for s in D.PHI])
    # Stage 2: passive rates and their placeholders.
    jphi = conv.matrix(der.rates)
    for i in range(4):
        for j in range(3):
            conv.bind(D.JPHI[i, j], jphi[i, j])
    phid = ca.mtimes(jphi, qd)
    for k in range(4):
        conv.bind(D.PHID[k], phid[k])
    # Stage 3: passive accelerations at qddot = 0.
    phib = conv.matrix(der.acc_bias)
    for k in range(4):
        conv.bind(D.PHIB[k], phib[k])
    # Stages 4-5.
    pose = conv.matrix(der.pose)
    jac = conv.matrix(der.jacobian)
    mass = conv.matrix(der.dyn.mass_matrix)
    bias = conv.matrix(der.dyn.bias)
    ke = conv(der.dyn.kinetic_energy)
    cosines = conv.matrix(der.closure)
    qdd = ca.solve(mass, force - bias)

    # Loop residuals and IK take their own inputs (phi given, pose given).
    conv_res = env()
    for k, sym in enumerate(D.PHI):
        conv_res.bind(sym, phi_in[k])
    loop_res = conv_res.matrix(der.loop)
    ik = conv_res.matrix(der.ik)
    ik_mode = conv_res.matrix(der.ik_mode)

    return {"phi": phi_vec, "cosines": cosines, "pose": pose, "ik": ik, "ik_mode": ik_mode,
            "loop": loop_res, "jphi": jphi, "phib": phib, "jac": jac, "mass": mass,
            "bias": bias, "qdd": qdd, "ke": ke}


INTEGRATORS = ("euler", "semi_implicit", "rk4")


def closed_loop_steps(mc: ca.Function) -> list[FunctionSpec]:
    """One step of computed force control (Eqs. 20-21) and the plant M qdd + C = F + F_d
    (docs/conventions.md; Eq. 24), for each integrator. The force is held over the step
    (zero-order hold).

    Explicit Euler (the paper's "Euler"): q+ = q + dt qd, qd+ = qd + dt qdd.
    Semi-implicit Euler: qd+ = qd + dt qdd, q+ = q + dt qd+.  RK4: classical, F held.
    """
    x = ca.SX.sym("x", 6)
    ref = ca.SX.sym("ref", 9)
    kp = ca.SX.sym("Kp", 3, 3)
    kv = ca.SX.sym("Kv", 3, 3)
    fd = ca.SX.sym("Fd", 3)
    dt = ca.SX.sym("dt")
    q, qd = x[:3], x[3:]
    q_d, qd_d, qdd_d = ref[:3], ref[3:6], ref[6:]
    mass, bias = mc(q, qd)
    qdd_ref = qdd_d + ca.mtimes(kp, q_d - q) + ca.mtimes(kv, qd_d - qd)  # Eq. 21
    force = ca.mtimes(mass, qdd_ref) + bias  # Eq. 20

    qdd = ca.solve(mass, force + fd - bias)  # Eq. 24
    nxt = {
        "euler": ca.vertcat(q + dt * qd, qd + dt * qdd),
        "semi_implicit": ca.vertcat(q + dt * (qd + dt * qdd), qd + dt * qdd),
    }

    # RK4 integrates the continuous-time closed loop: the control law is evaluated at every
    # stage, against the reference at the stage time (quintic Hermite between the samples k and
    # k+1, exact to O(dt^4) in acceleration), so the only error left is RK4's own.
    ref_next = ca.SX.sym("ref_next", 9)
    w = hermite_midpoint_weights()
    ends = [ref[:3], dt * ref[3:6], dt**2 * ref[6:], ref_next[:3], dt * ref_next[3:6],
            dt**2 * ref_next[6:]]
    mid = [sum(float(w[r, c]) * ends[c] for c in range(6)) for r in range(3)]
    ref_mid = ca.vertcat(mid[0], mid[1] / dt, mid[2] / dt**2)

    def closed_loop(xs, r):
        m_s, c_s = mc(xs[:3], xs[3:])
        acc = r[6:] + ca.mtimes(kp, r[:3] - xs[:3]) + ca.mtimes(kv, r[3:6] - xs[3:])
        return ca.vertcat(xs[3:], acc + ca.solve(m_s, fd))  # M qdd + C = M acc + C + F_d

    k1 = closed_loop(x, ref)
    k2 = closed_loop(x + dt / 2 * k1, ref_mid)
    k3 = closed_loop(x + dt / 2 * k2, ref_mid)
    k4 = closed_loop(x + dt * k3, ref_next)
    nxt["rk4"] = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    docs = {"x": "state (q, qdot) [m, m/s]",
            "ref": "reference (q_d, qdot_d, qddot_d) at t_k [m, m/s, m/s^2]",
            "ref_next": "reference at t_k + dt (RK4 only) [m, m/s, m/s^2]",
            "Kp": "position gain matrix Kp [1/s^2]", "Kv": "velocity gain matrix Kv [1/s]",
            "Fd": "disturbance force F_d added to F, held over the step [N]",
            "dt": "time step [s]"}
    specs = []
    for name in INTEGRATORS:
        ins = {"x": x, "ref": ref, **({"ref_next": ref_next} if name == "rk4" else {}),
               "Kp": kp, "Kv": kv, "Fd": fd, "dt": dt}
        f = ca.Function(f"vgt_cfc_step_{name}", list(ins.values()), [nxt[name], force],
                        list(ins), ["x_next", "F"], OPTS)
        held = "the force of t_k held over the step" if name != "rk4" else (
            "the continuous closed loop (force re-evaluated at each stage)")
        specs.append(FunctionSpec(
            f, f"one step of computed force control and the plant, {name} integrator, {held} "
            "(Eqs. 20-21, 24)",
            {k: docs[k] for k in ins},
            {"x_next": "state after dt [m, m/s]", "F": "actuator forces of Eq. 20 at t_k [N]"}))
    return specs


def hermite_midpoint_weights() -> sp.Matrix:
    """Weights (3x6) of the quintic Hermite interpolant at the middle of a step: from
    (p0, h v0, h^2 a0, p1, h v1, h^2 a1) to (p, h p', h^2 p'') at tau = 1/2 (derived in SymPy)."""
    tau = sp.Symbol("tau")
    coeff = sp.symbols("k0:6")
    poly = sum(c * tau**i for i, c in enumerate(coeff))
    ends = sp.symbols("p0 v0 a0 p1 v1 a1")
    eqs = [poly.subs(tau, 0) - ends[0], sp.diff(poly, tau).subs(tau, 0) - ends[1],
           sp.diff(poly, tau, 2).subs(tau, 0) - ends[2], poly.subs(tau, 1) - ends[3],
           sp.diff(poly, tau).subs(tau, 1) - ends[4], sp.diff(poly, tau, 2).subs(tau, 1) - ends[5]]
    sol = sp.solve(eqs, coeff, dict=True)[0]
    p = poly.xreplace(sol)
    rows = [p, sp.diff(p, tau), sp.diff(p, tau, 2)]
    half = sp.Rational(1, 2)
    return sp.Matrix(3, 6, lambda r, c: sp.diff(rows[r], ends[c]).subs(tau, half))
