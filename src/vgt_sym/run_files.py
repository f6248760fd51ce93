"""A closed-loop run's files (CSV and NPZ) and the metrics recomputed from them.

Every number the report and ``vgt-sym run`` print for a run (max and RMS task-space error,
largest and RMS actuator force, orientation drift) is recomputable from the run's saved time
series alone, with the same arithmetic as :mod:`vgt_sym.cases` (bitwise: the CSV holds every
value to 17 significant digits, which round-trips a double exactly). ``vgt-sym metrics FILE``
does it from the command line.

The files are untrusted input when read back: the NPZ is opened without pickles, the CSV is
parsed as numbers only, sizes are bounded and every column is checked.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from .errors import InvalidInputError

#: Columns of the time-series CSV and their units. F and Fd act over the step from t to t + dt,
#: so the last sample has none (nan). theta_d is the resolved orientation, theta_error the
#: drift of the free orientation from it (the orientation reached is theta_d + theta_error).
COLUMNS = ("t", "x_d", "y_d", "x", "y", "error", "s1", "s2", "s3", "sd1", "sd2", "sd3",
           "F1", "F2", "F3", "Fd1", "Fd2", "Fd3", "theta_d", "theta_error")
UNITS = ("s", "m", "m", "m", "m", "m", "m", "m", "m", "m/s", "m/s", "m/s",
         "N", "N", "N", "N", "N", "N", "rad", "rad")
#: The arrays of the NPZ file and their shapes ((N,) or (N, k); F and fd have N - 1 rows).
NPZ_ARRAYS = ("t", "p_desired", "p_actual", "error", "q", "qd", "F", "fd", "theta_d",
              "theta_error")
MAX_BYTES = 512 * 1024 * 1024  # a run file larger than this is refused unread


def file_stem(case: str, controller: str, integrator: str, fitness: str = "task") -> str:
    """Name of a run's files: two integrators, controllers or GA fitnesses never share a name
    (the paper's fitness keeps the name it always had)."""
    tail = "" if fitness == "task" else "+orientation"
    return f"{case}_{controller}{tail}_{integrator}"


def _theta(run) -> tuple[np.ndarray, np.ndarray]:
    """(theta resolved, theta reached - theta resolved) of a CaseRun, (N,) each [rad]."""
    return (np.asarray(run.resolution.theta, dtype=float),
            np.asarray(run.theta_error, dtype=float))


def save_csv(run, path: Path) -> Path:
    """The time series of a :class:`~vgt_sym.cases.CaseRun` as CSV (:data:`COLUMNS`, SI), with
    a units comment line first."""
    n = len(run.task.t)
    last = np.full((1, 3), np.nan)  # no step after the last sample
    theta_d, theta_error = _theta(run)
    table = np.column_stack([run.task.t, run.task.p, run.p_actual, run.error, run.sim.q,
                             run.sim.qd, np.vstack([run.sim.F[: n - 1], last]),
                             np.vstack([run.sim.fd[: n - 1], last]), theta_d, theta_error])
    path = Path(path)
    with path.open("w") as fh:
        fh.write("# units: " + ",".join(UNITS) + "\n" + ",".join(COLUMNS) + "\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.17g")
    return path


def save_npz(run, path: Path) -> Path:
    """The time series of a CaseRun as NPZ (:data:`NPZ_ARRAYS`)."""
    theta_d, theta_error = _theta(run)
    np.savez(path, t=run.task.t, p_desired=run.task.p, p_actual=run.p_actual, error=run.error,
             q=run.sim.q, qd=run.sim.qd, F=run.sim.F, fd=run.sim.fd, theta_d=theta_d,
             theta_error=theta_error)
    return Path(path)


def _check_size(path: Path) -> None:
    if not path.is_file():
        raise InvalidInputError(f"{path}: not a file (give the .csv or .npz that vgt-sym run "
                                "--out wrote)")
    size = path.stat().st_size
    if size > MAX_BYTES:
        raise InvalidInputError(f"{path}: {size} bytes, more than the {MAX_BYTES} a run file "
                                "may have")


def load_run(path: str | Path) -> dict[str, np.ndarray]:
    """The saved run at ``path`` (.csv or .npz) as arrays: ``t`` (N,), ``p_desired``,
    ``p_actual`` (N, 2), ``F`` (N - 1, 3), ``theta_d``, ``theta_error`` (N,). Refuses, naming the
    fault, a file that is not such a run."""
    path = Path(path)
    _check_size(path)
    if path.suffix == ".npz":
        return _load_npz(path)
    if path.suffix == ".csv":
        return _load_csv(path)
    raise InvalidInputError(f"{path}: a run file ends in .csv or .npz, not {path.suffix!r}")


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("t", "p_desired", "p_actual", "F", "theta_d",
                                "theta_error") if k not in z.files]
            if missing:
                raise InvalidInputError(f"{path}: no array {missing[0]!r} (a run NPZ holds "
                                        f"{', '.join(NPZ_ARRAYS)}; files of vgt_sym before "
                                        "the orientation was saved lack it: rerun vgt-sym run)")
            arrays = {k: np.asarray(z[k]) for k in ("t", "p_desired", "p_actual", "F",
                                                    "theta_d", "theta_error")}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise InvalidInputError(f"{path}: not a readable NPZ run file ({exc})") from None
    return _checked(path, arrays)


def _load_csv(path: Path) -> dict[str, np.ndarray]:
    text = path.read_bytes().decode("utf-8", errors="replace")
    lines = text.splitlines()
    body = [ln for ln in lines if ln.strip() and not ln.startswith("#")]
    if not body:
        raise InvalidInputError(f"{path}: empty (a run CSV has the header "
                                f"{','.join(COLUMNS)})")
    header = body[0].strip().split(",")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise InvalidInputError(f"{path}: no column {missing[0]!r} in the header (a run CSV "
                                f"has {','.join(COLUMNS)})")
    if len(body) < 3:
        raise InvalidInputError(f"{path}: t must be a column of at least 2 samples (the file "
                                f"has {len(body) - 1} data lines)")
    try:
        table = np.loadtxt(io.StringIO("\n".join(body[1:])), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise InvalidInputError(f"{path}: a value is not a number ({exc})") from None
    if table.shape[1] != len(header):
        raise InvalidInputError(f"{path}: {table.shape[1]} values a line, but the header names "
                                f"{len(header)} columns")
    col = {name: table[:, i] for i, name in enumerate(header)}
    arrays = {"t": col["t"], "p_desired": np.column_stack([col["x_d"], col["y_d"]]),
              "p_actual": np.column_stack([col["x"], col["y"]]),
              "F": np.column_stack([col["F1"], col["F2"], col["F3"]])[:-1],
              "theta_d": col["theta_d"], "theta_error": col["theta_error"]}
    return _checked(path, arrays)


def _checked(path: Path, a: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    n = a["t"].shape[0] if a["t"].ndim == 1 else -1
    if n < 2:
        raise InvalidInputError(f"{path}: t must be a column of at least 2 samples")
    want = {"t": (n,), "p_desired": (n, 2), "p_actual": (n, 2), "F": (n - 1, 3),
            "theta_d": (n,), "theta_error": (n,)}
    for k, shape in want.items():
        if a[k].shape != shape or a[k].dtype.kind != "f":
            raise InvalidInputError(f"{path}: {k} has shape {a[k].shape} ({a[k].dtype}), a run "
                                    f"of {n} samples has {shape} floats")
        if not np.isfinite(a[k]).all():
            raise InvalidInputError(f"{path}: {k} holds a value that is not finite")
    return a


def metrics_of(arrays: dict[str, np.ndarray]) -> dict[str, float]:
    """The run's metrics from its saved arrays (:func:`load_run`), as :mod:`vgt_sym.cases`
    computes them: max and RMS task-space error [mm] over every sample, largest |F_i| and the
    RMS of |F| over the steps [N], and the largest |theta_error| [deg]."""
    err = np.linalg.norm(arrays["p_actual"] - arrays["p_desired"], axis=1)
    force = arrays["F"]
    return {
        "max_error_mm": float(err.max() * 1e3),
        "rms_error_mm": float(np.sqrt(np.mean(err**2)) * 1e3),
        "max_force_N": float(np.abs(force).max()),
        "rms_force_N": float(np.sqrt(np.mean(np.sum(force**2, axis=1)))),
        "max_theta_error_deg": float(np.degrees(np.abs(arrays["theta_error"]).max())),
    }


__all__ = ("COLUMNS", "NPZ_ARRAYS", "UNITS", "file_stem", "load_run", "metrics_of", "save_csv",
           "save_npz")
