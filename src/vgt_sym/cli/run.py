"""vgt-sym run: one case study with one controller (paper section 3, Eqs. 20-24)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from . import options
from .output import OutputDir
from .progress import Reporter

#: Columns of the time series CSV and their units; F and Fd act over the step from t to t + dt,
#: so the last sample has none (nan).
COLUMNS = ("t", "x_d", "y_d", "x", "y", "error", "s1", "s2", "s3", "sd1", "sd2", "sd3",
           "F1", "F2", "F3", "Fd1", "Fd2", "Fd3")
UNITS = ("s", "m", "m", "m", "m", "m", "m", "m", "m", "m/s", "m/s", "m/s",
         "N", "N", "N", "N", "N", "N")

DESCRIPTION = """\
Run case1 or case2 in closed loop: the task trajectory, its redundancy resolution (Eq. 19),
and computed force control (Eqs. 20-21) of the plant M qdd + C = F + F_d with a seeded
disturbance uniform in [-2, 2] N, with the paper's fixed gains or gains tuned at every step by
the genetic algorithm (ga-oracle: its prediction knows the step's disturbance; ga-causal: it
does not). Prints the max and RMS task-space error and the largest force.

With --out DIR it writes, named <case>_<controller>_<integrator>: an .npz and a .csv of the
time series (columns t, x_d, y_d, x, y, error, s1..s3, sd1..sd3, F1..F3, Fd1..Fd3 in s, m,
m/s, N; the forces act over the step from t to t + dt, so the last row has nan there) and the
figures _path.png, _error.png, _force.png (need matplotlib).

GA runs take seconds to minutes: progress goes to stderr (a bar on a terminal, a line every
few seconds otherwise; none with --quiet)."""


def register(sub) -> None:
    from ..cases import CONTROLLERS
    from ..trajectories import CASES

    p = sub.add_parser("run", parents=[options.common_options(),
                                       options.output_options("the run's data and figures")],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="one case study with one controller (paper section 3)")
    p.add_argument("case", choices=sorted(CASES),
                   help="the paper's test trajectory: case1 (lines and a parabola, Eq. 25) or "
                        "case2 (figure eight, Eq. 26)")
    p.add_argument("--controller", choices=CONTROLLERS, default="fixed",
                   help="fixed: the paper's fixed gains (default); ga-oracle, ga-causal: gains "
                        "tuned by the GA at every step")
    p.add_argument("--integrator", default="euler", metavar="NAME",
                   help="integrator of the plant, one of the generated model's (read from its "
                        "manifest): euler (explicit, the paper's; default), semi_implicit, rk4")
    p.add_argument("--seed", type=options.seed, default=0, metavar="N",
                   help="seed of the disturbance and of the GA, a whole number in "
                        "[0, 2**63 - 1] (default 0)")
    p.add_argument("--dt", type=options.positive_seconds, default=1e-3, metavar="SECONDS",
                   help="time step in s (default 0.001); for case1 it must divide 6 s")
    p.set_defaults(func=run)


def file_stem(case: str, controller: str, integrator: str) -> str:
    """Name of a run's files: two integrators or controllers never share a name."""
    return f"{case}_{controller}_{integrator}"


def save_csv(run, path: Path) -> Path:
    """The time series of a :class:`~vgt_sym.cases.CaseRun` as CSV (:data:`COLUMNS`, SI)."""
    n = len(run.task.t)
    last = np.full((1, 3), np.nan)  # no step after the last sample
    table = np.column_stack([run.task.t, run.task.p, run.p_actual, run.error, run.sim.q,
                             run.sim.qd, np.vstack([run.sim.F[: n - 1], last]),
                             np.vstack([run.sim.fd[: n - 1], last])])
    with path.open("w") as fh:
        fh.write("# units: " + ",".join(UNITS) + "\n" + ",".join(COLUMNS) + "\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.17g")
    return path


def save_npz(run, path: Path) -> Path:
    np.savez(path, t=run.task.t, p_desired=run.task.p, p_actual=run.p_actual, error=run.error,
             q=run.sim.q, qd=run.sim.qd, F=run.sim.F, fd=run.sim.fd)
    return path


def run(args: argparse.Namespace) -> int:
    from ..cases import run_case

    stem = file_stem(args.case, args.controller, args.integrator)
    out = None
    if args.out is not None:
        out = OutputDir(args.out, args.force)
        out.check([f"{stem}.npz", f"{stem}.csv"])  # the figures are checked when moved in
    model = options.load_model(args)
    ga = args.controller.startswith("ga")
    label = f"{args.case} {args.controller} {args.integrator}"
    with Reporter("run", enabled=ga and not args.quiet) as reporter:
        result = run_case(model, args.case, args.controller, args.integrator, args.seed,
                          args.dt, progress=reporter.steps(label) if ga else None)
    info = {"case": result.case, "controller": result.controller,
            "integrator": result.integrator, "seed": result.seed, "dt": args.dt,
            **result.metrics}
    if out is not None:
        from ..figures import plot_case

        with out.staged() as stage:
            save_npz(result, stage / f"{stem}.npz")
            save_csv(result, stage / f"{stem}.csv")
            plot_case([result], stage, stem)
        info["files"] = [str(p) for p in out.written]
    if args.json:
        options.emit_json(info)
        return options.EXIT_OK
    options.say(
        args,
        f"{result.case}, {result.controller} gains, {result.integrator} plant, seed "
        f"{result.seed}: max error {info['max_error_mm']:.5f} mm, RMS "
        f"{info['rms_error_mm']:.5f} mm, max |F| {info['max_force_N']:.1f} N, "
        f"{info['wall_s']:.2f} s",
        *(f"  wrote {p}" for p in info.get("files", [])),
    )
    return options.EXIT_OK
