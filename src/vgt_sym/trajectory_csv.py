"""The CSV file of a user's task trajectory: read and checked field by field, nothing evaluated.

:func:`read_table` returns the checked columns; :func:`vgt_sym.trajectories.from_csv` turns them
into a :class:`~vgt_sym.trajectories.TaskTrajectory`.

The file (issue 9, item 4) is plain text, UTF-8 (a byte-order mark is allowed), at most
:data:`MAX_BYTES`, comma separated::

    # optional comment lines start with '#'
    t,x,y,vx,vy,ax,ay
    0.000,0.0200,0.2800,0.0,0.1257,-0.7896,0.0
    0.001,0.0200,0.2801,...

* a **header** naming the columns, in any order: ``t`` [s], ``x``, ``y`` [m] (the tool point
  O2 in the base frame, docs/conventions.md) are required; ``vx,vy`` [m/s] and ``ax,ay``
  [m/s^2] are optional, each pair both or neither. Names are matched without regard to case
  and surrounding spaces; any other name is refused (a typo such as ``vX`` or ``time`` must not
  silently become a computed column);
* one **sample** per line, as many fields as the header; every field a decimal number
  (``-1.5``, ``2e-3``, quoted or not), finite: no text, empty fields, ``nan``/``inf``, or
  spreadsheet formulas (``=A1*2``, ``@SUM(...)``), which are refused, not evaluated;
* ``t`` strictly increasing, at least 2 samples. (A closed-loop run also needs them uniformly
  spaced: :func:`vgt_sym.trajectories.uniform_step`.) Blank lines and ``#`` lines are skipped.

Missing velocities and accelerations come from the not-a-knot cubic spline through the
samples (:func:`vgt_sym.trajectories.from_samples`, in ``from_csv``). Every error is one
:class:`~vgt_sym.errors.InvalidInputError` naming the file, the line, the column and the fix.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from .errors import InvalidInputError

#: Largest trajectory file read [bytes] (checked before reading): about 500,000 samples of
#: t, x, y written with 17 significant digits, e.g. 8 minutes at 1 kHz.
MAX_BYTES = 32 * 2**20
REQUIRED = ("t", "x", "y")
PAIRS = (("vx", "vy"), ("ax", "ay"))
COLUMNS = REQUIRED + PAIRS[0] + PAIRS[1]
UNITS = MappingProxyType({"t": "s", "x": "m", "y": "m", "vx": "m/s", "vy": "m/s",
                          "ax": "m/s^2", "ay": "m/s^2"})
HEADER_HINT = "t,x,y[,vx,vy][,ax,ay] (s, m, m/s, m/s^2)"
# A decimal number as people and programs write it; float() alone would also take "nan",
# "inf", "1_000" and " 1 ".
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


@dataclass(frozen=True)
class Table:
    """The checked content of a trajectory CSV: ``columns`` maps each column of the header
    (lower case) to its values (N,) in SI units; ``lines`` (N,) is the line of each sample;
    ``name`` the file's stem made safe for file names; ``path`` the file."""

    columns: dict[str, NDArray[np.float64]]
    lines: NDArray[np.int64]
    name: str
    path: Path


def _looks_like_formula(text: str) -> bool:
    return (text[0] in "=@" or "(" in text
            or (text[0] in "+-" and len(text) > 1 and not (text[1].isdigit() or text[1] == ".")))


def _error(path: Path, where: str, what: str) -> InvalidInputError:
    return InvalidInputError(f"trajectory {path}{where}: {what}")


def _read_text(path: Path) -> str:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise _error(path, "", "no such file; give a CSV file with the header "
                     f"{HEADER_HINT}") from None
    except OSError as exc:
        raise _error(path, "", f"cannot be read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise _error(path, "", "is a directory, not a CSV file")
    if not stat.S_ISREG(st.st_mode):
        raise _error(path, "", "is not a regular file (a device, a pipe or a socket)")
    if st.st_size > MAX_BYTES:
        raise _error(path, "", f"is {st.st_size:,} bytes, more than the limit of {MAX_BYTES:,} "
                     "bytes for a trajectory (about 500,000 samples); resample the path "
                     "more coarsely or split it")
    try:
        with path.open("rb") as fh:
            data = fh.read(MAX_BYTES + 1)  # the file may have grown since stat
    except OSError as exc:
        raise _error(path, "", f"cannot be read ({exc.strerror or exc})") from None
    if len(data) > MAX_BYTES:
        raise _error(path, "", f"is more than the limit of {MAX_BYTES:,} bytes")
    if b"\0" in data:
        raise _error(path, "", "holds NUL bytes: a binary file, not a CSV text file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise _error(path, f", line {line}", "is not UTF-8 text; save the file as UTF-8 "
                     "CSV") from None


def _number(path: Path, line: int, column: str, cell: str) -> float:
    text = cell.strip()
    where = f", line {line}, column {column}"
    if not text:
        raise _error(path, where, f"the field is empty; every sample needs a number in each "
                     f"column ({UNITS[column]})")
    if _NUMBER.fullmatch(text):
        value = float(text)
        if not math.isfinite(value):
            raise _error(path, where, f"{text!r} is beyond the range of float64")
        return value
    shown = repr(text[:40] + ("..." if len(text) > 40 else ""))
    if _NON_FINITE.fullmatch(text):
        raise _error(path, where, f"{shown} is not a finite number; every field must be a "
                     "finite decimal number")
    if _looks_like_formula(text):
        raise _error(path, where, f"{shown} looks like a spreadsheet formula, which is not "
                     "evaluated; export the values (numbers), not the formulas")
    raise _error(path, where, f"{shown} is not a number; every field must be a decimal "
                 f"number such as 0.25 or -1.5e-3 ({UNITS[column]})")


def _header(path: Path, line: int, row: list[str]) -> list[str]:
    names = [c.strip().lower() for c in row]
    where = f", line {line} (the header)"
    if all(_NUMBER.fullmatch(n) for n in names if n):
        raise _error(path, where, f"the first line holds numbers, not column names; add the "
                     f"header line {HEADER_HINT}")
    seen = set()
    for name, raw in zip(names, row):
        if name not in COLUMNS:
            raise _error(path, where, f"unknown column {raw.strip()!r}; the columns are "
                         f"{HEADER_HINT}")
        if name in seen:
            raise _error(path, where, f"column {name!r} appears twice")
        seen.add(name)
    missing = [c for c in REQUIRED if c not in seen]
    if missing:
        raise _error(path, where, f"missing column{'s' if len(missing) > 1 else ''} "
                     f"{', '.join(missing)}; the header must name {HEADER_HINT}")
    for pair in PAIRS:
        given = [c for c in pair if c in seen]
        if len(given) == 1:
            other = pair[1 - pair.index(given[0])]
            raise _error(path, where, f"column {given[0]!r} without {other!r}: give both "
                         "or neither")
    return names


def read_table(path: str | os.PathLike) -> Table:
    """Read and check a trajectory CSV (module docstring): its columns [SI], the line of each
    sample, and a name for its outputs (the file's stem reduced to letters, digits, ``_``,
    ``-`` and ``.``).

    Raises:
        InvalidInputError: one line naming the file, the line and the column and what to do.
    """
    path = Path(path)
    text = _read_text(path)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    names: list[str] | None = None
    rows: list[list[float]] = []
    lines: list[int] = []
    try:
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            if row[0].lstrip().startswith("#"):
                continue
            if names is None:
                names = _header(path, line, row)
                continue
            if len(row) != len(names):
                raise _error(path, f", line {line}", f"{len(row)} fields, but the header has "
                             f"{len(names)} ({','.join(names)})")
            rows.append([_number(path, line, c, cell) for c, cell in zip(names, row)])
            lines.append(line)
    except csv.Error as exc:
        raise _error(path, f", line {reader.line_num}", f"not valid CSV ({exc})") from None
    if names is None:
        raise _error(path, "", f"is empty; a trajectory CSV needs the header {HEADER_HINT} "
                     "and at least 2 samples")
    if len(rows) < 2:
        raise _error(path, "", f"has {len(rows)} sample{'' if len(rows) == 1 else 's'}; a "
                     "trajectory needs at least 2")
    table = np.array(rows, dtype=np.float64)
    col = {name: table[:, i] for i, name in enumerate(names)}
    t = col["t"]
    steps = np.diff(t)
    if not (steps > 0).all():
        k = int(np.flatnonzero(~(steps > 0))[0])
        raise _error(path, f", line {lines[k + 1]}", f"t = {t[k + 1]!r} s does not come after "
                     f"t = {t[k]!r} s of line {lines[k]}; t must increase strictly from "
                     "sample to sample")
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem).strip(".") or "trajectory"
    for a in col.values():
        a.setflags(write=False)
    return Table(col, np.array(lines, dtype=np.int64), stem, path)


__all__ = ("COLUMNS", "MAX_BYTES", "REQUIRED", "Table", "read_table")
