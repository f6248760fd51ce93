"""vgt-sym check-derivation: the paper's printed formulas against the derivation."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import options

DESCRIPTION = """\
Compare each printed formula of the paper (or of your own TOML file) with the derivation:
symbolically with SymPy where it can decide, and numerically at 2000 random configurations
inside the strokes. Prints a table (or JSON with --json). With --strict the exit code is 1 if
a formula mismatches; a malformed formula file is a user error (exit 2). Needs SymPy."""


def register(sub) -> None:
    p = sub.add_parser("check-derivation", parents=[options.common_options()],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="compare the paper's printed formulas with the derivation")
    p.add_argument("--formulas", type=Path, default=None, metavar="FILE",
                   help="TOML file of printed formulas, [[formula]] tables with id, quantity "
                        "and printed (default: the paper's, shipped with vgt_sym)")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 if any formula mismatches (for CI)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import derivation_check as dc

    results = dc.check(options.load_model(args), args.formulas)
    if args.json:
        print(dc.as_json(results), flush=True)
    else:
        options.say(args, dc.format_table(results))
    if args.strict and any(r.status == "mismatch" for r in results):
        return options.EXIT_FAILED
    return options.EXIT_OK
