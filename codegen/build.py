"""Compose the staged SymPy derivation into CasADi functions with the geometry baked in.

Parameters are baked in as numbers (not an input vector): CasADi folds them into the
instruction list, which makes the compiled M and C shorter, and ties every generated file to one
geometry file by its hash. A geometry sweep regenerates (``make codegen GEOMETRY=... OUT=...``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import sympy as sp

from . import derive as D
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


def build_functions(der: Derivation, values: dict[sp.Symbol, float]) -> list[FunctionSpec]:
    """All generated functions, in a fixed order (the order of the C file and the manifest)."""
    q = ca.SX.sym("q", 3)
    qd = ca.SX.sym("qd", 3)
    force = ca.SX.sym("F", 3)
    pose_in = ca.SX.sym("pose", 3)
    phi_in = ca.SX.sym("phi", 4)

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

    q_doc = "actuator lengths (s1, s2, s3) [m]"
    qd_doc = "actuator rates (sdot1, sdot2, sdot3) [m/s]"

    def fn(name, ins, outs, doc, in_docs, out_docs):
        f = ca.Function(name, list(ins.values()), list(outs.values()),
                        list(ins), list(outs), OPTS)
        return FunctionSpec(f, doc, dict(zip(ins, in_docs)), dict(zip(outs, out_docs)))

    return [
        fn("vgt_passive", {"q": q}, {"phi": phi_vec},
           "passive angles (alpha, beta, gamma, theta), Eqs. 1-4, MODEL.md's assembly mode",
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
        fn("vgt_kinetic_energy", {"q": q, "qd": qd}, {"T": ke},
           "kinetic energy 0.5 qdot^T M qdot",
           [q_doc, qd_doc], ["[J]"]),
    ]
