"""vgt-sym run: one case study with one controller (paper section 3, Eqs. 20-24)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from ..errors import UsageError
from . import options, task
from .output import OutputDir
from .progress import Reporter

#: Columns of the time series CSV and their units; F and Fd act over the step from t to t + dt,
#: so the last sample has none (nan).
COLUMNS = ("t", "x_d", "y_d", "x", "y", "error", "s1", "s2", "s3", "sd1", "sd2", "sd3",
           "F1", "F2", "F3", "Fd1", "Fd2", "Fd3")
UNITS = ("s", "m", "m", "m", "m", "m", "m", "m", "m", "m/s", "m/s", "m/s",
         "N", "N", "N", "N", "N", "N")

DESCRIPTION = """\
Run case1 or case2, or your own path (--trajectory FILE), in closed loop: the task trajectory,
its redundancy resolution (Eq. 19), and computed force control (Eqs. 20-21) of the plant
M qdd + C = F + F_d with a seeded disturbance uniform in [-2, 2] N, with fixed gains (the
paper's for a case; --kp/--kv) or gains tuned at every step by the genetic algorithm
(ga-oracle: its prediction knows the step's disturbance; ga-causal: it does not), or constant
gains from an LQR on the exact-model error dynamics (lqr; --q-pos, --q-vel, --r). Prints the
max and RMS task-space error and the largest force.

--fitness: what the GA minimises at each step. task (default, the paper's): the predicted
task-space error |p - p_d| of the tool point; the orientation, which the task leaves free,
drifts (0.3-1.9 deg over seeds 0-2). task+orientation: |p - p_d| + d max(|theta - theta_d| -
0.05 deg, 0), theta_d the resolved orientation, d = 0.128 m the top plate's half-width (an
orientation error beyond the 0.05 deg band costs what it moves the plate's ends by); it keeps
theta within 0.1 deg of the resolved one (GA controllers only; vgt_sym.ga.GAConfig sets L and
the band).

--trajectory FILE: a CSV with the header t,x,y (s, m) and optional vx,vy (m/s), ax,ay (m/s^2),
one sample a line, t uniformly spaced (the control step is the sample step); missing velocities
and accelerations come from a not-a-knot cubic spline. The robot starts at rest at the first
sample. Default gains: Kp = 10000 I (1/s^2), Kv = 800 I (1/s), case 1's. A path that leaves
the workspace is refused, naming the first sample outside.

With --out DIR it writes, named <name>_<controller>_<integrator> (name: the case or the CSV
file's stem): an .npz and a .csv of the time series (columns t, x_d, y_d, x, y, error, s1..s3,
sd1..sd3, F1..F3, Fd1..Fd3 in s, m, m/s, N; the forces act over the step from t to t + dt, so
the last row has nan there) and the figures _path.png, _error.png, _force.png, _theta.png and
_resolution.png (need matplotlib).

GA runs take seconds to minutes: progress goes to stderr (a bar on a terminal, a line every
few seconds otherwise; none with --quiet)."""


def register(sub) -> None:
    from ..cases import CONTROLLERS
    from ..ga import OBJECTIVES as FITNESSES

    p = sub.add_parser("run", parents=[options.common_options(),
                                       options.output_options("the run's data and figures")],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="a case study or your own path (--trajectory FILE) in closed loop "
                            "(paper section 3)")
    task.add_path_arguments(p, "time step in s of a case (default 0.001); for case1 it must "
                               "divide 6 s. A --trajectory's step is that of its t column")
    p.add_argument("--controller", choices=CONTROLLERS, default="fixed",
                   help="fixed: the paper's fixed gains (default); ga-oracle, ga-causal: gains "
                        "tuned by the GA at every step; lqr: constant gains of an LQR on the "
                        "exact-model error dynamics (weights --q-pos, --q-vel, --r)")
    p.add_argument("--fitness", choices=FITNESSES, default="task",
                   help="the GA's fitness: task (the predicted tool-point error, the paper's; "
                        "default) or task+orientation (also the error of the orientation "
                        "against the resolved one, weighed by a length); with --controller "
                        "ga-oracle or ga-causal only")
    p.add_argument("--integrator", default="euler", metavar="NAME",
                   help="integrator of the plant, one of the generated model's (read from its "
                        "manifest): euler (explicit, the paper's; default), semi_implicit, rk4")
    p.add_argument("--seed", type=options.seed, default=0, metavar="N",
                   help="seed of the disturbance and of the GA, a whole number in "
                        "[0, 2**63 - 1] (default 0)")
    task.add_gain_arguments(p, "with --controller fixed only; default: the case's (case1 "
                               "Kp 10000, Kv 800; case2 Kp 1000, Kv 900), for --trajectory "
                               "Kp 10000, Kv 800")
    p.add_argument("--q-pos", type=_weight(True), default=None, metavar="W",
                   help="LQR weight on the position error [1/m^2], finite > 0 (default 1e8); "
                        "with --controller lqr only")
    p.add_argument("--q-vel", type=_weight(False), default=None, metavar="W",
                   help="LQR weight on the velocity error [s^2/m^2], finite >= 0 (default 2e4, "
                        "critical damping); with --controller lqr only")
    p.add_argument("--r", type=_weight(True), default=None, metavar="W",
                   help="LQR weight on the commanded correction Kp e + Kv ed [s^4/m^2], "
                        "finite > 0 (default 1). Defaults: Kp = 10000 I, Kv = 200 I, poles "
                        "-100 1/s (double); Kp = sqrt(q_pos/r), Kv = sqrt(q_vel/r + 2 Kp)")
    p.set_defaults(func=run)


def _weight(positive: bool):
    """argparse type of an LQR weight: a finite number, > 0 (or >= 0 for --q-vel)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if math.isfinite(v) and (v > 0 if positive else v >= 0):
            return v
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an LQR weight: give a finite number "
            f"{'> 0' if positive else '>= 0'}, e.g. 1e8")
    return parse


def file_stem(case: str, controller: str, integrator: str, fitness: str = "task") -> str:
    """Name of a run's files: two integrators, controllers or GA fitnesses never share a name
    (the paper's fitness keeps the name it always had)."""
    tail = "" if fitness == "task" else "+orientation"
    return f"{case}_{controller}{tail}_{integrator}"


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
    from ..cases import run_case, run_trajectory

    name, traj = task.task(args, "run")
    kp, kv = task.gains(args)
    if args.controller != "fixed" and (kp is not None or kv is not None):
        raise UsageError("--kp and --kv are fixed gains: they apply to --controller fixed only "
                         "(the GA and the LQR choose their own; see vgt-sym run --help)")
    weights = {k: getattr(args, k) for k in ("q_pos", "q_vel", "r")
               if getattr(args, k) is not None}
    if weights and args.controller != "lqr":
        raise UsageError("--q-pos, --q-vel and --r are the LQR's weights: they apply to "
                         "--controller lqr only (see vgt-sym run --help)")
    lqr = weights if args.controller == "lqr" else None
    ga = args.controller.startswith("ga")
    if args.fitness != "task" and not ga:
        raise UsageError(f"--fitness {args.fitness} is the GA's fitness: it applies to "
                         "--controller ga-oracle or ga-causal only (see vgt-sym run --help)")
    if traj is not None:
        from ..trajectories import uniform_step

        uniform_step(traj)  # refused before the model loads and the resolution runs
    stem = file_stem(name, args.controller, args.integrator, args.fitness)
    out = None
    if args.out is not None:
        out = OutputDir(args.out, args.force)
        out.check([f"{stem}.npz", f"{stem}.csv"])  # the figures are checked when moved in
    model = options.load_model(args)
    label = f"{name} {args.controller} {args.integrator}"
    with Reporter("run", enabled=ga and not args.quiet) as reporter:
        progress = reporter.steps(label) if ga else None
        if traj is None:
            result = run_case(model, args.case, args.controller, args.integrator, args.seed,
                              args.dt if args.dt is not None else 1e-3, progress=progress,
                              kp=kp, kv=kv, lqr=lqr, objective=args.fitness)
        else:
            result = run_trajectory(model, traj, args.controller, args.integrator, args.seed,
                                    kp=kp, kv=kv, lqr=lqr, progress=progress,
                                    objective=args.fitness)
    info = {"case": result.case, "controller": result.controller,
            "integrator": result.integrator, "seed": result.seed,
            "dt": result.sim.dt if traj is not None else (args.dt or 1e-3),
            **result.metrics}
    if ga:
        from ..ga import GAConfig

        info["fitness"] = result.objective
        info["orientation_length_m"] = GAConfig(objective=result.objective).length_for(model)
    if traj is not None:
        info["trajectory"] = str(args.trajectory)
        info["n_samples"] = len(traj)
    if result.controller in ("fixed", "lqr"):
        info["Kp"] = result.sim.Kp[0].tolist()
        info["Kv"] = result.sim.Kv[0].tolist()
    if result.controller == "lqr":
        from ..controllers import LQR

        ctrl = LQR(**lqr)
        info["lqr"] = {"q_pos": ctrl.q_pos, "q_vel": ctrl.q_vel, "r": ctrl.r,
                       "poles_re": np.real(ctrl.poles).tolist(),
                       "poles_im": np.imag(ctrl.poles).tolist()}
    if result.sim.stroke_exit is not None:
        info["stroke_exit"] = str(result.sim.stroke_exit)
    if out is not None:
        from ..figures import plot_case, plot_resolution

        with out.staged() as stage:
            save_npz(result, stage / f"{stem}.npz")
            save_csv(result, stage / f"{stem}.csv")
            plot_case([result], stage, stem)
            plot_resolution(model, result.task, result.resolution, stage, stem)
        info["files"] = [str(p) for p in out.written]
    if args.json:
        options.emit_json(info)
        return options.EXIT_OK
    # the GA's line names its fitness and the orientation drift it leaves (the task fixes x, y)
    fitness = f" (fitness {result.objective})" if ga else ""
    drift = f", theta drift {info['max_theta_error_deg']:.3f} deg" if ga else ""
    options.say(
        args,
        f"{result.case}, {result.controller} gains{fitness}, {result.integrator} plant, "
        f"seed {result.seed}: max error {info['max_error_mm']:.5f} mm, RMS "
        f"{info['rms_error_mm']:.5f} mm, max |F| {info['max_force_N']:.1f} N{drift}, "
        f"{info['wall_s']:.2f} s",
        *([f"  warning: a stroke left its limits: {info['stroke_exit']}"]
          if "stroke_exit" in info else []),
        *(f"  wrote {p}" for p in info.get("files", [])),
    )
    return options.EXIT_OK
