"""Issue 10, section 4: batched M + C on every core against one thread (goal: >= 1.8x on the
project's 2-core machine), the single-core scalar rate it started from, and the smallest
batches that are split (vgt_sym.parallel.min_rows).

The machine may be shared: each figure is measured in several rounds that alternate between the
settings compared, and both the best and the median round are printed.
"""

from __future__ import annotations

import os
import statistics
import time
from functools import partial

import numpy as np

import vgt_sym
from vgt_sym import parallel

from .common import line

N = 100_000
ROUNDS = 7


def _rounds(fns: list, number: int = 1, rounds: int = ROUNDS, cpu: list | None = None
            ) -> list[list[float]]:
    """Per-call wall times of each fn in ``fns``, ``rounds`` rounds, alternating between them
    (and, into ``cpu`` if given, the process's CPU time per call: all its threads)."""
    times: list[list[float]] = [[] for _ in fns]
    if cpu is not None:
        cpu[:] = [[] for _ in fns]
    for _ in range(rounds):
        for k, fn in enumerate(fns):
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(number):
                fn()
            times[k].append((time.perf_counter() - t0) / number)
            if cpu is not None:
                cpu[k].append((time.process_time() - c0) / number)
    return times


def run() -> list[str]:
    model = vgt_sym.load()
    cores = parallel.available_cores()
    out = [f"## Every core: batched M+C on 1 thread vs all {cores} cores (vgt_sym.parallel)"]
    # Other processes take cores from the threads (with autogroup scheduling a whole busy
    # session can): the load says how far the ratio below is the machine's, not the code's.
    out.append(line("machine load at start (1-minute average)", f"{os.getloadavg()[0]:.2f}",
                    f"on {os.cpu_count()} cores; a ratio needs the cores free"))
    rng = np.random.default_rng(0)
    qs = rng.uniform(model.params.s_min, model.params.s_max, size=(N, 3))
    qds = rng.uniform(-0.5, 0.5, size=(N, 3))
    one, every = model.data(threads=1), model.data(threads=cores)
    model.mc(qs, qds, data=one)
    model.mc(qs, qds, data=every)
    # the scalar reference: the driver's plain C loop over vgt_mc on the calling thread only
    ev = parallel.Driver(model).evaluator("vgt_mc")
    cpu: list = []
    t_loop, t_one, t_every = _rounds([lambda: ev([qs, qds], 1),
                                      lambda: model.mc(qs, qds, data=one),
                                      lambda: model.mc(qs, qds, data=every)], cpu=cpu)
    best = [min(t) for t in (t_loop, t_one, t_every)]
    med = [statistics.median(t) for t in (t_loop, t_one, t_every)]

    def rate(t: float) -> str:
        return f"{N / t / 1e6:.2f} M states/s"

    out.append(line("plain C loop over vgt_mc, one thread (reference)",
                    f"{best[0] / N * 1e9:.0f} ns/state",
                    f"{rate(best[0])}; median {med[0] / N * 1e9:.0f} ns/state"))
    out.append(line(f"batched M+C, model.mc N={N}, threads=1", rate(best[1]),
                    f"best of {ROUNDS}; median {rate(med[1])}"))
    out.append(line(f"batched M+C, model.mc N={N}, threads={cores}", rate(best[2]),
                    f"best of {ROUNDS}; median {rate(med[2])}"))
    ratio_best, ratio_med = best[1] / best[2], med[1] / med[2]
    goal = "met" if ratio_best >= 1.8 else "not met"
    out.append(line(f"ratio threads={cores} / threads=1", f"{ratio_best:.2f}x",
                    f"median {ratio_med:.2f}x; goal >= 1.8x on 2 cores: {goal}"
                    + ("" if cores >= 2 else " (this machine lets the process use 1 core)")))
    c_one, c_every = (statistics.median(c) / N * 1e9 for c in cpu[1:])
    # CPU time does not depend on what else the machine runs (wall time does): the work the
    # threads add, and what 2 free cores would give
    out.append(line("CPU time per state, threads=1 / all threads summed",
                    f"{c_one:.0f} / {c_every:.0f} ns",
                    f"medians: all threads together use {c_every / c_one:.2f}x the CPU of one"))
    out += _small_batches(model, cores)
    return out


def _small_batches(model, cores: int) -> list[str]:
    """The smallest batches that are split (2 x vgt_sym.parallel.min_rows rows: 2 threads) of
    the cheapest functions and of M + C: the threads must not make them slower."""
    out = []
    rng = np.random.default_rng(1)
    ops = {e["name"]: e["ops_cse"] for e in model.manifest["functions"]}
    for name in ("closure", "fk", "mc"):
        n = 2 * parallel.min_rows(ops[f"vgt_{name}"])
        q = rng.uniform(model.params.s_min, model.params.s_max, size=(n, 3))
        args = (q,) if name != "mc" else (q, np.zeros_like(q))
        f = getattr(model, name)
        one, every = model.data(threads=1), model.data(threads=cores)
        f(*args, data=one)
        f(*args, data=every)
        t1, tn = _rounds([partial(f, *args, data=one), partial(f, *args, data=every)],
                         number=20)
        b1, bn = min(t1), min(tn)
        m1, mn = statistics.median(t1), statistics.median(tn)
        out.append(line(f"smallest split batch: {name} N={n}, threads=1 / {cores}",
                        f"{b1 * 1e6:.0f} / {bn * 1e6:.0f} us", f"{b1 / bn:.2f}x (median "
                        f"{m1 / mn:.2f}x)"))
    return out
