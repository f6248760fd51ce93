"""Generated functions for users who control or optimise the robot (issue 9, part 3).

Built from the derivation's own CasADi expressions in :func:`codegen.build.build_functions`
(the task Jacobian ``J`` of Eq. 13, ``M`` and ``C`` of Eq. 18, the forward dynamics), so they
are exact consequences of the same model, differentiated by CasADi's algorithmic
differentiation where a derivative is needed (no finite differences, no second derivation):

* ``vgt_inverse_dynamics``: Eq. 18 solved for the force, ``F = M(q) qddot + C(q, qdot)``
  (``C`` includes the viscous friction ``c qdot``);
* ``vgt_task_acc_bias``: ``Jdot qdot = d/dt(J(q(t))) qdot``, the task-space acceleration at
  ``qddot = 0`` (``(x, y, theta)dd = J qddot + Jdot qdot``), for task-space control;
* ``vgt_forward_dynamics_jac``: the linearisation of ``qddot = M^-1 (F - C)`` in
  ``(q, qdot, F)``, three 3x3 blocks, for MPC (``dqdd_dF = M^-1``).

emit.py adds a C map over ``map_chunk`` states of each (their inputs are vectors).
"""

from __future__ import annotations

import casadi as ca

from .build import OPTS, FunctionSpec

_Q = "actuator lengths (s1, s2, s3) [m]"
_QD = "actuator rates (sdot1, sdot2, sdot3) [m/s]"
_QDD = "actuator accelerations (sddot1, sddot2, sddot3) [m/s^2]"
_F = "actuator forces [N]"


def task_acc_bias(jac: ca.SX, q: ca.SX, qd: ca.SX) -> ca.SX:
    """``Jdot qdot``: d/dt (J(q(t)) qdot) with qdot held, the directional derivative of
    ``J qdot`` along ``qdot`` (also the parametric family's, codegen/parametric.py)."""
    return ca.jtimes(ca.mtimes(jac, qd), q, qd)


def user_specs(q: ca.SX, qd: ca.SX, force: ca.SX, jac: ca.SX, mass: ca.SX, bias: ca.SX,
               qdd: ca.SX) -> list[FunctionSpec]:
    """The functions of this module from build.py's symbols ``q``, ``qd``, ``force`` and its
    expressions: ``jac`` (J(q), Eq. 13), ``mass`` and ``bias`` (M(q), C(q, qdot), Eq. 18) and
    ``qdd`` (the forward dynamics M^-1 (F - C))."""
    qdd_in = ca.SX.sym("qdd", 3)
    jdot_qd = task_acc_bias(jac, q, qd)

    def fn(name, ins, outs, doc, in_docs, out_docs):
        f = ca.Function(name, list(ins.values()), list(outs.values()), list(ins), list(outs),
                        OPTS)
        return FunctionSpec(f, doc, dict(zip(ins, in_docs)), dict(zip(outs, out_docs)))

    return [
        fn("vgt_inverse_dynamics", {"q": q, "qd": qd, "qdd": qdd_in},
           {"F": ca.mtimes(mass, qdd_in) + bias},
           "inverse dynamics F = M(q) qddot + C(q, qdot), Eq. 18 solved for the actuator forces "
           "(C includes the viscous friction c qdot)",
           [_Q, _QD, _QDD], ["actuator forces F [N]"]),
        fn("vgt_task_acc_bias", {"q": q, "qd": qd}, {"Jdot_qd": jdot_qd},
           "task-space acceleration bias Jdot qdot = d/dt(J) qdot of (x, y, theta) (Eq. 13 "
           "differentiated in time): the task acceleration is J qddot + Jdot qdot",
           [_Q, _QD], ["(3,) [m/s^2, m/s^2, rad/s^2]"]),
        fn("vgt_forward_dynamics_jac", {"q": q, "qd": qd, "F": force},
           {"dqdd_dq": ca.jacobian(qdd, q), "dqdd_dqd": ca.jacobian(qdd, qd),
            "dqdd_dF": ca.jacobian(qdd, force)},
           "linearisation of the forward dynamics qddot = M^-1 (F - C) of Eq. 18 at (q, qdot, F)"
           " (row i: qddot_i, column j: the j-th input)",
           [_Q, _QD, _F], ["3x3 d qddot / d q [1/s^2]", "3x3 d qddot / d qdot [1/s]",
                           "3x3 d qddot / d F = M^-1 [1/kg]"]),
    ]
