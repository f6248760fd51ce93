"""The output directory of ``python -m codegen``: which OUT may be replaced, and replacing it.

Codegen replaces OUT as a whole (an atomic directory exchange), so whatever OUT held is gone
afterwards. It therefore writes only into a directory that is

- absent,
- empty, or
- a previous generated directory: a ``manifest.json`` with model ``"vgt"`` and a known format,
  and nothing beside it but the files that manifest lists and the ``functions/`` folder.

Anything else (a regular file, the repository root, a directory with a file of the user's) is
refused with :class:`OutDirError` naming the resolved OUT and the entry that would be lost. All
of this is checked by :func:`prepare`, which the CLI calls *before* the derivation starts; it
also creates the staging directory (a hidden sibling ``.<name>.new-XXXXXXXX``) at once, so an
unwritable OUT is refused up front too, not after the derivation.

A run killed while writing leaves its staging directory behind. Each staging directory carries a
marker file (``MARKER``, held under an exclusive ``flock`` while its run is alive, removed last),
and :func:`prepare` removes the leftovers of this OUT that carry an unlocked marker: only
directories vgt_sym created, never one of a run still going.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path, PurePosixPath

try:
    import fcntl
except ImportError:  # not POSIX: leftovers are then removed without checking for a live run
    fcntl = None

MARKER = ".vgt_sym-codegen-staging"
MARKER_TEXT = (
    "Staging directory of `python -m codegen` (vgt_sym). If its run was killed, the next run\n"
    "for the same output directory removes it.\n"
)
KNOWN_FORMATS = (1, 2)
MAX_MANIFEST_BYTES = 16 * 1024 * 1024
FUNCTIONS_DIR = "functions"
# Format 1 manifests did not list every file; these two were always written beside the listed.
FORMAT1_UNLISTED = ("geometry.toml", "derivation.json")


class OutDirError(ValueError):
    """OUT cannot be written without losing something, or cannot be written at all."""


def _staging_prefix(out: Path) -> str:
    return f".{out.name}.new-"


def _safe_relpath(rel: object) -> str | None:
    """``rel`` if it is a plain relative posix path inside the directory, else None."""
    if not isinstance(rel, str) or not rel or "\\" in rel or rel.startswith("/"):
        return None
    parts = PurePosixPath(rel).parts
    if any(p in ("", ".", "..") for p in parts) or "\x00" in rel or "/".join(parts) != rel:
        return None
    return rel


def _listed_files(out: Path) -> set[str]:
    """The files the manifest of ``out`` lists (raises OutDirError if it is not vgt_sym's)."""
    mpath = out / "manifest.json"
    not_ours = f"so {out} is not a generated directory that codegen may replace"
    try:
        if not stat.S_ISREG(mpath.lstat().st_mode):
            raise OutDirError(f"{mpath} is not a regular file, {not_ours}; pass another --out")
        if mpath.stat().st_size > MAX_MANIFEST_BYTES:
            raise OutDirError(f"{mpath} is larger than any manifest, {not_ours}")
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        if isinstance(exc, OutDirError):
            raise
        raise OutDirError(
            f"{mpath} cannot be read as JSON ({exc}), {not_ours}; pass another --out"
        ) from exc
    if not isinstance(manifest, dict) or manifest.get("model") != "vgt":
        raise OutDirError(f"{mpath} is not a vgt_sym manifest (no model \"vgt\"), {not_ours}")
    fmt = manifest.get("format")
    if isinstance(fmt, bool) or fmt not in KNOWN_FORMATS:
        raise OutDirError(f"{mpath} has format {fmt!r}, not one of {list(KNOWN_FORMATS)}, "
                          f"{not_ours}; pass another --out")
    try:
        if fmt == 1:
            names = [manifest["c_source"], manifest["c_header"], *FORMAT1_UNLISTED]
            names += [f["serialized"] for f in manifest["functions"]]
        else:
            if not isinstance(manifest["files"], dict):
                raise TypeError("'files' is not an object")
            names = list(manifest["files"])
    except (KeyError, TypeError) as exc:
        raise OutDirError(f"{mpath}: field {exc} missing or malformed, {not_ours}") from exc
    listed = set()
    for name in names:
        rel = _safe_relpath(name)
        if rel is None:
            raise OutDirError(f"{mpath} lists the path {name!r}, which is not inside the "
                              f"directory, {not_ours}")
        listed.add(rel)
    return listed


def check_out(out: Path) -> None:
    """Refuse ``out`` (resolved) unless it is absent, empty, or a previous generated directory."""
    try:
        mode = out.lstat().st_mode
    except (FileNotFoundError, NotADirectoryError):
        return  # absent (whether its parent can be made is checked by prepare())
    except OSError as exc:
        raise OutDirError(
            f"{out} cannot be inspected ({exc.strerror}); pass another --out"
        ) from exc
    if not stat.S_ISDIR(mode):
        kind = "regular file" if stat.S_ISREG(mode) else "special file"
        raise OutDirError(
            f"{out} is a {kind}, not a directory; codegen writes a directory there and would "
            "replace it: pass another --out (a new or a generated directory)"
        )
    try:
        entries = sorted(e for e in os.listdir(out) if e != MARKER)
    except OSError as exc:
        raise OutDirError(f"{out} cannot be listed ({exc.strerror}); pass another --out") from exc
    if not entries:
        _check_writable(out, [])
        return
    if "manifest.json" not in entries:
        more = f" and {len(entries) - 1} more" if len(entries) > 1 else ""
        raise OutDirError(
            f"{out} is not empty and not a generated directory (no manifest.json; it holds "
            f"'{entries[0]}'{more}): codegen replaces the whole directory, so it writes only "
            "into an absent, empty or previously generated one; pass another --out"
        )
    listed = _listed_files(out)
    dirs = []
    for name in entries:
        if name == "manifest.json":
            continue
        path = out / name
        if path.is_dir() and not path.is_symlink():
            if name != FUNCTIONS_DIR:
                _unexpected(out, name)
            dirs.append(path)
            for sub in sorted(os.listdir(path)):
                rel = f"{name}/{sub}"
                if rel not in listed or ((path / sub).is_dir() and not (path / sub).is_symlink()):
                    _unexpected(out, rel)
        elif name not in listed:
            _unexpected(out, name)
    _check_writable(out, dirs)


def _unexpected(out: Path, rel: str):
    raise OutDirError(
        f"{out} holds '{rel}', which its manifest.json does not list: replacing the directory "
        "would delete it; move it out of there, or pass another --out"
    )


def _check_writable(out: Path, dirs: list[Path]) -> None:
    # The old tree is deleted after the exchange: a read-only one would stay behind.
    for d in (out, *dirs):
        if not os.access(d, os.W_OK | os.X_OK):
            raise OutDirError(f"{d} is not writable, so {out} cannot be replaced; "
                              "fix its permissions or pass another --out")


def _marker_is_free(directory: Path) -> bool:
    """True if ``directory`` carries vgt_sym's marker and no live run holds its lock."""
    marker = directory / MARKER
    try:
        if not stat.S_ISREG(marker.lstat().st_mode):
            return False
        fd = os.open(marker, os.O_RDONLY)
    except OSError:
        return False
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return False  # a run that is still writing holds it
        return True
    finally:
        os.close(fd)


def _remove_staging(directory: Path) -> None:
    """Delete a staging directory, its marker last (so a kill midway leaves it recognisable)."""
    with os.scandir(directory) as it:
        for entry in it:
            if entry.name == MARKER:
                continue
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
    marker = directory / MARKER
    if marker.exists() or marker.is_symlink():
        marker.unlink()
    directory.rmdir()


def remove_leftovers(out: Path) -> list[Path]:
    """Remove the staging directories of killed runs for ``out``; return the ones removed."""
    removed = []
    prefix = _staging_prefix(out)
    try:
        candidates = sorted(p for p in out.parent.iterdir() if p.name.startswith(prefix))
    except OSError:
        return removed
    for path in candidates:
        if path.is_symlink() or not path.is_dir() or not _marker_is_free(path):
            continue  # not a directory vgt_sym made, or a run is still using it
        try:
            _remove_staging(path)
            removed.append(path)
        except OSError:
            pass  # best effort: it stays marked, a later run tries again
    return removed


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two directories (Linux renameat2 RENAME_EXCHANGE); False if unsupported."""
    libc_name = ctypes.util.find_library("c")
    if not libc_name:
        return False
    libc = ctypes.CDLL(libc_name, use_errno=True)
    if not hasattr(libc, "renameat2"):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = libc.renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    return rc == 0


def _write_marker(directory: Path) -> int:
    """Put the marker into ``directory``; return its descriptor, locked (close it to release)."""
    fd = os.open(directory / MARKER, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, MARKER_TEXT.encode())
    except BaseException:
        os.close(fd)
        raise
    return fd


class Staging:
    """A staging directory for ``out``: write the new tree into ``path``, then :meth:`commit`.

    Use it as a context manager; leaving it without a commit deletes the staging directory and
    leaves ``out`` as it was.
    """

    def __init__(self, out: Path, path: Path, lock_fd: int):
        self.out = out
        self.path = path
        self._lock_fd: int | None = lock_fd
        self.leftovers_removed: list[Path] = []

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc) -> None:
        self.discard()

    def _release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def discard(self) -> None:
        """Delete the staging directory (if not committed); ``out`` is not touched."""
        if self.path is not None:
            try:
                _remove_staging(self.path)
            except OSError:
                pass  # it keeps its marker: the next run removes it
            self.path = None
        self._release()

    def commit(self) -> None:
        """Make the staging directory the new ``out`` in one rename-exchange, then delete the
        old tree. At every point a kill leaves ``out`` either old or new and complete, and any
        directory left at a staging name carries the marker."""
        out, new = self.out, self.path
        new_marker = out / MARKER
        if out.is_dir():
            os.close(_write_marker(out))  # the old tree, about to move to a staging name
            if _exchange(new, out):
                old = new
            else:  # no renameat2 (not Linux): two renames, out briefly absent
                old = new.with_name(new.name + "-old")
                os.rename(out, old)
                os.rename(new, out)
            self.path = old
            new_marker.unlink()
            self.discard()
        else:
            os.rename(new, out)
            self.path = None
            new_marker.unlink()
            self._release()


def prepare(out: str | Path) -> Staging:
    """Check ``out``, remove leftovers of killed runs, create the staging directory.

    Everything that can refuse OUT happens here, before the derivation; raises OutDirError naming
    the resolved OUT.
    """
    out = Path(out).resolve()
    check_out(out)
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        blocker = next((a for a in parent.parents if a.exists()), None)
        blocker = parent if parent.exists() else blocker
        why = (f"{blocker} is not a directory" if blocker is not None and not blocker.is_dir()
               else exc.strerror)
        raise OutDirError(
            f"{out}: its parent directory {parent} cannot be created ({why}); "
            "pass a writable --out"
        ) from exc
    removed = remove_leftovers(out)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=_staging_prefix(out), dir=parent))
    except OSError as exc:
        raise OutDirError(f"{out} cannot be written: creating a directory in {parent} failed "
                          f"({exc.strerror}); pass a writable --out") from exc
    try:
        fd = _write_marker(tmp)
        tmp.chmod(0o755)  # mkdtemp makes it private; generated/ is a normal checked-in folder
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutDirError(f"{out} cannot be written: writing into {tmp} failed "
                          f"({exc.strerror}); pass a writable --out") from exc
    staging = Staging(out, tmp, fd)
    staging.leftovers_removed = removed
    return staging


def replace_dir_atomically(out: str | Path, writer: Callable[[Path], None]) -> None:
    """Run ``writer(tmpdir)`` and, only if it succeeds, make tmpdir the new ``out``."""
    with prepare(out) as staging:
        writer(staging.path)
        staging.commit()
