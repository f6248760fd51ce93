"""Issue 2's benchmark: codegen time, single-state and batched M + C against lambdify."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import vgt_sym
from codegen.numpy_forms import NumpyForms

from .common import best_time, line

ROOT = Path(__file__).resolve().parent.parent


def run() -> list[str]:
    out = ["## Model: codegen, M + C latency and throughput (baseline: sympy.lambdify to NumPy)"]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "codegen", "--out", str(Path(tmp) / "g")],
                       cwd=ROOT, check=True, capture_output=True)
        wall = time.perf_counter() - t0
        out.append(line("make codegen (python -m codegen), wall", f"{wall:.2f} s"))

    model = vgt_sym.load()
    forms = NumpyForms(ROOT / "generated")
    q = np.array([0.27, 0.26, 0.38])
    qd = np.array([0.1, -0.2, 0.05])

    t_pub = best_time(lambda: model.mc(q, qd), repeat=5, number=20000)
    buf = model.buffer("vgt_mc")
    bq, bqd = buf.inputs

    def buffered():
        bq[:] = q
        bqd[:] = qd
        buf()

    t_buf = best_time(buffered, repeat=5, number=50000)
    t_trig = best_time(buf, repeat=5, number=50000)
    q1, qd1 = q[None, :], qd[None, :]
    t_lam = best_time(lambda: forms.mc(q1, qd1), repeat=5, number=500)
    out.append(line("single M+C, public model.mc(q, qd)", f"{t_pub * 1e6:.2f} us",
                    f"{t_lam / t_pub:.0f}x lambdify"))
    out.append(line("single M+C, model.buffer('vgt_mc') incl. writing q, qd",
                    f"{t_buf * 1e6:.2f} us",
                    f"{t_lam / t_buf:.0f}x lambdify"))
    out.append(line("single M+C, model.buffer('vgt_mc') call only", f"{t_trig * 1e6:.2f} us",
                    f"{t_lam / t_trig:.0f}x lambdify"))
    out.append(line("single M+C, baseline lambdify (cse=True) to NumPy", f"{t_lam * 1e6:.1f} us"))

    n = 100_000
    rng = np.random.default_rng(0)
    qs = rng.uniform(model.params.s_min, model.params.s_max, size=(n, 3))
    qds = rng.uniform(-0.5, 0.5, size=(n, 3))
    model.mc(qs[:10], qds[:10])
    t_batch = best_time(lambda: model.mc(qs, qds), repeat=3)
    t_lam_b = best_time(lambda: forms.mc(qs, qds), repeat=3)
    out.append(line(f"batched M+C, model.mc on N={n}", f"{n / t_batch / 1e6:.2f} M states/s",
                    f"{t_lam_b / t_batch:.1f}x lambdify"))
    out.append(line(f"batched M+C, baseline lambdify vectorized N={n}",
                    f"{n / t_lam_b / 1e6:.2f} M states/s"))
    out += parametric_lines(model, q, qd, qs, qds)
    return out


def parametric_lines(model, q, qd, qs, qds) -> list[str]:
    """The parametric model (issue 10, section 1; goal: at most 1.5x the baked cost) at the
    file's parameters against the baked model, each measurement alternating between the two
    (best of 5 rounds) so that the ratio does not depend on what else the machine did."""
    out = ["", "## Parametric model: model.with_params (vgt_p_*, p bound once) against baked"]
    t_make = best_time(lambda: model.with_params(b=0.15, m8=1.6), repeat=5, number=20)
    pm = model.with_params()

    def calls(m):
        buf = m.buffer("vgt_mc")
        bq, bqd = buf.inputs[:2]  # a parametric buffer's third input, p, is written once

        def buffered():
            bq[:] = q
            bqd[:] = qd
            buf()

        m.mc(q, qd)
        m.mc(qs[:10], qds[:10])
        return [(lambda: m.mc(q, qd), 20000), (buffered, 50000), (buf, 50000),
                (lambda: m.mc(qs, qds), 1)]

    pairs = list(zip(calls(model), calls(pm)))
    best = [[float("inf"), float("inf")] for _ in pairs]
    for _ in range(5):
        for k, ((fb, nb), (fp, np_)) in enumerate(pairs):
            best[k][0] = min(best[k][0], best_time(fb, repeat=1, number=nb))
            best[k][1] = min(best[k][1], best_time(fp, repeat=1, number=np_))
    n = len(qs)
    out.append(line("model.with_params(b=..., m8=...) (checks, binds p)",
                    f"{t_make * 1e3:.2f} ms"))
    names = ("single M+C, public pm.mc(q, qd)",
             "single M+C, pm.buffer('vgt_mc') incl. writing q, qd",
             "single M+C, pm.buffer('vgt_mc') call only", f"batched M+C, pm.mc on N={n}")
    ratios = []
    for k, (name, (tb, tp)) in enumerate(zip(names, best)):
        value = f"{n / tp / 1e6:.2f} M states/s" if k == 3 else f"{tp * 1e6:.2f} us"
        baked = f"{n / tb / 1e6:.2f} M/s" if k == 3 else f"{tb * 1e6:.2f} us"
        ratios.append(tp / tb)
        out.append(line(name, value, f"{tp / tb:.2f}x baked cost (baked {baked})"))
    worst = max(ratios)
    out.append(line("goal: parametric at most 1.5x the baked cost",
                    "met" if worst <= 1.5 else "not met", f"worst {worst:.2f}x"))
    return out
