"""vgt-sym sweep: the Cartesian product of a spec's axes on Dask, rows into a directory."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TextIO

from . import options
from .progress import INTERVAL_S, _isatty

DESCRIPTION = """\
Run one study (run | resolve | workspace) at every point of the Cartesian product of the axes
of SPEC (TOML), one Dask task per point, and store one row per task in DIR as it completes:

  [sweep]
  study = "run"
  [axes]
  case = ["case1", "case2"]
  controller = ["fixed", "ga-causal"]
  seed = { range = [0, 200] }          # 0, 1, ..., 199
  # design axes (model.with_params): b = [0.13, 0.142, 0.15], d = { linspace = [0.12, 0.13, 3] }

Axes: for run the keywords of vgt_sym.cases.run_case (case, controller, integrator, seed,
dt, kp, kv, lqr, ...), for resolve case, dt, method, grid_step, for every study the design
parameters (b, d, s1_min .. s3_max, c, m2 .. m8, I2 .. I8, rho_c2 .. rho_c8). A value is a list,
one value, { range = [a, b] } or { linspace = [a, b, n] }.

Without --scheduler a local Dask cluster of --workers processes (default: the machine's cores);
with --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786) an existing cluster (dask scheduler,
dask worker ...; every worker needs vgt_sym and the generated directory at the same path).

DIR: pandas.read_parquet(DIR) reads the rows: task, the axes, (seed), status ("ok" or
"failed"), error_kind, error, the study's metrics (run: max_error_mm, rms_error_mm,
max_force_N, max_theta_error_deg; resolve: max_cost, min_margin_mm, ...; workspace:
theta_min_deg, theta_max_deg, area_mm2), extra, vgt_sym_version, manifest_sha256,
spec_sha256. A point that fails (a design that does not assemble, a diverged loop) is a
failed row with its error; the sweep goes on. The summary figure of a finished sweep is
DIR/_figures/summary.png. The same command again resumes: finished tasks are not recomputed.
A DIR of another spec, model or version, or a non-empty DIR that is not a sweep's, is
refused; nothing in DIR that vgt-sym did not write is changed.

Progress goes to stderr: a bar on a terminal, a line every few seconds otherwise."""


def register(sub) -> None:
    p = sub.add_parser("sweep", parents=[options.common_options()],
                       formatter_class=options.HelpFormatter, description=DESCRIPTION,
                       help="a study over the Cartesian product of a spec's axes, on Dask")
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help="the sweep spec (TOML)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="the results directory (created if absent; the same DIR again "
                        "resumes)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="the address of an existing Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=_workers, default=None, metavar="N",
                   help="worker processes of the local cluster (default: the machine's cores); "
                        "not with --scheduler")
    p.set_defaults(func=run)


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 1024:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of workers: a whole number "
                                         "in [1, 1024]")
    return n


class SweepProgress:
    """``progress(done, total, failed)`` of a sweep on ``stream``: a tqdm bar (done / total,
    rate, ETA) on a terminal, otherwise a line at most every ``interval`` seconds (and at the
    end) with the ETA from the rate of this run."""

    def __init__(self, enabled: bool = True, stream: TextIO | None = None,
                 interval: float = INTERVAL_S, tty: bool | None = None, clock=time.monotonic):
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.tty = _isatty(self.stream) if tty is None else tty
        self.interval = interval
        self.clock = clock
        self._bar = None
        self._start: tuple[float, int] | None = None
        self._last = 0.0

    def __call__(self, done: int, total: int, failed: int) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if self._start is None:
            self._start = (now, done)
            self._last = now
            if self.tty:
                from tqdm import tqdm

                self._bar = tqdm(total=total, initial=done, desc="sweep", unit="task",
                                 file=self.stream, dynamic_ncols=True, leave=False)
            elif done < total:
                print(f"sweep: {done}/{total} tasks have rows, running the other "
                      f"{total - done}", file=self.stream, flush=True)
            else:
                print(f"sweep: all {total} tasks have rows", file=self.stream, flush=True)
            return
        if self._bar is not None:
            self._bar.set_postfix_str(f"{failed} failed" if failed else "", refresh=False)
            self._bar.update(done - self._bar.n)  # tqdm redraws at most every 0.1 s
            if done >= total:
                self._bar.refresh()  # the end is shown even when it came within 0.1 s
        elif now - self._last >= self.interval or done >= total:
            self._last = now
            t0, d0 = self._start
            rate = (done - d0) / max(now - t0, 1e-9)
            eta = f", ETA {_duration((total - done) / rate)}" if rate > 0 and done < total \
                else ""
            print(f"sweep: {done}/{total} ({100.0 * done / total:.0f} %), {failed} failed, "
                  f"{now - t0:.0f} s{eta}", file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def run(args: argparse.Namespace) -> int:
    from ..sweep import engine, spec

    sp = spec.load(args.spec)  # refused before the model loads or a cluster starts
    model = options.load_model(args)
    reporter = SweepProgress(enabled=not args.quiet)
    try:
        info = engine.run_sweep(sp, args.out, model=model, scheduler=args.scheduler,
                                workers=args.workers, progress=reporter)
    except KeyboardInterrupt:  # (also with --quiet: what to do next)
        reporter.close()
        print(f"vgt-sym sweep: the rows of the finished tasks are in {args.out}: run the same "
              "command again to resume", file=sys.stderr)
        raise
    finally:
        reporter.close()
    for w in info["warnings"]:
        print(f"vgt-sym sweep: warning: {w}", file=sys.stderr)
    if args.json:
        options.emit_json(info)
        return options.EXIT_OK
    resumed = f", {info['done_before']} found from before" if info["done_before"] else ""
    options.say(
        args,
        f"sweep {args.spec}: {info['n_tasks']} tasks of study {info['study']} "
        f"({info['computed']} computed{resumed}), {info['failed']} failed (see the error "
        f"column), {info['wall_s']:.1f} s",
        f"  rows: {info['out']} (pandas.read_parquet)",
        *([f"  figure: {info['figure']}"] if info["figure"] else []),
    )
    return options.EXIT_OK
