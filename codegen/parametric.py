"""The parametric family ``vgt_p_<name>(..., p)`` (issue 10, section 1).

The same staged derivation as the baked functions (:func:`codegen.build.compose`), with every
geometry and mass parameter left symbolic and stacked into one input vector ``p`` of 30 entries
in the order of ``vgt_params`` (:data:`codegen.build.PARAM_NAMES`: b, d, s1..3_min,
s1..3_max, c, then m, I, rho_c of bodies 2..8). The runtime binds ``p`` once
(``model.with_params(...)``), so a design study needs no regeneration and no compile.

The family holds the functions of one state behind the Model's methods (the kinematics, the
passive rates, the Jacobian, M, C and the dynamics built on them), except the linearisation
``vgt_forward_dynamics_jac`` (1.1 s of compile on its own); the GA's prediction stays baked
(its C is among the largest and a parametric form would add much to the one-time compile). The
closed-loop steps have their parametric form, with separate controller and plant parameters,
in codegen/parametric_closed_loop.py; the redundancy resolution's one-point functions theirs
in codegen/parametric_redundancy.py (appended to this family by :func:`parametric_specs`). The
stroke limits are in ``p`` for the order and for the runtime's stroke checks; no function of
this table depends on them (the redundancy functions do: Eq. 19 and the stroke constraints).
"""

from __future__ import annotations

import casadi as ca

from . import derive as D
from .build import OPTS, PARAM_NAMES, FunctionSpec, compose
from .geometry import BODY_IDS
from .user_functions import task_acc_bias

P_DOC = f"the {len(PARAM_NAMES)} parameters ({', '.join(PARAM_NAMES)}), the order of vgt_params " \
    "[m, kg, kg m^2, N s/m]"
_Q = "actuator lengths (s1, s2, s3) [m]"
_QD = "actuator rates (sdot1, sdot2, sdot3) [m/s]"
_POSE = "(x, y, theta) [m, m, rad]"

# The baked functions that have a parametric form vgt_p_<name> (runtime: vgt_sym.parametric).
COVERED = ("vgt_passive", "vgt_closure", "vgt_fk", "vgt_ik", "vgt_ik_mode", "vgt_loop_residual",
           "vgt_passive_rates", "vgt_passive_acc_bias", "vgt_jacobian", "vgt_jacobian_det",
           "vgt_mass_matrix", "vgt_bias", "vgt_mc", "vgt_forward_dynamics",
           "vgt_inverse_dynamics", "vgt_task_acc_bias", "vgt_kinetic_energy")


def parameter_symbols(p: ca.SX) -> dict:
    """Each SymPy parameter symbol of the derivation -> its entry of ``p`` (PARAM_NAMES)."""
    syms = [D.b, D.d, *D.S_MIN, *D.S_MAX, D.c_fric]
    for bid in BODY_IDS:
        syms += [D.MASS[bid], D.INERTIA[bid], D.RHO[bid]]
    assert [str(s) for s in syms] == list(PARAM_NAMES), "PARAM_NAMES and derive's symbols"
    return {s: p[i] for i, s in enumerate(syms)}


def parametric_specs(der) -> list[FunctionSpec]:
    """``vgt_p_<name>`` for each name of :data:`COVERED`: the baked function's inputs, then
    ``p``; the same outputs."""
    p = ca.SX.sym("p", len(PARAM_NAMES))
    q = ca.SX.sym("q", 3)
    qd = ca.SX.sym("qd", 3)
    force = ca.SX.sym("F", 3)
    qdd_in = ca.SX.sym("qdd", 3)
    pose_in = ca.SX.sym("pose", 3)
    phi_in = ca.SX.sym("phi", 4)
    ex = compose(der, parameter_symbols(p), q, qd, force, pose_in, phi_in)
    mass, bias = ex["mass"], ex["bias"]

    table = [  # name, inputs, outputs, output docs
        ("passive", {"q": q}, {"phi": ex["phi"]}, ["(alpha, beta, gamma, theta) [rad]"]),
        ("closure", {"q": q}, {"cosines": ex["cosines"]}, ["(cos beta, cos(alpha - beta)) [-]"]),
        ("fk", {"q": q}, {"pose": ex["pose"]}, [_POSE]),
        ("ik", {"pose": pose_in}, {"q": ex["ik"]}, [_Q]),
        ("ik_mode", {"pose": pose_in}, {"signs": ex["ik_mode"]}, ["(B11_y [m], cross [m^2])"]),
        ("loop_residual", {"q": q, "phi": phi_in}, {"residual": ex["loop"]},
         ["residuals of Eqs. 1-4 [m]"]),
        ("passive_rates", {"q": q}, {"Jphi": ex["jphi"]}, ["4x3 [rad/m]"]),
        ("passive_acc_bias", {"q": q, "qd": qd}, {"phib": ex["phib"]}, ["(4,) [rad/s^2]"]),
        ("jacobian", {"q": q}, {"J": ex["jac"]}, ["3x3 [-, -, rad/m]"]),
        ("jacobian_det", {"q": q}, {"detJ": ca.det(ex["jac"])}, ["det J [rad/m]"]),
        ("mass_matrix", {"q": q}, {"M": mass}, ["3x3 [kg]"]),
        ("bias", {"q": q, "qd": qd}, {"C": bias}, ["(3,) [N]"]),
        ("mc", {"q": q, "qd": qd}, {"M": mass, "C": bias}, ["3x3 [kg]", "(3,) [N]"]),
        ("forward_dynamics", {"q": q, "qd": qd, "F": force}, {"qdd": ex["qdd"]},
         ["(3,) [m/s^2]"]),
        ("inverse_dynamics", {"q": q, "qd": qd, "qdd": qdd_in},
         {"F": ca.mtimes(mass, qdd_in) + bias}, ["actuator forces F [N]"]),
        ("task_acc_bias", {"q": q, "qd": qd}, {"Jdot_qd": task_acc_bias(ex["jac"], q, qd)},
         ["(3,) [m/s^2, m/s^2, rad/s^2]"]),
        ("kinetic_energy", {"q": q, "qd": qd}, {"T": ex["ke"]}, ["[J]"]),
    ]
    docs = {"q": _Q, "qd": _QD, "F": "actuator forces [N]", "pose": _POSE,
            "qdd": "actuator accelerations (sddot1, sddot2, sddot3) [m/s^2]", "p": P_DOC,
            "phi": "(alpha, beta, gamma, theta) [rad]"}
    specs = []
    for short, ins, outs, out_docs in table:
        ins = {**ins, "p": p}
        name = f"vgt_p_{short}"
        f = ca.Function(name, list(ins.values()), list(outs.values()), list(ins), list(outs),
                        OPTS)
        specs.append(FunctionSpec(
            f, f"vgt_{short} with the parameters as the input p (the parametric family)",
            {k: docs[k] for k in ins}, dict(zip(outs, out_docs))))
    assert tuple(f"vgt_{t[0]}" for t in table) == COVERED
    # The redundancy resolution's functions from the same parametric inverse kinematics.
    from .parametric_redundancy import parametric_redundancy_specs  # imports FunctionSpec too
    return specs + parametric_redundancy_specs(p, pose_in, ex["ik"], ex["ik_mode"], P_DOC)
