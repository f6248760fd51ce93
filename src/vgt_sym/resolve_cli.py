"""``vgt-sym resolve``: the redundancy resolution of a case trajectory (Eq. 19, IPOPT).

The command line of :mod:`vgt_sym.redundancy`, kept out of that library package (which imports
no argparse and prints nothing).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .errors import InvalidInputError, OutputExistsError


def cmd_resolve(args: argparse.Namespace) -> int:
    from . import load
    from .redundancy import resolve_trajectory, save
    from .redundancy.io import SUFFIXES
    from .trajectories import CASES

    if args.out and Path(args.out).suffix.lower() not in SUFFIXES:
        raise InvalidInputError(f"--out {args.out}: the file name must end in .csv or .npz")
    if args.out and not args.force and (Path(args.out).exists() or Path(args.out).is_symlink()):
        raise OutputExistsError(f"--out {args.out} exists; add --force to replace it")
    model = load(args.generated)
    try:
        traj = CASES[args.case](args.dt)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"--dt {args.dt}: {exc}") from exc
    r = resolve_trajectory(model, traj, method=args.method)
    info = r.summary()
    if args.out:
        info["out"] = str(save(r, args.out, overwrite=args.force))
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(f"resolve {args.case}: {len(r)} points at dt = {args.dt} s ({r.method}, "
              f"IPOPT {info['ipopt_status']}, {info['ipopt_iterations']} iterations)")
        print(f"  largest cost (Eq. 19)          {r.max_cost:.6g}")
        print(f"  smallest distance to a limit   {r.min_margin * 1e3:.4f} mm")
        print(f"  points with a stroke at limit  {r.n_active}")
        print(f"  theta range                    {info['theta_range_deg'][0]:.3f} .. "
              f"{info['theta_range_deg'][1]:.3f} deg")
        print(f"  wall time                      {r.wall_s:.3f} s")
        if args.out:
            print(f"  wrote {info['out']}")
    return 0


def register(sub) -> None:
    """Add ``vgt-sym resolve case1|case2 [--dt] [--json] [--out FILE] [--force]`` to ``sub``."""
    from .redundancy import METHODS

    p = sub.add_parser(
        "resolve", help="redundancy resolution of a case trajectory (Eq. 19, IPOPT)",
        description="Resolve the redundancy of case1 or case2 by minimizing Eq. 19 and print "
                    "the largest cost, the smallest distance to a stroke limit and the wall "
                    "time. --out writes the joint trajectory (.csv or .npz): columns t, x, y, "
                    "theta, s1..s3, sd1..sd3, sdd1..sdd3 in SI units (s, m, rad, m/s, m/s^2).")
    p.add_argument("case", choices=["case1", "case2"], help="the paper's test trajectory")
    p.add_argument("--dt", type=float, default=1e-3, help="sample step [s] (default 0.001)")
    p.add_argument("--json", action="store_true", help="print a JSON object instead")
    p.add_argument("--out", default=None, help="write the joint trajectory (.csv or .npz)")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--method", choices=list(METHODS), default="nlp",
                   help="one NLP for all points (default), the same with stroke constraints, "
                        "or point by point")
    p.set_defaults(func=cmd_resolve)
