"""What the subcommands of vgt-sym share: the parser class, argument types, common options.

Every argument is checked here, at parse time, by the one validator of vgt_sym
(:mod:`vgt_sym.validate`), so a bad value is one line naming the option, exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .. import validate
from ..errors import GeneratedCodeError, InvalidInputError, UsageError, VgtError

#: Exit codes of vgt-sym (documented in the README).
EXIT_OK = 0
EXIT_FAILED = 1  # a --strict mismatch, or an internal error (with its traceback)
EXIT_USER = 2  # a user error: bad argument, bad or damaged input file, refused output


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are exceptions (:class:`UsageError`), not an exit.

    argparse would print the usage and exit 2 itself; raising lets :func:`vgt_sym.cli.main`
    report every user error the same way (one line on stderr, JSON on stdout with --json).
    """

    def error(self, message: str):  # noqa: D102 - argparse's hook
        raise UsageError(f"{message} (see {self.prog} --help)")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions keep their line breaks; option help is wrapped as usual."""


def seed(text: str) -> int:
    """argparse type of --seed: a whole number in [0, 2**63 - 1] (validate.as_seed)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a whole number; a seed is a whole number in [0, 2**63 - 1]"
        ) from None
    try:
        return validate.as_seed(value, "the seed")
    except InvalidInputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def positive_seconds(text: str) -> float:
    """argparse type of --dt: a finite number of seconds > 0."""
    try:
        return validate.as_float(float(text), "dt", positive=True)
    except (ValueError, InvalidInputError):  # not a number, NaN, inf, 0 or negative
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a time step: give a finite number of seconds > 0, e.g. 0.001"
        ) from None


def common_options() -> argparse.ArgumentParser:
    """--generated, --json and --quiet, accepted by every subcommand."""
    p = argparse.ArgumentParser(add_help=False)
    # SUPPRESS: given after the subcommand it overrides the global one, otherwise it is absent
    # and the global value (or its default) stays.
    p.add_argument("--generated", type=Path, default=argparse.SUPPRESS, metavar="DIR",
                   help="the generated model directory (default: $VGT_SYM_GENERATED, else the "
                        "generated/ directory of the repository)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON document on stdout instead of text (also on failure: "
                        '{"error": ..., "kind": ...})')
    p.add_argument("--quiet", action="store_true",
                   help="print no text and no progress (errors still go to stderr; --json "
                        "output is still printed)")
    return p


def output_options(what: str, default: str | None = None) -> argparse.ArgumentParser:
    """--out DIR and --force for a subcommand that writes files (``what`` says which)."""
    p = argparse.ArgumentParser(add_help=False)
    where = (f"default {default}" if default is not None
             else "without --out nothing is written")
    p.add_argument("--out", type=Path, default=default, metavar="DIR",
                   help=f"directory to write {what} into, created if absent ({where})")
    p.add_argument("--force", action="store_true",
                   help="overwrite files of the same names in --out (without it an existing "
                        "file is never overwritten: exit 2)")
    return p


def load_model(args: argparse.Namespace):
    """The model of --generated. The directory is user input: whatever fault it has, the user
    gets one line naming it (:class:`GeneratedCodeError`), not a traceback."""
    from .. import load

    try:
        return load(args.generated)
    except VgtError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged directory may fail in any way
        where = args.generated if args.generated is not None else "the default directory"
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise GeneratedCodeError(
            f"cannot load the generated model from {where}: {text} (the directory is damaged "
            "or incomplete: regenerate it with make codegen OUT=<dir>)"
        ) from exc


def emit_json(obj) -> None:
    """Print ``obj`` as one JSON document on stdout (NumPy values as plain numbers/lists)."""

    def plain(o):
        import numpy as np

        if isinstance(o, Path):
            return str(o)
        return np.asarray(o).tolist()

    print(json.dumps(obj, indent=1, default=plain), flush=True)


def say(args: argparse.Namespace, *lines: str) -> None:
    """Print text output unless --quiet or --json."""
    if not (args.quiet or args.json):
        for line in lines:
            print(line)
        sys.stdout.flush()
