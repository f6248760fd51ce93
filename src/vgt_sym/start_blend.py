"""A start from rest that does not ask for an instant velocity (issue 11, section 1).

The closed loop starts the robot at rest at q_d(0) (docs/conventions.md). Case 2's figure eight
starts moving (v(0) = (a0, b0) = 60 mm/s per axis), so the first step asks for the whole
velocity at once: with e = 0 and C(q, 0) = 0 the first force is ``M (qdd_d(0) + Kv qd_d(0))``,
158 N with case 2's fixed gains, against at most about 14 N afterwards.

The remedy here keeps the geometric path and blends only the **time law**: the robot follows
``p(s(t))`` with a warped time s whose rate ramps from 0 to 1 over the blend length T_b by the
C2 smoothstep ``sigma(u) = 10 u^3 - 15 u^4 + 6 u^5`` (u = t / T_b)::

    s(t)  = T_b (2.5 u^4 - 3 u^5 + u^6)        for t < T_b   (s(T_b) = T_b / 2)
    s(t)  = t - T_b / 2                         after it
    v_b   = v(s) s',   a_b = a(s) s'^2 + v(s) s''

so s' = s'' = 0 at t = 0 (at rest, no acceleration), s' = 1, s'' = 0 at T_b: the task velocity
and acceleration are continuous everywhere (the blended path is C2 in time where the case is),
every point of the case's path is visited, in the same order, and after the blend the motion
is the case's delayed by T_b / 2 (the run is T_b / 2 longer). The blend must be a whole number
of 2 dt so that the samples after it are exactly the case's samples.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

from . import trajectories
from .errors import InvalidInputError
from .validate import as_float

#: The cases whose time law is known in closed form: (evaluator, duration [s]).
CASE_EVAL = MappingProxyType({
    "case1": (trajectories.case1_eval, trajectories.CASE1_DURATION),
    "case2": (trajectories.case2_eval, trajectories.CASE2_DURATION)})


def time_warp(t: np.ndarray, blend: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The warped time s(t) and its rates s', s'' for a blend of length ``blend`` [s]
    (module docstring); ``blend = 0`` is the identity."""
    t = np.asarray(t, dtype=float)
    if blend == 0:
        return t.copy(), np.ones_like(t), np.zeros_like(t)
    u = np.clip(t / blend, 0.0, 1.0)
    inside = t < blend
    s = np.where(inside, blend * (2.5 * u ** 4 - 3 * u ** 5 + u ** 6), t - blend / 2)
    sd = np.where(inside, 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5, 1.0)
    sdd = np.where(inside, (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4) / blend, 0.0)
    return s, sd, sdd


def blended_case(case: str, blend: float, dt: float = 1e-3) -> trajectories.TaskTrajectory:
    """The task trajectory of ``case`` ("case1" or "case2") started from rest by a time-law
    blend of ``blend`` seconds (a whole number of ``2 dt``, >= 0; 0 gives the case itself),
    sampled at ``dt`` (module docstring). Its name is the case's."""
    if case not in CASE_EVAL:
        raise InvalidInputError(f"blend: case must be one of {sorted(CASE_EVAL)}, not {case!r} "
                                "(a blend needs the case's time law in closed form)")
    blend = as_float(blend, "blend", nonnegative=True)
    base = trajectories.CASES[case](dt)
    if blend == 0:
        return base
    m = blend / (2 * dt)
    if abs(m - round(m)) > 1e-9 * max(1.0, m) or round(m) < 1:
        raise InvalidInputError(f"blend = {blend!r} s must be a positive whole number of 2 dt = "
                                f"{2 * dt!r} s (so the samples after it are the case's)")
    fn, _ = CASE_EVAL[case]
    n = len(base) + int(round(m))
    t = np.arange(n, dtype=float) * dt
    s, sd, sdd = time_warp(t, blend)
    # after the blend the case's own sample times, exactly (no rounding of t - T_b / 2)
    k = np.arange(n) - int(round(m))
    after = t >= blend
    s[after] = base.t[k[after]]
    p, v, a = fn(s)
    vb = v * sd[:, None]
    ab = a * sd[:, None] ** 2 + v * sdd[:, None]
    return trajectories.TaskTrajectory(t=t, p=p, v=vb, a=ab, name=case)
