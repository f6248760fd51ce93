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
    out += parametric_lines(model, q, qd, qs, qds, t_pub, t_buf, t_trig, t_batch)
    return out


def parametric_lines(model, q, qd, qs, qds, t_pub, t_buf, t_trig, t_batch) -> list[str]:
    """The parametric model (issue 10, section 1; goal: at most 1.5x the baked cost) at the
    file's parameters, against the baked lines above."""
    out = ["", "## Parametric model: model.with_params (vgt_p_*, p bound once) against baked"]
    t_make = best_time(lambda: model.with_params(b=0.15, m8=1.6), repeat=5, number=20)
    pm = model.with_params()
    pm.mc(q, qd)
    t_pub_p = best_time(lambda: pm.mc(q, qd), repeat=5, number=20000)
    buf = pm.buffer("vgt_mc")
    bq, bqd = buf.inputs[:2]  # the third input, p, is written once

    def buffered():
        bq[:] = q
        bqd[:] = qd
        buf()

    t_buf_p = best_time(buffered, repeat=5, number=50000)
    t_trig_p = best_time(buf, repeat=5, number=50000)
    pm.mc(qs[:10], qds[:10])
    t_batch_p = best_time(lambda: pm.mc(qs, qds), repeat=3)
    n = len(qs)
    out.append(line("model.with_params(b=..., m8=...) (checks, binds p)",
                    f"{t_make * 1e3:.2f} ms"))
    out.append(line("single M+C, public pm.mc(q, qd)", f"{t_pub_p * 1e6:.2f} us",
                    f"{t_pub_p / t_pub:.2f}x baked cost"))
    out.append(line("single M+C, pm.buffer('vgt_mc') incl. writing q, qd",
                    f"{t_buf_p * 1e6:.2f} us", f"{t_buf_p / t_buf:.2f}x baked cost"))
    out.append(line("single M+C, pm.buffer('vgt_mc') call only", f"{t_trig_p * 1e6:.2f} us",
                    f"{t_trig_p / t_trig:.2f}x baked cost"))
    out.append(line(f"batched M+C, pm.mc on N={n}", f"{n / t_batch_p / 1e6:.2f} M states/s",
                    f"{t_batch_p / t_batch:.2f}x baked cost"))
    worst = max(t_pub_p / t_pub, t_buf_p / t_buf, t_trig_p / t_trig, t_batch_p / t_batch)
    out.append(line("goal: parametric at most 1.5x the baked cost",
                    "met" if worst <= 1.5 else "not met", f"worst {worst:.2f}x"))
    return out
