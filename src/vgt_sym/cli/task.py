"""What vgt-sym run and resolve share: which path (a case or --trajectory FILE) and --kp/--kv.

Exactly one of the positional case (case1, case2) and ``--trajectory FILE`` (a CSV of
``t,x,y[,vx,vy][,ax,ay]`` in s, m, m/s, m/s^2: :mod:`vgt_sym.trajectory_csv`) names the path.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from ..errors import UsageError
from . import options

TRAJECTORY_HELP = ("a CSV file of your own path instead of a case: a header t,x,y (s, m; the "
                   "tool point in the base frame) with optional vx,vy (m/s) and ax,ay (m/s^2), "
                   "one sample a line; missing velocities and accelerations come from a "
                   "not-a-knot cubic spline through the samples")


def add_path_arguments(p: argparse.ArgumentParser, dt_help: str) -> None:
    """The positional case, --trajectory FILE and --dt (which applies to a case only)."""
    from ..trajectories import CASES

    p.add_argument("case", nargs="?", choices=sorted(CASES), default=None,
                   help="the paper's test trajectory: case1 (lines and a parabola, Eq. 25) or "
                        "case2 (figure eight, Eq. 26); or give --trajectory FILE instead")
    p.add_argument("--trajectory", type=Path, default=None, metavar="FILE",
                   help=TRAJECTORY_HELP)
    p.add_argument("--dt", type=options.positive_seconds, default=None, metavar="SECONDS",
                   help=dt_help)


def gain(text: str) -> list[float]:
    """argparse type of --kp/--kv: one number, or nine separated by commas (or by spaces in one
    quoted argument). One argument, so that a case after the option is not taken for a gain."""
    values = []
    for part in text.replace(",", " ").split():
        try:
            v = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{part!r} is not a number") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{part!r} is not a finite number")
        values.append(v)
    if not values:
        raise argparse.ArgumentTypeError(f"{text!r} holds no number")
    return values


def add_gain_arguments(p: argparse.ArgumentParser, defaults: str) -> None:
    p.add_argument("--kp", type=gain, default=None, metavar="K",
                   help="fixed position gain Kp of Eq. 21 [1/s^2]: one number for the diagonal "
                        "(Kp = K I, K >= 0), or nine numbers separated by commas, the 3 x 3 "
                        f"matrix row by row; {defaults}")
    p.add_argument("--kv", type=gain, default=None, metavar="K",
                   help=f"fixed velocity gain Kv of Eq. 21 [1/s], given as --kp is; {defaults}")


def gains(args: argparse.Namespace) -> tuple[np.ndarray | None, np.ndarray | None]:
    """--kp and --kv as (3, 3) matrices (None where not given), checked by the library's rule
    (:func:`vgt_sym.cases.gain_matrix`) but named as options."""
    from ..cases import gain_matrix
    from ..errors import InvalidInputError

    out = []
    for opt in ("kp", "kv"):
        values = getattr(args, opt)
        if values is None:
            out.append(None)
            continue
        if len(values) not in (1, 9):
            raise UsageError(f"--{opt} takes one number (a diagonal gain) or nine (the 3 x 3 "
                             f"matrix row by row), not {len(values)} (see --help)")
        try:
            out.append(gain_matrix(values[0] if len(values) == 1 else values, f"--{opt}"))
        except InvalidInputError as exc:
            raise UsageError(str(exc)) from None
    return out[0], out[1]


def task(args: argparse.Namespace, command: str):
    """The task path the arguments name: ``(name, TaskTrajectory or None)``; None for a case,
    which the library samples itself. Refuses both or neither (a UsageError, exit 2)."""
    if (args.case is None) == (args.trajectory is None):
        both = "both" if args.case is not None else "neither"
        raise UsageError(f"give a case (case1 or case2) or --trajectory FILE, exactly one "
                         f"({both} given; see vgt-sym {command} --help)")
    if args.trajectory is None:
        return args.case, None
    if args.dt is not None:
        raise UsageError("--dt is the sample step of a case; a --trajectory file has its own "
                         f"times t (see vgt-sym {command} --help)")
    from ..trajectories import from_csv

    traj = from_csv(args.trajectory)
    return traj.name, traj
