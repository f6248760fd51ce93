"""vgt-sym report: every study of the paper, written as one Markdown report with figures."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from . import options
from .output import OutputDir
from .progress import Reporter

DEFAULT_OUT = "out/report"

DESCRIPTION = """\
Run every study (the model at a reference pose, the derivation check, the workspace, both
cases with the three controllers and two plant integrators) and write DIR/report.md with its
figures beside it and each case run's time series in DIR/runs/ (vgt-sym metrics recomputes a
row of the report from its file). Takes about a minute; progress goes to stderr (a bar on a
terminal, a line every few seconds otherwise; none with --quiet). Needs SymPy and
matplotlib. Files that exist in DIR are not overwritten unless --force (make report passes
it)."""


def register(sub) -> None:
    p = sub.add_parser("report", parents=[options.common_options(),
                                          options.output_options("the report and its figures",
                                                                 DEFAULT_OUT)],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="run every study and write a Markdown report")
    p.add_argument("--studies", type=Path, default=None, metavar="DIR",
                   help="a directory where vgt-sym studies (make studies) saved the full "
                        "studies' results: the section Beyond the paper uses those of them that "
                        "were computed on this model (others are refused, naming the file) "
                        "instead of computing the quick forms")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import report

    out = OutputDir(args.out, args.force)
    out.check([report.REPORT_NAME])  # refuse before a minute of work; the figures on moving in
    model = options.load_model(args)
    if args.studies is not None:
        _check_studies(args.studies, model)  # refuse a bad record before a minute of work
    t0 = time.perf_counter()
    with out.staged() as stage, Reporter("report", enabled=not args.quiet) as reporter:
        report.write_report(model, stage, progress=reporter, studies_dir=args.studies)
    info = {"report": str(out.path / report.REPORT_NAME),
            "files": [str(p) for p in out.written], "wall_s": time.perf_counter() - t0}
    if args.json:
        options.emit_json(info)
    else:
        n_figures = sum(p.suffix == ".png" for p in out.written)
        options.say(args, f"report: wrote {info['report']} and {n_figures} "
                          f"figures in {info['wall_s']:.1f} s")
    return options.EXIT_OK


def _check_studies(directory: Path, model) -> None:
    """``--studies DIR`` must be a directory; every record in it must be valid for this model
    (:func:`vgt_sym.studies.load_results`)."""
    from ..errors import UsageError
    from ..studies import STUDIES, load_results

    if not directory.is_dir():
        raise UsageError(f"--studies {directory}: not a directory (vgt-sym studies --out DIR "
                         "writes one; make studies writes out/studies)")
    for name in STUDIES:
        path = directory / f"{name}.json"
        if path.is_file():
            load_results(path, model, name)
