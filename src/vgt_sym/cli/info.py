"""vgt-sym info: the model at a reference pose (what was generated, what it costs)."""

from __future__ import annotations

import argparse

from . import options

DESCRIPTION = """\
Load the generated model (checking it) and print it at the reference pose
q = (0.25, 0.25, 0.37) m, qdot = (0.1, -0.2, 0.05) m/s: pose, passive angles, det J, M, C,
and the cost of the compiled M + C. --json prints the same numbers in SI units (m, rad, kg,
N). Useful as a check that a generated directory loads: vgt-sym info --quiet exits 0 or 2."""


def register(sub) -> None:
    p = sub.add_parser("info", parents=[options.common_options()],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="the model at a reference pose")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..model_summary import model_table, reference_values

    model = options.load_model(args)
    if args.json:
        options.emit_json(reference_values(model))
    else:
        options.say(args, f"# vgt_sym model from {model.generated_dir} "
                          f"(geometry {model.params.source})\n", model_table(model))
    return options.EXIT_OK
