"""Monte-Carlo over disturbance seeds (issue 10 section 3): how the errors of the paper's cases
spread over the disturbance, beside the paper's single numbers.

The full study (``make studies``, :func:`compute` with ``full=True``) is the sweep
:data:`FULL_SPEC`: 200 disturbance seeds x {fixed, ga-causal} x {case1, case2} (800 closed-loop
runs of :func:`vgt_sym.cases.run_case`, explicit Euler, dt = 1 ms, the seed also seeds the GA),
run by the sweep engine (:mod:`vgt_sym.sweep`, a Dask ``LocalCluster`` of every core) into
``out/studies/monte_carlo`` (resumable). Per case and controller it gives the median, the 95th
percentile (linear interpolation between order statistics, NumPy's default) and the worst over
the seeds of the max and RMS task-space error and of the orientation drift
(``max_theta_error_deg``: the largest |theta(q(t)) - theta_d(t)|), with the seed of the worst
run and the seed-0 run the report's case table shows.

The quick form (``full=False``, the report) reads the full results when a finished sweep of
:data:`FULL_SPEC` made with this generated model and vgt_sym version is in the results
directory (``results_dir``; default ``$VGT_SYM_STUDIES/monte_carlo`` if that variable is set,
else ``out/studies/monte_carlo`` under the current directory, where ``make studies`` writes
it). Otherwise it computes :data:`QUICK_SEEDS` seeds with fixed gains only, in this process
(one redundancy resolution per case, about 2 s), and says so in its section.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ..cases import PAPER, resolve_case, run_case

#: The full study: a sweep spec (the TOML tables of ``vgt-sym sweep``, as a dict).
FULL_SPEC = MappingProxyType({
    "sweep": MappingProxyType({"study": "run", "description": "Monte-Carlo over disturbance "
                               "seeds (studies/monte_carlo.py)"}),
    "axes": MappingProxyType({"case": ("case1", "case2"), "controller": ("fixed", "ga-causal"),
                              "seed": MappingProxyType({"range": (0, 200)})}),
})
QUICK_SEEDS = 100  #: seeds of the quick form (fixed gains, both cases)
METRICS = (("max_error_mm", "max error", "mm"), ("rms_error_mm", "RMS error", "mm"),
           ("max_theta_error_deg", "orientation drift", "deg"))
PERCENTILE = 95.0
FIGURE = "monte_carlo.png"


def full_spec():
    """:data:`FULL_SPEC` as a validated :class:`~vgt_sym.sweep.spec.Spec`."""
    from ..sweep import spec

    def plain(x):
        if isinstance(x, MappingProxyType | dict):
            return {k: plain(v) for k, v in x.items()}
        return [plain(v) for v in x] if isinstance(x, tuple | list) else x

    return spec.parse(plain(FULL_SPEC), "studies/monte_carlo.py FULL_SPEC")


def default_results_dir() -> Path:
    """Where ``make studies`` writes the full sweep (module docstring)."""
    base = os.environ.get("VGT_SYM_STUDIES")
    return (Path(base) if base else Path("out") / "studies") / "monte_carlo"


def compute(model, *, full: bool = False, progress=None, results_dir: str | Path | None = None,
            workers: int | None = None, scheduler: str | None = None) -> dict:
    """The study's results (module docstring). ``progress(label, done, total)`` as the
    report's. ``full=True`` runs (or resumes) the full sweep into ``results_dir`` on Dask
    (``workers``, ``scheduler`` as ``vgt-sym sweep``'s)."""
    results_dir = Path(results_dir) if results_dir is not None else default_results_dir()
    progress = progress or (lambda label, done, total: None)
    if full:
        from ..sweep import engine
        from ..sweep.store import read_finished
        from ..sweep.tasks import manifest_sha256

        sp = full_spec()
        engine.run_sweep(sp, results_dir, model=model, workers=workers, scheduler=scheduler,
                         progress=lambda done, total, failed: progress("monte_carlo sweep",
                                                                       done, total))
        frame, why = read_finished(results_dir, sp, manifest_sha256(model))
        if frame is None:
            raise RuntimeError(why)  # the sweep just finished: a bug if it is not readable
        return _summarise(_records(frame), "full", str(results_dir), "")
    found, why = _finished(model, results_dir)
    if found is not None:
        return _summarise(found, "full", str(results_dir), "")
    return _summarise(_quick(model, progress), "quick", str(results_dir), why)


def _finished(model, results_dir: Path):
    try:
        from ..sweep.store import read_finished
        from ..sweep.tasks import manifest_sha256
    except ModuleNotFoundError:
        return None, "the sweep extra is not installed"
    try:
        frame, why = read_finished(results_dir, full_spec(), manifest_sha256(model))
    except ModuleNotFoundError:  # pyarrow absent
        return None, "the sweep extra (pyarrow) is not installed"
    return (None, why) if frame is None else (_records(frame), "")


def _records(frame) -> list[dict]:
    cols = ["case", "controller", "seed", "status", "error"] + [m for m, _, _ in METRICS]
    out = []
    for r in frame[cols].itertuples(index=False):
        rec = dict(zip(cols, r))
        rec["seed"] = int(rec["seed"])
        for m, _, _ in METRICS:
            rec[m] = None if rec[m] is None or not np.isfinite(rec[m]) else float(rec[m])
        out.append(rec)
    return out


def _quick(model, progress) -> list[dict]:
    """Fixed gains, QUICK_SEEDS seeds, both cases, in this process (the sweep's task
    function, one resolution per case)."""
    out = []
    for case in ("case1", "case2"):
        resolved = resolve_case(model, case)
        for seed in range(QUICK_SEEDS):
            progress(f"monte_carlo {case}", seed, QUICK_SEEDS)
            m = run_case(model, case, "fixed", seed=seed, resolved=resolved).metrics
            out.append({"case": case, "controller": "fixed", "seed": seed, "status": "ok",
                        "error": None, **{k: m[k] for k, _, _ in METRICS}})
        progress(f"monte_carlo {case}", QUICK_SEEDS, QUICK_SEEDS)
    return out


def _summarise(records: list[dict], source: str, results_dir: str, why: str) -> dict:
    groups = []
    keys = sorted({(r["case"], r["controller"]) for r in records},
                  key=lambda k: (k[0], ("fixed", "ga-oracle", "ga-causal").index(k[1])
                                 if k[1] in ("fixed", "ga-oracle", "ga-causal") else 9))
    for case, ctrl in keys:
        rs = sorted((r for r in records if (r["case"], r["controller"]) == (case, ctrl)),
                    key=lambda r: r["seed"])
        ok = [r for r in rs if r["status"] == "ok"]
        seeds = [r["seed"] for r in ok]
        stats, values = {}, {}
        for m, _, _ in METRICS:
            v = np.array([r[m] for r in ok], dtype=float)
            values[m] = v.tolist()
            if len(v):
                k = int(np.argmax(v))
                stats[m] = {"median": float(np.median(v)),
                            "p95": float(np.percentile(v, PERCENTILE)),
                            "worst": float(v[k]), "worst_seed": seeds[k],
                            "best": float(v.min())}
        seed0 = next((r for r in ok if r["seed"] == 0), None)
        paper = PAPER.get((case, "fixed" if ctrl == "fixed" else
                           "ga" if ctrl.startswith("ga") else ctrl))
        groups.append({
            "case": case, "controller": ctrl, "n": len(rs), "n_ok": len(ok),
            "failed": [{"seed": r["seed"], "error": r["error"]} for r in rs
                       if r["status"] != "ok"],
            "seeds": [min(seeds), max(seeds)] if seeds else None,
            "stats": stats, "values": values,
            "seed0": None if seed0 is None else {m: seed0[m] for m, _, _ in METRICS},
            "paper": None if paper is None else dict(paper),
        })
    return {"source": source, "results_dir": results_dir, "why_quick": why,
            "percentile": PERCENTILE, "groups": groups}


def _fmt(x: float) -> str:
    return f"{x:.4g}" if abs(x) < 1e4 else f"{x:.0f}"


def section(results: dict) -> str:
    """The Markdown subsection: the table of median / 95th percentile / worst over seeds
    beside the seed-0 run and the paper's numbers."""
    p = results["percentile"]
    lines = ["### Monte-Carlo over disturbance seeds\n"]
    n_runs = sum(g["n"] for g in results["groups"])
    if results["source"] == "full":
        lines.append(f"{n_runs} closed-loop runs (explicit Euler, dt = 1 ms; the seed draws the "
                     "disturbance and seeds the GA), run as one sweep on Dask by `make studies` "
                     f"(results: `{results['results_dir']}`, readable with "
                     "`pandas.read_parquet`).\n")
    else:
        lines.append(f"Quick form: {n_runs} fixed-gain runs (explicit Euler, dt = 1 ms). "
                     f"`make studies` runs the full study (200 seeds x fixed, ga-causal x both "
                     f"cases) and this section then shows it ({results['why_quick']}).\n")
    lines.append(f"Median / {p:.0f}th percentile / worst over the seeds; errors are the "
                 "task-space error of the tool point [mm], drift the largest |theta - "
                 "theta_d| [deg]. The paper reports one run each (seed unknown); its GA is "
                 "compared with ga-causal here.\n")
    lines.append("| case | controller | seeds | max error [mm] | RMS error [mm] | drift [deg] | "
                 "seed 0 max / RMS [mm] | paper max / RMS [mm] |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for g in results["groups"]:
        cells = []
        for m, _, _ in METRICS:
            s = g["stats"].get(m)
            cells.append("n/a" if s is None else
                         f"{_fmt(s['median'])} / {_fmt(s['p95'])} / {_fmt(s['worst'])} "
                         f"(seed {s['worst_seed']})")
        s0 = g["seed0"]
        seed0 = "n/a" if s0 is None else f"{_fmt(s0['max_error_mm'])} / " \
            f"{_fmt(s0['rms_error_mm'])}"
        paper = "n/a" if g["paper"] is None else \
            f"{g['paper']['max_error_mm']} / {g['paper']['rms_error_mm']}"
        seeds = "" if g["seeds"] is None else f"{g['n_ok']} ({g['seeds'][0]}-{g['seeds'][1]})"
        if g["failed"]:
            seeds += f", {len(g['failed'])} failed"
        lines.append(f"| {g['case']} | {g['controller']} | {seeds} | " + " | ".join(cells)
                     + f" | {seed0} | {paper} |")
    lines.append("")
    for g in results["groups"]:
        if g["paper"] is None or "max_error_mm" not in g["stats"]:
            continue
        s, pm = g["stats"], g["paper"]
        above = {m: sum(v >= pm[m] for v in g["values"][m])
                 for m in ("max_error_mm", "rms_error_mm")}
        lines.append(
            f"- {g['case']}, {g['controller']}: the paper's max error {pm['max_error_mm']} mm is "
            f"{pm['max_error_mm'] / s['max_error_mm']['median']:.2g} times the median and "
            f"{pm['max_error_mm'] / s['max_error_mm']['worst']:.2g} times the worst of "
            f"{g['n_ok']} seeds ({above['max_error_mm']} seeds reach it); its RMS error "
            f"{pm['rms_error_mm']} mm is {pm['rms_error_mm'] / s['rms_error_mm']['median']:.2g} "
            f"times the median ({above['rms_error_mm']} seeds reach it; RMS over the seeds "
            f"from {_fmt(s['rms_error_mm']['best'])} to {_fmt(s['rms_error_mm']['worst'])} mm).")
    lines.append(f"\n![Monte-Carlo over seeds]({FIGURE})\n")
    return "\n".join(lines) + "\n"


def figures(results: dict, out_dir: str | Path) -> list[Path]:
    """Box plots over the seeds (whiskers at the extremes) of each metric per case and
    controller, the paper's numbers as red diamonds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = [g for g in results["groups"] if g["n_ok"]]
    fig, axs = plt.subplots(1, len(METRICS), figsize=(15, 4.6))
    labels = [f"{g['case']}\n{g['controller']}" for g in groups]
    for ax, (m, title, unit) in zip(axs, METRICS):
        data = [g["values"][m] for g in groups]
        if data:
            ax.boxplot(data, whis=(0, 100))
            ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        for k, g in enumerate(groups, start=1):
            if g["paper"] is not None and m in g["paper"]:
                ax.plot(k, g["paper"][m], "D", color="tab:red",
                        label="paper" if k == 1 or "paper" not in
                        ax.get_legend_handles_labels()[1] else None)
        if data and all(min(d) > 0 for d in data):
            ax.set_yscale("log")
        ax.set_title(f"{title} over seeds [{unit}]", fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=8)
    n = sum(g["n_ok"] for g in groups)
    fig.suptitle(f"Monte-Carlo over disturbance seeds ({results['source']} form, {n} runs)")
    fig.tight_layout()
    path = out_dir / FIGURE
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
