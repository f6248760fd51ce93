"""Study "SDRE and LQR against fixed gains and the GA" (issue 11 section 2) and the force
weight of the LQR/SDRE as a remedy for the force peaks (section 1).

Every controller runs the same closed loop (:func:`vgt_sym.cases.run_case`: the case's
trajectory and redundancy resolution, the robot at rest at q_d(0), the conventions' seeded
disturbance, explicit Euler at dt = 1 ms): ``fixed`` (the paper's gains), ``ga-oracle``,
``ga-causal``, ``lqr`` and ``sdre`` (default weights q_pos 1e8, q_vel 2e4, r 1, r_force 0).
Per run: max and RMS task error, peak and RMS |F| over the actuators and steps, the largest
orientation drift |theta(q) - theta_d|, and the compute time per control step (the closed
loop's wall time over its steps; for the SDRE also the CPU time of its own computation per
step, median and p99). Each number is given as the median and the worst over the seeds.
The force-weight sweep runs lqr and sdre at several ``r_force`` (seed 0).

Quick form (the report): fixed and lqr on seeds 0-2, ga-oracle and ga-causal on seed 0,
sdre on seed 0; the sweep with six weights for lqr on both cases and two for sdre on case
2 (its CARE every 10 steps). ``full=True``: every controller on seeds 0-9, the sdre sweep on
both cases with the CARE at every step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import cases
from ..model import Model

CASES = ("case1", "case2")
CONTROLLERS = ("fixed", "ga-oracle", "ga-causal", "lqr", "sdre")
METRICS = ("max_error_mm", "rms_error_mm", "max_force_N", "rms_force_N",
           "max_theta_error_deg", "step_us")
SWEEP = (0.0, 1e-2, 1e-1, 1.0, 10.0, 100.0)  # r_force [1/N^2]
QUICK_SEEDS = MappingProxyType({"fixed": 3, "lqr": 3, "ga-oracle": 1, "ga-causal": 1,
                                "sdre": 1})
FULL_SEEDS = 10


def _run_metrics(run) -> dict:
    sim = run.sim
    m = run.metrics
    out = {"seed": run.seed,
           "max_error_mm": m["max_error_mm"], "rms_error_mm": m["rms_error_mm"],
           "max_force_N": m["max_force_N"],
           # sqrt(mean_k |F_k|^2), the run metrics' definition (vgt-sym metrics)
           "rms_force_N": m["rms_force_N"],
           "max_theta_error_deg": m["max_theta_error_deg"],
           "step_us": sim.wall_s / (len(sim.t) - 1) * 1e6}
    if "compute_cpu_s" in sim.extra:
        cpu = sim.extra["compute_cpu_s"]
        out["ctrl_cpu_median_us"] = float(np.median(cpu) * 1e6)
        out["ctrl_cpu_p99_us"] = float(np.percentile(cpu, 99) * 1e6)
    return out


def _summary(runs: list[dict]) -> dict:
    keys = [k for k in runs[0] if k != "seed"]
    return {k: {"median": float(np.median([r[k] for r in runs])),
                "worst": float(np.max([r[k] for r in runs]))} for k in keys}


def compute(model: Model, *, full: bool = False,
            progress: Callable[[int, int], object] | None = None) -> dict:
    """Runs the study (see the module docstring); ``progress(done, total)`` after every run."""
    if full:
        return run_study(model, {c: FULL_SEEDS for c in CONTROLLERS}, SWEEP, CASES, SWEEP[1:],
                         1, progress)
    return run_study(model, QUICK_SEEDS, SWEEP, ("case2",), (1e-1, 10.0), 10, progress)


def run_study(model: Model, seeds: Mapping[str, int], sweep_lqr: tuple[float, ...],
              sweep_sdre_cases: tuple[str, ...], sweep_sdre_values: tuple[float, ...],
              sdre_every_sweep: int,
              progress: Callable[[int, int], object] | None = None) -> dict:
    """The study with its sizes given: ``seeds`` per controller (0 leaves one out), the
    lqr sweep's r_force values, the cases and values of the sdre sweep and its CARE interval."""
    seeds = dict(seeds)
    total = (len(CASES) * sum(seeds.values()) + len(CASES) * len(sweep_lqr)
             + len(sweep_sdre_cases) * len(sweep_sdre_values))
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    data = model.data()
    out: dict = {"seeds": seeds, "dt": 1e-3, "integrator": "euler",
                 "weights": {"q_pos": 1e8, "q_vel": 2e4, "r": 1.0, "r_force": 0.0},
                 "cases": {}, "sweep": {}, "sweep_values": {"lqr": list(sweep_lqr),
                                                             "sdre": list(sweep_sdre_values)},
                 "sweep_sdre_every": sdre_every_sweep}
    for case in CASES:
        resolved = cases.resolve_case(model, case, data=data)
        per = out["cases"][case] = {}
        for ctrl in CONTROLLERS:
            if not seeds[ctrl]:
                continue  # a controller left out (0 seeds)
            runs = []
            for seed in range(seeds[ctrl]):
                runs.append(_run_metrics(cases.run_case(model, case, ctrl, seed=seed,
                                                        resolved=resolved, data=data)))
                tick()
            per[ctrl] = {"runs": runs, "summary": _summary(runs)}
        sweep = out["sweep"][case] = {"lqr": [], "sdre": []}
        for rf in sweep_lqr:
            run = cases.run_case(model, case, "lqr", resolved=resolved, data=data,
                                 lqr={"r_force": rf})
            sweep["lqr"].append({"r_force": rf, **_run_metrics(run)})
            tick()
        if case in sweep_sdre_cases:
            for rf in sweep_sdre_values:
                run = cases.run_case(model, case, "sdre", resolved=resolved, data=data,
                                     sdre={"r_force": rf, "every": sdre_every_sweep})
                sweep["sdre"].append({"r_force": rf, **_run_metrics(run)})
                tick()
    return out


def _mw(s: dict, key: str, fmt: str) -> str:
    med, worst = s[key]["median"], s[key]["worst"]
    return f"{med:{fmt}} ({worst:{fmt}})"


def section(results: dict) -> str:
    """The Markdown subsection; every number from ``results``."""
    seeds = results["seeds"]
    lines = ["### SDRE and LQR against fixed gains and the GA", ""]
    lines.append(
        "The same closed loop for every controller (the case's resolved path, the robot at rest "
        f"at q_d(0), the seeded disturbance, {results['integrator']} at dt = "
        f"{results['dt'] * 1e3:g} ms); lqr and sdre with q_pos = "
        f"{results['weights']['q_pos']:g}, q_vel = {results['weights']['q_vel']:g}, r = "
        f"{results['weights']['r']:g}, r_force = {results['weights']['r_force']:g}. The SDRE "
        "freezes the error dynamics at the state (A(x) = [[0, I], [0, -M^-1 Cm(q, qd)]] with "
        "the exact factorisation C = Cm qd) and solves its Riccati equation at every step. "
        "Each cell: median (worst) over the seeds; time per step: the closed loop's wall time "
        "over its steps (the plant included).")
    lines.append("")
    for case, per in results["cases"].items():
        lines += [f"**{case}**", "",
                  "| controller | seeds | max error [mm] | RMS error [mm] | peak \\|F\\| [N] | "
                  "RMS \\|F\\| [N] | max theta drift [deg] | time per step [us] |",
                  "|---|---|---|---|---|---|---|---|"]
        for ctrl, block in per.items():
            s = block["summary"]
            lines.append(
                f"| {ctrl} | {seeds[ctrl]} | {_mw(s, 'max_error_mm', '.4f')} | "
                f"{_mw(s, 'rms_error_mm', '.5f')} | {_mw(s, 'max_force_N', '.1f')} | "
                f"{_mw(s, 'rms_force_N', '.3f')} | {_mw(s, 'max_theta_error_deg', '.3f')} | "
                f"{_mw(s, 'step_us', '.1f')} |")
        if "sdre" not in per:
            continue
        sd = per["sdre"]["summary"]
        lines += ["", f"The SDRE's own computation per step (factorisation, CARE, gains) in "
                      f"{case}: CPU time median {sd['ctrl_cpu_median_us']['median']:.0f} us, "
                      f"p99 {sd['ctrl_cpu_p99_us']['median']:.0f} us (worst seed "
                      f"{sd['ctrl_cpu_p99_us']['worst']:.0f} us) against the 1000 us of a "
                      "1 kHz loop.", ""]
    lines += ["**Force weight** (seed 0): r_force [1/N^2] weighs the feedback force M u in the "
              "LQR's and the SDRE's cost (the LQR's constant gains designed at M(q_d(0)); the "
              f"SDRE's CARE every {results['sweep_sdre_every']} step(s) in this sweep).", "",
              "| case | controller | r_force | max error [mm] | RMS error [mm] | peak \\|F\\| [N] "
              "| RMS \\|F\\| [N] |", "|---|---|---|---|---|---|---|"]
    for case, sw in results["sweep"].items():
        for ctrl, rows in sw.items():
            for r in rows:
                lines.append(f"| {case} | {ctrl} | {r['r_force']:g} | {r['max_error_mm']:.4f} | "
                             f"{r['rms_error_mm']:.5f} | {r['max_force_N']:.1f} | "
                             f"{r['rms_force_N']:.3f} |")
    lq = results["sweep"]["case2"]["lqr"]
    base, soft = lq[0], min(lq, key=lambda r: r["max_force_N"])
    fixed2 = results["cases"]["case2"].get("fixed")
    fixed_text = ("" if fixed2 is None else
                  f"the fixed gains peak at {fixed2['summary']['max_force_N']['median']:.1f} N "
                  "at the start (the robot at rest while the path moves); ")
    lines += ["", f"In case 2 {fixed_text}the default LQR peaks at "
              f"{base['max_force_N']:.1f} N, and "
              f"its force weight r_force = {soft['r_force']:g} brings the peak to "
              f"{soft['max_force_N']:.1f} N at a max error of {soft['max_error_mm']:.3f} mm "
              f"(against {base['max_error_mm']:.3f} mm): the peak is the feedback's answer to "
              "the initial velocity error, and the weight trades it for tracking. The RMS force "
              f"barely moves ({base['rms_force_N']:.3f} -> {soft['rms_force_N']:.3f} N): it is "
              "the inverse dynamics of the path, mostly friction.", "",
              "Recompute any row from a saved run: `vgt-sym run CASE --controller C --seed S "
              "[--r-force W] --out DIR` writes DIR/CASE_C_euler.csv and .npz, and `vgt-sym "
              "metrics DIR/CASE_C_euler.csv` prints its max and RMS error, max |F_i|, RMS "
              "|F| (sqrt of the mean of F1^2 + F2^2 + F3^2 over the steps) and the largest "
              "drift |theta_error|, bitwise the numbers of the row's seed.", ""]
    return "\n".join(lines)


def figures(results: dict, out_dir) -> list[Path]:
    """``controllers_force_weight.png``: peak and RMS force against max error along the force
    weight sweep, per case, beside the other controllers' medians."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    marks = {"fixed": "s", "ga-oracle": "^", "ga-causal": "v", "lqr": "o", "sdre": "D"}
    colors = {"lqr": "tab:blue", "sdre": "tab:red"}
    for ax, (case, sw) in zip(axes, results["sweep"].items()):
        for ctrl, rows in sw.items():
            if not rows:
                continue
            err = [r["max_error_mm"] for r in rows]
            color = colors[ctrl]
            ax.plot(err, [r["max_force_N"] for r in rows], "-" + marks[ctrl], color=color,
                    label=f"{ctrl} peak |F| (r_force sweep)")
            ax.plot(err, [r["rms_force_N"] for r in rows], ":" + marks[ctrl], color=color,
                    alpha=0.6, label=f"{ctrl} RMS F")
            for r in rows:
                ax.annotate(f"{r['r_force']:g}", (r["max_error_mm"], r["max_force_N"]),
                            fontsize=7, xytext=(3, 3), textcoords="offset points")
        for ctrl, block in results["cases"][case].items():
            if ctrl in ("lqr", "sdre"):
                continue
            s = block["summary"]
            ax.plot(s["max_error_mm"]["median"], s["max_force_N"]["median"], marks[ctrl],
                    color="k", mfc="none", label=f"{ctrl} (median over seeds)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("max task error [mm]")
        ax.set_ylabel("force [N]")
        ax.set_title(f"{case}: force weight r_force [1/N^2] vs tracking")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "controllers_force_weight.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


__all__ = ("compute", "figures", "run_study", "section")
