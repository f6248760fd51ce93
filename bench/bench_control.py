"""Issue 4's benchmark: the 6000-step fixed-gain case 1 run (compiled loop vs a Python loop
calling the compiled model once per step) and the GA-tuned run as a real-time factor."""

from __future__ import annotations

import time

import numpy as np

import vgt_sym
from vgt_sym import ga
from vgt_sym.cases import FIXED_GAINS, resolve_case
from vgt_sym.closed_loop import Problem, disturbance, simulate
from vgt_sym.controllers import GA, FixedGains

from .common import best_time, line


def python_loop(model, t, q_d, qd_d, qdd_d, kp, kv, fd):
    """What a user would write: explicit Euler in Python, M and C from the compiled model
    through its low-overhead buffer (the fastest per-step call there is)."""
    mc = model.buffer("vgt_mc")
    q_in, qd_in = mc.inputs
    mass, bias = mc.outputs
    dt = t[1] - t[0]
    q, qd = q_d[0].copy(), np.zeros(3)
    out = np.empty((len(t), 3))
    out[0] = q
    for k in range(len(t) - 1):
        q_in[:] = q
        qd_in[:] = qd
        mc()
        force = mass @ (qdd_d[k] + kp @ (q_d[k] - q) + kv @ (qd_d[k] - qd)) + bias
        qdd = np.linalg.solve(mass, force + fd[k] - bias)
        q, qd = q + dt * qd, qd + dt * qdd
        out[k + 1] = q
    return out


def run() -> list[str]:
    out = ["## Control: 6000-step case 1 (fixed gains) and the GA-tuned run"]
    model = vgt_sym.load()
    task, res = resolve_case(model, "case1")
    kp, kv = FIXED_GAINS["case1"]
    n = len(task.t)
    fd = disturbance(n - 1, seed=0)
    args = (model, task.t, res.q, res.qd, res.qdd, kp, kv)

    def fixed(integrator):
        problem = Problem(task.t, res.q, res.qd, res.qdd, fd=fd)  # validated in the timing too
        return simulate(model, problem, FixedGains(kp, kv), integrator)

    sim = fixed("euler")
    t_c = best_time(lambda: fixed("euler"), repeat=5)
    t_py = best_time(lambda: python_loop(*args, fd), repeat=2)
    q_py = python_loop(*args, fd)
    out.append(line(f"fixed gains, compiled loop ({n - 1} steps, explicit Euler)",
                    f"{t_c * 1e3:.2f} ms", f"{t_py / t_c:.0f}x the Python loop"))
    out.append(line("fixed gains, Python loop calling the compiled model per step",
                    f"{t_py * 1e3:.1f} ms", f"max |q diff| {np.abs(q_py - sim.q).max():.1e} m"))
    for integ in ("semi_implicit", "rk4"):
        t_i = best_time(lambda integ=integ: fixed(integ), repeat=3)
        out.append(line(f"fixed gains, compiled loop, {integ}", f"{t_i * 1e3:.2f} ms"))

    out += parametric_lines(model, task, res, kp, kv, fd)

    problem = Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p, fd=fd)
    sim_s = (n - 1) * (task.t[1] - task.t[0])
    ga.library(model)  # compiled (or taken from the cache) before the clock starts
    for fitness in ("oracle", "causal"):
        t0 = time.perf_counter()
        simulate(model, problem, GA(fitness=fitness, seed=0))
        wall = time.perf_counter() - t0
        evals = (n - 1) * 30 * 31
        out.append(line(f"GA-tuned case 1, {fitness} ({n - 1} steps x 31 x 30 fitness evals)",
                        f"{wall:.2f} s",
                        f"real-time factor {sim_s / wall:.1f} ({wall / evals * 1e9:.0f} ns/eval)"))
    return out


def parametric_lines(model, task, res, kp, kv, fd) -> list[str]:
    """The parametric closed-loop step (vgt_p_cfc_step_*, controller and plant parameters as
    inputs) against the baked one on the same run, measured alternately (best of 5 rounds);
    and a run with every perturbation of issue 11 section 4 at once."""
    from vgt_sym.perturbation import Perturbation

    pm = model.with_params()
    problem = Problem(task.t, res.q, res.qd, res.qdd, fd=fd)
    n = len(task.t) - 1
    out = []
    for integ in ("euler", "rk4"):
        best = {"baked": np.inf, "parametric": np.inf}
        for _ in range(5):
            for name, m in (("baked", model), ("parametric", pm)):
                t0 = time.perf_counter()
                simulate(m, problem, FixedGains(kp, kv), integ)
                best[name] = min(best[name], time.perf_counter() - t0)
        out.append(line(f"fixed gains, parametric step (with_params), {integ}",
                        f"{best['parametric'] * 1e3:.2f} ms",
                        f"{best['parametric'] / best['baked']:.2f}x baked "
                        f"({best['baked'] * 1e3:.2f} ms)"))
    pert = Perturbation(payload=1.0, model_error=-0.1, encoder_resolution=1e-6, force_limit=50.0)
    t_p = best_time(lambda: simulate(model, problem, FixedGains(kp, kv), perturbation=pert),
                    repeat=5)
    out.append(line("fixed gains, all four perturbations at once, euler",
                    f"{t_p * 1e3:.2f} ms", f"{n} steps, one C loop"))
    return out
