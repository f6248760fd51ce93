"""SymPy derivation of the VGT model: loop closures, passive rates, Jacobian, M(q), C(q, qdot).

Everything is symbolic in the geometry and mass parameters and is written in the passive angles
(alpha, beta, gamma, theta) rather than in nested acos/atan2 of the strokes: the expressions stay
small, and the closed-form angles enter only once, at the start of the compiled chain.

The derivation is staged; each stage is a set of SymPy expressions in the symbols of the stages
before it (the chain is composed in CasADi, so no stage is ever expanded into the next):

1. ``passive``: alpha, beta, gamma, theta from q (closed form, docs/conventions.md's assembly mode).
2. ``passive_rates``: d(phi)/dq = -Phi_phi^-1 Phi_q (implicit differentiation of Eqs. 1-4).
3. ``passive_acc_bias``: phi_ddot at qddot = 0 (second derivative of Eqs. 1-4).
4. ``pose``, ``jacobian``: the tool pose (Eqs. 5-6) and J = d(x, y, theta)/dq (Eq. 13).
5. ``mass_matrix``, ``bias``: virtual work over bodies 2-8 (Eqs. 15-18).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

from .geometry import BODY_IDS

# --- symbols -------------------------------------------------------------------------------------
s1, s2, s3 = Q = sp.symbols("s1 s2 s3", positive=True)
sd1, sd2, sd3 = QD = sp.symbols("sdot1 sdot2 sdot3", real=True)
alpha, beta, gamma, theta = PHI = sp.symbols("alpha beta gamma theta", real=True)
PHID = sp.symbols("alpha_dot beta_dot gamma_dot theta_dot", real=True)
PHIB = sp.symbols("alpha_b beta_b gamma_b theta_b", real=True)  # phi_ddot at qddot = 0
b, d = sp.symbols("b d", positive=True)
c_fric = sp.symbols("c", nonnegative=True)
MASS = {i: sp.Symbol(f"m{i}", positive=True) for i in BODY_IDS}
INERTIA = {i: sp.Symbol(f"I{i}", nonnegative=True) for i in BODY_IDS}
RHO = {i: sp.Symbol(f"rho_c{i}", nonnegative=True) for i in BODY_IDS}
X, Y, TH = sp.symbols("x y theta_p", real=True)  # an input pose (x, y, theta) for the IK
S_MIN = sp.symbols("s1_min s2_min s3_min", positive=True)  # the stroke box (Eq. 19's q_im)
S_MAX = sp.symbols("s1_max s2_max s3_max", positive=True)  # (q_iM)
JPHI = sp.Matrix(4, 3, lambda i, j: sp.Symbol(f"Jphi_{i}{j}", real=True))  # stage-2 placeholders


def e(angle: sp.Expr) -> sp.Matrix:
    """Unit vector of direction ``angle``."""
    return sp.Matrix([sp.cos(angle), sp.sin(angle)])


A0 = sp.Matrix([-b, 0])
B0 = sp.Matrix([b, 0])


def loop_closure() -> sp.Matrix:
    """Residuals of the loop closures, paper Eqs. 1-4 (zero on the mechanism)."""
    return sp.Matrix(
        [
            2 * b + s2 * sp.cos(gamma) - s3 * sp.cos(beta),
            s2 * sp.sin(gamma) - s3 * sp.sin(beta),
            s1 * sp.cos(alpha) + 2 * d * sp.cos(theta) - s3 * sp.cos(beta),
            s1 * sp.sin(alpha) + 2 * d * sp.sin(theta) - s3 * sp.sin(beta),
        ]
    )


def passive_closed_form() -> dict[sp.Symbol, sp.Expr]:
    """Passive angles from q for conventions.md's assembly mode (two triangles, law of cosines).

    beta in (0, pi): B11 above the base line. alpha - beta in (0, pi): A11 left of the diagonal.
    gamma and theta follow from the points B11 and A11 with atan2 (Eqs. 1-4 solved).
    """
    cos_beta = (s3**2 + 4 * b**2 - s2**2) / (4 * b * s3)
    cos_ab = (s1**2 + s3**2 - 4 * d**2) / (2 * s1 * s3)
    beta_q = sp.acos(cos_beta)
    alpha_q = beta_q + sp.acos(cos_ab)
    # Points in the base frame, written in the angles already found (the chain composes them).
    b11 = A0 + s3 * e(beta)
    a11 = A0 + s1 * e(alpha)
    gamma_q = sp.atan2(b11[1] - B0[1], b11[0] - B0[0])
    theta_q = sp.atan2(b11[1] - a11[1], b11[0] - a11[0])
    return {beta: beta_q, alpha: alpha_q, gamma: gamma_q, theta: theta_q}


def closure_cosines() -> sp.Matrix:
    """Cosines of beta and of (alpha - beta) from the law of cosines: the mechanism assembles
    (both triangles close, non-degenerate) exactly where both lie strictly inside (-1, 1)."""
    return sp.Matrix(
        [
            (s3**2 + 4 * b**2 - s2**2) / (4 * b * s3),
            (s1**2 + s3**2 - 4 * d**2) / (2 * s1 * s3),
        ]
    )


def tool_pose() -> sp.Matrix:
    """Tool point O2 and plate angle, paper Eqs. 5-6: (x, y, theta)."""
    return sp.Matrix(
        [
            s1 * sp.cos(alpha) + d * sp.cos(theta) - b,
            s1 * sp.sin(alpha) + d * sp.sin(theta),
            theta,
        ]
    )


def inverse_kinematics() -> sp.Matrix:
    """Strokes from the pose (x, y, theta): the pivots A11, B11 are O2 -/+ d e(theta)."""
    o2 = sp.Matrix([X, Y])
    a11 = o2 - d * e(TH)
    b11 = o2 + d * e(TH)
    return sp.Matrix(
        [
            sp.sqrt((a11 - A0).dot(a11 - A0)),
            sp.sqrt((b11 - B0).dot(b11 - B0)),
            sp.sqrt((b11 - A0).dot(b11 - A0)),
        ]
    )


def inverse_kinematics_mode() -> sp.Matrix:
    """Signs that fix the assembly mode of an IK solution: B11_y > 0 (0 < beta < pi) and the
    cross product (B11 - A0) x (A11 - A0) > 0 (0 < alpha - beta < pi)."""
    o2 = sp.Matrix([X, Y])
    u = (o2 + d * e(TH)) - A0
    w = (o2 - d * e(TH)) - A0
    return sp.Matrix([u[1], u[0] * w[1] - u[1] * w[0]])


def passive_rates() -> sp.Matrix:
    """d(alpha, beta, gamma, theta)/dq (4x3), by implicit differentiation of Eqs. 1-4 (the
    paper's Appendix 1): Phi_q + Phi_phi dphi/dq = 0."""
    phi_res = loop_closure()
    jq = phi_res.jacobian(Q)
    jp = phi_res.jacobian(PHI)
    sol = -jp.LUsolve(jq)
    return sol.applyfunc(lambda ex: sp.simplify(sp.trigsimp(ex)))


def _second_order(expr: sp.Matrix) -> sp.Matrix:
    """zd^T H zd for each entry of expr(q, phi), zd = (qdot, phidot)."""
    z = list(Q) + list(PHI)
    zd = list(QD) + list(PHID)
    out = []
    for ex in expr:
        acc = 0
        for i, zi in enumerate(z):
            dex = sp.diff(ex, zi)
            for j, zj in enumerate(z):
                acc += sp.diff(dex, zj) * zd[i] * zd[j]
        out.append(acc)
    return sp.Matrix(len(out), 1, out)


def passive_acc_bias() -> sp.Matrix:
    """phi_ddot at qddot = 0: Phi_phi phi_ddot = -zd^T H_Phi zd (second derivative of Eqs. 1-4)."""
    phi_res = loop_closure()
    jp = phi_res.jacobian(PHI)
    rhs = -_second_order(phi_res)
    return jp.LUsolve(rhs).applyfunc(sp.simplify)


def task_jacobian() -> sp.Matrix:
    """J = d(x, y, theta)/dq, paper Eq. 13, in terms of the passive rates (JPHI placeholders)."""
    pose = tool_pose()
    return pose.jacobian(Q) + pose.jacobian(PHI) * JPHI


@dataclass(frozen=True)
class Body:
    """A body's centre of mass position r(q, phi) and angle (one of the passive angles)."""

    bid: str
    r: sp.Matrix
    angle_index: int


def bodies() -> list[Body]:
    """Bodies 2-8 (docs/conventions.md): where each centre of mass sits and how the body turns."""
    ea, eg, eb, et = e(alpha), e(gamma), e(beta), e(theta)
    return [
        Body("2", A0 + RHO["2"] * ea, 0),
        Body("3", A0 + (s1 - RHO["3"]) * ea, 0),
        Body("4", B0 + RHO["4"] * eg, 2),
        Body("5", B0 + (s2 - RHO["5"]) * eg, 2),
        Body("6", A0 + RHO["6"] * eb, 1),
        Body("7", A0 + (s3 - RHO["7"]) * eb, 1),
        Body("8", A0 + s1 * ea + RHO["8"] * et, 3),
    ]


@dataclass
class Dynamics:
    """M(q) and C(q, qdot) of Eq. 18 in the staged symbols, and each body's Jacobians."""

    mass_matrix: sp.Matrix
    bias: sp.Matrix
    kinetic_energy: sp.Expr
    jv: dict[str, sp.Matrix] = field(default_factory=dict)
    jw: dict[str, sp.Matrix] = field(default_factory=dict)


def dynamics() -> Dynamics:
    """Virtual work over bodies 2-8, paper Eqs. 15-18, docs/conventions.md's form:

    M = sum m Jv^T Jv + I Jw^T Jw,  C = sum m Jv^T u + I Jw^T w + c qdot,
    with a_c = Jv qddot + u and omega_dot = Jw qddot + w (Eq. 17). In the plane the gyroscopic
    term omega x I omega of Eq. 15 vanishes and there is no gravity (horizontal plane).
    Jv = dr/dq + dr/dphi JPHI; u = dr/dphi phi_b + zd^T H_r zd (phi_b: PHIB placeholders).
    """
    qd = sp.Matrix(QD)
    phib = sp.Matrix(PHIB)
    mass = sp.zeros(3, 3)
    bias = sp.zeros(3, 1)
    ke = sp.Integer(0)
    dyn = Dynamics(mass, bias, ke)
    for body in bodies():
        m, inertia = MASS[body.bid], INERTIA[body.bid]
        jv = body.r.jacobian(Q) + body.r.jacobian(PHI) * JPHI
        jw = JPHI[body.angle_index, :]
        u = body.r.jacobian(PHI) * phib + _second_order(body.r)
        w = phib[body.angle_index]
        mass += m * jv.T * jv + inertia * jw.T * jw
        bias += m * jv.T * u + inertia * jw.T * w
        dyn.jv[body.bid] = jv
        dyn.jw[body.bid] = jw
    bias += c_fric * qd
    dyn.mass_matrix = mass
    dyn.bias = bias
    dyn.kinetic_energy = sp.Rational(1, 2) * (qd.T * mass * qd)[0, 0]
    return dyn


def parameter_values(geo) -> dict[sp.Symbol, float]:
    """Numbers of a validated :class:`~codegen.geometry.Geometry` for each parameter symbol."""
    values: dict[sp.Symbol, float] = {b: geo.b, d: geo.d, c_fric: geo.c}
    for bid in BODY_IDS:
        values[MASS[bid]] = geo.bodies[bid]["m"]
        values[INERTIA[bid]] = geo.bodies[bid]["I"]
        values[RHO[bid]] = geo.bodies[bid]["rho_c"]
    values.update(zip(S_MIN, geo.s_min))
    values.update(zip(S_MAX, geo.s_max))
    return values
