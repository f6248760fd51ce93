"""The closed loop's generated functions beyond the steps: the force law alone and the genetic
algorithm's prediction (paper 2.3.3; the GA's operators and loop stay in csrc/ga_cfc.c).

At every control step the GA scores ~930 candidate gain pairs by the task-space error they are
predicted to cause ``H`` steps ahead. These functions are what it evaluates:

* ``vgt_ga_free_<integrator>`` (once per step): for the integrators whose first gain-dependent
  position has a closed form, ``q_pred = base + dt^2 (Kp e + Kv edot)`` with
  ``base = q + a dt qdot + dt^2 (qdd_d + M(q)^-1 F_d)`` (explicit Euler: ``a = 2`` at ``H = 2``;
  semi-implicit Euler: ``a = 1`` at ``H = 1``): the computed force law with the exact model
  makes ``qdd = qdd_d + Kp e + Kv edot + M^-1 F_d`` (Eqs. 20-21, 24). :func:`build` checks the
  closed form against the generated steps at random states.
* ``vgt_ga_fitness`` (per candidate): ``|fk(q_pred)[:2] - p_d|`` from ``[Kp^T Kv^T]`` (the
  decoded chromosome as it is: Kp, then Kv, row-major).
* ``vgt_ga_task_error`` (per candidate, other integrators and horizons): ``|fk(q)[:2] - p_d|``
  of a position the C code reached by ``H`` generated steps.
* ``vgt_ga_fitness_pose`` and ``vgt_ga_pose_error``: the same two with the orientation held too
  (the GA's objective ``task+orientation``):
  ``|p - p_d| + L max(|theta - theta_d| - band, 0)``. With ``band = 0`` and ``L = d``, the
  half-width of the top plate, this bounds the position error of every point of the plate
  within ``d`` of O2, its joints A11 and B11 included (their error is ``e_p + e_theta x r``,
  ``|r| <= d``, so at most ``|e_p| + d |e_theta|``, to first order in ``e_theta``): an angle
  counts as the length it moves the plate's ends by. A sum rather than a root of squares,
  so the orientation keeps its weight ``L`` per radian when the task error is large (the
  start of case 2); the band leaves the orientation free, as the paper's fitness does, as
  long as it stays within ``band`` of the resolved one. With ``L = 0`` it is the task error
  bitwise (``x + 0 = x``).
* ``vgt_cfc_force``: the force of Eqs. 20-21 alone, taken from the generated step (so the law
  has one source), for users' own loops (:func:`vgt_sym.control.computed_force`).

The arithmetic is the one the GA has always done, operation for operation (the 3x3 solve is
Gaussian elimination with partial pivoting, the pivot chosen by ``if_else``), so its fitness
values, and therefore the gains it chooses, are bitwise those of the hand-written C they
replace.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

# Integrators whose first gain-dependent position is q + a dt qd + dt^2 qdd (force held over
# the step): a, and the horizon at which that holds.
CLOSED_FORM = {"euler": (2.0, 2), "semi_implicit": (1.0, 1)}
OPTS = {"cse": True}


def build(fk: ca.Function, mc: ca.Function, steps: list) -> list:
    """FunctionSpecs of the GA's prediction and of the force law, from the model's ``fk``,
    ``mc = (M, C)`` and the generated closed-loop ``steps`` (FunctionSpecs)."""
    from .build import FunctionSpec

    by_name = {s.function.name(): s.function for s in steps}
    specs = [_force(steps[0].function)]
    for name, (a, horizon) in CLOSED_FORM.items():
        step = by_name.get(f"vgt_cfc_step_{name}")
        if step is None:
            continue
        f = _free_response(mc, a, name, horizon)
        _check_closed_form(f, step, fk, horizon)
        specs.append(FunctionSpec(
            f, f"the GA's prediction with the {name} plant at H = {horizon}, the part that does "
            f"not depend on the gains (q_pred = base + dt^2 (Kp e + Kv edot), Eqs. 20-21, 24)",
            {"x": "state (q, qdot) at t_k [m, m/s]",
             "ref": "reference (q_d, qdot_d, qddot_d) at t_k [m, m/s, m/s^2]",
             "Fd": "disturbance the prediction assumes, held [N]", "dt": "time step [s]"},
            {"base": f"q_k + {a:g} dt qdot_k + dt^2 (qddot_d + M^-1 F_d) [m]",
             "e": "q_d - q at t_k [m]", "ed": "qdot_d - qdot at t_k [m/s]",
             "dt2": "dt^2 [s^2]"}))
    target_doc = "desired tool position (x_d, y_d) at t_{k+H} [m]"
    specs.append(FunctionSpec(
        _fitness(fk), "the GA's fitness of one candidate: |fk(base + dt^2 (Kp e + Kv edot))"
        "[:2] - p_d| (paper 2.3.3)",
        {"KT": "gains [Kp^T Kv^T] (3x6; stored as Kp, then Kv, row-major) [1/s^2, 1/s]",
         "base": "from vgt_ga_free_<integrator> [m]",
         "e": "q_d - q at t_k [m]", "ed": "qdot_d - qdot at t_k [m/s]",
         "dt2": "dt^2 [s^2] (from vgt_ga_free_<integrator>: squared once per step)",
         "target": target_doc},
        {"error": "predicted task-space position error [m]"}))
    specs.append(FunctionSpec(
        _task_error(fk), "task-space position error |fk(q)[:2] - p_d| of the tool point",
        {"q": "actuator lengths (s1, s2, s3) [m]", "target": target_doc},
        {"error": "task-space position error [m]"}))
    pose_doc = ("desired pose (x_d, y_d, theta_d) at t_{k+H}: the task position and the "
                "resolved orientation [m, m, rad]")
    length_doc = "length L that weighs the orientation error (an angle times L is a length) [m]"
    band_doc = "tolerance band: |theta - theta_d| up to it costs nothing [rad]"
    pose_out = {"error": "|p - p_d| + L max(|theta - theta_d| - band, 0) [m]"}
    specs.append(FunctionSpec(
        _fitness_pose(fk), "the GA's fitness of one candidate with the orientation held "
        "(objective task+orientation): the pose error of fk(base + dt^2 (Kp e + Kv edot))",
        {"KT": "gains [Kp^T Kv^T] (3x6; stored as Kp, then Kv, row-major) [1/s^2, 1/s]",
         "base": "from vgt_ga_free_<integrator> [m]",
         "e": "q_d - q at t_k [m]", "ed": "qdot_d - qdot at t_k [m/s]",
         "dt2": "dt^2 [s^2] (from vgt_ga_free_<integrator>: squared once per step)",
         "target": pose_doc, "length": length_doc, "band": band_doc},
        pose_out))
    specs.append(FunctionSpec(
        _pose_error(fk), "pose error |fk(q)[:2] - p_d| + L max(|theta - theta_d| - band, 0) "
        "of the tool point and the top plate's orientation",
        {"q": "actuator lengths (s1, s2, s3) [m]", "target": pose_doc, "length": length_doc,
         "band": band_doc},
        pose_out))
    return specs


def _force(step: ca.Function) -> object:
    from .build import FunctionSpec

    args = {step.name_in(i): s for i, s in enumerate(step.sx_in())}
    ins = {k: args[k] for k in ("x", "ref", "Kp", "Kv")}
    force = step.call(args)["F"]
    # F depends on the state, the reference at t_k and the gains only (not on F_d, dt, ref_next)
    f = ca.Function("vgt_cfc_force", list(ins.values()), [force], list(ins), ["F"], OPTS)
    return FunctionSpec(
        f, "computed force control alone, F = M(q) (qddot_d + Kp e + Kv edot) + C(q, qdot) "
        "(Eqs. 20-21), the force of the generated steps",
        {"x": "state (q, qdot) [m, m/s]",
         "ref": "reference (q_d, qdot_d, qddot_d) [m, m/s, m/s^2]",
         "Kp": "position gain matrix Kp [1/s^2]", "Kv": "velocity gain matrix Kv [1/s]"},
        {"F": "actuator forces of Eq. 20 [N]"})


def _pivoted_solve3(A: ca.SX, b: ca.SX) -> list:
    """A^-1 b (3x3) by Gaussian elimination with partial pivoting (the first row of the largest
    |pivot| on ties), the pivot rows chosen by if_else: exactly the operations of the textbook
    loop, so the result is bitwise that of the C loop it replaces."""
    a = [[A[i, j] for j in range(3)] + [b[i]] for i in range(3)]
    for col in range(3):
        best = ca.fabs(a[col][col])
        pick = {}
        for r in range(col + 1, 3):
            take = ca.fabs(a[r][col]) > best
            for s in pick:
                pick[s] = ca.logic_and(pick[s], ca.logic_not(take))
            pick[r] = take
            best = ca.if_else(take, ca.fabs(a[r][col]), best)
        if pick:
            top = list(a[col])
            for r, take in pick.items():  # at most one is true: that row swaps with col
                top = [ca.if_else(take, a[r][j], top[j]) for j in range(4)]
                a[r] = [ca.if_else(take, a[col][j], a[r][j]) for j in range(4)]
            a[col] = top
        for r in range(col + 1, 3):
            f = a[r][col] / a[col][col]
            a[r] = [a[r][j] if j < col else a[r][j] - f * a[col][j] for j in range(4)]
    y = [None] * 3
    for i in (2, 1, 0):
        s = a[i][3]
        for j in range(i + 1, 3):
            s = s - a[i][j] * y[j]
        y[i] = s / a[i][i]
    return y


def _free_response(mc: ca.Function, a: float, name: str, horizon: int) -> ca.Function:
    x = ca.SX.sym("x", 6)
    ref = ca.SX.sym("ref", 9)
    fd = ca.SX.sym("Fd", 3)
    dt = ca.SX.sym("dt")
    q, qd = x[:3], x[3:]
    mass = mc(q, qd)[0]
    y = _pivoted_solve3(mass, fd)  # M^-1 F_d: the disturbance's acceleration
    base = [q[i] + a * dt * qd[i] + dt * dt * (ref[6 + i] + y[i]) for i in range(3)]
    e = ref[:3] - q
    ed = ref[3:6] - qd
    return ca.Function(f"vgt_ga_free_{name}", [x, ref, fd, dt],
                       [ca.vertcat(*base), e, ed, dt * dt],
                       ["x", "ref", "Fd", "dt"], ["base", "e", "ed", "dt2"], OPTS)


def _task_error_of(pose: ca.SX, target: ca.SX) -> ca.SX:
    ex = pose[0] - target[0]
    ey = pose[1] - target[1]
    return ca.sqrt(ex * ex + ey * ey)


def _pose_error_of(pose: ca.SX, target: ca.SX, length: ca.SX, band: ca.SX) -> ca.SX:
    # theta - theta_d unwrapped: both lie well inside (-pi, pi) for this mechanism (its
    # orientation workspace spans tens of degrees), so the plain difference is the angle
    over = ca.fmax(ca.fabs(pose[2] - target[2]) - band, 0.0)
    return _task_error_of(pose, target) + length * over


def _predicted_q(KT: ca.SX, base: ca.SX, e: ca.SX, ed: ca.SX, dt2: ca.SX) -> ca.SX:  # noqa: N803
    """base + dt^2 (Kp e + Kv ed), summed in the order the GA has always used."""
    q = []
    for i in range(3):
        acc = KT[0, i] * e[0] + KT[0, 3 + i] * ed[0]  # Kp[i, 0] e_0 + Kv[i, 0] ed_0
        for j in (1, 2):
            acc = acc + (KT[j, i] * e[j] + KT[j, 3 + i] * ed[j])
        q.append(base[i] + dt2 * acc)
    return ca.vertcat(*q)


def _candidate_symbols() -> tuple:
    # [Kp^T Kv^T]: column-major storage is Kp then Kv row-major, the genes' order, so the GA
    # passes a decoded chromosome as it is
    return (ca.SX.sym("KT", 3, 6), ca.SX.sym("base", 3), ca.SX.sym("e", 3),
            ca.SX.sym("ed", 3), ca.SX.sym("dt2"))


def _fitness(fk: ca.Function) -> ca.Function:
    KT, base, e, ed, dt2 = _candidate_symbols()  # noqa: N806
    target = ca.SX.sym("target", 2)
    err = _task_error_of(fk(_predicted_q(KT, base, e, ed, dt2)), target)
    return ca.Function("vgt_ga_fitness", [KT, base, e, ed, dt2, target], [err],
                       ["KT", "base", "e", "ed", "dt2", "target"], ["error"], OPTS)


def _fitness_pose(fk: ca.Function) -> ca.Function:
    KT, base, e, ed, dt2 = _candidate_symbols()  # noqa: N806
    target = ca.SX.sym("target", 3)
    length, band = ca.SX.sym("length"), ca.SX.sym("band")
    err = _pose_error_of(fk(_predicted_q(KT, base, e, ed, dt2)), target, length, band)
    return ca.Function("vgt_ga_fitness_pose", [KT, base, e, ed, dt2, target, length, band],
                       [err], ["KT", "base", "e", "ed", "dt2", "target", "length", "band"],
                       ["error"], OPTS)


def _pose_error(fk: ca.Function) -> ca.Function:
    q = ca.SX.sym("q", 3)
    target = ca.SX.sym("target", 3)
    length, band = ca.SX.sym("length"), ca.SX.sym("band")
    return ca.Function("vgt_ga_pose_error", [q, target, length, band],
                       [_pose_error_of(fk(q), target, length, band)],
                       ["q", "target", "length", "band"], ["error"], OPTS)


def _task_error(fk: ca.Function) -> ca.Function:
    q = ca.SX.sym("q", 3)
    target = ca.SX.sym("target", 2)
    return ca.Function("vgt_ga_task_error", [q, target], [_task_error_of(fk(q), target)],
                       ["q", "target"], ["error"], OPTS)


def _check_closed_form(free: ca.Function, step: ca.Function, fk: ca.Function,
                       horizon: int) -> None:
    """The closed form must be the generated steps: compare at random states and gains, and
    check that the position ``horizon - 1`` steps ahead does not depend on the gains."""
    rng = np.random.default_rng(0)
    args = {step.name_in(i): s for i, s in enumerate(step.sx_in())}
    gains = ca.vertcat(ca.vec(args["Kp"]), ca.vec(args["Kv"]))
    xs = args["x"]
    for h in range(1, horizon + 1):
        xs = step.call({**args, "x": xs})["x_next"]
        if ca.depends_on(xs[:3], gains) != (h == horizon):
            raise AssertionError(f"{step.name()}: the position first depends on the gains "
                                 f"{h} step(s) ahead, not {horizon}")
    for _ in range(20):
        q = np.array([0.27, 0.26, 0.38]) + rng.uniform(-0.02, 0.02, 3)
        x = np.r_[q, rng.uniform(-0.3, 0.3, 3)]
        ref = np.r_[q + rng.uniform(-1e-3, 1e-3, 3), rng.uniform(-0.3, 0.3, 6)]
        kp, kv = rng.uniform(0, 1e4, (3, 3)), rng.uniform(0, 300, (3, 3))
        fd, dt = rng.uniform(-2, 2, 3), 1e-3
        base, e, ed, _ = (np.asarray(v).ravel() for v in free(x, ref, fd, dt))
        closed = base + dt**2 * (kp @ e + kv @ ed)
        xk = x
        for _ in range(horizon):  # the reference held: the closed form takes ref at t_k
            call = {"x": xk, "ref": ref, "Kp": kp, "Kv": kv, "Fd": fd, "dt": dt}
            if "ref_next" in args:
                call["ref_next"] = ref
            xk = np.asarray(step.call(call)["x_next"]).ravel()
        if not np.allclose(closed, xk[:3], rtol=1e-12, atol=1e-14):
            raise AssertionError(f"{free.name()} disagrees with {step.name()}: {closed} vs "
                                 f"{xk[:3]}")
