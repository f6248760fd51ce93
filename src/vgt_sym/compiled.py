"""Compile generated C into a cached shared library, checked before every load.

The library is cached by the content hash of its sources and the compiler command, so it is
built once per geometry and reused by every process. A cached library is trusted only with its
sidecar ``<lib>.json`` (size and sha256, written after a successful compile): a library that
does not match it (truncated, replaced, half-written) is rebuilt, never loaded; loading a
truncated library would kill the process with SIGBUS.

A compile runs under a per-library lock (``flock``) into a temporary file with vgt_sym's own
prefix, then replaces the library in one atomic rename, so concurrent processes never see a
half-written file; a compile killed mid-way leaves its temporary file, which the next compile
in that cache removes (once no live process holds its lock). An unusable cache directory (not
creatable, read-only) falls back to a private directory under the system's temporary
directory; the caller warns once.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import stat
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

from .errors import BuildError

CFLAGS = ("-O2", "-fPIC", "-shared")
TMP_PREFIX = ".vgt_sym-tmp-"  # only files with this prefix are ever removed from a cache
SIDECAR_FORMAT = 1


def cache_dir() -> Path:
    """``$VGT_SYM_CACHE``, else ``$XDG_CACHE_HOME/vgt_sym``, else ``~/.cache/vgt_sym``."""
    env = os.environ.get("VGT_SYM_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vgt_sym"


def private_cache_dir() -> Path:
    """The fallback cache: ``<tmp>/vgt_sym-<uid>``, created private (0700) and owned by us."""
    return Path(tempfile.gettempdir()) / f"vgt_sym-{os.getuid()}"


def find_compiler() -> str | None:
    """``$CC`` if set, else the first of cc, gcc, clang on PATH."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass(frozen=True)
class Build:
    """Outcome of :func:`build`: the verified library (None: none could be built) and the
    reasons the configured cache or the compiler could not be used (for one warning)."""

    library: Path | None
    problems: tuple[str, ...] = ()
    has_compiler: bool = True


def _sidecar(lib: Path) -> Path:
    return lib.with_name(lib.name + ".json")


def verify(lib: Path, key: str) -> bool:
    """True if ``lib`` is a regular file matching its sidecar (size, sha256, cache key)."""
    try:
        st = os.stat(lib)
        if not stat.S_ISREG(st.st_mode):
            return False
        meta = json.loads(_sidecar(lib).read_text())
        if not (isinstance(meta, dict) and meta.get("format") == SIDECAR_FORMAT
                and meta.get("key") == key and meta.get("size") == st.st_size):
            return False
        return hashlib.sha256(lib.read_bytes()).hexdigest() == meta.get("sha256")
    except (OSError, ValueError):
        return False


def _prepare(directory: Path, private: bool) -> None:
    """Create ``directory``; a private one must be ours and closed to others (it holds code
    that will be loaded, so nobody else may plant a library there)."""
    if private:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(directory)
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
            raise OSError(f"{directory} is not a private directory of this user")
    else:
        directory.mkdir(parents=True, exist_ok=True)
    if not os.access(directory, os.W_OK | os.X_OK):
        raise PermissionError(f"{directory} is not writable")


@contextlib.contextmanager
def _locked(lock_path: Path, blocking: bool = True):
    """Hold an exclusive flock on ``lock_path`` (released when the process dies)."""
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        yield
    finally:
        os.close(fd)


def _remove_stale_temporaries(directory: Path) -> None:
    """Remove what killed compiles left: vgt_sym temporaries whose lock nobody holds."""
    for tmp in directory.glob(f"{TMP_PREFIX}*"):
        stem = tmp.name[len(TMP_PREFIX):].rsplit("-", 1)[0]
        lock = directory / f"{stem}.lock"
        try:
            if lock.exists():
                with _locked(lock, blocking=False):
                    tmp.unlink(missing_ok=True)
            else:
                tmp.unlink(missing_ok=True)
        except BlockingIOError:
            pass  # a live compile owns it
        except OSError:
            pass  # not ours to fight over; the next compile tries again


def _compile_into(directory: Path, name: str, key: str, cmd_head: list[str],
                  sources: tuple[Path, ...]) -> Path:
    """Build ``directory/name`` under its lock (unless another process just did)."""
    lib = directory / name
    with _locked(directory / f"{lib.stem}.lock"):
        if verify(lib, key):
            return lib
        _remove_stale_temporaries(directory)
        fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{lib.stem}-", suffix=".so",
                                   dir=directory)
        os.close(fd)
        try:
            cmd = [*cmd_head, *map(str, sources), "-o", tmp, "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise BuildError(
                    f"compiling {sources[0]} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}"
                )
            data = Path(tmp).read_bytes()
            meta = {"format": SIDECAR_FORMAT, "key": key, "size": len(data),
                    "sha256": hashlib.sha256(data).hexdigest(),
                    "sources": [s.name for s in sources], "command": " ".join(cmd_head)}
            fd, tmp_meta = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{lib.stem}-", suffix=".json",
                                            dir=directory)
            with os.fdopen(fd, "w") as fh:
                json.dump(meta, fh, indent=1, sort_keys=True)
            os.chmod(tmp_meta, 0o644)
            # Library first, then its sidecar: a reader between the two renames sees a
            # mismatch and waits for this lock (it never loads an unverified file).
            os.replace(tmp, lib)
            os.replace(tmp_meta, _sidecar(lib))
        finally:
            for leftover in directory.glob(f"{TMP_PREFIX}{lib.stem}-*"):
                leftover.unlink(missing_ok=True)
    return lib


def build(c_source: Path, extra_sources: tuple[Path, ...] = (),
          include_dirs: tuple[Path, ...] = (), flags: tuple[str, ...] = ()) -> Build:
    """The verified shared library of ``c_source`` (plus ``extra_sources``), built if needed.

    ``include_dirs`` go on the include path (``-I``); their headers are part of the cache key,
    and so are the extra compiler ``flags`` (e.g. ``-pthread``).
    Tries the configured cache, then the private fallback; raises :class:`BuildError` only
    when the compiler itself fails on the sources."""
    cc = find_compiler()
    if cc is None:
        return Build(None, ("no C compiler found (set CC or install gcc)",), has_compiler=False)
    sources = (Path(c_source), *map(Path, extra_sources))
    h = hashlib.sha256()
    headers = [p for d in include_dirs for p in sorted(Path(d).glob("*.h"))]
    try:
        for src in (*sources, *headers):
            h.update(src.read_bytes())
    except OSError as exc:
        raise BuildError(f"cannot read {exc.filename}: {exc.strerror}") from None
    cmd_head = [cc, *CFLAGS, *flags, *(f"-I{d}" for d in include_dirs)]
    h.update(" ".join(cmd_head).encode())
    key = h.hexdigest()[:20]
    name = f"{sources[0].stem}-{key}.so"
    problems = []
    for directory, private in ((cache_dir(), False), (private_cache_dir(), True)):
        if verify(directory / name, key):
            return Build(directory / name, tuple(problems))
        try:
            _prepare(directory, private)
            return Build(_compile_into(directory, name, key, cmd_head, sources),
                         tuple(problems))
        except BuildError:
            raise
        except OSError as exc:
            problems.append(f"cache directory {directory} is unusable ({exc})")
    return Build(None, tuple(problems))


def compile_library(c_source: Path, extra_sources: tuple[Path, ...] = (),
                    include_dirs: tuple[Path, ...] = (),
                    flags: tuple[str, ...] = ()) -> Path | None:
    """The verified shared library built from ``c_source`` (cached); None without a compiler.

    Warns (once per call) if the configured cache could not be used; raises
    :class:`BuildError` if no cache directory is usable at all."""
    result = build(c_source, extra_sources, include_dirs, flags)
    if not result.has_compiler:
        return None
    if result.problems:
        where = (f"using {result.library.parent}" if result.library is not None
                 else "nowhere to build")
        message = f"vgt_sym: {'; '.join(result.problems)}; {where}"
        if result.library is None:
            raise BuildError(message + " (set VGT_SYM_CACHE to a writable directory)")
        warnings.warn(message, RuntimeWarning, stacklevel=2)
    return result.library
