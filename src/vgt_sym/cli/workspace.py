"""vgt-sym workspace: reachable and orientation workspace (paper section 2.1, Fig. 2)."""

from __future__ import annotations

import argparse

import numpy as np

from . import options
from .output import OutputDir

FIGURE = "workspace.png"

DESCRIPTION = f"""\
The orientation range of the top plate (IPOPT over the stroke box) and the area of the
reachable workspace of the tool point (bounded by the curves R1-R6, Eqs. 7-9). With --out DIR
also the figure DIR/{FIGURE} (paper Fig. 2; needs matplotlib); without --out nothing is
written."""


def register(sub) -> None:
    p = sub.add_parser("workspace", parents=[options.common_options(),
                                             options.output_options(f"the figure {FIGURE}")],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="reachable and orientation workspace (paper Fig. 2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import workspace

    out = OutputDir(args.out, args.force) if args.out is not None else None
    if out is not None:
        out.check([FIGURE])  # refuse before the work, not after
    model = options.load_model(args)
    info = workspace.summary(model)
    if out is not None:
        with out.staged() as stage:
            workspace.plot_workspace(model, stage, filename=FIGURE)
        info["files"] = [str(p) for p in out.written]
    if args.json:
        options.emit_json(info)
        return options.EXIT_OK
    options.say(
        args,
        f"orientation range of the top plate: [{info['theta_min_deg']:.2f}, "
        f"{info['theta_max_deg']:.2f}] deg (paper: about [-30.3, 32.9] deg)",
        f"  theta_min at q = {np.round(info['q_theta_min'], 6).tolist()} m, "
        f"theta_max at q = {np.round(info['q_theta_max'], 6).tolist()} m",
        f"reachable workspace area: {info['area_mm2']:.1f} mm^2",
        *(f"wrote {p}" for p in info.get("files", [])),
    )
    return options.EXIT_OK
