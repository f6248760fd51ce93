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
    return out
