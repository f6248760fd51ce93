"""vgt-sym studies: the full form of the studies beyond the paper (``make studies``)."""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import time
from pathlib import Path

from ..errors import UsageError
from . import options
from .sweep import SweepProgress, _workers

DEFAULT_OUT = "out/studies"
#: The study modules of vgt_sym.studies that have a full form (run by default, in this order).
STUDIES = ("monte_carlo",)

DESCRIPTION = f"""\
Run the full form of the studies beyond the paper (default: all of {', '.join(STUDIES)}) and
write DIR/<study>/_study/section.md, results.json and the study's figures. Studies that are
sweeps (monte_carlo: 200 disturbance seeds x fixed, ga-causal x case1, case2) run on a Dask
cluster (a local one of --workers processes, default every core, or --scheduler ADDRESS) into
DIR/<study>/ (rows readable with pandas.read_parquet), resumable: the same command again after
an interruption runs only what is missing. The report (make report) shows the full results
when they are in out/studies (or $VGT_SYM_STUDIES). Takes minutes (make studies)."""


def register(sub) -> None:
    p = sub.add_parser("studies", parents=[options.common_options()],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="the full studies beyond the paper (minutes; make studies)")
    p.add_argument("names", nargs="*", metavar="STUDY",
                   help=f"the studies to run (default all: {', '.join(STUDIES)})")
    p.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), metavar="DIR",
                   help=f"the studies' directory (default {DEFAULT_OUT}; resumed if present)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler for the sweeps (default: a local cluster)")
    p.add_argument("--workers", type=_workers, default=None, metavar="N",
                   help="worker processes of the local cluster (default: the machine's cores)")
    p.set_defaults(func=run)


def _progress(bar: SweepProgress):
    """The report's ``progress(label, done, total)`` onto the sweep's bar."""
    return lambda label, done, total: bar(done, total, 0)


def run(args: argparse.Namespace) -> int:
    names = args.names or list(STUDIES)
    for n in names:
        if n not in STUDIES:
            raise UsageError(f"unknown study {n!r}: one of {', '.join(STUDIES)}")
    model = options.load_model(args)
    info = {}
    for name in names:
        mod = importlib.import_module(f"vgt_sym.studies.{name}")
        t0 = time.perf_counter()
        bar = SweepProgress(enabled=not args.quiet)
        extra = {k: v for k, v in (("results_dir", args.out / name), ("workers", args.workers),
                                   ("scheduler", args.scheduler))
                 if k in inspect.signature(mod.compute).parameters}
        try:
            results = mod.compute(model, full=True, progress=_progress(bar), **extra)
        finally:
            bar.close()
        where = args.out / name / "_study"
        where.mkdir(parents=True, exist_ok=True)
        (where / "results.json").write_text(json.dumps(results, indent=1))
        (where / "section.md").write_text(mod.section(results))
        figs = mod.figures(results, where)
        info[name] = {"dir": str(where), "files": [str(where / "section.md"),
                                                   str(where / "results.json"),
                                                   *map(str, figs)],
                      "wall_s": time.perf_counter() - t0}
        options.say(args, f"studies: {name}: wrote {where}/section.md, results.json and "
                          f"{len(figs)} figure(s) in {info[name]['wall_s']:.0f} s")
    if args.json:
        options.emit_json(info)
    return options.EXIT_OK
