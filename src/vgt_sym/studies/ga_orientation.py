"""Study: a GA that also holds the orientation (issue 11 sec. 3; the report's "Beyond the paper").

The paper's GA fitness is the predicted task-space error |p - p_d| of the tool point, so the
orientation theta, which the task (x, y) leaves free, random-walks away from the resolved one
and the strokes with it. The objective ``task+orientation`` (:class:`vgt_sym.ga.GAConfig`)
scores ``|p - p_d| + L max(|theta - theta_d| - band, 0)`` instead (L = d, the top plate's
half-width; band 0.05 deg). This study runs both objectives x {ga-oracle, ga-causal} x
{case 1, case 2} over disturbance seeds (the same seed drives the disturbance and the GA, as
``vgt-sym run --seed`` does), beside the fixed gains on the same disturbances, and reports per
run the drift max |theta - theta_d|, the max and RMS task error, the max joint error
max |q - q_d| and the peak force, as median and worst over the seeds.

``full=False`` (the report): seeds 0-1, explicit Euler (the paper's integrator), on the
machine's cores (at most 2 threads, one :class:`~vgt_sym.data.Data` each). ``full=True``
(``make studies``): seeds 0-11 with explicit and semi-implicit Euler, and the sweep of the
orientation term's length and band over the tuning seeds 0-2 that chose the defaults (the
seeds 3-11 check them).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import cases, ga
from ..model import Model

CASES = ("case1", "case2")
CONTROLLERS = ("ga-oracle", "ga-causal")
OBJECTIVES = ga.OBJECTIVES
POSE = "task+orientation"
#: The goal of issue 11 sec. 3: the orientation within this of the resolved one [deg].
DRIFT_GOAL_DEG = 0.1
#: The seeds on which the orientation term's length and band were chosen (the sweep).
TUNING_SEEDS = (0, 1, 2)
QUICK = MappingProxyType({"seeds": (0, 1), "integrators": ("euler",)})
FULL = MappingProxyType({"seeds": tuple(range(12)), "integrators": ("euler", "semi_implicit")})
#: (length [m] or None for d, band [deg]) of the full form's sweep, on TUNING_SEEDS, Euler.
SWEEP = ((None, 0.0), (None, 0.03), (None, 0.05), (None, 0.07), (0.03, 0.05), (0.5, 0.05))
METRICS = ("drift_deg", "max_error_mm", "rms_error_mm", "max_joint_error_mm", "max_force_N")
#: Every n-th sample of seed 0's orientation error kept for the figure.
TRACE_EVERY = 10


def _run_metrics(run) -> dict:
    """The per-run numbers, from the run itself (recomputable from its saved CSV and the
    resolution's: see the section)."""
    m = run.metrics
    joint = np.linalg.norm(run.sim.q - run.resolution.q, axis=1)
    return {"drift_deg": m["max_theta_error_deg"], "max_error_mm": m["max_error_mm"],
            "rms_error_mm": m["rms_error_mm"], "max_joint_error_mm": float(joint.max() * 1e3),
            "max_force_N": m["max_force_N"]}


def _jobs(names, seeds, integrators) -> list[dict]:
    return [{"case": c, "integrator": i, "controller": ctrl, "objective": obj, "seed": s}
            for c in names for i in integrators for ctrl in CONTROLLERS for obj in OBJECTIVES
            for s in seeds]


def _sweep_jobs(names) -> list[dict]:
    return [{"case": c, "integrator": "euler", "controller": ctrl, "objective": POSE,
             "seed": s, "length": length, "band_deg": band}
            for length, band in SWEEP for c in names for ctrl in CONTROLLERS
            for s in TUNING_SEEDS]


def _execute(model: Model, jobs: list[dict], resolved: dict, workers: int,
             progress: Callable | None, label: str) -> list[dict]:
    """Run the GA jobs on ``workers`` threads (each its own Data; the C loop releases the
    GIL), in job order; the results do not depend on the thread (tests/test_threads.py)."""
    from ..closed_loop import Problem, disturbance, simulate
    from ..controllers import GA

    local = threading.local()
    done = [0]
    lock = threading.Lock()

    def one(job: dict) -> dict:
        data = getattr(local, "data", None)
        if data is None:
            data = local.data = model.data()
        task, res = resolved[job["case"]]
        row = dict(job)
        if "length" in job:  # the sweep: the GA with its own settings, same run conditions
            cfg = ga.GAConfig(objective=POSE, orientation_length=job["length"],
                              orientation_band=math.radians(job["band_deg"]))
            n = len(task.t)
            prob = Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p,
                           fd=disturbance(n - 1, job["seed"]))
            sim = simulate(model, prob, GA(cfg, fitness=job["controller"].removeprefix("ga-"),
                                           seed=job["seed"]), job["integrator"], data=data)
            pose = model.fk(sim.q, data=data)
            err = np.linalg.norm(pose[:, :2] - task.p, axis=1)
            row.update(drift_deg=float(np.degrees(np.abs(pose[:, 2] - res.theta).max())),
                       max_error_mm=float(err.max() * 1e3),
                       rms_error_mm=float(np.sqrt(np.mean(err**2)) * 1e3),
                       max_joint_error_mm=float(np.linalg.norm(sim.q - res.q, axis=1).max()
                                                * 1e3),
                       max_force_N=float(np.abs(sim.F).max()))
            row["length"] = cfg.length_for(model)
        else:
            run = cases.run_case(model, job["case"], job["controller"], job["integrator"],
                                 job["seed"], resolved=(task, res), objective=job["objective"],
                                 data=data)
            row.update(_run_metrics(run))
            if job["seed"] == 0:
                row["theta_trace_deg"] = np.degrees(run.theta_error[::TRACE_EVERY]).tolist()
        with lock:
            done[0] += 1
            if progress is not None:
                progress(label, done[0], len(jobs))
        return row

    if workers <= 1:
        return [one(j) for j in jobs]
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, jobs))


def _fixed(model: Model, resolved: dict, seeds, integrators) -> list[dict]:
    rows = []
    for c in resolved:
        for i in integrators:
            for s in seeds:
                run = cases.run_case(model, c, "fixed", i, s, resolved=resolved[c])
                row = {"case": c, "integrator": i, "controller": "fixed", "objective": "-",
                       "seed": s, **_run_metrics(run)}
                if s == 0:
                    row["theta_trace_deg"] = np.degrees(run.theta_error[::TRACE_EVERY]).tolist()
                rows.append(row)
    return rows


def _stats(values: list[float]) -> dict:
    return {"median": float(np.median(values)), "worst": float(np.max(values)),
            "best": float(np.min(values))}


def _summary(runs: list[dict]) -> list[dict]:
    """Median, worst (largest) and best over seeds of every metric, per (case, integrator,
    controller, objective); and for the GA the share of the fixed gains' RMS improvement that
    task+orientation keeps, seed by seed: (fixed - pose) / (fixed - task)."""
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["case"], r["integrator"], r["controller"], r["objective"]),
                          []).append(r)
    by_seed = {(r["case"], r["integrator"], r["controller"], r["objective"], r["seed"]): r
               for r in runs}
    out = []
    for (c, i, ctrl, obj), rows in groups.items():
        entry = {"case": c, "integrator": i, "controller": ctrl, "objective": obj,
                 "n_seeds": len(rows), "seeds": [r["seed"] for r in rows]}
        for k in METRICS:
            entry[k] = _stats([r[k] for r in rows])
        if obj == POSE:
            kept = []
            for r in rows:
                fixed = by_seed[(c, i, "fixed", "-", r["seed"])]["rms_error_mm"]
                task = by_seed[(c, i, ctrl, "task", r["seed"])]["rms_error_mm"]
                kept.append((fixed - r["rms_error_mm"]) / (fixed - task))
            entry["rms_improvement_kept"] = {"median": float(np.median(kept)),
                                             "worst": float(np.min(kept))}
        out.append(entry)
    return out


def compute(model: Model, *, full: bool = False, progress: Callable | None = None,
            seeds=None, integrators=None, case_names=CASES, dt: float = 1e-3,
            workers: int | None = None) -> dict:
    """Run the study (see the module docstring). ``seeds``, ``integrators``, ``case_names``,
    ``dt`` and ``workers`` override the form's (a smaller study for tests; ``dt`` is the
    cases' sample step, 1 ms in the report). ``progress(label, done, total)`` as the
    report's."""
    form = FULL if full else QUICK
    seeds = tuple(form["seeds"] if seeds is None else seeds)
    integrators = tuple(form["integrators"] if integrators is None else integrators)
    if workers is None:
        workers = max(1, min(2, os.cpu_count() or 1))
    t0 = time.perf_counter()
    resolved = {c: cases.resolve_case(model, c, dt) for c in case_names}
    runs = _fixed(model, resolved, seeds, integrators)
    runs += _execute(model, _jobs(case_names, seeds, integrators), resolved, workers, progress,
                     "ga orientation: runs")
    sweep = (_execute(model, _sweep_jobs(case_names), resolved, workers, progress,
                      "ga orientation: sweep") if full else [])
    pose_drifts = [r["drift_deg"] for r in runs if r["objective"] == POSE]
    check = [r["drift_deg"] for r in runs
             if r["objective"] == POSE and r["seed"] not in TUNING_SEEDS]
    cfg = ga.GAConfig(objective=POSE)
    return {
        "full": full, "seeds": list(seeds), "integrators": list(integrators), "dt": dt,
        "cases": list(case_names),
        "orientation_length_m": cfg.length_for(model),
        "orientation_band_deg": math.degrees(cfg.band()),
        "drift_goal_deg": DRIFT_GOAL_DEG, "tuning_seeds": list(TUNING_SEEDS),
        "worst_pose_drift_deg": float(max(pose_drifts)),
        "worst_pose_drift_check_seeds_deg": float(max(check)) if check else None,
        "runs": runs, "summary": _summary(runs),
        "sweep": sweep, "sweep_summary": _sweep_summary(sweep),
        "trace_every": TRACE_EVERY, "wall_s": time.perf_counter() - t0,
    }


def _sweep_summary(sweep: list[dict]) -> list[dict]:
    """Median and worst over the tuning seeds per (length, band, case, controller)."""
    groups: dict[tuple, list[dict]] = {}
    for r in sweep:
        groups.setdefault((r["length"], r["band_deg"], r["case"], r["controller"]),
                          []).append(r)
    return [{"length": length, "band_deg": band, "case": c, "controller": ctrl,
             "drift_deg": _stats([r["drift_deg"] for r in rows]),
             "rms_error_mm": _stats([r["rms_error_mm"] for r in rows])}
            for (length, band, c, ctrl), rows in groups.items()]


# --- the section -------------------------------------------------------------------------------
_INTEGRATOR = MappingProxyType({"euler": "explicit Euler",
                               "semi_implicit": "semi-implicit Euler"})


def _find(results: dict, case, integ, ctrl, obj) -> dict:
    for e in results["summary"]:
        if (e["case"], e["integrator"], e["controller"], e["objective"]) == (case, integ, ctrl,
                                                                             obj):
            return e
    raise KeyError((case, integ, ctrl, obj))


def _mw(stat: dict, fmt: str) -> str:
    return f"{stat['median']:{fmt}} / {stat['worst']:{fmt}}"


def section(results: dict) -> str:
    """The study's Markdown subsection, every number from ``results``."""
    seeds = results["seeds"]
    length, band = results["orientation_length_m"], results["orientation_band_deg"]
    goal = results["drift_goal_deg"]
    span = f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"{seeds[0]}"
    lines = [
        "### A GA that also holds the orientation\n",
        "The paper's GA scores a candidate by the predicted task-space error |p - p_d| of the "
        "tool point alone, so the orientation theta, which the path (x, y) leaves free, "
        "random-walks away from the resolved one, and the strokes with it. "
        "`vgt-sym run CASE --controller ga-oracle|ga-causal --fitness task+orientation` scores "
        f"|p - p_d| + L max(|theta - theta_d| - band, 0) instead, theta_d the resolved "
        f"orientation, L = {length * 1e3:.0f} mm (d, the top plate's half-width: L times an "
        "angle is how far the orientation error moves the plate's joints A11, B11 from where "
        "they belong, so the fitness bounds the position error of every point of the plate, to "
        f"first order) and band = {band:.3g} deg (inside it the orientation is free, as the "
        "paper's; a GA that must hit theta_d exactly searches a point instead of a line of the "
        "gains' reach and loses its accuracy). A sum, not a root of squares, so the orientation "
        "keeps its weight while the task error is large (the start of case 2).\n",
        f"Seeds {span} ({len(seeds)} seeds; each seed drives the disturbance and the GA), "
        f"dt = {results['dt'] * 1e3:g} ms. Each cell: median / worst over the seeds. Drift: "
        "max |theta - theta_d|; joint error: max |q - q_d| (Euclidean, three strokes); RMS "
        "kept: the share of the fixed gains' RMS improvement that task+orientation keeps, "
        "(fixed - new) / (fixed - task), median / worst.\n",
    ]
    for integ in results["integrators"]:
        lines.append(f"\n{_INTEGRATOR.get(integ, integ)} plant:\n")
        lines.append("| case | controller | fitness | drift [deg] | max error [mm] | "
                     "RMS error [mm] | max joint error [mm] | peak force [N] | RMS kept |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for case in results["cases"]:
            rows = [("fixed", "-")] + [(c, o) for c in CONTROLLERS for o in OBJECTIVES]
            for ctrl, obj in rows:
                e = _find(results, case, integ, ctrl, obj)
                kept = e.get("rms_improvement_kept")
                kept_s = (f"{kept['median'] * 100:.1f} % / {kept['worst'] * 100:.1f} %"
                          if kept else "")
                lines.append(
                    f"| {case} | {ctrl} | {obj} | {_mw(e['drift_deg'], '.3f')} | "
                    f"{_mw(e['max_error_mm'], '.5f')} | {_mw(e['rms_error_mm'], '.5f')} | "
                    f"{_mw(e['max_joint_error_mm'], '.3f')} | {_mw(e['max_force_N'], '.1f')} | "
                    f"{kept_s} |")
    worst = results["worst_pose_drift_deg"]
    task_drifts = [r["drift_deg"] for r in results["runs"] if r["objective"] == "task"]
    pose_kept = [e["rms_improvement_kept"] for e in results["summary"]
                 if "rms_improvement_kept" in e]
    verdict = "under" if worst < goal else "NOT under"
    n_pose = sum(r["objective"] == POSE for r in results["runs"])
    lines.append(
        f"\nWith task+orientation the largest drift of its {n_pose} runs "
        f"is {worst:.3f} deg, {verdict} the goal of {goal:g} deg (the paper's fitness: "
        f"{min(task_drifts):.2f}-{max(task_drifts):.2f} deg); it keeps "
        f"{min(k['median'] for k in pose_kept) * 100:.0f}-"
        f"{max(k['median'] for k in pose_kept) * 100:.0f} % of the RMS improvement over the "
        f"fixed gains (median over seeds; worst seed "
        f"{min(k['worst'] for k in pose_kept) * 100:.0f} %).")
    ratios, below = [], []
    for e in results["summary"]:
        if e["objective"] == POSE:
            key = (e["case"], e["integrator"], e["controller"])
            task = _find(results, *key, "task")["rms_error_mm"]["median"]
            fixed = _find(results, e["case"], e["integrator"], "fixed", "-")
            ratios.append(e["rms_error_mm"]["median"] / task)
            below.append(fixed["rms_error_mm"]["median"] / e["rms_error_mm"]["median"])
    def span(ctrl_obj: tuple, metric: str, fmt: str) -> str:
        v = [e[metric]["median"] for e in results["summary"]
             if (e["controller"], e["objective"]) in ctrl_obj]
        lo, hi = f"{min(v):{fmt}}", f"{max(v):{fmt}}"
        return lo if lo == hi else f"{lo}-{hi}"
    ga_task = tuple((c, "task") for c in CONTROLLERS)
    ga_pose = tuple((c, POSE) for c in CONTROLLERS)
    fixed = (("fixed", "-"),)
    lines[-1] += (
        f" Its median RMS error is {min(ratios):.1f}-{max(ratios):.1f} times the paper's "
        f"fitness's and {min(below):.0f}-{max(below):.0f} times below the fixed gains'. The "
        f"max joint error (medians) falls from {span(ga_task, 'max_joint_error_mm', '.2f')} mm "
        f"to {span(ga_pose, 'max_joint_error_mm', '.2f')} mm (fixed gains "
        f"{span(fixed, 'max_joint_error_mm', '.2f')} mm); the peak forces are in the tables.")
    check = results.get("worst_pose_drift_check_seeds_deg")
    tuning = f"{results['tuning_seeds'][0]}-{results['tuning_seeds'][-1]}"
    if check is not None:
        lines[-1] += (f" L and the band were chosen on seeds {tuning}; on the other seeds alone "
                      f"the worst drift is {check:.3f} deg.")
    sweep = _sweep_summary(results["sweep"])
    if sweep:
        lines.append(f"\nThe choice of L and the band (seeds {tuning}, explicit Euler; median / "
                     "worst): without a band the GA holds theta tightly but loses much of its "
                     "tracking; a wider band or a smaller L lets the drift near the goal; a "
                     "larger L costs tracking at the band's edge.\n")
        lines.append("| L [mm] | band [deg] | case | controller | drift [deg] | "
                     "RMS error [mm] |")
        lines.append("|---|---|---|---|---|---|")
        for e in sweep:
            lines.append(f"| {e['length'] * 1e3:.0f} | {e['band_deg']:.3g} | {e['case']} | "
                         f"{e['controller']} | {_mw(e['drift_deg'], '.3f')} | "
                         f"{_mw(e['rms_error_mm'], '.5f')} |")
    lines.append(
        "\nEvery number is recomputable from saved runs: `vgt-sym run CASE --controller C "
        "--fitness F --seed S --json` prints max_theta_error_deg (the drift), max_error_mm, "
        "rms_error_mm and max_force_N; with `--out DIR` its CSV holds s1..s3, and `vgt-sym "
        "resolve CASE --out DIR` writes the reference s1..s3 and theta: the joint error is the "
        "largest Euclidean norm of their difference row by row.\n")
    return "\n".join(lines) + "\n"


# --- the figures -------------------------------------------------------------------------------
def figures(results: dict, out_dir) -> list[Path]:
    """theta - theta_d against time (seed 0, first integrator) per case, and drift against RMS
    error over the seeds, as ``ga_orientation_theta.png`` and ``ga_orientation_scatter.png``."""
    from ..figures import COLORS, _plt, _save

    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    integ = results["integrators"][0]
    band, goal = results["orientation_band_deg"], results["drift_goal_deg"]
    names = results["cases"]
    fig, axes = plt.subplots(len(names), 2, figsize=(13, 3.2 * len(names)),
                             layout="constrained", squeeze=False)
    for row, case in zip(axes, names):
        for zoom, ax in enumerate(row):
            for r in results["runs"]:
                if r["case"] != case or r["integrator"] != integ or "theta_trace_deg" not in r:
                    continue
                if zoom and r["objective"] == "task":
                    continue  # the zoom shows what stays near the band
                y = np.asarray(r["theta_trace_deg"])
                t = np.arange(len(y)) * results["dt"] * results["trace_every"]
                style = "--" if r["objective"] == POSE else "-"
                label = r["controller"] + ("" if r["objective"] == "-"
                                           else f", {r['objective']}")
                ax.plot(t, y, style, lw=1, color=COLORS.get(r["controller"], "k"), label=label)
            for v, ls in ((band, ":"), (goal, "-.")):
                ax.axhline(v, color="0.5", ls=ls, lw=0.8)
                ax.axhline(-v, color="0.5", ls=ls, lw=0.8)
            if zoom:
                ax.set_ylim(-1.5 * goal, 1.5 * goal)
            ax.set_title(f"{case}, seed 0, {_INTEGRATOR.get(integ, integ)}"
                         + (": fixed and task+orientation" if zoom else
                            f": dotted the band (+-{band:g} deg), dash-dotted the goal "
                            f"(+-{goal:g} deg)"), fontsize=9)
            ax.set_xlabel("t [s]")
            ax.set_ylabel("theta - theta_d [deg]")
            ax.legend(fontsize=7, ncol=3 - zoom)
    paths = [_save(fig, out_dir / "ga_orientation_theta.png")]
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4), layout="constrained",
                             squeeze=False)
    for ax, case in zip(axes[0], names):
        for r in results["runs"]:
            if r["case"] != case:
                continue
            marker = {"task": "o", POSE: "^"}.get(r["objective"], "s")
            ax.scatter(r["rms_error_mm"], r["drift_deg"], marker=marker, s=18,
                       color=COLORS.get(r["controller"], "k"), alpha=0.7)
        ax.axhline(goal, color="0.5", ls="-.", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("RMS task error [mm]")
        ax.set_ylabel("drift max |theta - theta_d| [deg]")
        ax.set_title(case, fontsize=9)
    fig.suptitle("drift against RMS error, every seed and integrator: squares fixed gains, "
                 "circles task, triangles task+orientation; red ga-oracle, green ga-causal",
                 fontsize=9)
    paths.append(_save(fig, out_dir / "ga_orientation_scatter.png"))
    return paths
