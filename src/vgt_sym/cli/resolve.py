"""vgt-sym resolve: redundancy resolution of a case or of your own path (Eq. 19, IPOPT)."""

from __future__ import annotations

import argparse
import math
from types import MappingProxyType

from ..errors import UsageError
from . import options, task
from .output import OutputDir

FORMATS = MappingProxyType({"csv": (".csv",), "npz": (".npz",), "both": (".csv", ".npz")})

DESCRIPTION = """\
Resolve the redundancy of case1 or case2, or of your own path (--trajectory FILE): the
orientation theta(t) that minimizes the joint limit cost of Eq. 19 along the task path, and the
strokes s(t) with their rates. Prints the largest cost, the smallest distance to a stroke limit
and the wall time. With --out DIR it writes DIR/<name>_resolution.csv (and/or .npz, --format;
name: the case or the CSV file's stem): columns t, x, y, theta, s1..s3, sd1..sd3, sdd1..sdd3 in
SI units (s, m, rad, m/s, m/s^2); the CSV has a units comment line first.

--criterion force|singularity|joint-limits (or --weights): resolve the whole trajectory as one
NLP instead of point by point: theta(t) a C2 cubic spline (--knot-step), the path exact, every
stroke at least --margin inside its limits, the ends as Eq. 19 has them. force: the
least mean |F|^2 of the inverse-dynamics force along the desired motion (F = M qdd + C, Eq.
18); singularity: the least largest det J along the path (det J grows without bound at a
parallel singularity); joint-limits: Eq. 19, the default (without --weights exactly what
vgt-sym resolve gives without --criterion). --weights force=1,joint-limits=0.5,singularity=0:
a weighted sum of the criteria, each divided by its value at Eq. 19's solution (also
smoothness, the mean theta_ddot^2; --criterion force is force=1,smoothness=0.01). The ends
keep Eq. 19's orientation and rates (--ends rest: free, at rest where the path rests). With
--criterion or --weights the files get the columns F1..F3 (N), the force of the desired
motion; every run prints (and --json holds) max_force_N, rms_force_N, min_margin_mm and
max_det_j.

--trajectory FILE: a CSV with the header t,x,y (s, m) and optional vx,vy (m/s), ax,ay (m/s^2),
one sample a line, t strictly increasing; missing velocities and accelerations come from a
not-a-knot cubic spline through the samples. A path that leaves the workspace is refused,
naming the first sample outside (index, line, time, point in mm) and the boundary it
crosses."""


def register(sub) -> None:
    from ..redundancy import METHODS
    from ..redundancy.criteria import CRITERIA

    p = sub.add_parser("resolve", parents=[options.common_options(),
                                           options.output_options("the joint trajectory")],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="redundancy resolution of a case or of your own path (Eq. 19, "
                            "IPOPT)")
    task.add_path_arguments(p, "sample step in s of a case (default 0.001); for case1 it must "
                               "divide 6 s. A --trajectory keeps its own times")
    p.add_argument("--method", choices=list(METHODS), default="nlp",
                   help="nlp: one NLP for all points (default); nlp-constrained: the same with "
                        "the stroke limits as constraints; pointwise: point by point")
    p.add_argument("--criterion", choices=list(CRITERIA), default=None,
                   help="joint-limits: Eq. 19 (the default); force: least mean |F|^2 of the "
                        "desired motion; singularity: least largest det J; both as one "
                        "whole-trajectory NLP over a C2 spline theta(t)")
    p.add_argument("--weights", type=_weights, default=None, metavar="NAME=W,...",
                   help="a weighted sum of the criteria instead (force, joint-limits, "
                        "singularity, smoothness = mean theta_ddot^2; each normalised by its "
                        "Eq. 19 value), e.g. force=1,joint-limits=0.5 (--criterion force is "
                        "force=1,smoothness=0.01)")
    p.add_argument("--margin", type=_nonnegative("--margin"), default=None, metavar="MM",
                   help="with --criterion force|singularity or --weights: every stroke stays "
                        "at least MM mm inside its limits (default 1)")
    p.add_argument("--knot-step", type=_positive("--knot-step"), default=None,
                   metavar="SECONDS", help="knot step of the spline theta(t) (default 0.05)")
    p.add_argument("--ends", choices=["eq19", "rest"], default=None,
                   help="with --criterion force|singularity or --weights: eq19 (default): "
                        "theta and its rates at both ends are Eq. 19's; rest: free, except "
                        "theta_dot = 0 where the path rests (theta_ddot = 0 where it does not "
                        "accelerate either)")
    p.add_argument("--format", choices=list(FORMATS), default="csv",
                   help="file format written into --out: csv (default), npz or both")
    p.set_defaults(func=run)


def _weights(text: str) -> dict[str, float]:
    """argparse type of --weights: ``name=w`` pairs separated by commas."""
    from ..redundancy.criteria import WEIGHT_KEYS

    out: dict[str, float] = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        name = name.strip()
        try:
            w = float(value)
        except ValueError:
            w = math.nan
        if not sep or name not in WEIGHT_KEYS or not math.isfinite(w) or w < 0 or name in out:
            raise argparse.ArgumentTypeError(
                f"{item!r}: give NAME=W pairs separated by commas, NAME one of "
                f"{', '.join(WEIGHT_KEYS)} (each once), W a finite number >= 0, e.g. "
                "force=1,joint-limits=0.5")
        out[name] = w
    if not any(out.values()):
        raise argparse.ArgumentTypeError(f"{text!r}: every weight is 0; give one a weight > 0")
    return out


def _nonnegative(flag: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if math.isfinite(v) and v >= 0:
            return v
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: give a finite number >= 0")
    return parse


def _positive(flag: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if math.isfinite(v) and v > 0:
            return v
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: give a finite number > 0")
    return parse


def run(args: argparse.Namespace) -> int:
    from .. import redundancy
    from ..cases import resolve_trajectory
    from ..redundancy.criteria import force_metrics, resolve_criteria_trajectory
    from ..trajectories import CASES

    name, traj = task.task(args, "resolve")
    dt = args.dt if args.dt is not None else 1e-3
    names = [f"{name}_resolution{s}" for s in FORMATS[args.format]]
    out = None
    if args.out is not None:
        out = OutputDir(args.out, args.force)
        out.check(names)  # refuse before the work, not after
    if args.weights is not None and args.criterion is not None:
        raise UsageError("give --criterion or --weights, not both (--weights force=1 is "
                         "--criterion force)")
    spline = args.weights is not None or args.criterion in ("force", "singularity")
    given = [f for f, v in (("--margin", args.margin), ("--knot-step", args.knot_step),
                            ("--ends", args.ends)) if v is not None]
    if given and not spline:
        raise UsageError(f"{', '.join(given)}: these shape the whole-trajectory NLP; they "
                         "apply with --criterion force|singularity or --weights only (Eq. 19 "
                         "resolves point by point)")
    model = options.load_model(args)
    if traj is None:
        path = CASES[args.case](dt)
        r = redundancy.resolve_trajectory(model, path, method=args.method)
    else:
        path = traj
        r = resolve_trajectory(model, traj, method=args.method)
    if spline:
        r = resolve_criteria_trajectory(model, path, criterion=args.criterion or "force",
                                        weights=args.weights,
                                        margin=(1.0 if args.margin is None else args.margin) * 1e-3,
                                        knot_step=args.knot_step or 0.05,
                                        ends=args.ends or "eq19", warm=r)
    info = r.summary()
    forces = force_metrics(model, r)
    info.update(forces)
    info["criterion"] = "weights" if args.weights is not None else (args.criterion
                                                                     or "joint-limits")
    if args.weights is not None:
        info["weights"] = args.weights
    if traj is not None:
        info["trajectory"] = str(args.trajectory)
    if out is not None:
        out.path.mkdir(parents=True, exist_ok=True)
        force = (model.inverse_dynamics(r.q, r.qd, r.qdd)
                 if spline or args.criterion is not None else None)
        info["files"] = [str(redundancy.save(r, out.path / n, overwrite=args.force,
                                             force=force)) for n in names]
    if args.json:
        options.emit_json(info)
        return options.EXIT_OK
    where = f"at dt = {dt} s" if traj is None else f"from {args.trajectory}"
    options.say(
        args,
        f"resolve {name}: {len(r)} points {where} ({r.method}, "
        f"IPOPT {info['ipopt_status']}, {info['ipopt_iterations']} iterations)",
        f"  largest cost (Eq. 19)          {r.max_cost:.6g}",
        f"  smallest distance to a limit   {r.min_margin * 1e3:.4f} mm",
        f"  points with a stroke at limit  {r.n_active}",
        f"  force of the desired motion    max {forces['max_force_N']:.4f} N, RMS "
        f"{forces['rms_force_N']:.4f} N (criterion {info['criterion']})",
        f"  largest det J                  {forces['max_det_j']:.4f} rad/m",
        f"  theta range                    {info['theta_range_deg'][0]:.3f} .. "
        f"{info['theta_range_deg'][1]:.3f} deg",
        f"  wall time                      {r.wall_s:.3f} s",
        *(f"  wrote {p}" for p in info.get("files", [])),
    )
    return options.EXIT_OK
