"""The --out directory of a subcommand: nothing in it is overwritten unless --force.

``--out`` names a directory in every subcommand (created if absent). The files of a command are
written into a hidden staging directory inside it first and moved in only when the command has
succeeded and none of their names exists there (or --force): a failed or refused run leaves
the directory as it was, and no file that vgt-sym did not write is replaced without --force.
A staging directory left by a killed run (its process is gone) is removed by the next run.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from ..errors import InvalidInputError, OutputExistsError

STAGING_PREFIX = ".vgt-sym-new-"
#: Suffixes that make an --out that does not exist look like a file name (the old meaning of
#: ``resolve --out FILE.csv``): refused, since the user most likely means a file.
FILE_SUFFIXES = frozenset({".csv", ".npz", ".npy", ".png", ".pdf", ".svg", ".md", ".json",
                           ".txt", ".toml"})


class OutputDir:
    """The output directory ``path`` of option ``option``; ``force`` allows overwriting."""

    def __init__(self, path: str | Path, force: bool = False, option: str = "--out"):
        self.path = Path(path)
        self.force = force
        self.option = option
        self.written: list[Path] = []
        if self.path.exists() and not self.path.is_dir():
            raise InvalidInputError(
                f"{option} {self.path} is an existing file, not a directory: {option} names a "
                "directory (created if absent) into which the outputs are written")
        if not self.path.exists() and self.path.suffix.lower() in FILE_SUFFIXES:
            raise InvalidInputError(
                f"{option} {self.path} looks like a file name, but {option} names a directory "
                f"(created if absent) into which the outputs are written; give a directory, "
                f"e.g. {option} {self.path.with_suffix('')}")

    def check(self, names: Iterable[str | Path]) -> None:
        """Refuse (:class:`OutputExistsError`) if a file of one of ``names`` exists in the
        directory and --force was not given, or if one of them is a directory."""
        for name in names:
            target = self.path / name
            if target.is_dir():
                raise OutputExistsError(
                    f"{target} exists and is a directory: move it away or choose another "
                    f"{self.option}")
            if (target.exists() or target.is_symlink()) and not self.force:
                raise OutputExistsError(f"{target} exists: pass --force to overwrite it")

    @contextlib.contextmanager
    def staged(self) -> Iterator[Path]:
        """A fresh directory to write into; its files are moved into ``path`` on success
        (after :meth:`check` of all of them, so a refusal moves none), and it is removed."""
        missing = [p for p in (self.path, *self.path.parents) if not p.exists()]
        self.path.mkdir(parents=True, exist_ok=True)
        self._remove_stale()
        stage = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=self.path))
        ok = False
        try:
            yield stage
            self.written = self._commit(stage)
            ok = True
        finally:
            shutil.rmtree(stage, ignore_errors=True)
            if not ok:  # leave no empty directory that this run created
                for p in missing:
                    try:
                        p.rmdir()
                    except OSError:
                        break

    def _commit(self, stage: Path) -> list[Path]:
        files = sorted(p for p in stage.rglob("*") if p.is_file())
        rel = [p.relative_to(stage) for p in files]
        self.check(rel)
        for src, name in zip(files, rel):
            dest = self.path / name
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dest)
        return [self.path / name for name in rel]

    def _remove_stale(self) -> None:
        """Remove staging directories of runs that were killed (their process is gone)."""
        for d in self.path.glob(STAGING_PREFIX + "*"):
            pid = d.name[len(STAGING_PREFIX):].split("-", 1)[0]
            if d.is_dir() and not d.is_symlink() and pid.isdigit() and not _alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. PermissionError: it exists, owned by someone else
        return True
    return True
