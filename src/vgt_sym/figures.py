"""Figures of the case studies, as the paper's Figs. 4-9 (matplotlib, Agg; mm, s, N)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

INTEGRATOR_NAMES = {"euler": "explicit Euler", "semi_implicit": "semi-implicit Euler",
                    "rk4": "RK4"}
STYLE = {"fixed": ("tab:blue", "-"), "ga-oracle": ("tab:red", "--"),
         "ga-causal": ("tab:green", ":")}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_case(runs: list, out_dir: Path, stem: str) -> dict[str, Path]:
    """Desired vs actual path (Figs. 4, 7), absolute error (Figs. 5, 8) and actuator forces
    (Figs. 6, 9) of one case, one curve per controller. Returns the PNG paths."""
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    case = runs[0].case
    paths = {}

    fig, ax = plt.subplots(figsize=(6, 5))
    task = runs[0].task
    ax.plot(task.p[:, 0] * 1e3, task.p[:, 1] * 1e3, "k-", lw=3, alpha=0.3, label="desired")
    for r in runs:
        c, ls = STYLE[r.controller]
        ax.plot(r.p_actual[:, 0] * 1e3, r.p_actual[:, 1] * 1e3, color=c, ls=ls, lw=1,
                label=f"actual, {r.controller}")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    ax.set_title(f"{case}: trajectory tracking ({INTEGRATOR_NAMES[runs[0].integrator]} plant)")
    paths["path"] = out_dir / f"{stem}_path.png"
    fig.tight_layout()
    fig.savefig(paths["path"], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in runs:
        c, ls = STYLE[r.controller]
        ax.semilogy(r.task.t, np.maximum(r.error * 1e3, 1e-7), color=c, ls=ls, lw=0.8,
                    label=f"{r.controller}: max {r.metrics['max_error_mm']:.4f} mm, "
                          f"RMS {r.metrics['rms_error_mm']:.4f} mm")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|e| [mm] (log)")
    ax.set_title(f"{case}: absolute position error of the tool point")
    ax.legend(fontsize=8)
    paths["error"] = out_dir / f"{stem}_error.png"
    fig.tight_layout()
    fig.savefig(paths["error"], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for r in runs:
        c, ls = STYLE[r.controller]
        for i, ax in enumerate(axes):
            ax.plot(r.task.t[:-1], r.sim.F[:, i], color=c, ls=ls, lw=0.6, label=r.controller)
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"F{i + 1} [N]" + (" (diagonal)" if i == 2 else ""))
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"{case}: actuator forces (F3: the diagonal actuator, as Figs. 6, 9)")
    paths["force"] = out_dir / f"{stem}_force.png"
    fig.tight_layout()
    fig.savefig(paths["force"], dpi=110)
    plt.close(fig)
    return paths
