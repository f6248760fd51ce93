"""Figures of the case studies, as the paper's Figs. 4-9 (matplotlib, Agg; mm, s, N)."""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

import numpy as np

INTEGRATOR_NAMES = MappingProxyType({"euler": "explicit Euler",
                                     "semi_implicit": "semi-implicit Euler", "rk4": "RK4"})
STYLE = MappingProxyType({"fixed": ("tab:blue", "-"), "ga-oracle": ("tab:red", "--"),
                          "ga-causal": ("tab:green", ":")})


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


def draw_mechanism(model, q, path: Path) -> Path:
    """The mechanism at strokes ``q`` [m], drawn from the model's own kinematics (Eqs. 1-6):
    pivots, actuators, the top plate, the base frame, the angles alpha, beta, gamma, theta,
    the tool point O2 and each body's centre of mass (bodies 2-8). Saved as PNG (mm)."""
    plt = _plt()
    from matplotlib.patches import Arc

    q = np.asarray(q, dtype=float)
    alpha, beta, gamma, theta = model.passive(q)
    b, d = model.params.b, model.params.d
    s1, s2, s3 = q

    def u(a):
        return np.array([np.cos(a), np.sin(a)])

    A0, B0 = np.array([-b, 0.0]), np.array([b, 0.0])
    A11 = A0 + s1 * u(alpha)
    B11 = A0 + s3 * u(beta)
    O2 = A11 + d * u(theta)
    mm = 1e3
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    ax.plot(*(np.array([A0 - [0.03, 0], B0 + [0.03, 0]]).T * mm), color="0.6", lw=6,
            solid_capstyle="butt", zorder=0)
    ax.annotate("", xy=(70, 0), xytext=(0, 0), arrowprops=dict(arrowstyle="->", lw=1.2))
    ax.annotate("", xy=(0, 70), xytext=(0, 0), arrowprops=dict(arrowstyle="->", lw=1.2))
    ax.text(72, -10, "x", fontsize=11)
    ax.text(4, 70, "y", fontsize=11)
    ax.text(4, -22, "base frame origin\n(midpoint of A0 B0)", fontsize=7, color="0.3")
    links = [(A0, A11, "s1", "tab:blue"), (B0, B11, "s2", "tab:green"),
             (A0, B11, "s3 (diagonal)", "tab:orange")]
    for p0, p1, name, col in links:
        ax.plot(*(np.array([p0, p1]).T * mm), color=col, lw=3, label=f"actuator {name}")
    ax.plot(*(np.array([A11, B11]).T * mm), color="k", lw=5, label="top plate (body 8)")
    for name, p, off in (("A0", A0, (-22, -12)), ("B0", B0, (6, -12)), ("A11", A11, (-28, 4)),
                         ("B11", B11, (6, 4))):
        ax.plot(*(p * mm), "ko", ms=7, mfc="w", zorder=5)
        ax.annotate(name, p * mm, textcoords="offset points", xytext=off, fontsize=10)
    ax.plot(*(O2 * mm), "r*", ms=14, zorder=6)
    ax.annotate("O2 (tool point)", O2 * mm, textcoords="offset points", xytext=(-30, 10),
                color="r", fontsize=9)
    # Centres of mass, MODEL conventions: each along its actuator from the pivot it hangs on.
    rho = {k: v["rho_c"] for k, v in model.params.bodies.items()}
    com = {"2": A0 + rho["2"] * u(alpha), "3": A11 - rho["3"] * u(alpha),
           "4": B0 + rho["4"] * u(gamma), "5": B11 - rho["5"] * u(gamma),
           "6": A0 + rho["6"] * u(beta), "7": B11 - rho["7"] * u(beta),
           "8": A11 + rho["8"] * u(theta)}
    for k, p in com.items():
        ax.plot(*(p * mm), "D", color="purple", ms=5, zorder=6)
        ax.annotate(k, p * mm, textcoords="offset points", xytext=(5, -9), color="purple",
                    fontsize=8)
    ax.plot([], [], "D", color="purple", ms=5, label="centre of mass of body i")

    def arc(center, r, a, name, col):
        lo, hi = sorted((0.0, np.degrees(a)))
        ax.add_patch(Arc(center * mm, 2 * r, 2 * r, theta1=lo, theta2=hi, color=col, lw=1))
        ax.plot(*(np.array([center, center + (r / mm) * 1.25 * u(0.0)]).T * mm), color=col,
                lw=0.6, ls=":")
        ax.annotate(name, (center + (r / mm) * 1.05 * u(a / 2)) * mm, color=col, fontsize=11)

    arc(A0, 45, alpha, "alpha", "tab:blue")
    arc(A0, 80, beta, "beta", "tab:orange")
    arc(B0, 40, gamma, "gamma", "tab:green")
    arc(A11, 55, theta, "theta", "k")
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(f"VGT at q = ({s1:.3f}, {s2:.3f}, {s3:.3f}) m: all angles from the +x axis",
                 fontsize=10)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3)
    ax.grid(alpha=0.2)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
