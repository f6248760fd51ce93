"""vgt-sym run: one case study with one controller (paper section 3, Eqs. 20-24)."""

from __future__ import annotations

import argparse
import math

import numpy as np

from ..errors import UsageError
from ..run_files import file_stem, save_csv, save_npz
from . import options, task
from .output import OutputDir
from .progress import Reporter

DESCRIPTION = """\
Run case1 or case2, or your own path (--trajectory FILE), in closed loop: the task trajectory,
its redundancy resolution (Eq. 19), and computed force control (Eqs. 20-21) of the plant
M qdd + C = F + F_d with a seeded disturbance uniform in [-2, 2] N, with fixed gains (the
paper's for a case; --kp/--kv) or gains tuned at every step by the genetic algorithm
(ga-oracle: its prediction knows the step's disturbance; ga-causal: it does not), constant
gains from an LQR on the exact-model error dynamics (lqr; --q-pos, --q-vel, --r, --r-force),
or the State-Dependent Riccati Equation controller on the nonlinear model (sdre: a CARE of the
error dynamics frozen at the state, solved every --every steps; the same weights). Prints the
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
sd1..sd3, F1..F3, Fd1..Fd3, theta_d, theta_error in s, m, m/s, N, rad; the forces act over the
step from t to t + dt, so the last row has nan there) and the figures _path.png, _error.png,
_force.png, _theta.png and _resolution.png (need matplotlib). vgt-sym metrics FILE recomputes
every printed number from either file.

GA and SDRE runs take seconds to minutes: progress goes to stderr (a bar on a terminal, a line
every few seconds otherwise; none with --quiet)."""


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
                        "exact-model error dynamics (weights --q-pos, --q-vel, --r, --r-force); "
                        "sdre: the State-Dependent Riccati Equation controller on the nonlinear "
                        "model (the same weights, --every)")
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
                   help="LQR/SDRE weight on the position error [1/m^2], finite > 0 (default "
                        "1e8); with --controller lqr or sdre only")
    p.add_argument("--q-vel", type=_weight(False), default=None, metavar="W",
                   help="LQR/SDRE weight on the velocity error [s^2/m^2], finite >= 0 (default "
                        "2e4, critical damping); with --controller lqr or sdre only")
    p.add_argument("--r", type=_weight(True), default=None, metavar="W",
                   help="LQR/SDRE weight on the commanded correction Kp e + Kv ed [s^4/m^2], "
                        "finite > 0 (default 1). LQR defaults: Kp = 10000 I, Kv = 200 I, poles "
                        "-100 1/s (double); Kp = sqrt(q_pos/r), Kv = sqrt(q_vel/r + 2 Kp)")
    p.add_argument("--r-force", type=_weight(False), default=None, metavar="W",
                   help="LQR/SDRE weight on the feedback force M u the correction costs [1/N^2], "
                        "finite >= 0 (default 0): the remedy for force peaks (the LQR designs "
                        "its constant gains at M(q_d(0)), the SDRE uses M(q) at every step)")
    p.add_argument("--every", type=_every, default=None, metavar="N",
                   help="SDRE: solve the Riccati equation every N steps, holding its gains in "
                        "between (default 1: every step); with --controller sdre only")
    p.add_argument("--blend", type=_blend, default=0.0, metavar="SECONDS",
                   help="start the case from rest by blending its time law over SECONDS (a "
                        "whole number of 2 dt, e.g. 0.2): the same path, the speed ramped up "
                        "from 0 by a C2 smoothstep, the motion then delayed by SECONDS/2 "
                        "(default 0: the paper's start, case 2 then asks for its whole "
                        "velocity at once); cases only")
    g = p.add_argument_group(
        "a real loop (fixed and lqr controllers; issue 11 section 4)",
        "what the exact-model simulation lacks; all nominal (the defaults) is the exact-model "
        "run, bit for bit")
    g.add_argument("--payload", type=_number("payload", "kg", ">= 0", 0.0), default=0.0,
                   metavar="KG",
                   help="a point mass at the top plate's centre of mass, carried by the plant "
                        "and unknown to the controller (default 0)")
    g.add_argument("--model-error", type=_number("model error", "", "> -1", -1.0), default=0.0,
                   metavar="FRAC",
                   help="the controller's masses and inertias of every body are (1 + FRAC) "
                        "times the plant's, e.g. -0.1 (default 0; at most 10)")
    g.add_argument("--encoder-resolution", type=_number("encoder resolution", "m", "> 0", None),
                   default=None, metavar="M",
                   help="the controller sees each stroke rounded to a multiple of M and its "
                        "rate by the backward difference of two readings (euler and "
                        "semi_implicit only), e.g. 1e-6")
    g.add_argument("--force-limit", type=_number("force limit", "N", "> 0", None), default=None,
                   metavar="N", help="actuator saturation in the plant: |F_i| <= N")
    p.set_defaults(func=run)


def _number(what: str, unit: str, rule: str, bound: float | None):
    """argparse type of a perturbation option: a finite number obeying ``rule`` (>= 0 from 0.0,
    > -1 from -1.0, > 0 from None)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        ok = math.isfinite(v) and (v >= 0.0 if bound == 0.0 else v > (bound or 0.0))
        if ok:
            return v
        raise argparse.ArgumentTypeError(
            f"{text!r} is not {_article(what)} {what}: give a finite number {rule}"
            f"{' ' + unit if unit else ''}")
    return parse


def _describe(pert) -> str:
    """The perturbation of a run for its summary line ("" when exact)."""
    parts = [f"payload {pert.payload:g} kg" if pert.payload else "",
             f"model error {pert.model_error:+g}" if pert.model_error else "",
             f"encoder {pert.encoder_resolution:g} m" if pert.encoder_resolution else "",
             f"force limit {pert.force_limit:g} N" if pert.force_limit else ""]
    return "".join(f", {p}" for p in parts if p)


def _article(word: str) -> str:
    return "an" if word[0] in "aeiou" else "a"


def _blend(text: str) -> float:
    """argparse type of --blend: a finite number of seconds >= 0."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if math.isfinite(v) and v >= 0:
        return v
    raise argparse.ArgumentTypeError(f"{text!r} is not a blend length: give seconds >= 0, "
                                     "e.g. 0.2")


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


def _every(text: str) -> int:
    """argparse type of --every: a whole number >= 1."""
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v >= 1 and str(v) == text.strip():
        return v
    raise argparse.ArgumentTypeError(f"{text!r} is not a step count: give a whole number >= 1, "
                                     "e.g. 10")


def run(args: argparse.Namespace) -> int:
    from ..cases import run_case, run_trajectory

    name, traj = task.task(args, "run")
    kp, kv = task.gains(args)
    if args.controller != "fixed" and (kp is not None or kv is not None):
        raise UsageError("--kp and --kv are fixed gains: they apply to --controller fixed only "
                         "(the GA, the LQR and the SDRE choose their own; see vgt-sym run "
                         "--help)")
    weights = {k: getattr(args, k) for k in ("q_pos", "q_vel", "r", "r_force")
               if getattr(args, k) is not None}
    if weights and args.controller not in ("lqr", "sdre"):
        raise UsageError("--q-pos, --q-vel, --r and --r-force are the LQR's and the SDRE's "
                         "weights: they apply to --controller lqr or sdre only (see vgt-sym "
                         "run --help)")
    if args.every is not None:
        if args.controller != "sdre":
            raise UsageError("--every is the SDRE's Riccati update interval: it applies to "
                             "--controller sdre only (see vgt-sym run --help)")
        weights["every"] = args.every
    lqr = weights if args.controller == "lqr" else None
    sdre = weights if args.controller == "sdre" else None
    if args.blend and traj is not None:
        raise UsageError("--blend applies to case1 and case2 (their time law is known in "
                         "closed form), not to --trajectory; put the ramp into your file")
    from ..perturbation import Perturbation

    real = {"payload": args.payload, "model_error": args.model_error,
            "encoder_resolution": args.encoder_resolution, "force_limit": args.force_limit}
    pert = Perturbation(**real)  # checked before the model loads
    if not pert.exact and (args.controller.startswith("ga") or args.controller == "sdre"):
        raise UsageError("--payload, --model-error, --encoder-resolution and --force-limit "
                         "apply to --controller fixed and lqr: the GA runs the baked model in "
                         "its own compiled loop, the SDRE computes its law from the true model "
                         "(see vgt-sym run --help)")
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
    slow = ga or args.controller == "sdre"  # seconds: a progress bar
    with Reporter("run", enabled=slow and not args.quiet) as reporter:
        progress = reporter.steps(label) if slow else None
        if traj is None:
            result = run_case(model, args.case, args.controller, args.integrator, args.seed,
                              args.dt if args.dt is not None else 1e-3, progress=progress,
                              kp=kp, kv=kv, lqr=lqr, sdre=sdre, blend=args.blend,
                              objective=args.fitness, **real)
        else:
            result = run_trajectory(model, traj, args.controller, args.integrator, args.seed,
                                    kp=kp, kv=kv, lqr=lqr, sdre=sdre, progress=progress,
                                    objective=args.fitness, **real)
    info = {"case": result.case, "controller": result.controller,
            "integrator": result.integrator, "seed": result.seed,
            "dt": result.sim.dt if traj is not None else (args.dt or 1e-3),
            **result.metrics}
    if args.blend:
        info["blend_s"] = args.blend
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
        from ..cases import lqr_for

        ctrl = lqr_for(model, result.sim.q[0], lqr)
        info["lqr"] = {"q_pos": ctrl.q_pos, "q_vel": ctrl.q_vel, "r": ctrl.r,
                       "r_force": ctrl.r_force,
                       "poles_re": np.real(ctrl.poles).tolist(),
                       "poles_im": np.imag(ctrl.poles).tolist()}
    if result.controller == "sdre":
        from ..controllers import SDRE

        ctrl = SDRE(**sdre)
        per_step = result.sim.extra["compute_s"]
        info["sdre"] = {"q_pos": ctrl.q_pos, "q_vel": ctrl.q_vel, "r": ctrl.r,
                        "r_force": ctrl.r_force, "every": ctrl.every,
                        "care_solves": int(result.sim.extra["care_solves"]),
                        "compute_median_us": float(np.median(per_step) * 1e6),
                        "compute_p99_us": float(np.percentile(per_step, 99) * 1e6)}
    if not pert.exact:
        info["perturbation"] = pert.as_dict()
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
        f"seed {result.seed}{_describe(pert)}: max error {info['max_error_mm']:.5f} mm, RMS "
        f"{info['rms_error_mm']:.5f} mm, max |F| {info['max_force_N']:.1f} N{drift}, "
        f"{info['wall_s']:.2f} s",
        *([f"  warning: a stroke left its limits: {info['stroke_exit']}"]
          if "stroke_exit" in info else []),
        *(f"  wrote {p}" for p in info.get("files", [])),
    )
    return options.EXIT_OK
