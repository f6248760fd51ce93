"""Model error, payload, sensors, saturation (issue 11 section 4): what could make the paper's
case-1 fixed-gain error 0.2173 mm, about 9 times an exact-model simulation's?

Cases 1 and 2 with the paper's fixed gains (explicit Euler, dt 1 ms, the conventions'
disturbance) under each candidate of :mod:`vgt_sym.perturbation` alone: a payload on the top
plate the controller does not know, the controller's masses and inertias off by a fraction, an
encoder (quantised strokes, rates by backward differences), actuator force limits. Every number
is the median and the worst over the disturbance seeds.

For case 1 the paper gives three numbers of one run: max 0.2173 mm, RMS 0.0896 mm, and the max
on the first straight line (0-2 s) 0.08765 mm, so the error grows on the parabola (4-6 s) to
2.48 times the line's. A candidate *reproduces the numbers* if its median max and RMS error are
within :data:`TOLERANCE` of the paper's, and *the shape* if its parabola / first-line ratio of
the max error is within :data:`TOLERANCE` of 2.48; :func:`section` says which do, computed from
the results.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import cases
from ..data import data_for
from ..model import Model

#: The paper's case-1 fixed-gain numbers (section 3): max, RMS and the max on the first line.
PAPER_CASE1 = MappingProxyType({"max_error_mm": 0.2173, "rms_error_mm": 0.0896,
                                "line1_max_mm": 0.08765})
PAPER_RATIO = PAPER_CASE1["max_error_mm"] / PAPER_CASE1["line1_max_mm"]
TOLERANCE = 0.25  # relative: "reproduces" = within 25 % of the paper's number
CASES = ("case1", "case2")

QUICK = MappingProxyType({
    "seeds": (0, 1, 2, 3, 4),
    "payload": (0.5, 1.0, 2.0, 5.0),  # kg (the plate is 1.772 kg)
    "model_error": (-0.3, -0.15, 0.15, 0.3),
    "encoder_resolution": (1e-6, 1e-5, 3e-5, 1e-4),  # m
    # N; case 1's exact peak is 6.0 N (on the parabola): 4-4.5 N is where the error crosses
    # the paper's
    "force_limit": (3.0, 4.0, 4.25, 4.5, 5.0, 10.0, 20.0, 50.0),
})
FULL = MappingProxyType({
    "seeds": tuple(range(10)),
    "payload": (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0),
    "model_error": (-0.5, -0.4, -0.3, -0.2, -0.1, -0.05, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5),
    "encoder_resolution": (1e-7, 1e-6, 3e-6, 1e-5, 3e-5, 5e-5, 1e-4, 2e-4),
    "force_limit": (3.0, 3.5, 4.0, 4.1, 4.2, 4.25, 4.3, 4.4, 4.5, 5.0, 7.0, 10.0, 20.0, 50.0,
                    100.0),
})
KINDS = ("payload", "model_error", "encoder_resolution", "force_limit")


def _run_metrics(run) -> dict:
    """A run's errors [mm], peak force [N] and, for case 1, the max on each piece (the first
    line 0-2 s, the second 2-4 s, the parabola 4-6 s)."""
    e, t = run.error * 1e3, run.task.t
    out = {"max_error_mm": float(e.max()), "rms_error_mm": float(np.sqrt(np.mean(e**2))),
           "max_force_N": float(np.abs(run.sim.F).max())}
    if run.case == "case1":
        line1, line2, par = e[t < 2.0], e[(t >= 2.0) & (t < 4.0)], e[t >= 4.0]
        out.update(line1_max_mm=float(line1.max()), line2_max_mm=float(line2.max()),
                   parabola_max_mm=float(par.max()),
                   parabola_over_line1=float(par.max() / line1.max()))
    return out


def _summary(rows: list[dict]) -> dict:
    """Median and worst (the largest) over seeds of every metric."""
    return {k: {"median": float(np.median([r[k] for r in rows])),
                "worst": float(np.max([r[k] for r in rows]))} for k in rows[0]}


def compute(model: Model, *, full: bool = False,
            progress: Callable[[int, int], object] | None = None,
            spec: Mapping | None = None) -> dict:
    """Every candidate alone, cases 1 and 2, the paper's fixed gains, over the seeds (QUICK
    or FULL, or ``spec``: the same keys, e.g. a smaller grid); the exact run as the
    reference."""
    spec = {k: list(v) for k, v in (spec or (FULL if full else QUICK)).items()}
    data = data_for(model, None)
    candidates = [("exact", None)] + [(k, v) for k in KINDS for v in spec[k]]
    total = len(CASES) * len(candidates) * len(spec["seeds"])
    done = 0
    results: dict = {"spec": spec, "paper_case1": dict(PAPER_CASE1), "paper_ratio": PAPER_RATIO,
                     "tolerance": TOLERANCE, "cases": {}}
    for case in CASES:
        resolved = cases.resolve_case(model, case, data=data)
        rows = []
        for kind, value in candidates:
            per_seed = []
            for seed in spec["seeds"]:
                kw = {} if kind == "exact" else {kind: value}
                run = cases.run_case(model, case, "fixed", "euler", seed, resolved=resolved,
                                     data=data, **kw)
                per_seed.append(_run_metrics(run))
                done += 1
                if progress is not None:
                    progress(done, total)
            rows.append({"kind": kind, "value": value, **_summary(per_seed)})
        results["cases"][case] = rows
    results["verdict"] = _verdict(results["cases"]["case1"])
    return results


def _close(x: float, want: float) -> bool:
    return abs(x / want - 1.0) <= TOLERANCE


def _verdict(rows: list[dict]) -> dict:
    """Which case-1 candidates reproduce (within TOLERANCE, medians over the seeds) the
    paper's max error, its RMS error, its shape (the parabola / first-line ratio), all three;
    the one closest in max error."""
    hits: dict[str, list[str]] = {"max": [], "rms": [], "shape": [], "all": [], "line1": []}
    for r in rows:
        ok = {"max": _close(r["max_error_mm"]["median"], PAPER_CASE1["max_error_mm"]),
              "rms": _close(r["rms_error_mm"]["median"], PAPER_CASE1["rms_error_mm"]),
              "shape": _close(r["parabola_over_line1"]["median"], PAPER_RATIO)}
        ok["all"] = all(ok.values())
        ok["line1"] = _close(r["line1_max_mm"]["median"], PAPER_CASE1["line1_max_mm"])
        for key, hit in ok.items():
            if hit:
                hits[key].append(_label(r))
    closest = min(rows, key=lambda r: abs(math.log(r["max_error_mm"]["median"]
                                                    / PAPER_CASE1["max_error_mm"])))
    return {**hits, "closest": _label(closest), "closest_row": closest}


def _label(r: dict) -> str:
    if r["kind"] == "exact":
        return "exact model"
    v = r["value"]
    if r["kind"] == "payload":
        return f"payload {v:g} kg"
    if r["kind"] == "model_error":
        return f"model error {v * 100:+g} %"
    if r["kind"] == "encoder_resolution":
        return f"encoder {v * 1e6:g} um"
    return f"force limit {v:g} N"


def _mw(stat: dict, fmt: str) -> str:
    return f"{stat['median']:{fmt}} ({stat['worst']:{fmt}})"


def section(results: dict) -> str:
    """The Markdown subsection: a table per case and the plain statement on the paper's
    case-1 numbers and shape."""
    spec, paper, v = results["spec"], results["paper_case1"], results["verdict"]
    tol = results["tolerance"] * 100
    seeds = spec["seeds"]
    lines = [
        "### Model error, payload, sensors, saturation",
        "",
        f"Cases 1 and 2 with the paper's fixed gains (explicit Euler, dt 1 ms), each candidate "
        f"alone, {len(seeds)} disturbance seeds ({seeds[0]}-{seeds[-1]}): median (worst). "
        "Payload: a point mass at the top plate's centre of mass carried by the plant, "
        "unknown to the controller; model error: the controller's masses and inertias times "
        "(1 + FRAC), the plant exact; encoder: strokes rounded to the resolution, rates by "
        "backward differences; force limit: |F_i| <= N in the plant "
        "(`vgt-sym run CASE --payload KG --model-error FRAC --encoder-resolution M "
        "--force-limit N`).",
        "",
    ]
    for case, rows in results["cases"].items():
        c1 = case == "case1"
        head = "| candidate | max error [mm] | RMS error [mm] | max \\|F\\| [N] |"
        rule = "|---|---|---|---|"
        if c1:
            head += " first line 0-2 s [mm] | parabola 4-6 s [mm] | parabola / first line |"
            rule += "---|---|---|"
        lines += [f"**{case}**", "", head, rule]
        for r in rows:
            row = (f"| {_label(r)} | {_mw(r['max_error_mm'], '.4f')} | "
                   f"{_mw(r['rms_error_mm'], '.4f')} | {_mw(r['max_force_N'], '.4g')} |")
            if c1:
                row += (f" {_mw(r['line1_max_mm'], '.4f')} | {_mw(r['parabola_max_mm'], '.4f')}"
                        f" | {_mw(r['parabola_over_line1'], '.2f')} |")
            lines.append(row)
        if c1:
            lines.append(f"| paper | {paper['max_error_mm']} | {paper['rms_error_mm']} | | "
                         f"{paper['line1_max_mm']} | {paper['max_error_mm']} | "
                         f"{results['paper_ratio']:.2f} |")
        lines.append("")
    exact = results["cases"]["case1"][0]
    cr = v["closest_row"]

    def names(xs: list[str]) -> str:
        return ", ".join(xs) if xs else "none"

    lines += [
        f"**Does any candidate reproduce the paper's case 1?** The exact model gives "
        f"{exact['max_error_mm']['median']:.4f} mm max "
        f"({paper['max_error_mm'] / exact['max_error_mm']['median']:.1f} times less than the "
        f"paper's {paper['max_error_mm']} mm), RMS {exact['rms_error_mm']['median']:.4f} mm, "
        f"and a parabola / first-line ratio of {exact['parabola_over_line1']['median']:.2f} "
        f"(the paper's {results['paper_ratio']:.2f}). Within {tol:g} % of the paper's max: "
        f"{names(v['max'])}; of its RMS: {names(v['rms'])}; of its shape (the ratio): "
        f"{names(v['shape'])}; all three: {names(v['all'])}. The closest in max error is "
        f"{v['closest']} ({cr['max_error_mm']['median']:.4f} mm max, RMS "
        f"{cr['rms_error_mm']['median']:.4f} mm, first line "
        f"{cr['line1_max_mm']['median']:.4f} mm, ratio "
        f"{cr['parabola_over_line1']['median']:.2f}, peak force "
        f"{cr['max_force_N']['median']:.4g} N against "
        f"{exact['max_force_N']['median']:.1f} N exact). On the first line (0-2 s) the paper "
        f"has {paper['line1_max_mm']} mm, "
        f"{paper['line1_max_mm'] / exact['line1_max_mm']['median']:.1f} times the exact "
        f"model's {exact['line1_max_mm']['median']:.4f} mm; within {tol:g} % of it: "
        f"{names(v['line1'])}.",
        "",
        ("So no single candidate in these ranges reproduces the paper's case-1 numbers and "
         "shape together: the paper's simulation must differ in something else, or in "
         "several things at once." if not v["all"] else
         f"So {names(v['all'])} reproduces the paper's case-1 numbers and shape."),
        "",
    ]
    return "\n".join(lines)


def figures(results: dict, out_dir: Path) -> list[Path]:
    """``model_error.png``: max and RMS error (median, worst-seed band) vs payload, model error,
    encoder resolution and force limit, cases 1 and 2; the paper's case-1 numbers dashed."""
    from ..figures import _plt, _save

    plt = _plt()
    out_dir = Path(out_dir)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    colours = {"case1": "tab:blue", "case2": "tab:orange"}
    for ax, kind in zip(axes.ravel(), KINDS):
        for case, rows in results["cases"].items():
            exact = rows[0]
            pts = [r for r in rows if r["kind"] == kind]
            if kind in ("payload", "model_error"):
                pts = [{**exact, "value": 0.0}] + pts
            pts.sort(key=lambda r: r["value"])
            x = np.array([r["value"] for r in pts]) * (100 if kind == "model_error" else 1)
            for metric, style in (("max_error_mm", "-"), ("rms_error_mm", ":")):
                med = [r[metric]["median"] for r in pts]
                worst = [r[metric]["worst"] for r in pts]
                ax.plot(x, med, style, marker="o", ms=3, color=colours[case],
                        label=f"{case} {metric.split('_')[0]}")
                ax.fill_between(x, med, worst, color=colours[case], alpha=0.15, lw=0)
        paper = results["paper_case1"]
        ax.axhline(paper["max_error_mm"], color="k", ls="--", lw=0.8, label="paper case1 max")
        ax.axhline(paper["rms_error_mm"], color="k", ls="-.", lw=0.8, label="paper case1 RMS")
        ax.set_yscale("log")
        if kind in ("encoder_resolution", "force_limit"):
            from matplotlib.ticker import NullFormatter

            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())  # the decades only: no overlap
        unit = {"payload": "payload [kg]", "model_error": "model error [%]",
                "encoder_resolution": "encoder resolution [m]",
                "force_limit": "force limit [N]"}[kind]
        ax.set_xlabel(unit)
        ax.set_ylabel("task error [mm]")
        ax.grid(True, which="both", lw=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    n = len(results["spec"]["seeds"])
    fig.suptitle(f"Fixed gains under payload, model error, encoder, force limit: median over "
                 f"{n} seeds (line), up to the worst seed (band)", fontsize=10)
    fig.tight_layout()
    return [_save(fig, out_dir / "model_error.png")]


__all__ = ("FULL", "PAPER_CASE1", "QUICK", "compute", "figures", "section")
