"""The parametric closed-loop steps ``vgt_p_cfc_step_<integrator>`` (issue 10 section 1, issue 11
section 4).

The baked steps (:func:`codegen.build.closed_loop_steps`) compute the force of Eqs. 20-21 and
integrate the plant of Eq. 24 with the same M, C, parameters folded in. These steps take the
controller's model and the plant's model as two parameter vectors (``p_ctrl``, ``p_plant``: the
30 parameters of ``vgt_params`` each), so a design runs in closed loop without regeneration
(``simulate`` on a ``model.with_params(...)``) and a controller can be given a model that
differs from the plant's (a payload the controller does not know, masses off by a fraction).
Two more imperfections of a real loop are inputs:

* ``F_max`` [N]: actuator saturation, the applied force is ``min(max(F, -F_max), F_max)``
  component by component (``inf``: none, and then bitwise the unsaturated force);
* ``enc`` [m] (explicit and semi-implicit Euler): an encoder of resolution ``enc``. The
  controller sees ``q_m = enc * floor(q / enc + 1/2)`` (rounded to the nearest count) and
  ``qd_m = (q_m - q_m_prev) / dt`` (backward difference of two readings); the reading is carried
  from step to step as a second state ``qm`` (input ``qm``: the previous reading, output
  ``qm_next``: this step's). ``enc = 0``: no encoder, the controller sees the true state (and
  ``qm_next = q``).

RK4 integrates the continuous closed loop (the force re-evaluated at each stage, as the baked
RK4): a sampled encoder does not fit it, so its parametric form has ``F_max`` and the two models
but no encoder. With ``p_ctrl = p_plant`` (and no limit, no encoder) each step is the baked
step's arithmetic up to the rounding of the folded constants.

Each has a mapaccum C loop ``<name>_acc`` (``SIM_CHUNK`` steps a call, codegen/emit.py) like
the baked steps; every per-step argument, the parameter vectors included, is one column per
step. The RK4 step calls one stage function (``vgt_p_cfc_rk4_stage``, a CasADi call node)
four times instead of inlining four copies of two M, C evaluations: the same arithmetic, a
sixth less C and about 1.3 s less of the one-time compile.
"""

from __future__ import annotations

import casadi as ca

from .build import OPTS, PARAM_NAMES, FunctionSpec, compose, hermite_midpoint_weights
from .parametric import P_DOC, parameter_symbols

PREFIX = "vgt_p_cfc_step_"
INTEGRATORS = ("euler", "semi_implicit", "rk4")
#: The integrators whose parametric step has the encoder (a sampled controller: force held).
WITH_ENCODER = ("euler", "semi_implicit")


def _parametric_mc(der) -> ca.Function:
    """``(q, qd, p) -> (M, C)`` of Eq. 18 with the parameters as the input p (the same
    composition as the baked and the vgt_p_* functions)."""
    p = ca.SX.sym("p", len(PARAM_NAMES))
    q, qd = ca.SX.sym("q", 3), ca.SX.sym("qd", 3)
    ex = compose(der, parameter_symbols(p), q, qd, ca.SX.sym("F", 3), ca.SX.sym("pose", 3),
                 ca.SX.sym("phi", 4))
    return ca.Function("p_mc", [q, qd, p], [ex["mass"], ex["bias"]])


def parametric_closed_loop_specs(der) -> list[FunctionSpec]:
    """``vgt_p_cfc_step_<integrator>`` for euler, semi_implicit (with the encoder) and rk4."""
    mc = _parametric_mc(der)
    n_p = len(PARAM_NAMES)
    x = ca.SX.sym("x", 6)
    qm = ca.SX.sym("qm", 3)
    ref = ca.SX.sym("ref", 9)
    ref_next = ca.SX.sym("ref_next", 9)
    kp = ca.SX.sym("Kp", 3, 3)
    kv = ca.SX.sym("Kv", 3, 3)
    fd = ca.SX.sym("Fd", 3)
    dt = ca.SX.sym("dt")
    enc = ca.SX.sym("enc")
    f_max = ca.SX.sym("F_max")
    p_ctrl = ca.SX.sym("p_ctrl", n_p)
    p_plant = ca.SX.sym("p_plant", n_p)
    q, qd = x[:3], x[3:]

    def saturate(force):
        return ca.fmin(ca.fmax(force, -f_max), f_max)

    def law(qc, qdc, r):
        """Eqs. 20-21 on the controller's model at the state it sees, then the actuators'
        limit."""
        m_c, c_c = mc(qc, qdc, p_ctrl)
        acc = r[6:] + ca.mtimes(kp, r[:3] - qc) + ca.mtimes(kv, r[3:6] - qdc)  # Eq. 21
        return saturate(ca.mtimes(m_c, acc) + c_c)  # Eq. 20, limited

    def plant_acc(qs, qds, force):
        """Eq. 24 on the plant's model: M qdd + C = F + F_d."""
        m_p, c_p = mc(qs, qds, p_plant)
        return ca.solve(m_p, force + fd - c_p)

    # The encoder: if_else picks the true state when enc = 0 (the other branch, 0 * inf, is
    # discarded, not propagated).
    on = enc > 0
    q_m = ca.if_else(on, enc * ca.floor(q / enc + 0.5), q)
    qd_m = ca.if_else(on, (q_m - qm) / dt, qd)
    force = law(q_m, qd_m, ref)
    qdd = plant_acc(q, qd, force)
    nxt = {
        "euler": ca.vertcat(q + dt * qd, qd + dt * qdd),
        "semi_implicit": ca.vertcat(q + dt * (qd + dt * qdd), qd + dt * qdd),
    }

    # RK4 as the baked one: the law at every stage against the reference at the stage time
    # (quintic Hermite midpoint), the true state (no encoder), the limit at every stage.
    w = hermite_midpoint_weights()
    ends = [ref[:3], dt * ref[3:6], dt**2 * ref[6:], ref_next[:3], dt * ref_next[3:6],
            dt**2 * ref_next[6:]]
    mid = [sum(float(w[r, c]) * ends[c] for c in range(6)) for r in range(3)]
    ref_mid = ca.vertcat(mid[0], mid[1] / dt, mid[2] / dt**2)

    # One stage as its own function, called four times without inlining: the C has the stage
    # once (not four copies of two M, C evaluations), which keeps the one-time compile short.
    xs, rs = ca.SX.sym("xs", 6), ca.SX.sym("r", 9)
    f_s = law(xs[:3], xs[3:], rs)
    stage = ca.Function("vgt_p_cfc_rk4_stage", [xs, rs, kp, kv, fd, f_max, p_ctrl, p_plant],
                        [ca.vertcat(xs[3:], plant_acc(xs[:3], xs[3:], f_s)), f_s], OPTS)

    def closed_loop(xs, r):
        out = stage.call([xs, r, kp, kv, fd, f_max, p_ctrl, p_plant], False, True)
        return out[0], out[1]

    k1, force_rk4 = closed_loop(x, ref)
    k2, _ = closed_loop(x + dt / 2 * k1, ref_mid)
    k3, _ = closed_loop(x + dt / 2 * k2, ref_mid)
    k4, _ = closed_loop(x + dt * k3, ref_next)
    nxt["rk4"] = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    docs = {"x": "true state (q, qdot) of the plant [m, m/s]",
            "qm": "the encoder's previous reading of q (ignored when enc = 0) [m]",
            "ref": "reference (q_d, qdot_d, qddot_d) at t_k [m, m/s, m/s^2]",
            "ref_next": "reference at t_k + dt [m, m/s, m/s^2]",
            "Kp": "position gain matrix Kp [1/s^2]", "Kv": "velocity gain matrix Kv [1/s]",
            "Fd": "disturbance force F_d added to F, held over the step [N]",
            "dt": "time step [s]",
            "enc": "encoder resolution (0: the controller sees the true state) [m]",
            "F_max": "actuator limit |F_i| <= F_max on the applied force (inf: none) [N]",
            "p_ctrl": "the controller's model: " + P_DOC,
            "p_plant": "the plant's model: " + P_DOC}
    out_docs = {"x_next": "true state after dt [m, m/s]",
                "qm_next": "this step's encoder reading (q when enc = 0) [m]",
                "F": "applied actuator forces (Eq. 20, limited) at t_k [N]"}
    specs = []
    for name in INTEGRATORS:
        encoder = name in WITH_ENCODER
        ins = {"x": x, **({"qm": qm} if encoder else {}), "ref": ref,
               **({"ref_next": ref_next} if name == "rk4" else {}),
               "Kp": kp, "Kv": kv, "Fd": fd, "dt": dt, **({"enc": enc} if encoder else {}),
               "F_max": f_max, "p_ctrl": p_ctrl, "p_plant": p_plant}
        outs = {"x_next": nxt[name], **({"qm_next": q_m} if encoder else {}),
                "F": force if encoder else force_rk4}
        f = ca.Function(PREFIX + name, list(ins.values()), list(outs.values()), list(ins),
                        list(outs), OPTS)
        held = ("the force of t_k held over the step, from the encoder's view if enc > 0"
                if encoder else "the continuous closed loop (force re-evaluated at each stage)")
        specs.append(FunctionSpec(
            f, f"one step of computed force control with the controller's model p_ctrl on the "
            f"plant p_plant, {name} integrator, {held}, forces limited to F_max (Eqs. 20-21, "
            "24)", {k: docs[k] for k in ins}, {k: out_docs[k] for k in outs}))
    return specs
