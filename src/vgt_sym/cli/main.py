"""Parser and entry point of vgt-sym: the subcommands, the exit codes, the error rule.

Exit codes: 0 success; 1 a --strict mismatch (check-derivation), or an internal error (a bug:
the traceback goes to stderr); 2 a user error (a bad argument, a missing, malformed or damaged
input file or generated directory, an output that exists without --force, a run that diverged):
one line on stderr, never a traceback. With --json a failure also prints
{"error": <the line>, "kind": <the error class>} on stdout.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from pathlib import Path
from types import MappingProxyType

from .. import __version__
from ..errors import UsageError, VgtError
from . import (
    check_derivation,
    info,
    metrics,
    options,
    report,
    resolve,
    run,
    studies,
    sweep,
    workspace,
)

PROG = "vgt-sym"
SUBCOMMANDS = (check_derivation, info, workspace, resolve, run, metrics, sweep, studies, report)
COMMAND_NAMES = ("check-derivation", "info", "workspace", "resolve", "run", "metrics", "sweep",
                 "studies", "report")
#: Optional dependencies whose absence is the user's to fix, with the extra that installs them.
OPTIONAL = MappingProxyType({"matplotlib": "plot", "sympy": "codegen", "scipy": "test",
                             "dask": "sweep", "distributed": "sweep", "pandas": "sweep",
                             "pyarrow": "sweep"})

DESCRIPTION = """\
The compiled symbolic model of the 3-DoF VGT planar parallel manipulator, and the studies of
the paper: one subcommand each.

  check-derivation  the paper's printed formulas against the derivation
  info              the model at a reference pose (what was generated, what it costs)
  workspace         reachable and orientation workspace (Fig. 2)
  resolve CASE      redundancy resolution of a case trajectory (Eq. 19, IPOPT);
                    resolve --trajectory FILE: of your own path (a CSV t,x,y)
  run CASE          computed force control of a case (Eqs. 20-24);
                    run --trajectory FILE [--kp K --kv K]: of your own path
  metrics FILE      a saved run's numbers, recomputed from its .csv or .npz
  sweep SPEC.toml   a study over the Cartesian product of a spec's axes, on Dask
  studies           the studies beyond the paper (--full: complete), saved for the report
  report            every study, written as a Markdown report with figures
  studies           the full studies beyond the paper (minutes; make studies)

Every subcommand takes --json, --quiet and --generated DIR; those that write files take
--out DIR (a directory, created if absent) and --force (without it no existing file is
overwritten). Exit codes: 0 ok, 1 a --strict mismatch or an internal error, 2 a user error
(one line on stderr; with --json also {"error": ..., "kind": ...} on stdout)."""


def build_parser() -> argparse.ArgumentParser:
    ap = options.Parser(prog=PROG, description=DESCRIPTION,
                        formatter_class=options.HelpFormatter)
    ap.add_argument("--version", action="version", version=f"{PROG} {__version__}",
                    help="print the version of vgt_sym and exit")
    ap.add_argument("--generated", type=Path, default=None, metavar="DIR",
                    help="the generated model directory (default: $VGT_SYM_GENERATED, else the "
                         "generated/ directory of the repository); also accepted after the "
                         "subcommand")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND",
                            help="the subcommand to run, with its own options",
                            title="commands (vgt-sym COMMAND --help for each)")
    for module in SUBCOMMANDS:
        module.register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run vgt-sym with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help and --version print and exit 0
        return exc.code if isinstance(exc.code, int) else options.EXIT_OK
    except UsageError as exc:
        # The subcommand's --json is not parsed yet: look for it in argv.
        return _user_error(exc, json_out="--json" in argv, prog=_prog(argv))
    prog = f"{PROG} {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - sorted into user errors and bugs below
        if _is_user_error(exc):
            return _user_error(exc, args.json, prog)
        traceback.print_exc()
        print(f"{prog}: internal error (a bug in vgt_sym; please report it with the "
              "traceback above)", file=sys.stderr)
        if args.json:
            options.emit_json({"error": _one_line(exc), "kind": type(exc).__name__})
        return options.EXIT_FAILED


def _is_user_error(exc: BaseException) -> bool:
    """Errors whose cause is the user's input or environment, not a bug of vgt_sym."""
    if isinstance(exc, VgtError):  # raised on purpose, with a message that says what to do
        return True
    if isinstance(exc, OSError):  # a path the user gave: missing, unwritable, a full disk
        return True
    return isinstance(exc, ModuleNotFoundError) and \
        (exc.name or "").split(".")[0] in OPTIONAL


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, ModuleNotFoundError) and (exc.name or "").split(".")[0] in OPTIONAL:
        name = exc.name.split(".")[0]
        return (f"{name} is not installed but needed here: pip install "
                f"'vgt_sym[{OPTIONAL[name]}]'")
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _user_error(exc: BaseException, json_out: bool, prog: str) -> int:
    line = _one_line(exc)
    print(f"{prog}: error: {line}", file=sys.stderr, flush=True)
    if json_out:
        options.emit_json({"error": line, "kind": type(exc).__name__})
    return options.EXIT_USER


def _prog(argv: list[str]) -> str:
    command = next((a for a in argv if a in COMMAND_NAMES), None)
    return f"{PROG} {command}" if command else PROG
