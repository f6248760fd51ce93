"""Every study of the paper, written as one Markdown report with figures (``vgt-sym report``).

Sections are produced by functions ``section_*(model, out_dir, progress) -> str``. Progress of
the long runs goes to a callback ``progress(label, done, total)`` (see :data:`Progress`): this
module prints nothing, the command line connects the callback to a bar or to log lines.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from types import MappingProxyType

from .model_summary import model_table

#: ``progress(label, done, total)``: ``label`` names the step being worked on (e.g.
#: ``"case1 ga-oracle euler"``), ``done`` of ``total`` units of it are finished (time steps for a
#: closed-loop run; 0 of 1 when a step starts, 1 of 1 when it ends).
Progress = Callable[[str, int, int], object]

REPORT_NAME = "report.md"  #: the report's file in its output directory
RUNS_DIR = "runs"  #: the folder beside the report holding each case run's time series (.npz)


def _no_progress(label: str, done: int, total: int) -> None:
    return None


def section_model(model, out_dir: Path, progress: Progress) -> str:
    return "## The model at a reference pose\n\n" + model_table(model) + "\n"


def section_derivation(model, out_dir: Path, progress: Progress) -> str:
    from . import derivation_check as dc

    table = dc.format_table(dc.check(model))
    return (
        "## Derivation check: the paper's printed formulas against the derivation\n\n"
        "Each printed formula (Appendix 1, Eqs. 5-6, 10-11, 14, 22-23) compared with the "
        "derivation, symbolically where SymPy decides it and numerically at 2000 random "
        "configurations inside the strokes. A mismatch shows the derived (correct) form.\n\n"
        + table + "\n"
    )


def section_workspace(model, out_dir: Path, progress: Progress) -> str:
    from . import workspace

    info = workspace.summary(model)
    fig = workspace.plot_workspace(model, out_dir)
    return (
        "## Workspace (paper section 2.1, Fig. 2)\n\n"
        f"Reachable workspace of the tool point: area {info['area_mm2']:.1f} mm^2, bounded by "
        "the six curves R1-R6 (Eqs. 7-9, derived; the printed Eq. 7 is garbled: the correct "
        "form is |O2 - A0|^2 = (s1^2 + s3^2)/2 - d^2).\n\n"
        f"Orientation range of the top plate over the workspace, by optimization over the "
        f"stroke box (IPOPT, multi-start; a 41^3 grid as a check): "
        f"**[{info['theta_min_deg']:.2f} deg, {info['theta_max_deg']:.2f} deg]** "
        f"(theta_min at q = {[round(v, 4) for v in info['q_theta_min']]} m, theta_max at "
        f"q = {[round(v, 4) for v in info['q_theta_max']]} m; both at corners of the stroke "
        "box). The paper reports about [-30.3 deg, 32.9 deg]: the lower end reproduces; the "
        f"upper end is {32.9 - info['theta_max_deg']:.2f} deg lower here.\n\n"
        f"![workspace]({fig.name})\n"
    )


def section_cases(model, out_dir: Path, progress: Progress) -> str:
    from .cases import PAPER, REPORT_CONTROLLERS, resolve_case, run_case
    from .figures import plot_case, plot_resolution
    from .run_files import file_stem, save_npz

    runs_dir = out_dir / RUNS_DIR
    runs_dir.mkdir(exist_ok=True)

    lines = [
        "## Case studies (paper section 3): computed force control, fixed and GA gains\n",
        "Trajectories, gains and disturbance as conventions.md fixes them (the paper publishes "
        "neither its trajectory coefficients nor its step): dt = 1 ms, disturbance uniform in "
        "[-2, 2] N per component and step (seed 0), robot at rest at q_d(0). Errors: "
        "task-space position error of the tool point, max and RMS over all samples, in mm. "
        "`ga-oracle`: the GA's prediction knows this step's disturbance sample (as a "
        "simulation study can); `ga-causal`: it does not.\n",
        "| case | controller | plant integrator | max error [mm] | RMS error [mm] | "
        "max abs F [N] | max theta drift [deg] | wall [s] | paper max [mm] | paper RMS [mm] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    results = {}
    runs_of = {}
    figures = []
    for case in ("case1", "case2"):
        progress(f"{case} resolve", 0, 1)
        resolved = resolve_case(model, case)
        progress(f"{case} resolve", 1, 1)
        resolution_figure = plot_resolution(model, *resolved, out_dir, case)
        for integrator in ("euler", "semi_implicit"):
            runs = []
            for controller in REPORT_CONTROLLERS:
                label = f"{case} {controller} {integrator}"
                progress(label, 0, len(resolved[0].t))

                def step(done: int, total: int, label: str = label) -> None:
                    progress(label, done, total)

                run = run_case(model, case, controller, integrator, seed=0, resolved=resolved,
                               progress=step)
                progress(label, len(resolved[0].t), len(resolved[0].t))
                save_npz(run, runs_dir / f"{file_stem(case, controller, integrator)}.npz")
                runs.append(run)
                results[(case, controller, integrator)] = run.metrics
                runs_of[(case, controller, integrator)] = run
                paper = PAPER[(case, "fixed" if controller == "fixed" else "ga")]
                m = run.metrics
                lines.append(
                    f"| {case} | {controller} | {integrator} | {m['max_error_mm']:.5f} | "
                    f"{m['rms_error_mm']:.5f} | {m['max_force_N']:.1f} | "
                    f"{m['max_theta_error_deg']:.3f} | {m['wall_s']:.2f} | "
                    f"{paper['max_error_mm']} | {paper['rms_error_mm']} |")
            progress(f"{case} {integrator} figures", 0, 1)
            figures.append((case, integrator, resolution_figure,
                            plot_case(runs, out_dir, f"{case}_{integrator}")))
            progress(f"{case} {integrator} figures", 1, 1)
    lines.append("")
    lines.append(
        f"Every number of a row is recomputable from that run's saved time series alone, "
        f"`{RUNS_DIR}/<case>_<controller>_<integrator>.npz` beside this report: "
        f"`vgt-sym metrics {RUNS_DIR}/case1_fixed_euler.npz` prints them (the same arithmetic, "
        "bitwise the same numbers; `vgt_sym.run_files.load_run` reads the arrays). "
        "`vgt-sym run CASE --controller C --integrator I --out DIR` writes the same run as "
        ".npz and .csv.\n")
    lines.append(claims_table(results))
    lines.append(explanation(results))
    lines.append(figure_guide(runs_of))
    paper_fig = {"case1": {"path": 4, "error": 5, "force": 6},
                 "case2": {"path": 7, "error": 8, "force": 9}}
    for case, integrator, resolution_figure, paths in figures:
        if integrator == "euler":
            lines.append(f"\n### {case}: redundancy resolution\n")
            lines.append(f"![{case} resolution]({resolution_figure.name})\n")
        lines.append(f"\n### {case}, {INTEGRATOR_TITLES[integrator]} plant\n")
        for kind, path in paths.items():
            no = paper_fig[case].get(kind)
            what = FIGURE_TITLES[kind] + (f" (paper Fig. {no})" if no else "")
            lines.append(f"{what}:\n\n![{case} {integrator} {kind}]({path.name})\n")
    return "\n".join(lines) + "\n"


INTEGRATOR_TITLES = MappingProxyType({"euler": "explicit Euler",
                                      "semi_implicit": "semi-implicit Euler"})
FIGURE_TITLES = MappingProxyType({
    "path": "Tool path coloured by the tracking error, with a zoom at the largest error",
    "error": "Tracking error against time",
    "force": "Actuator forces per controller (where the start is off scale, it is shown at "
             "full scale beside the rest)",
    "theta": "Orientation drift theta - theta_d",
})


def figure_guide(runs: dict) -> str:
    """What the figures show, and the two force spikes explained with this run's numbers."""
    import numpy as np

    def start_force(case: str) -> float:
        r = runs[(case, "fixed", "euler")]
        return float(np.abs(r.sim.F[0]).max())

    spikes = []
    for (case, ctrl, integ), r in sorted(runs.items()):
        fit = r.sim.extra.get("fitness")
        k0 = max(1, int(np.searchsorted(r.task.t, r.task.t[0] + 0.1)))
        if fit is None or len(fit) <= k0 + 1 or not fit[-1] > 5 * np.nanmax(fit[k0:-1]):
            continue
        f = np.abs(r.sim.F)
        lag = float(np.linalg.norm(r.task.v[-1]) * r.sim.dt)
        spikes.append(
            f"{case} {ctrl} {integ}: {f[-1].max():.1f} N at the last step against at most "
            f"{f[k0:-1].max():.1f} N after the start; the GA's predicted error there "
            f"{fit[-1] * 1e6:.0f} um (before it at most {np.nanmax(fit[k0:-1]) * 1e6:.1f} um), "
            f"|v(end)| dt = {lag * 1e6:.0f} um")
    spike_text = "; ".join(spikes) if spikes else "none in this run"
    return (
        "\n**Reading the figures.** The path figures colour the tool path by its tracking error "
        "(log scale, one scale for the controllers of a figure) and zoom in at the largest "
        "error, where the arrow is the error vector from the desired to the actual position at "
        "that instant: at the scale of the whole path the two paths are micrometres apart and "
        "cannot be told apart. The force figures show each controller's forces at the scale "
        "of the signal after the start; where the start is off that scale (case 2), the first "
        "0.1 s is shown at full scale beside the rest. "
        f"**The start** (case 2: up to {start_force('case2'):.0f} N in the first step with "
        f"fixed gains, against {start_force('case1'):.1f} N in case 1) is real: the figure "
        "eight starts moving while the robot is at rest, so the first step's force is "
        "M (qdd_d + Kv qd_d(0)) (e = 0, C = 0 at rest): the whole velocity error times Kv; "
        "case 1 starts at rest. "
        "**The last step** of the case-2 GA runs with the explicit Euler plant is an artefact "
        "of the GA's prediction, not of the plant: with explicit Euler the gains first act on "
        "the position two steps ahead (H = 2), and beyond the last sample the GA's target is "
        "clamped to the last sample (ga.py, 'End of the trajectory'), so at the last step it "
        "steers the position one step past the end back to where the path was one step "
        "earlier, |v| dt behind, which takes large gains; case 1 ends at rest (no lag), and "
        "semi-implicit Euler has H = 1 (no clamp). That force acts over the final step only: "
        "no recorded position depends on it (explicit Euler's next position does not depend "
        "on the force), so no error figure of the report does, and the max |F| column is set "
        f"by the start. Found here: {spike_text}. (In the run CSV the forces are those of the "
        "step from t to t + dt, so its last row, after which no step follows, is nan; the "
        "spike is the row before it.) The resolution figures show each stroke against its "
        "limits and the chosen theta(t) inside the band of orientations that keep every "
        "stroke within them; the theta figures show the drift of the free orientation that "
        "the max theta drift column reports.\n"
    )


def explanation(results: dict) -> str:
    """Why the numbers differ from the paper's, with this run's figures."""
    def m(case, ctrl, key="max_error_mm"):
        return results[(case, ctrl, "euler")][key]

    ratio1 = 0.2173 / m("case1", "fixed")
    return (
        "\n**What reproduces and why.** The paper publishes neither its trajectory coefficients, "
        "nor its step, nor how its disturbance is drawn, so its numbers can only be compared in "
        "kind. With an exact model, computed force control cancels the dynamics: the error left "
        "is the response of `edd + Kv ed + Kp e = -M^-1 F_d` to the disturbance plus the "
        "integrator's error, which depends on the gains, the disturbance and the step far more "
        "than on the path. So the case-2 fixed-gain error "
        f"({m('case2', 'fixed'):.4f} mm, Kp = 1000) comes out close to the paper's 0.0712 mm, "
        f"while the case-1 one ({m('case1', 'fixed'):.4f} mm, Kp = 10000) is {ratio1:.0f} times "
        "smaller than the paper's 0.2173 mm: the paper's growth of the error on the parabola "
        "points at something its simulation had and this model has not (model mismatch, or a "
        "larger or slower disturbance), which the paper does not describe. The GA's advantage "
        "reproduces: its RMS error is well below the fixed gains' in both cases (GA "
        f"{m('case1', 'ga-oracle', 'rms_error_mm'):.5f} vs fixed "
        f"{m('case1', 'fixed', 'rms_error_mm'):.5f} mm in case 1; "
        f"{m('case2', 'ga-oracle', 'rms_error_mm'):.5f} vs "
        f"{m('case2', 'fixed', 'rms_error_mm'):.5f} mm in case 2), also without knowing the "
        "disturbance (`ga-causal`). In case 2 the GA's maximum error is its start: the robot is "
        "at rest while the figure eight starts moving (qdot_d(0) != 0), and Kv <= 300 corrects "
        "that more slowly than the fixed Kv = 900 (the paper notes the same). The GA minimizes "
        "the task-space error only, so the free orientation drifts (the theta column): the "
        "redundancy the GA does not see.\n"
    )


def claims_table(results: dict) -> str:
    """The paper's qualitative claims, each checked against the numbers of this run."""
    def m(case, ctrl, key, integ="euler"):
        return results[(case, ctrl, integ)][key]

    rows = []
    for integ in ("euler", "semi_implicit"):
        checks = [
            ("case 1: GA max error below fixed (paper 0.0462 < 0.2173 mm)",
             m("case1", "ga-oracle", "max_error_mm", integ) < m("case1", "fixed", "max_error_mm",
                                                                integ)),
            ("case 1: GA RMS below fixed (paper 0.009556 < 0.0896)",
             m("case1", "ga-oracle", "rms_error_mm", integ) < m("case1", "fixed", "rms_error_mm",
                                                                integ)),
            ("case 2: GA RMS below fixed (paper 0.009 < 0.044582)",
             m("case2", "ga-oracle", "rms_error_mm", integ) < m("case2", "fixed", "rms_error_mm",
                                                                integ)),
            ("case 2: GA max error above fixed, from the start (paper 0.22 > 0.0712 mm)",
             m("case2", "ga-oracle", "max_error_mm", integ) > m("case2", "fixed", "max_error_mm",
                                                                integ)),
            ("case 1: fixed-gain max error within a factor 2 of the paper's 0.2173 mm",
             0.5 < m("case1", "fixed", "max_error_mm", integ) / 0.2173 < 2),
            ("case 2: fixed-gain max error within a factor 2 of the paper's 0.0712 mm",
             0.5 < m("case2", "fixed", "max_error_mm", integ) / 0.0712 < 2),
            ("causal GA (no disturbance knowledge) still beats fixed gains in RMS, both cases",
             all(m(c, "ga-causal", "rms_error_mm", integ) < m(c, "fixed", "rms_error_mm", integ)
                 for c in ("case1", "case2"))),
        ]
        rows += [f"| {text} | {integ} | {'yes' if ok else 'no'} |" for text, ok in checks]
    return ("| claim of the paper (GA = ga-oracle) | plant integrator | reproduces here |\n"
            "|---|---|---|\n" + "\n".join(rows) + "\n")


def section_beyond(model, out_dir: Path, progress: Progress,
                   studies_dir: Path | None = None) -> str:
    """The studies of :mod:`vgt_sym.studies`, each from ``studies_dir/<study>.json`` when that
    holds its record for this model (``vgt-sym studies --full``), else computed here in its
    quick form. Each record is saved beside the report (``studies/<study>.json``)."""
    from .studies import STUDIES, load_results, run_study, save_results, study

    if not STUDIES:
        return ""
    saved = out_dir / "studies"
    saved.mkdir(exist_ok=True)
    parts = ["## Beyond the paper\n",
             "What the paper leaves open (its section 4 and 2.3.1), measured on the same model, "
             "plant and disturbance. Each study's numbers are in `studies/<study>.json` beside "
             "this report; `vgt-sym studies --only STUDY [--full] --out DIR` recomputes one "
             "(`--full`: the complete form, e.g. more seeds; `make studies` runs them all and "
             "`make report` then reads them).\n"]
    for name in STUDIES:
        label = f"study {name}"
        source = None if studies_dir is None else Path(studies_dir) / f"{name}.json"
        progress(label, 0, 1)
        if source is not None and source.is_file():
            record = load_results(source, model, name)
        else:
            record = run_study(name, model, full=False,
                               progress=lambda done, total, label=label: progress(label, done,
                                                                                  total))
        save_results(record, saved / f"{name}.json")
        module = study(name)
        module.figures(record["results"], out_dir)
        form = "full" if record["full"] else "quick"
        parts.append(module.section(record["results"]).rstrip() + "\n")
        parts.append(f"_({form} form, computed in {record['wall_s']:.1f} s; "
                     f"`vgt-sym studies --only {name}{' --full' if record['full'] else ''}`)_\n")
        progress(label, 1, 1)
    return "\n".join(parts) + "\n"


SECTIONS = (section_model, section_derivation, section_workspace, section_cases, section_beyond)


def write_report(model, out_dir: Path, progress: Progress | None = None,
                 studies_dir: Path | None = None) -> Path:
    """Run every study and write ``out_dir/report.md`` with its figures beside it.

    ``progress(label, done, total)`` (optional) is told of every step (see :data:`Progress`).
    ``studies_dir``: where ``vgt-sym studies`` saved the full studies' records (used for the
    section "Beyond the paper" when they are there; else their quick forms run here).
    Existing files of the same names in ``out_dir`` are replaced: the caller decides whether
    that is allowed (the CLI writes into a fresh directory and refuses to overwrite).
    """
    progress = progress or _no_progress
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    parts = ["# vgt_sym: the paper's studies, reproduced\n",
             f"Model: `{model.generated_dir}` (geometry `{model.params.source}`, sha256 "
             f"`{model.params.sha256[:12]}`), backend {model.backend}.\n"]
    for section in SECTIONS:
        name = section.__name__.removeprefix("section_")
        progress(name, 0, 1)
        if section is section_beyond:
            parts.append(section(model, out_dir, progress, studies_dir=studies_dir))
        else:
            parts.append(section(model, out_dir, progress))
        progress(name, 1, 1)
    parts.append(f"\n_Report made in {time.perf_counter() - t0:.1f} s._\n")
    path = out_dir / REPORT_NAME
    path.write_text("\n".join(parts))
    return path


__all__ = ("REPORT_NAME", "RUNS_DIR", "SECTIONS", "Progress", "write_report")
