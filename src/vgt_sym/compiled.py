"""Compile generated/'s C source into a cached shared library and load its functions.

The library is cached by the content hash of the C source and the compiler command, so it is
built once per geometry and reused by every process (PyDy/Pinocchio-JIT's pain of recompiling
on each call is avoided). Without a C compiler the serialized CasADi functions are used instead,
with one warning.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

from .errors import BuildError

CFLAGS = ("-O2", "-fPIC", "-shared")


def cache_dir() -> Path:
    """``$VGT_SYM_CACHE``, else ``$XDG_CACHE_HOME/vgt_sym``, else ``~/.cache/vgt_sym``."""
    env = os.environ.get("VGT_SYM_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "vgt_sym"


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


def compile_library(c_source: Path, extra_sources: tuple[Path, ...] = (),
                    include_dirs: tuple[Path, ...] = ()) -> Path | None:
    """The shared library built from ``c_source`` (cached); None when there is no compiler.

    ``include_dirs`` go on the include path (``-I``); their headers are part of the cache key."""
    cc = find_compiler()
    if cc is None:
        return None
    sources = (c_source, *extra_sources)
    headers = [p for d in include_dirs for p in sorted(Path(d).glob("*.h"))]
    h = hashlib.sha256()
    for src in (*sources, *headers):
        h.update(src.read_bytes())
    h.update(" ".join((cc, *CFLAGS)).encode())
    key = h.hexdigest()[:20]
    out = cache_dir() / f"{c_source.stem}-{key}.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    cmd = [cc, *CFLAGS, *(f"-I{d}" for d in include_dirs), *map(str, sources), "-o", tmp, "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(
                f"compiling {c_source} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}"
            )
        os.replace(tmp, out)  # atomic: concurrent processes never see a half-written library
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


_warned = False


def load_functions(
    names: list[str],
    c_source: Path,
    serialized: dict[str, Path],
    prefer: str = "compiled",
    extra_names: list[str] = (),
) -> tuple[dict[str, ca.Function], str]:
    """Load every function by name, compiled if possible; returns (functions, backend).

    ``extra_names`` exist only in the compiled library (the generated C maps)."""
    global _warned
    lib = compile_library(c_source) if prefer == "compiled" else None
    if lib is not None:
        return {n: ca.external(n, str(lib)) for n in [*names, *extra_names]}, "compiled"
    if prefer == "compiled" and not _warned:
        warnings.warn(
            "vgt_sym: no C compiler found (set CC or install gcc); using the serialized CasADi "
            "functions, which are correct but several times slower",
            RuntimeWarning,
            stacklevel=3,
        )
        _warned = True
    return {n: ca.Function.load(str(serialized[n])) for n in names}, "serialized"
