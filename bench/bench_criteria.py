"""Whole-trajectory redundancy resolution by criteria (issue 11): one IPOPT NLP per case at
1 ms over a C2 spline theta(t), warm started from Eq. 19 (vgt_sym.redundancy.criteria).

Each line is one solve (the NLP is built per call, so every solve includes building it), with
Eq. 19's resolution given as the warm start; the note has the CPU time of the process (the
wall time is longer on a shared machine), IPOPT's iterations and the RMS force of the desired
motion against Eq. 19's. Goal: each NLP in at most 10 s (wall).
"""

from __future__ import annotations

import time

import vgt_sym
from vgt_sym import redundancy, trajectories
from vgt_sym.redundancy.criteria import force_metrics, resolve_criteria_trajectory

from .common import line

RUNS = (("force", None), ("singularity", None),
        ("force=1,joint-limits=1", {"force": 1.0, "joint-limits": 1.0}))


def run() -> list[str]:
    out = ["## Redundancy resolution by criteria: one NLP per case at 1 ms (warm start Eq. 19)"]
    model = vgt_sym.load()
    worst = 0.0
    for case in ("case1", "case2"):
        task = trajectories.CASES[case](1e-3)
        eq19 = redundancy.resolve_trajectory(model, task)
        f19 = force_metrics(model, eq19)
        for label, w in RUNS:
            t0, c0 = time.perf_counter(), time.process_time()
            r = resolve_criteria_trajectory(model, task, criterion=label if w is None else
                                            "force", weights=w, warm=eq19)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            worst = max(worst, wall)
            fm = force_metrics(model, r)
            out.append(line(f"{case} (N={len(task)}), --criterion {label}" if w is None else
                            f"{case} (N={len(task)}), --weights {label}", f"{wall:.2f} s",
                            f"cpu {cpu:.2f} s, {r.stats['ipopt_iterations']} it, RMS F "
                            f"{fm['rms_force_N']:.4f} N "
                            f"({100 * (fm['rms_force_N'] / f19['rms_force_N'] - 1):+.2f} % vs "
                            f"Eq. 19), max det J {fm['max_det_j']:.3f}"))
    out.append(line("goal: each whole-trajectory NLP in at most 10 s",
                    "met" if worst <= 10.0 else "NOT met", f"worst {worst:.2f} s"))
    return out
