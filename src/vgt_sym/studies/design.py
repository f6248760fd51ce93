"""Design study: the (b, d) plane around the paper's design (issue 10, section 3).

Over a grid of base half-width b and plate half-length d around the paper's design
(b = 0.142 m, d = 0.128 m; +-:data:`SPAN`, :data:`QUICK_N`^2 designs in the quick form,
:data:`FULL_N`^2 with ``full=True``), each design a :meth:`~vgt_sym.Model.with_params` of the
loaded model (no regeneration), :func:`vgt_sym.design.design_metrics` gives the orientation
range, the reachable-workspace area, the largest |det J| and the largest condition number of the
orientation-scaled J over the stroke box, and the peak fixed-gain force of case 1; designs where
something fails are marked with the reason. Then one gradient-based optimisation
(:func:`vgt_sym.design.optimise`, IPOPT through CasADi on the parametric family): the largest
orientation range at no less area and no larger |det J| than the paper's design, checked
afterwards with the non-smooth metrics. ``full=True`` also solves it in a box twice as wide.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import design
from ..model import Model

PAPER = (0.142, 0.128)  #: the paper's design (b, d) [m]
SPAN = 0.15  #: the grid spans (1 +- SPAN) times the paper's b and d
QUICK_N = 3
FULL_N = 9
#: The heat maps: result key, title, unit, format, whether larger is better.
METRICS = (
    ("theta_range_deg", "orientation range", "deg", "{:.2f}", True),
    ("area_mm2", "workspace area", "mm^2", "{:.0f}", True),
    ("max_abs_det_j", "largest |det J| over the stroke box", "1/m", "{:.3f}", False),
    ("max_cond_scaled", "largest cond(diag(1, 1, L) J)", "-", "{:.3f}", False),
    ("case1_max_force_N", "peak force, case 1, fixed gains", "N", "{:.2f}", False),
)


def compute(model: Model, *, full: bool = False,
            progress: Callable[[int, int], object] | None = None) -> dict:
    """The grid's metrics and the optimisation as JSON values (module docstring)."""
    n = FULL_N if full else QUICK_N
    b_values = [PAPER[0] * (1 + s) for s in np.linspace(-SPAN, SPAN, n)]
    d_values = [PAPER[1] * (1 + s) for s in np.linspace(-SPAN, SPAN, n)]
    total = n * n + (2 if full else 1)
    rows, done = [], 0
    for d in d_values:
        for b in b_values:
            rows.append(design.design_metrics(model, b, d))
            done += 1
            if progress is not None:
                progress(done, total)
    paper = next(r for r in rows if np.isclose(r["b"], PAPER[0]) and np.isclose(r["d"], PAPER[1]))
    optima = []
    for span in (SPAN, 2 * SPAN) if full else (SPAN,):
        optima.append(design.optimise(model, span=span, ref=PAPER))
        done += 1
        if progress is not None:
            progress(done, total)
    return {"full": bool(full), "paper_b": PAPER[0], "paper_d": PAPER[1], "span": SPAN,
            "b": b_values, "d": d_values, "grid": rows, "paper": paper, "optima": optima,
            "settings": {"box_n": design.BOX_N, "orientation_length_m": design.ORIENTATION_LENGTH,
                         "cases": list(design.CASES)}}


def _marked(row: dict) -> list[str]:
    """Why a design is marked: refused, singular inside the box, a case path outside."""
    why = []
    if "design" in row["errors"]:
        why.append("refused: " + row["errors"]["design"])
    elif not row["fully_assembled"]:
        why.append("the stroke box does not assemble everywhere (a parallel singularity "
                   "inside it)")
    for case, inside in row["inside"].items():
        if inside is False:
            why.append(f"{case}'s path leaves the workspace")
    return why


def _mm(x: float) -> str:
    return f"{x * 1e3:.1f}"


def section(results: dict) -> str:
    """The study's Markdown subsection, every number from ``results``."""
    r = results
    rows, paper = r["grid"], r["paper"]
    n = len(r["b"])
    lines = [
        "### Design: the (b, d) plane around the paper's design",
        "",
        f"{n} x {n} designs, b from {_mm(r['b'][0])} to {_mm(r['b'][-1])} mm and d from "
        f"{_mm(r['d'][0])} to {_mm(r['d'][-1])} mm (the paper's b = {_mm(r['paper_b'])} mm, "
        f"d = {_mm(r['paper_d'])} mm, +-{100 * r['span']:.0f} %), every other parameter the "
        "paper's; each design is `model.with_params(b=..., d=...)` (the parametric family, no "
        "regeneration). The orientation range is the verified optimum of theta over the stroke "
        "box (`workspace.orientation_range`), the area that of the boundary R1-R6 (Eqs. 7-9); "
        f"|det J| (J = d(x, y, theta)/dq, Eqs. 13-14) and the condition number of "
        f"diag(1, 1, L) J (L = {r['settings']['orientation_length_m'] * 1e3:.0f} mm, the "
        "paper's d, gives the orientation row a length unit) are the largest on a "
        f"{r['settings']['box_n']}^3 grid of the stroke box; the peak force is case 1 with the "
        "paper's fixed gains (`cases.run_case` on the design). Figure: `design_heatmaps.png`.",
        "",
    ]
    lo, hi = paper["min_abs_det_j"], paper["max_abs_det_j"]
    if lo is not None:
        lines += [f"At the paper's design |det J| lies in [{lo:.2f}, {hi:.2f}] 1/m over the "
                  "stroke box, the orientation range is "
                  f"{paper['theta_range_deg']:.2f} deg ({paper['theta_min_deg']:.2f} to "
                  f"{paper['theta_max_deg']:.2f} deg) and the area {paper['area_mm2']:.0f} "
                  "mm^2.", ""]
    clean = [row for row in rows if not _marked(row)]
    lines += [f"Best and worst over the {len(clean)} designs that are not marked (below):", "",
              "| metric | paper's design | best (b, d in mm) | worst (b, d in mm) | designs "
              "without a value |", "|---|---|---|---|---|"]
    for key, title, unit, fmt, larger in METRICS:
        vals = [(row[key], row) for row in clean if row[key] is not None]
        missing = sum(row[key] is None for row in rows)
        pv = paper[key]
        pv_text = fmt.format(pv) if pv is not None else "-"
        if vals:
            best = max(vals, key=lambda v: v[0]) if larger else min(vals, key=lambda v: v[0])
            worst = min(vals, key=lambda v: v[0]) if larger else max(vals, key=lambda v: v[0])
            cells = [f"{fmt.format(v)} ({_mm(w['b'])}, {_mm(w['d'])})" for v, w in (best, worst)]
        else:
            cells = ["-", "-"]
        lines.append(f"| {title} [{unit}] | {pv_text} | {cells[0]} | {cells[1]} | {missing} |")
    lines.append("")
    marked = [(row, _marked(row)) for row in rows]
    marked = [(row, why) for row, why in marked if why]
    if marked:
        lines.append(f"Marked designs ({len(marked)} of {len(rows)}; crossed in the figure), "
                     "(b, d) in mm:")
        lines.append("")
        reasons: dict[str, list[str]] = {}
        for row, why in marked:
            for w in why:
                reasons.setdefault(w, []).append(f"({_mm(row['b'])}, {_mm(row['d'])})")
        lines += [f"- {w}: {', '.join(at)}" for w, at in reasons.items()]
        lines.append("")
    opt_ok = [row for row in clean if row["area_mm2"] >= paper["area_mm2"]
              and row["max_abs_det_j"] <= paper["max_abs_det_j"]] if paper["area_mm2"] else []
    if opt_ok:
        best = max(opt_ok, key=lambda row: row["theta_range_deg"])
        lines += [f"Of the grid's designs, {len(opt_ok)} meet the optimisation's constraints "
                  "below (area no less, largest |det J| no larger than the paper's design); the "
                  f"largest orientation range among them is {best['theta_range_deg']:.2f} deg "
                  f"at b = {_mm(best['b'])} mm, d = {_mm(best['d'])} mm.", ""]
    failed = [row for row in rows if "case1_max_force_N" in row["errors"]
              and row["inside"].get("case1")]
    if failed:
        lines.append("The case-1 run failed although its path is inside the workspace, (b, d) "
                     "in mm:")
        lines.append("")
        lines += [f"- ({_mm(row['b'])}, {_mm(row['d'])}): "
                  f"{row['errors']['case1_max_force_N'][:300]}" for row in failed]
        lines.append("")
    for k, opt in enumerate(r["optima"]):
        lines += _optimum_lines(opt, again=k > 0)
    return "\n".join(lines).rstrip() + "\n"


def _optimum_lines(opt: dict, again: bool = False) -> list[str]:
    c = opt["check"]
    db, dd = opt["b"] - opt["ref_b"], opt["d"] - opt["ref_d"]
    head = [f"**The same optimisation with b, d in +-{100 * opt['span']:.0f} %**: IPOPT "
            f"{opt['status']} in {opt['iterations']} iterations, {opt['wall_s']:.1f} s. It finds "
            f"b = {_mm(opt['b'])} mm ({100 * db / opt['ref_b']:+.1f} %), d = {_mm(opt['d'])} mm "
            f"({100 * dd / opt['ref_d']:+.1f} %), an orientation range of "
            f"{opt['theta_range_deg']:.2f} deg; active: {', '.join(opt['active']) or 'none'}."]
    text = head if again else [
        f"**Optimisation** (IPOPT through CasADi on `vgt_p_fk`, `vgt_p_jacobian_det`; b, d in "
        f"+-{100 * opt['span']:.0f} % of the paper's): maximise theta(q_hi) - theta(q_lo) over "
        "(b, d, q_hi, q_lo) with both stroke vectors in the stroke box (the range's max and min "
        "over the box lifted into variables, so every term is smooth); subject to the area of "
        f"the R1-R6 boundary sampled at {opt['settings']['boundary_n']} strokes per edge >= the "
        f"paper's ({opt['area_ref_mm2_sampled']:.0f} mm^2 sampled alike), |det J| <= the "
        f"paper's largest ({opt['det_ref']:.3f} 1/m) at the {opt['settings']['detj_n']}^3 grid "
        "points of the box (no nearer a singularity), and the whole box assembling with "
        f"{opt['settings']['assembly_margin_m'] * 1e3:.0f} mm to spare. IPOPT: "
        f"{opt['status']} in {opt['iterations']} iterations, {opt['wall_s']:.1f} s. It finds "
        f"b = {_mm(opt['b'])} mm ({100 * db / opt['ref_b']:+.1f} %), d = {_mm(opt['d'])} mm "
        f"({100 * dd / opt['ref_d']:+.1f} %), an orientation range of "
        f"{opt['theta_range_deg']:.2f} deg; active: {', '.join(opt['active']) or 'none'}.",
    ]
    if c["theta_range_deg"] is not None and c["area_mm2"] is not None:
        text.append(
            f"Checked with the non-smooth metrics at the optimum: orientation range "
            f"{c['theta_range_deg']:.2f} deg ({c['theta_min_deg']:.2f} to "
            f"{c['theta_max_deg']:.2f}), area {c['area_mm2']:.0f} mm^2, |det J| in "
            f"[{c['min_abs_det_j']:.2f}, {c['max_abs_det_j']:.2f}] 1/m on the "
            f"{design.BOX_N}^3 grid, largest scaled condition number {c['max_cond_scaled']:.2f}"
            f"; the case paths inside: {', '.join(k for k, v in c['inside'].items() if v)}"
            + (f"; case-1 peak force {c['case1_max_force_N']:.2f} N, max error "
               f"{c['case1_max_error_mm']:.5f} mm." if c["case1_max_force_N"] is not None
               else "."))
    return [" ".join(text), ""]


def figures(results: dict, out_dir: Path) -> list[Path]:
    """``design_heatmaps.png``: one heat map per metric over (b, d) [mm], the paper's design
    (star) and the optimum (diamond) marked, marked designs crossed, cells without a value
    grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = results
    b = np.array(r["b"]) * 1e3
    d = np.array(r["d"]) * 1e3
    n = len(b)

    def edges(v):
        step = v[1] - v[0] if len(v) > 1 else 1.0
        return np.r_[v - step / 2, v[-1] + step / 2]

    grid = {(i, j): r["grid"][j * n + i] for j in range(n) for i in range(n)}
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    for ax, (key, title, unit, _fmt, larger) in zip(axes.flat, METRICS, strict=False):
        z = np.array([[np.nan if grid[i, j][key] is None else grid[i, j][key]
                       for i in range(n)] for j in range(n)])
        cmap = "viridis" if larger else "viridis_r"
        if np.isfinite(z).any():
            # |det J| and cond grow without bound near a singularity: a log scale.
            norm = (matplotlib.colors.LogNorm() if key in ("max_abs_det_j", "max_cond_scaled")
                    else None)
            mesh = ax.pcolormesh(edges(b), edges(d), z, cmap=cmap, shading="flat", norm=norm)
            fig.colorbar(mesh, ax=ax, label=f"{unit} ({'larger' if larger else 'smaller'} "
                         "is better: yellow)")
            if n <= 5:  # a small grid: the values in the cells
                for (i, j), row in grid.items():
                    if row[key] is not None:
                        ax.text(b[i], d[j], _fmt.format(row[key]), ha="center",
                                va="center", fontsize=8, color="0.1",
                                bbox={"fc": "white", "alpha": 0.6, "lw": 0})
        for (i, j), row in grid.items():
            if row[key] is None:  # no value: a grey cell
                ax.add_patch(plt.Rectangle(
                    (edges(b)[i], edges(d)[j]), edges(b)[i + 1] - edges(b)[i],
                    edges(d)[j + 1] - edges(d)[j], facecolor="0.85", lw=0))
            if _marked(row):
                ax.plot(b[i], d[j], "x", ms=7, mew=1.5, color="tab:red")
        ax.plot(r["paper_b"] * 1e3, r["paper_d"] * 1e3, "*", ms=15, mfc="white", mec="k",
                label="paper's design")
        for opt in r["optima"][:1]:
            ax.plot(opt["b"] * 1e3, opt["d"] * 1e3, "D", ms=8, mfc="tab:red", mec="k",
                    label="optimum (max orientation range)")
        ax.set_title(f"{title} [{unit}]", fontsize=10)
        ax.set_xlabel("b [mm]")
        ax.set_ylabel("d [mm]")
        ax.set_xlim(edges(b)[0], edges(b)[-1])
        ax.set_ylim(edges(d)[0], edges(d)[-1])
    ax = axes.flat[-1]
    ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    handles += [plt.Line2D([], [], ls="", marker="x", ms=7, mew=1.5, color="tab:red"),
                plt.Rectangle((0, 0), 1, 1, facecolor="0.85")]
    labels += ["marked: not fully assembled, or a case path outside", "no value"]
    ax.legend(handles, labels, loc="center", fontsize=9)
    fig.suptitle("Design study over (b, d) (parametric model; the other parameters the paper's)")
    out = Path(out_dir) / "design_heatmaps.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return [out]
