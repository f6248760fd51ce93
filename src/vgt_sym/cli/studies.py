"""vgt-sym studies: the studies beyond the paper, each saved as a checked JSON record."""

from __future__ import annotations

import argparse
import inspect
import time

from . import options
from .output import OutputDir
from .progress import Reporter

DEFAULT_OUT = "out/studies"

DESCRIPTION = """\
Run the studies beyond the paper (vgt_sym.studies: where the actuator forces come from and
other redundancy criteria, SDRE/LQR against fixed gains and the GA, an orientation-holding GA,
model error and sensors, Monte-Carlo over disturbance seeds, the design study) and write, per
study, DIR/<study>.json (its numbers, the model's manifest digest, the wall time), its
Markdown section DIR/<study>.md and its figures. Without --full each runs its quick form (the
one the report computes, seconds); with --full its complete form (more seeds, finer grids:
minutes; make studies). Studies that are sweeps (monte_carlo: 200 disturbance seeds x fixed,
ga-causal x case1, case2) run on a Dask cluster (a local one of --workers processes, default
every core, or --scheduler ADDRESS) into DIR/<study>/ (rows readable with
pandas.read_parquet), resumable: the same command again after an interruption runs only what
is missing. vgt-sym report --studies DIR then uses the records. Existing files in DIR are not
overwritten unless --force."""


def register(sub) -> None:
    from .sweep import _workers

    p = sub.add_parser("studies", parents=[options.common_options(),
                                           options.output_options("the studies' results",
                                                                  DEFAULT_OUT)],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="the studies beyond the paper, saved for the report")
    p.add_argument("--only", default=None, metavar="NAMES",
                   help="comma-separated studies to run (default: all of them)")
    p.add_argument("--full", action="store_true",
                   help="the complete form of each study (minutes) instead of the quick one")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler for the sweeps (default: a local cluster)")
    p.add_argument("--workers", type=_workers, default=None, metavar="N",
                   help="worker processes of the local cluster (default: the machine's cores)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import UsageError
    from ..studies import STUDIES, run_study, save_results, study

    names = list(STUDIES) if args.only is None else [n.strip() for n in args.only.split(",")]
    unknown = [n for n in names if n not in STUDIES]
    if unknown or not names:
        raise UsageError(f"--only: no study {unknown[0] if unknown else '(empty)'!r}; the "
                         f"studies are {', '.join(STUDIES) or '(none)'}")
    out = OutputDir(args.out, args.force)
    out.check([f"{n}.{ext}" for n in names for ext in ("json", "md")])
    model = options.load_model(args)
    t0 = time.perf_counter()
    info: dict = {"studies": {}}
    with out.staged() as stage, Reporter("studies", enabled=not args.quiet) as reporter:
        for name in names:
            module = study(name)
            # a sweep's rows live in DIR/<study>/, outside the staging: they are resumable
            accepted = inspect.signature(module.compute).parameters
            extra = {k: v for k, v in (("results_dir", out.path / name),
                                       ("workers", args.workers),
                                       ("scheduler", args.scheduler)) if k in accepted}
            record = run_study(name, model, full=args.full, progress=reporter.steps(name),
                               **extra)
            save_results(record, stage / f"{name}.json")
            module.figures(record["results"], stage)
            (stage / f"{name}.md").write_text(module.section(record["results"]))
            info["studies"][name] = {"wall_s": record["wall_s"], "full": record["full"]}
    info["files"] = [str(p) for p in out.written]
    info["wall_s"] = time.perf_counter() - t0
    if args.json:
        options.emit_json(info)
    else:
        options.say(args, *(f"{n}: {v['wall_s']:.1f} s" for n, v in info["studies"].items()),
                    f"studies: wrote {len(out.written)} files into {out.path} in "
                    f"{info['wall_s']:.1f} s")
    return options.EXIT_OK
