"""Writing a resolved joint trajectory (:func:`save`): CSV or NPZ, SI units, atomically."""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError, OutputExistsError
from .formulation import Resolution

COLUMNS = ("t", "x", "y", "theta", "s1", "s2", "s3", "sd1", "sd2", "sd3", "sdd1", "sdd2", "sdd3")
UNITS = ("s", "m", "m", "rad", "m", "m", "m", "m/s", "m/s", "m/s", "m/s^2", "m/s^2", "m/s^2")
SUFFIXES = (".csv", ".npz")
#: The columns that ``save(..., force=F)`` appends: the inverse-dynamics force of the desired
#: motion, F = M(q) qdd + C(q, qd) (Eq. 18) [N].
FORCE_COLUMNS = ("F1", "F2", "F3")


def save(resolution: Resolution, path: str | os.PathLike, *, overwrite: bool = False,
         force: np.ndarray | None = None) -> Path:
    """Write the joint trajectory as CSV (``.csv``) or NPZ (``.npz``), SI units.

    Columns (CSV) or arrays (NPZ): ``t, x, y, theta, s1..s3, sd1..sd3, sdd1..sdd3`` in
    s, m, m, rad, m, m/s, m/s^2. The CSV has one header line of names and a comment line of
    units before it (``# units: ...``); the NPZ also holds ``active`` and ``cost``.
    ``force`` (N, 3) [N], if given, is appended as the columns ``F1, F2, F3``
    (:data:`FORCE_COLUMNS`).

    An existing ``path`` is refused (:class:`~vgt_sym.errors.OutputExistsError`) unless
    ``overwrite``. The file is written to a temporary file in the same directory, which then
    takes the name in one step: a reader never sees half a file, and a failed write leaves
    nothing behind.

    Raises:
        InvalidInputError: a name that does not end in .csv or .npz, a directory, or a parent
            directory that does not exist.
        OutputExistsError: ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InvalidInputError(f"{path}: the file name must end in .csv or .npz")
    if path.is_dir():
        raise InvalidInputError(f"{path} is a directory; name a .csv or .npz file")
    if not overwrite and (path.exists() or path.is_symlink()):
        raise OutputExistsError(f"{path} exists; pass overwrite=True (vgt-sym: --force) to "
                                "replace it, or name another file")
    parent = path.parent
    if not parent.is_dir():
        raise InvalidInputError(f"{path}: the directory {parent} does not exist; create it first")
    r = resolution
    table = np.column_stack([r.t, r.p, r.theta, r.q, r.qd, r.qdd])
    columns, units = COLUMNS, UNITS
    if force is not None:
        force = np.asarray(force, dtype=float)
        if force.shape != (len(r), 3):
            raise InvalidInputError(f"force must have shape ({len(r)}, 3), not {force.shape}")
        table = np.column_stack([table, force])
        columns, units = COLUMNS + FORCE_COLUMNS, UNITS + ("N",) * 3
    tmp = _temp_file(path)
    try:
        if suffix == ".csv":
            with open(tmp, "w") as fh:
                fh.write("# units: " + ",".join(units) + "\n" + ",".join(columns) + "\n")
                np.savetxt(fh, table, delimiter=",", fmt="%.17g")
                fh.flush()
                os.fsync(fh.fileno())
        else:
            with open(tmp, "wb") as fh:
                np.savez(fh, **{c: table[:, j] for j, c in enumerate(columns)},
                         active=r.active, cost=r.cost)
                fh.flush()
                os.fsync(fh.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            _link_new(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    return path


def _temp_file(path: Path) -> Path:
    """A new empty hidden file beside ``path`` (created exclusively, mode 0666 & ~umask)."""
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue
        return tmp


def _link_new(tmp: Path, path: Path) -> None:
    """Give ``tmp``'s content the name ``path`` only if ``path`` does not exist (no race)."""
    try:
        os.link(tmp, path)  # fails if path exists, even if it appeared since the check
    except FileExistsError:
        raise OutputExistsError(f"{path} exists; pass overwrite=True (vgt-sym: --force) to "
                                "replace it, or name another file") from None
    except OSError:  # a file system without hard links: the check above, then a rename
        if path.exists() or path.is_symlink():
            raise OutputExistsError(f"{path} exists; pass overwrite=True to replace it") \
                from None
        os.replace(tmp, path)
