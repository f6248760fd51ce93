"""Issue 11's SDRE benchmark: the controller's computation per control step (median and p99)
against the 1 kHz budget, its parts (factorisation, CARE: ours vs SciPy's), and the per-step
time of the other controllers in the same run as the baseline."""

from __future__ import annotations

import time

import numpy as np

import vgt_sym
from vgt_sym import ga, sdre
from vgt_sym.cases import FIXED_GAINS, resolve_case
from vgt_sym.closed_loop import Problem, disturbance, simulate
from vgt_sym.controllers import GA, LQR, SDRE, FixedGains, StateFeedback
from vgt_sym.riccati import care

from .common import best_time, line

BUDGET_S = 1e-3  # one control step at 1 kHz


class _Constant(StateFeedback):
    """Fixed gains through the per-step Python path (Plant.step): what the SDRE's loop costs
    without the SDRE."""

    name = "constant-per-step"

    def __init__(self, kp, kv):
        self.kp, self.kv = kp, kv

    def gains(self, plant, k, x):
        return self.kp, self.kv


def _us(x: float) -> str:
    return f"{x * 1e6:.1f} us"


def _per_call(fn, n: int = 300, repeat: int = 5) -> float:
    """CPU time per call of this thread [s], best of ``repeat`` (on a shared machine the wall
    time of a tight loop includes the other processes' share of the core; the per-step lines
    above give the wall time)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time()
        for _ in range(n):
            fn()
        best = min(best, (time.thread_time() - t0) / n)
    return best


def run() -> list[str]:
    out = ["## SDRE: per-step computation against the 1 kHz budget (baseline: the other "
           "controllers, same run)"]
    model = vgt_sym.load()
    ga.library(model)
    for case in ("case1", "case2"):
        task, res = resolve_case(model, case)
        n = len(task.t)
        pr = Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p, fd=disturbance(n - 1, 0))
        steps = n - 1
        runs = [simulate(model, pr, SDRE()) for _ in range(3)]
        wall = np.stack([r.extra["compute_s"] for r in runs])
        cpu = np.stack([r.extra["compute_cpu_s"] for r in runs])
        one = wall[0]
        best = wall.min(axis=0)  # per step, the best of 3 runs: other processes' preemption off
        p99 = float(np.percentile(best, 99))
        out.append(line(f"{case} SDRE controller per step, wall (one run of {steps})",
                        f"{_us(float(np.median(one)))}",
                        f"p99 {_us(float(np.percentile(one, 99)))}, max "
                        f"{_us(float(one.max()))}"))
        out.append(line(f"{case} SDRE controller per step, CPU time (one run)",
                        f"{_us(float(np.median(cpu[0])))}",
                        f"p99 {_us(float(np.percentile(cpu[0], 99)))}"))
        out.append(line(f"{case} SDRE controller per step, wall, best of 3 runs",
                        f"{_us(float(np.median(best)))}",
                        f"p99 {_us(p99)}: {BUDGET_S / p99:.1f}x inside 1 ms "
                        f"(margin {_us(BUDGET_S - p99)})"))
        loop = min(r.wall_s for r in runs) / steps
        out.append(line(f"{case} SDRE closed loop per step (controller + plant step)",
                        _us(loop), f"real-time factor {1e-3 / loop:.1f}"))
        every = simulate(model, pr, SDRE(every=10))
        cs = every.extra["compute_s"]
        out.append(line(f"{case} SDRE every 10 steps, controller per step",
                        _us(float(np.median(cs))),
                        f"p99 {_us(float(np.percentile(cs, 99)))}, "
                        f"{every.extra['care_solves']} CAREs"))
        # the baseline: every other controller's whole closed-loop step in the same run
        kp, kv = FIXED_GAINS[case]
        t_fixed = best_time(lambda pr=pr, kp=kp, kv=kv: simulate(model, pr,
                                                                 FixedGains(kp, kv)),
                            repeat=5) / steps
        t_lqr = best_time(lambda pr=pr: simulate(model, pr, LQR()), repeat=5) / steps
        t_py = best_time(lambda pr=pr, kp=kp, kv=kv: simulate(model, pr, _Constant(kp, kv)),
                         repeat=2) / steps
        out.append(line(f"{case} fixed gains per step (compiled loop)", _us(t_fixed)))
        out.append(line(f"{case} lqr per step (compiled loop)", _us(t_lqr)))
        out.append(line(f"{case} fixed gains per step through Plant.step (Python)", _us(t_py),
                        "the SDRE's loop without the SDRE"))
        for fitness in ("oracle", "causal"):
            t0 = time.perf_counter()
            simulate(model, pr, GA(fitness=fitness, seed=0))
            t_ga = (time.perf_counter() - t0) / steps
            out.append(line(f"{case} ga-{fitness} per step (C loop, 31 x 30 evals)",
                            _us(t_ga)))

    # the parts of one SDRE step at a case-2 state
    task, res = resolve_case(model, "case2")
    q, qd = res.q[100], res.qd[100]
    factors = sdre.exact_factors(model)
    mass, c_mat = factors(q, qd)
    ctrl = SDRE()
    a22 = -np.linalg.solve(mass, c_mat)
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), a22]])
    b = np.vstack([np.zeros((3, 3)), -np.eye(3)])
    q_w = np.diag([1e8] * 3 + [2e4] * 3)
    out.append(line("SDRE step parts (CPU): factorisation M, Cm (13 vgt_mc calls)",
                    _us(_per_call(lambda: factors(q, qd)))))
    out.append(line("SDRE step parts (CPU): CARE, sign function (riccati.care)",
                    _us(t_own := _per_call(lambda: care(a, b, q_w, np.eye(3))))))
    try:
        import scipy.linalg
    except ImportError:
        out.append(line("SDRE step parts (CPU): CARE, scipy solve_continuous_are", "n/a",
                        "scipy not installed"))
    else:
        t_sp = _per_call(lambda: scipy.linalg.solve_continuous_are(a, b, q_w, np.eye(3)),
                         n=100)
        p_own, p_sp = care(a, b, q_w, np.eye(3)), scipy.linalg.solve_continuous_are(
            a, b, q_w, np.eye(3))
        out.append(line("SDRE step parts (CPU): CARE, scipy solve_continuous_are", _us(t_sp),
                        f"{t_sp / t_own:.1f}x ours; max rel. diff "
                        f"{np.abs(p_own - p_sp).max() / np.abs(p_sp).max():.1e}"))
    out.append(line("SDRE step parts (CPU): gains_at (weights, CARE, K)",
                    _us(_per_call(lambda: ctrl.gains_at(mass, c_mat)))))
    return out
