"""Issue 10 section 4: a small Monte-Carlo sweep, serial against 2 Dask workers.

The sweep: {case1, case2} x {fixed, ga-causal} x SEEDS seeds, each task a full
``run_case`` (its redundancy resolution included), as ``make studies`` runs them. Serial: the
same task function (:func:`vgt_sym.sweep.tasks.evaluate`) point after point in this process.
Two workers: :func:`vgt_sym.sweep.engine.run_sweep` on a 2-process ``LocalCluster``, once
including the cluster's start (what ``vgt-sym sweep --workers 2`` costs) and once on a cluster
already running with the model loaded in its workers (the steady-state rate a long sweep has).
The rows must equal the serial ones bit for bit (every metric but the wall times).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import vgt_sym
from vgt_sym import ga
from vgt_sym.sweep import engine, spec, tasks

from .common import line

SEEDS = 4
ROUNDS = 3
GOAL = 1 / 1.7  #: 2 workers in at most this fraction of the serial time


def _load_ga() -> None:
    ga.library(vgt_sym.load())  # (returns nothing: a ctypes library does not pickle)


def _same(frame, serial: list[dict]) -> bool:
    names = [n for n, _ in tasks.METRICS["run"] if n not in tasks.TIMINGS]
    got = frame.sort_values("task")
    return all(getattr(r, n) == s[n] for r, s in zip(got.itertuples(), serial) for n in names)


def run() -> list[str]:
    import dask
    from distributed import Client, LocalCluster

    out = ["## Sweep: a small Monte-Carlo, serial against 2 Dask workers"]
    model = vgt_sym.load()
    ga.library(model)  # compiled (or taken from the cache) before any clock starts
    sp = spec.parse({"sweep": {"study": "run"},
                     "axes": {"case": ["case1", "case2"], "controller": ["fixed", "ga-causal"],
                              "seed": {"range": [0, SEEDS]}}}, "bench")
    serial_times, warm_times, busy = [], [], []
    with tempfile.TemporaryDirectory(prefix="vgt_sym-bench-sweep-") as tmp:
        t0 = time.perf_counter()
        engine.run_sweep(sp, Path(tmp) / "cold", model=model, workers=2, figure=False)
        t_cold = time.perf_counter() - t0
        with dask.config.set(dict(engine.LOCAL_CONFIG)):  # as the sweep's own cluster
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40,
                                   scheduler_kwargs=dict(engine.LOCAL_SCHEDULER))
        with cluster:
            warm = spec.parse({"sweep": {"study": "run"},
                               "axes": {"case": "case1", "controller": "fixed", "dt": 0.01,
                                        "seed": [0, 1]}}, "warm-up")
            # each worker loads the model once (as any long sweep's first tasks do)
            engine.run_sweep(warm, Path(tmp) / "warmup", model=model,
                             scheduler=cluster.scheduler_address, figure=False)
            with Client(cluster) as client:  # the GA library too, on every worker
                client.run(_load_ga)
            # serial and parallel alternately, best of ROUNDS each: the machine's other load
            # comes and goes, and alternating exposes both modes to it alike
            for k in range(ROUNDS):
                t0 = time.perf_counter()
                serial = [tasks.evaluate(model, "run", p) for p in sp.points()]
                serial_times.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                engine.run_sweep(sp, Path(tmp) / f"warm{k}", model=model,
                                 scheduler=cluster.scheduler_address, figure=False)
                warm_times.append(time.perf_counter() - t0)
                rows = pd_read(Path(tmp) / f"warm{k}")
                # how busy the two workers were: their tasks' own wall over 2 x the sweep's
                busy.append(float(rows["wall_s"].sum()) / (2 * warm_times[-1]))
        same = _same(pd_read(Path(tmp) / "cold"), serial) and all(
            _same(pd_read(Path(tmp) / f"warm{k}"), serial) for k in range(ROUNDS))
    t_serial, t_warm = min(serial_times), min(warm_times)
    out.append(line(f"serial, one process ({sp.n_tasks} tasks: {SEEDS} seeds x 2 x 2)",
                    f"{t_serial:.2f} s", f"best of {ROUNDS}: "
                    + " ".join(f"{t:.1f}" for t in serial_times)))
    out.append(line("2 workers, cluster already running", f"{t_warm:.2f} s",
                    f"{t_warm / t_serial:.3f} of serial ({t_serial / t_warm:.2f}x); best of "
                    f"{ROUNDS}: " + " ".join(f"{t:.1f}" for t in warm_times)))
    out.append(line("2 workers, LocalCluster started by the sweep (once)", f"{t_cold:.2f} s",
                    f"{t_cold / t_serial:.3f} of serial ({t_serial / t_cold:.2f}x)"))
    out.append(line("  the workers' tasks' wall over 2 x the sweep's wall",
                    f"{max(busy):.1%}", "(below 100 %: idle workers or engine overhead)"))
    load = os.getloadavg()[0]
    out.append(line("  load average of the machine at the end (1 min)", f"{load:.2f}",
                    "(above ~0.5, other processes share the 2 cores and slow the workers)"))
    out.append(line("rows equal the serial ones (bitwise, wall times aside)",
                    "yes" if same else "NO"))
    verdict = "met" if t_warm <= GOAL * t_serial else "not met"
    out.append(line(f"goal: 2 workers in at most 1/1.7 = {GOAL:.3f} of serial", verdict,
                    f"{t_warm / t_serial:.3f} running cluster, {t_cold / t_serial:.3f} "
                    "with its start"))
    return out


def pd_read(path: Path):
    import pandas as pd

    return pd.read_parquet(path)
