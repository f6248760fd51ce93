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

SEEDS = 6
GOAL = 1 / 1.7  #: 2 workers in at most this fraction of the serial time


def _load_ga() -> None:
    ga.library(vgt_sym.load())  # (returns nothing: a ctypes library does not pickle)


def _same(frame, serial: list[dict]) -> bool:
    names = [n for n, _ in tasks.METRICS["run"] if n not in tasks.TIMINGS]
    got = frame.sort_values("task")
    return all(getattr(r, n) == s[n] for r, s in zip(got.itertuples(), serial) for n in names)


def run() -> list[str]:
    from distributed import Client, LocalCluster

    out = ["## Sweep: a small Monte-Carlo, serial against 2 Dask workers"]
    model = vgt_sym.load()
    ga.library(model)  # compiled (or taken from the cache) before any clock starts
    sp = spec.parse({"sweep": {"study": "run"},
                     "axes": {"case": ["case1", "case2"], "controller": ["fixed", "ga-causal"],
                              "seed": {"range": [0, SEEDS]}}}, "bench")
    t0 = time.perf_counter()
    serial = [tasks.evaluate(model, "run", p) for p in sp.points()]
    t_serial = time.perf_counter() - t0
    out.append(line(f"serial, one process ({sp.n_tasks} tasks: {SEEDS} seeds x 2 x 2)",
                    f"{t_serial:.2f} s", f"{t_serial / sp.n_tasks * 1e3:.0f} ms/task"))
    with tempfile.TemporaryDirectory(prefix="vgt_sym-bench-sweep-") as tmp:
        t0 = time.perf_counter()
        engine.run_sweep(sp, Path(tmp) / "cold", model=model, workers=2, figure=False)
        t_cold = time.perf_counter() - t0
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=40,
                          scheduler_kwargs=dict(engine.LOCAL_SCHEDULER)) as cluster:
            warm = spec.parse({"sweep": {"study": "run"},
                               "axes": {"case": "case1", "controller": "fixed", "dt": 0.01,
                                        "seed": [0, 1]}}, "warm-up")
            # each worker loads the model once (as any long sweep's first tasks do)
            engine.run_sweep(warm, Path(tmp) / "warmup", model=model,
                             scheduler=cluster.scheduler_address, figure=False)
            with Client(cluster) as client:  # the GA library too, on every worker
                client.run(_load_ga)
            t0 = time.perf_counter()
            engine.run_sweep(sp, Path(tmp) / "warm", model=model,
                             scheduler=cluster.scheduler_address, figure=False)
            t_warm = time.perf_counter() - t0
        import pandas as pd

        warm_rows = pd.read_parquet(Path(tmp) / "warm")
        same = _same(pd.read_parquet(Path(tmp) / "cold"), serial) and _same(warm_rows, serial)
        # how busy the two workers were: their tasks' own wall times over 2 x the sweep's
        busy = float(warm_rows["wall_s"].sum()) / (2 * t_warm)
    out.append(line("2 workers, LocalCluster started by the sweep", f"{t_cold:.2f} s",
                    f"{t_cold / t_serial:.3f} of serial ({t_serial / t_cold:.2f}x)"))
    out.append(line("2 workers, cluster already running", f"{t_warm:.2f} s",
                    f"{t_warm / t_serial:.3f} of serial ({t_serial / t_warm:.2f}x)"))
    out.append(line("  the workers' tasks' wall over 2 x the sweep's wall", f"{busy:.1%}",
                    "(below 100 %: idle workers or engine overhead)"))
    load = os.getloadavg()[0]
    out.append(line("  load average of the machine at the end (1 min)", f"{load:.2f}",
                    "(other processes share the 2 cores: the ratios need an idle machine)"))
    out.append(line("rows equal the serial ones (bitwise, wall times aside)",
                    "yes" if same else "NO"))
    verdict = "met" if t_warm <= GOAL * t_serial else "not met"
    out.append(line(f"goal: 2 workers in at most 1/1.7 = {GOAL:.3f} of serial", verdict,
                    f"{t_warm / t_serial:.3f} running cluster, {t_cold / t_serial:.3f} "
                    "with its start"))
    return out
