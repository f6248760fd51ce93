"""Figures of the case studies (paper Figs. 4-9) and of the redundancy resolution (matplotlib,
Agg; shown in mm, deg, s, N, computed in SI).

:func:`plot_case` draws, for one path and one plant integrator, one figure of each kind with
one panel (or curve) per controller, named ``<stem>_<kind>.png``, where ``stem`` names the path
and the integrator (two integrators never overwrite each other's figures):

* ``path``: the tracked path coloured by the tracking error on a log scale (Figs. 4, 7): the
  errors are micrometres, so desired and actual paths lie on each other at any useful scale;
  the colour shows where along the path the error is, and the largest error is marked;
* ``error``: |e(t)| on a log scale (Figs. 5, 8);
* ``force``: the actuator forces, one block per controller (Figs. 6, 9), scaled to the signal
  after the start, with a narrow panel of the start at full scale beside it where the start
  is off that scale (case 2 starts with about 200 N: the robot is at rest while the path is
  not); a force off scale at the last step is marked;
* ``theta``: the orientation drift theta(q(t)) - theta_d(t): the task fixes (x, y) only.

:func:`plot_resolution` draws the redundancy resolution (Eq. 19): each stroke against its
limits and theta(t) inside the band of orientations that keep every stroke in its limits.
"""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

import numpy as np

INTEGRATOR_NAMES = MappingProxyType({"euler": "explicit Euler",
                                     "semi_implicit": "semi-implicit Euler", "rk4": "RK4"})
COLORS = MappingProxyType({"fixed": "tab:blue", "ga-oracle": "tab:red",
                           "ga-causal": "tab:green", "lqr": "tab:purple"})
#: The start left out of the forces' scale [s] (at most this, and at most 5 % of the run).
FORCE_START = 0.1
DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _integrator(runs: list) -> str:
    return INTEGRATOR_NAMES.get(runs[0].integrator, runs[0].integrator)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    return path


def plot_case(runs: list, out_dir: Path, stem: str) -> dict[str, Path]:
    """The path, error, force and orientation-drift figures of one path (``runs``: CaseRuns of
    the same task and integrator, one per controller), as ``out_dir/<stem>_<kind>.png``.
    Returns ``{kind: path}`` in the order path, error, force, theta."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return {"path": _path_figure(runs, out_dir / f"{stem}_path.png"),
            "error": _error_figure(runs, out_dir / f"{stem}_error.png"),
            "force": _force_figure(runs, out_dir / f"{stem}_force.png"),
            "theta": _theta_figure(runs, out_dir / f"{stem}_theta.png")}


def _path_figure(runs: list, path: Path) -> Path:
    """Top row: each controller's tool path coloured by |e| (log scale shared by the panels),
    the largest error circled. Bottom row: a zoom around that sample, a few errors wide, with
    the desired path, the actual one and the error vector at that instant."""
    plt = _plt()
    from matplotlib.colors import LogNorm

    n = len(runs)
    task = runs[0].task
    span = np.ptp(task.p, axis=0)
    aspect = float(np.clip(span[1] / max(span[0], 1e-9), 0.3, 1.5))
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n + 1.3, 4.2 * aspect + 4.3), squeeze=False,
                             layout="constrained",
                             gridspec_kw={"height_ratios": [4.2 * aspect, 3.0]})
    errors = np.concatenate([r.error for r in runs]) * 1e3
    vmax = float(errors.max())
    positive = errors[errors > 0]
    # the lowest decade shown: the 1st percentile, at most 4 decades below the largest error
    vmin = max(float(np.percentile(positive, 1)) if len(positive) else vmax / 1e4, vmax / 1e4)
    norm = LogNorm(vmin=vmin, vmax=vmax)
    for j, r in enumerate(runs):
        ax, zoom = axes[0, j], axes[1, j]
        p = r.p_actual * 1e3
        e = r.error * 1e3
        # (the desired path is not drawn here: micrometres away, the actual path covers it)
        ax.add_collection(_coloured_line(p, e, norm, 3.0))
        ax.autoscale_view()
        k = int(np.argmax(r.error))
        ax.plot(*p[0], marker=">", color="k", ms=8, zorder=4, ls="none")
        ax.annotate("start", p[0], textcoords="offset points", xytext=(-8, -14), fontsize=8)
        ax.plot(*p[k], marker="o", mfc="none", mec="tab:red", ms=12, mew=1.8, zorder=5)
        ax.set_title(f"{r.controller}: max {r.metrics['max_error_mm']:.4f} mm, "
                     f"RMS {r.metrics['rms_error_mm']:.4f} mm", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.grid(alpha=0.2)
        _zoom(zoom, task.p * 1e3, p, e, k, norm, float(r.task.t[k]))
    axes[0, 0].set_ylabel("y [mm]")
    axes[1, 0].set_ylabel("y [mm]")
    sm = plt.cm.ScalarMappable(norm=norm, cmap="viridis")
    fig.colorbar(sm, ax=axes[0].tolist(), shrink=0.9, label="tracking error |e| [mm] (log)")
    fig.suptitle(f"{runs[0].case}: the tool path coloured by its tracking error "
                 f"({_integrator(runs)} plant)\nbelow: a zoom at the largest error", fontsize=11)
    return _save(fig, path)


def _coloured_line(p: np.ndarray, e: np.ndarray, norm, width: float, keep=None):
    """A LineCollection of the path ``p`` (N, 2) whose segment colours are the larger error of
    their two ends (``keep``: a mask of the segments to draw)."""
    from matplotlib.collections import LineCollection

    seg = np.stack([p[:-1], p[1:]], axis=1)
    c = np.maximum(e[:-1], e[1:])
    if keep is not None:
        seg, c = seg[keep], c[keep]
    lc = LineCollection(seg, cmap="viridis", norm=norm, linewidths=width, capstyle="round")
    lc.set_array(np.clip(c, norm.vmin, None))
    return lc


def _crossing(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Which segments of the path ``p`` (N, 2) have a bounding box meeting the box [lo, hi]."""
    a, b = p[:-1], p[1:]
    return ((np.minimum(a, b) <= hi) & (np.maximum(a, b) >= lo)).all(axis=1)


def _zoom(ax, p_d: np.ndarray, p: np.ndarray, e: np.ndarray, k: int, norm, t_k: float) -> None:
    from matplotlib.collections import LineCollection
    from matplotlib.ticker import MaxNLocator

    half = max(2.5 * float(e[k]), 1e-4)  # mm
    c = 0.5 * (p[k] + p_d[k])
    lo, hi = c - 1.5 * half, c + 1.5 * half
    seg_in = _crossing(p, lo, hi)
    d_in = _crossing(p_d, lo, hi)
    ax.add_collection(LineCollection(np.stack([p_d[:-1], p_d[1:]], axis=1)[d_in], colors="k",
                                     linewidths=1.0, linestyles="--"))
    ax.plot([], [], "k--", lw=1.0, label="desired path")
    ax.add_collection(_coloured_line(p, e, norm, 2.5, keep=seg_in))
    ax.plot([], [], color="tab:olive", lw=2.5, label="actual path (colour: |e|)")
    ax.annotate("", xy=p[k], xytext=p_d[k],
                arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.5))
    ax.plot(*p_d[k], "o", color="k", ms=4, label=f"desired at t = {t_k:.3g} s")
    ax.plot(*p[k], "o", color="tab:red", ms=4, label=f"actual, |e| = {e[k]:.4f} mm")
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False)
    ax.xaxis.set_major_locator(MaxNLocator(4))
    ax.yaxis.set_major_locator(MaxNLocator(5))
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [mm]")
    ax.grid(alpha=0.2)
    ax.set_title(f"zoom at the largest error ({2 * half:.3g} mm wide)", fontsize=8)
    ax.legend(fontsize=6.5, loc="best")


def _error_figure(runs: list, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.0 + 0.2 * len(runs)), layout="constrained")
    for r in runs:
        # |e| = 0 at t = 0 (the robot starts on the path) has no logarithm: floored at 1 nm
        ax.semilogy(r.task.t, np.maximum(r.error * 1e3, 1e-6), color=COLORS.get(r.controller),
                    lw=0.6, alpha=0.85,
                    label=f"{r.controller}: max {r.metrics['max_error_mm']:.4f} mm, "
                          f"RMS {r.metrics['rms_error_mm']:.4f} mm")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|e| [mm] (log)")
    ax.set_title(f"{runs[0].case}: position error of the tool point ({_integrator(runs)} "
                 "plant)", fontsize=10)
    ax.grid(alpha=0.25, which="both", lw=0.4)
    fig.legend(fontsize=8, loc="outside lower center", ncol=1, frameon=False)
    return _save(fig, path)


def _force_scale(runs: list, i: int, k0: int) -> tuple[float, float]:
    """y-limits of actuator i for the forces from step k0 on, without the last step."""
    vals = np.concatenate([r.sim.F[k0:-1, i] if len(r.sim.F) > k0 + 1 else r.sim.F[:, i]
                           for r in runs])
    lo, hi = float(vals.min()), float(vals.max())
    pad = 0.08 * max(hi - lo, 1e-9)
    return lo - pad, hi + pad


def _force_figure(runs: list, path: Path) -> Path:
    """One block per controller, one row per actuator, at the scale of the signal after the
    start (shared by the controllers). Where the start is off that scale (case 2), each row
    has a narrow panel of the first ``FORCE_START`` s at full scale beside the rest."""
    plt = _plt()
    n = len(runs)
    t = runs[0].task.t
    duration = float(t[-1] - t[0])
    skip = min(FORCE_START, 0.05 * duration)
    k0 = max(1, int(np.searchsorted(t, t[0] + skip)))  # the steps 0 .. k0 - 1 are "the start"
    scale = [_force_scale(runs, i, k0) for i in range(3)]
    split = any(not (scale[i][0] <= r.sim.F[:k0, i].min() and r.sim.F[:k0, i].max()
                     <= scale[i][1] + 0.5 * (scale[i][1] - scale[i][0]))
                for r in runs for i in range(3))
    if not split:
        scale = [_force_scale(runs, i, 0) for i in range(3)]
    fig = plt.figure(figsize=((4.6 if split else 4.0) * n + 0.6, 7.4), layout="constrained")
    subs = np.atleast_1d(fig.subfigures(1, n, wspace=0.02))
    for sub, r in zip(subs, runs):
        col = COLORS.get(r.controller)
        ts = r.task.t[:-1]
        if split:
            axes = sub.subplots(3, 2, sharex="col", gridspec_kw={"width_ratios": [1, 4.2],
                                                                  "wspace": 0.04})
        else:
            axes = sub.subplots(3, 1, sharex="col", squeeze=False)
        for i in range(3):
            f = r.sim.F[:, i]
            main = axes[i, -1]
            if split:
                a0 = axes[i, 0]
                a0.plot(ts[: k0 + 1], f[: k0 + 1], color=col, lw=0.8, marker=".", ms=2.5)
                # a little room left of t0: the first step's force is often the largest
                a0.set_xlim(ts[0] - 0.06 * skip, ts[0] + skip)
                a0.tick_params(labelsize=7)
                a0.grid(alpha=0.25, lw=0.4)
                main.plot(ts[k0:], f[k0:], color=col, lw=0.4)
                main.set_xlim(ts[k0], ts[-1] + 0.01 * duration)
                main.yaxis.tick_right()
            else:
                main.plot(ts, f, color=col, lw=0.4)
            lo, hi = scale[i]
            main.set_ylim(lo, hi)
            main.tick_params(labelsize=7)
            main.grid(alpha=0.25, lw=0.4)
            if len(f) > k0 and not lo <= f[-1] <= hi:  # off the scale at the last step
                up = f[-1] > hi
                y = hi if up else lo
                main.plot(ts[-1], y, marker="^" if up else "v", color="k", ms=6,
                          clip_on=False, zorder=5)
                main.annotate(f"last step {f[-1]:.1f} N", (ts[-1], y), fontsize=7, ha="right",
                              textcoords="offset points", xytext=(-6, -10 if up else 4))
            axes[i, 0].set_ylabel(f"F{i + 1} [N]" + (" (diagonal)" if i == 2 else ""),
                                  fontsize=9)
        if split:
            axes[0, 0].set_title("start, full scale", fontsize=7)
            axes[0, 1].set_title(f"t > {skip:g} s", fontsize=7)
        for ax in axes[-1]:
            ax.set_xlabel("t [s]", fontsize=8)
        sub.suptitle(f"{r.controller}: max |F| {r.metrics['max_force_N']:.1f} N", fontsize=10)
    fig.suptitle(f"{runs[0].case}: actuator forces ({_integrator(runs)} plant)", fontsize=11)
    return _save(fig, path)


def _theta_figure(runs: list, path: Path) -> Path:
    plt = _plt()
    n = len(runs)
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 1.9 * n + 1.0), squeeze=False, sharex=True,
                             layout="constrained")
    for ax, r in zip(axes[:, 0], runs):
        d = np.degrees(r.theta_error)
        ax.plot(r.task.t, d, color=COLORS.get(r.controller), lw=0.7)
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_ylabel("[deg]")
        ax.set_title(f"{r.controller}: max |theta - theta_d| = "
                     f"{r.metrics['max_theta_error_deg']:.3f} deg", fontsize=9, loc="left")
        ax.grid(alpha=0.25, lw=0.4)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{runs[0].case}: orientation drift theta(t) - theta_d(t) of the top plate "
                 f"({_integrator(runs)} plant; the task fixes only x, y)", fontsize=10)
    return _save(fig, path)


def orientation_band(model, p: np.ndarray, n_theta: int = 721) -> tuple[np.ndarray, np.ndarray]:
    """The first and last orientation [rad] on a grid of ``n_theta`` over the model's
    orientation range at which each point ``p`` (N, 2) [m] has every stroke in its limits (the
    assembly mode of conventions.md; batched ``Model.ik``), NaN where none: the band inside
    which the redundancy resolution chooses theta. Grid resolution: about 0.1 deg."""
    from .workspace import orientation_range

    rng = orientation_range(model)
    theta = np.linspace(rng.theta_min, rng.theta_max, n_theta)
    poses = np.empty((len(p), n_theta, 3))
    poses[..., :2] = p[:, None, :]
    poses[..., 2] = theta[None, :]
    ok = model.ik(poses.reshape(-1, 3), on_invalid="mask").valid.reshape(len(p), n_theta)
    anyv = ok.any(axis=1)
    first = np.where(anyv, theta[np.argmax(ok, axis=1)], np.nan)
    last = np.where(anyv, theta[n_theta - 1 - np.argmax(ok[:, ::-1], axis=1)], np.nan)
    return first, last


def plot_resolution(model, task, resolution, out_dir: Path, stem: str) -> Path:
    """The redundancy resolution of ``task`` (Eq. 19) as ``out_dir/<stem>_resolution.png``:
    each stroke [mm] against its limits (the samples where one is at a limit marked), and the
    chosen theta(t) [deg] inside the band of orientations that keep every stroke in its limits
    (:func:`orientation_band`, on at most 800 samples)."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    res = resolution
    t = res.t
    par = model.params
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 8.6), sharex=True, layout="constrained",
                             gridspec_kw={"height_ratios": [1, 1, 1, 1.5]})
    names = ("s1", "s2", "s3 (diagonal)")
    colors = ("tab:blue", "tab:green", "tab:orange")
    for i, ax in enumerate(axes[:3]):
        q = res.q[:, i] * 1e3
        lo, hi = par.s_min[i] * 1e3, par.s_max[i] * 1e3
        span = hi - lo
        ax.axhspan(lo - 0.2 * span, lo, color="0.85")
        ax.axhspan(hi, hi + 0.2 * span, color="0.85")
        ax.axhline(lo, color="k", lw=0.8, ls="--")
        ax.axhline(hi, color="k", lw=0.8, ls="--")
        ax.plot(t, q, color=colors[i], lw=1.2)
        at = np.abs(res.active) == i + 1
        if at.any():
            ax.plot(t[at], q[at], "o", color="tab:red", ms=3, label="at its limit")
            ax.legend(fontsize=7, loc="upper right")
        margin = np.minimum(res.q[:, i] - par.s_min[i], par.s_max[i] - res.q[:, i]) * 1e3
        k = int(np.argmin(margin))
        ax.set_ylim(lo - 0.2 * span, hi + 0.2 * span)
        ax.set_ylabel(f"{names[i].split()[0]} [mm]")
        ax.set_title(f"{names[i]}: limits [{lo:.0f}, {hi:.0f}] mm (dashed), closest "
                     f"{margin[k]:.2f} mm at t = {t[k]:.3g} s", fontsize=9, loc="left")
    ax = axes[3]
    idx = np.unique(np.linspace(0, len(t) - 1, min(len(t), 800)).round().astype(int))
    first, last = orientation_band(model, res.p[idx])
    ax.fill_between(t[idx], np.degrees(first), np.degrees(last), color="tab:purple", alpha=0.18,
                    lw=0, label="orientations with every stroke in its limits")
    ax.plot(t, np.degrees(res.theta), color="tab:purple", lw=1.4,
            label="theta(t) chosen by Eq. 19")
    ax.set_ylabel("theta [deg]")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"orientation of the top plate; largest cost (Eq. 19) {res.max_cost:.3f}",
                 fontsize=9, loc="left")
    for a in axes:
        a.grid(alpha=0.25, lw=0.4)
    fig.suptitle(f"{task.name}: redundancy resolution (Eq. 19, {res.method}): strokes and "
                 "orientation", fontsize=10)
    return _save(fig, out_dir / f"{stem}_resolution.png")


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
