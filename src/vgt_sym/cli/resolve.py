"""vgt-sym resolve: redundancy resolution of a case or of your own path (Eq. 19, IPOPT)."""

from __future__ import annotations

import argparse
from types import MappingProxyType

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

--trajectory FILE: a CSV with the header t,x,y (s, m) and optional vx,vy (m/s), ax,ay (m/s^2),
one sample a line, t strictly increasing; missing velocities and accelerations come from a
not-a-knot cubic spline through the samples. A path that leaves the workspace is refused,
naming the first sample outside (index, line, time, point in mm) and the boundary it
crosses."""


def register(sub) -> None:
    from ..redundancy import METHODS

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
    p.add_argument("--format", choices=list(FORMATS), default="csv",
                   help="file format written into --out: csv (default), npz or both")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import redundancy
    from ..cases import resolve_trajectory
    from ..trajectories import CASES

    name, traj = task.task(args, "resolve")
    dt = args.dt if args.dt is not None else 1e-3
    names = [f"{name}_resolution{s}" for s in FORMATS[args.format]]
    out = None
    if args.out is not None:
        out = OutputDir(args.out, args.force)
        out.check(names)  # refuse before the work, not after
    model = options.load_model(args)
    if traj is None:
        r = redundancy.resolve_trajectory(model, CASES[args.case](dt), method=args.method)
    else:
        r = resolve_trajectory(model, traj, method=args.method)
    info = r.summary()
    if traj is not None:
        info["trajectory"] = str(args.trajectory)
    if out is not None:
        out.path.mkdir(parents=True, exist_ok=True)
        info["files"] = [str(redundancy.save(r, out.path / n, overwrite=args.force))
                         for n in names]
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
        f"  theta range                    {info['theta_range_deg'][0]:.3f} .. "
        f"{info['theta_range_deg'][1]:.3f} deg",
        f"  wall time                      {r.wall_s:.3f} s",
        *(f"  wrote {p}" for p in info.get("files", [])),
    )
    return options.EXIT_OK
