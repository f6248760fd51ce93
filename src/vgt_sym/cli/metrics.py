"""vgt-sym metrics: a saved run's numbers, recomputed from its file alone."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import options

DESCRIPTION = """\
Recompute the metrics of a closed-loop run from the .csv or .npz that vgt-sym run --out (or
vgt-sym report, into its runs/ folder) wrote: max and RMS task-space error [mm] over every
sample, the largest actuator force |F_i| and the RMS of |F| over the steps [N], and the largest
orientation drift |theta - theta_d| [deg]. They equal bitwise the numbers the run printed
(the files hold every value to 17 significant digits). No model is loaded."""


def register(sub) -> None:
    p = sub.add_parser("metrics", parents=[options.common_options()],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="a saved run's metrics, recomputed from its file")
    p.add_argument("file", type=Path, help="a run's .csv or .npz")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..run_files import load_run, metrics_of

    values = metrics_of(load_run(args.file))
    if args.json:
        options.emit_json({"file": str(args.file), **values})
        return options.EXIT_OK
    options.say(args, f"{args.file}: max error {values['max_error_mm']:.5f} mm, RMS "
                      f"{values['rms_error_mm']:.5f} mm, max |F| {values['max_force_N']:.1f} N, "
                      f"RMS |F| {values['rms_force_N']:.2f} N, max theta drift "
                      f"{values['max_theta_error_deg']:.3f} deg")
    return options.EXIT_OK
