"""The results directory of a sweep: durable rows, resume, and what is refused.

Layout of ``DIR`` (``pandas.read_parquet(DIR)`` reads the rows and nothing else: pyarrow skips
names that start with ``.`` or ``_``)::

    DIR/part-<first task>-<tag>.parquet   rows, one file per batch of finished tasks
    DIR/_figures/summary.png              the summary figure of the finished sweep
    DIR/.vgt-sweep/sweep.json             what the rows are of: spec hash, study, tasks,
                                          the generated model's manifest hash, vgt_sym version
    DIR/.vgt-sweep/spec.toml, spec.json   the spec as given, and its canonical form
    DIR/.vgt-sweep/lock                   held (flock) while a sweep writes DIR

Every part is written to a hidden temporary file, flushed to disk and renamed into place, so
a part is there whole or not at all, whenever the client is killed; the tasks it holds are the
finished ones (resume reads their ``task`` column). A task is in at most one part: the client
writes each task's row once, and only tasks with no row are run.

Refused (:class:`~vgt_sym.errors.OutputExistsError`, nothing touched): a ``DIR`` that is a
file, or not empty and not a sweep directory; a sweep directory of another spec, another
generated model or another vgt_sym version (the rows would mix); one that another sweep is
writing; a damaged or foreign part. Nothing in ``DIR`` that vgt_sym did not create is
overwritten or deleted: other files are reported (they would confuse ``read_parquet``), and
only this module's own temporary files of dead processes are removed.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import time
import uuid
from pathlib import Path

from .. import __version__
from ..errors import OutputExistsError
from .spec import Spec
from .tasks import METRICS

STATE = ".vgt-sweep"
FIGURES = "_figures"
TMP_PREFIX = ".vgt-sweep-tmp-"
STATE_FORMAT = 1
PART = re.compile(r"part-\d{7}-[0-9a-f]{8}\.parquet")
FLUSH_S = 1.0  #: a finished row waits at most this long before it is on disk
FLUSH_ROWS = 256
META = (("status", "str"), ("error_kind", "str"), ("error", "str"))
VERSIONS = (("extra", "str"), ("vgt_sym_version", "str"), ("manifest_sha256", "str"),
            ("spec_sha256", "str"))


def columns(spec: Spec) -> list[tuple[str, str]]:
    """The columns of a sweep's rows, with types: ``task``, the axes, ``seed`` (for ``run``
    also when it is not an axis: the row says which disturbance it had), the status, the
    study's metrics, ``extra`` and the versions."""
    cols = [("task", "int")] + [(n, spec.column_type(n)) for n in spec.names]
    if spec.study == "run" and "seed" not in spec.names:
        cols.append(("seed", "int"))
    return cols + list(META) + list(METRICS[spec.study]) + list(VERSIONS)


def default_seed() -> int:
    """The seed of :func:`vgt_sym.cases.run_case` when none is given."""
    import inspect

    from ..cases import run_case

    return int(inspect.signature(run_case).parameters["seed"].default)


def _arrow_type(kind: str):
    import pyarrow as pa

    return {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64()}.get(kind, pa.string())


class ResultsDir:
    """The results directory ``path`` of ``spec`` computed with the generated model whose
    manifest hash is ``manifest``; open it with ``with ResultsDir(...) as rd`` (holds the
    lock)."""

    def __init__(self, path: str | Path, spec: Spec, manifest: str):
        self.path = Path(path)
        self.spec = spec
        self.manifest = manifest
        self.columns = columns(spec)
        self.warnings: list[str] = []
        self._buffer: list[dict] = []
        self._first_buffered = 0.0
        self._lock = None
        self._done: set[int] = set()
        self._parts: list[Path] = []
        self._seed = default_seed() if spec.study == "run" and "seed" not in spec.names else None

    # --- opening -----------------------------------------------------------------------------

    def __enter__(self) -> ResultsDir:
        self._open()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.flush()
        finally:
            if self._lock is not None:
                self._lock.close()
                self._lock = None

    def _state(self) -> dict:
        return {"format": STATE_FORMAT, "spec_sha256": self.spec.sha256,
                "study": self.spec.study, "n_tasks": self.spec.n_tasks,
                "manifest_sha256": self.manifest, "vgt_sym_version": __version__,
                "columns": [n for n, _ in self.columns]}

    def _open(self) -> None:
        p = self.path
        if p.exists() and not p.is_dir():
            raise OutputExistsError(f"--out {p} is a file: --out names the sweep's results "
                                    "directory (created if absent)")
        state_dir = p / STATE
        if p.is_dir() and not (state_dir / "sweep.json").is_file():
            # (only .vgt-sweep: a first run killed before its state was written)
            entries = sorted(e.name for e in p.iterdir() if e.name != STATE)
            if entries:
                raise OutputExistsError(
                    f"--out {p} is not empty ({entries[0]}{', ...' if len(entries) > 1 else ''})"
                    " and is not a sweep directory of vgt-sym: give a new or empty directory "
                    "(nothing in it was touched)")
        if state_dir.is_symlink() or (state_dir.exists() and not state_dir.is_dir()):
            raise OutputExistsError(f"{state_dir} is not a directory of vgt-sym: give another "
                                    "--out")
        fresh = not (state_dir / "sweep.json").is_file()
        state_dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(state_dir / "lock", "a+")  # noqa: SIM115 - held until __exit__
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            self._lock = None
            raise OutputExistsError(f"another vgt-sym sweep is writing {p} right now: wait for "
                                    "it, or give another --out") from None
        if fresh:
            _atomic_write(state_dir / "spec.toml", self.spec.source or self.spec.canonical())
            _atomic_write(state_dir / "spec.json", self.spec.canonical())
            _atomic_write(state_dir / "sweep.json", json.dumps(self._state(), indent=1))
        else:
            self._check_state(state_dir / "sweep.json")
        self._remove_stale_temporaries()
        self._done = self._read_done()

    def _check_state(self, path: Path) -> None:
        try:
            old = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise OutputExistsError(f"{path} is damaged ({exc}): give another --out") from None
        if not isinstance(old, dict) or old.get("format") != STATE_FORMAT:
            raise OutputExistsError(f"{path} is not a sweep state of this vgt_sym (format "
                                    f"{old.get('format') if isinstance(old, dict) else '?'}): "
                                    "give another --out")
        new = self._state()
        where = f"{self.path}/{STATE}/spec.toml"
        if old.get("spec_sha256") != new["spec_sha256"]:
            raise OutputExistsError(
                f"--out {self.path} holds the results of another sweep (study "
                f"{old.get('study')!r}, {old.get('n_tasks')} tasks; its spec is {where}): the "
                "rows of two specs are not mixed; give another --out, or that spec to resume")
        for key, what in (("manifest_sha256", "generated model (manifest)"),
                          ("vgt_sym_version", "vgt_sym version")):
            if old.get(key) != new[key]:
                raise OutputExistsError(
                    f"--out {self.path} was computed with another {what} ({old.get(key)!s:.16}, "
                    f"now {new[key]!s:.16}): its rows would not be reproducible with this one; "
                    "give another --out")

    def _remove_stale_temporaries(self) -> None:
        """Remove this module's temporary files left by processes that died (their pid is in
        the name); nothing else is removed."""
        for d in (self.path, self.path / FIGURES):
            if not d.is_dir():
                continue
            for f in d.glob(TMP_PREFIX + "*"):
                pid = f.name[len(TMP_PREFIX):].split("-", 1)[0]
                if f.is_file() and not f.is_symlink() and pid.isdigit() \
                        and not _alive(int(pid)):
                    f.unlink(missing_ok=True)

    def _read_done(self) -> set[int]:
        import pyarrow.parquet as pq

        done: set[int] = set()
        for entry in sorted(self.path.iterdir()):
            name = entry.name
            if name.startswith((".", "_")):  # ours, or hidden from read_parquet as ours are
                continue
            if not PART.fullmatch(name) or not entry.is_file() or entry.is_symlink():
                self.warnings.append(
                    f"{entry} was not written by vgt-sym sweep: left as it is, but "
                    "pandas.read_parquet of the directory will try to read it (move it away)")
                continue
            try:
                table = pq.read_table(entry, columns=["task", "spec_sha256"])
                tasks = table.column("task").to_pylist()
                specs = set(table.column("spec_sha256").to_pylist())
            except Exception as exc:  # noqa: BLE001 - a damaged file fails in many ways
                raise OutputExistsError(f"{entry} is damaged or not a part of this sweep "
                                        f"({' '.join(str(exc).split())}): move it away and "
                                        "run again to recompute its tasks") from None
            if specs != {self.spec.sha256}:
                raise OutputExistsError(f"{entry} holds rows of another sweep: move it away")
            for t in tasks:
                if not isinstance(t, int) or not 0 <= t < self.spec.n_tasks or t in done:
                    raise OutputExistsError(f"{entry} holds task {t!r} "
                                            f"{'twice' if t in done else 'outside this sweep'}"
                                            ": move it away and run again")
                done.add(t)
            self._parts.append(entry)
        return done

    # --- rows --------------------------------------------------------------------------------

    @property
    def done(self) -> frozenset[int]:
        """The tasks with a row (on disk or waiting to be written)."""
        return frozenset(self._done)

    def todo(self) -> list[int]:
        """The tasks without a row, in task order."""
        return [t for t in range(self.spec.n_tasks) if t not in self._done]

    def add(self, task: int, row: dict) -> None:
        """Record the row of ``task`` (from :func:`~.tasks.evaluate`); written by
        :meth:`flush`, at the latest :data:`FLUSH_S` after the first row waiting."""
        if task in self._done:
            raise ValueError(f"task {task} has a row already")  # a bug of the engine
        point = self.spec.point(task)
        full = {"task": task}
        for name, kind in self.columns[1:1 + len(self.spec.names)]:
            v = point[name]
            full[name] = json.dumps(v, sort_keys=True) if kind == "json" else \
                float(v) if kind == "float" else v
        if self._seed is not None:
            full["seed"] = self._seed
        full.update({n: row.get(n) for n, _ in META + METRICS[self.spec.study]})
        full.update(extra=row.get("extra"), vgt_sym_version=__version__,
                    manifest_sha256=self.manifest, spec_sha256=self.spec.sha256)
        if not self._buffer:
            self._first_buffered = time.monotonic()
        self._buffer.append(full)
        self._done.add(task)
        if (len(self._buffer) >= FLUSH_ROWS
                or time.monotonic() - self._first_buffered >= FLUSH_S):
            self.flush()

    def flush(self) -> Path | None:
        """Write the waiting rows as one part (atomically); returns its path."""
        if not self._buffer:
            return None
        import pyarrow as pa
        import pyarrow.parquet as pq

        schema = pa.schema([(n, _arrow_type(k)) for n, k in self.columns])
        # The rows leave the buffer before the part is written: a Ctrl-C anywhere in here
        # must not let the caller's final flush write them a second time. If the part did
        # not reach its name they go back (the final flush retries them).
        rows, self._buffer = self._buffer, []
        final = self.path / f"part-{rows[0]['task']:07d}-{uuid.uuid4().hex[:8]}.parquet"
        try:
            table = pa.Table.from_pylist(rows, schema=schema)
            with _temporary(self.path, ".parquet") as tmp:
                pq.write_table(table, tmp)
                _fsync(tmp)
                os.replace(tmp, final)
        except BaseException:
            if not final.exists():
                self._buffer = rows + self._buffer
            raise
        finally:
            if final.exists():
                self._parts.append(final)
        _fsync_dir(self.path)
        return final

    def frame(self):
        """Every row of this sweep's parts as a pandas DataFrame, in task order (the parts
        only: a foreign file in the directory does not stop it)."""
        import pandas as pd
        import pyarrow.parquet as pq

        self.flush()
        if not self._parts:
            return pd.DataFrame(columns=[n for n, _ in self.columns])
        table = pq.read_table([str(p) for p in self._parts])
        return table.to_pandas().sort_values("task", ignore_index=True)

    def figure_path(self) -> Path:
        return self.path / FIGURES / "summary.png"

    def write_figure(self, draw) -> Path | None:
        """``draw(path)`` writes the summary figure to a temporary file that replaces
        ``_figures/summary.png`` if that is absent or still the one vgt-sym wrote (its sha256 is
        kept in the state); a file put there by someone else is left alone (None)."""
        target = self.figure_path()
        record = self.path / STATE / "figure.sha256"
        if target.exists() or target.is_symlink():
            mine = record.is_file() and target.is_file() and not target.is_symlink() and \
                _sha256(target) == record.read_text().strip()
            if not mine:
                self.warnings.append(f"{target} was not written by vgt-sym: left as it is, no "
                                     "summary figure written")
                return None
        target.parent.mkdir(exist_ok=True)
        with _temporary(target.parent, ".png") as tmp:
            draw(tmp)
            _atomic_write(record, _sha256(tmp))
            os.replace(tmp, target)
        return target


def read_finished(path: str | Path, spec: Spec, manifest: str):
    """The rows of a finished sweep of ``spec`` in ``path`` computed with the generated model
    of manifest hash ``manifest`` and this vgt_sym version, read without writing anything (no
    lock); ``(frame, "")``, or ``(None, why not)`` when it is absent, another sweep's,
    unfinished or unreadable."""
    import pyarrow.parquet as pq

    path = Path(path)
    state = path / STATE / "sweep.json"
    if not state.is_file():
        return None, f"no sweep results in {path}"
    try:
        old = json.loads(state.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None, f"{state} is damaged"
    if not isinstance(old, dict):
        return None, f"{state} is damaged"
    for key, want, what in (("spec_sha256", spec.sha256, "another spec"),
                            ("manifest_sha256", manifest, "another generated model"),
                            ("vgt_sym_version", __version__, "another vgt_sym version")):
        if old.get(key) != want:
            return None, f"the results in {path} are of {what}"
    files = sorted(p for p in path.glob("part-*.parquet") if PART.fullmatch(p.name))
    try:
        frame = pq.read_table([str(p) for p in files]).to_pandas() if files else None
    except Exception as exc:  # noqa: BLE001 - a damaged part fails in many ways
        return None, f"the results in {path} are unreadable ({' '.join(str(exc).split())})"
    n = 0 if frame is None else frame["task"].nunique()
    if frame is None or n != spec.n_tasks or len(frame) != n \
            or set(frame["spec_sha256"]) != {spec.sha256}:
        return None, f"the sweep in {path} is unfinished ({n} of {spec.n_tasks} tasks)"
    return frame.sort_values("task", ignore_index=True), ""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@contextlib.contextmanager
def _temporary(directory: Path, suffix: str):
    """A temporary file name in ``directory`` (hidden, with this process's pid), removed if
    the block fails before renaming it."""
    tmp = directory / f"{TMP_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}{suffix}"
    try:
        yield tmp
    finally:
        tmp.unlink(missing_ok=True)


def _atomic_write(path: Path, text: str) -> None:
    with _temporary(path.parent, ".tmp") as tmp:
        tmp.write_text(text)
        _fsync(tmp)
        os.replace(tmp, path)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system syncs directories
        _fsync(path)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


__all__ = ("FIGURES", "STATE", "ResultsDir", "columns", "read_finished")
