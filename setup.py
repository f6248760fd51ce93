"""Wheel build step: ship the checked-in ``generated/`` inside the package.

``generated/`` lives once, at the top of the repository. A (non-editable) build copies it to
``vgt_sym/_generated`` after the same checks ``vgt_sym.load`` makes (manifest valid, every
listed file's sha256, params against the geometry copy) and after checking that it is not
stale against ``codegen/`` (geometry content hash, derivation sources hash): a stale or
damaged ``generated/`` is never packaged. The copy is marked as installed, so that the
installed loader does not look for the sources, which are not installed. Metadata is in
pyproject.toml.
"""

from __future__ import annotations

import importlib
import shutil
import sys
import types
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
INSTALLED_DIR = "_generated"  # vgt_sym.loader.INSTALLED_DIR


def _manifest_module():
    """vgt_sym/manifest.py (standard library only) without importing vgt_sym itself, whose
    dependencies (CasADi, NumPy) a build environment does not have."""
    name = "_vgt_sym_build"
    if name not in sys.modules:
        pkg = types.ModuleType(name)
        pkg.__path__ = [str(ROOT / "src" / "vgt_sym")]
        sys.modules[name] = pkg
    return importlib.import_module(f"{name}.manifest")


def copy_generated(src: Path, dst: Path) -> None:
    """Check ``src`` (a generated directory in the checkout) and copy it to ``dst``."""
    mf = _manifest_module()
    gdir = src.resolve()
    fix = "run `make codegen` (and commit generated/) before building vgt_sym"
    try:
        m = mf.validate(mf.parse(gdir / mf.MANIFEST, fix), gdir / mf.MANIFEST, fix)
        files = mf.read_files(gdir, m, fix)
        mf.check_params(gdir, m, files[mf.GEOMETRY_COPY].decode("utf-8"), fix)
        missing = mf.check_sources(gdir, m)
    except Exception as exc:  # GeneratedCodeError of the build-time import, and I/O errors
        raise SystemExit(f"setup.py: refusing to package {gdir}: {exc}") from None
    if missing:
        raise SystemExit(f"setup.py: refusing to package {gdir}: {' and '.join(missing)} not "
                         "found, so its staleness cannot be checked")
    if dst.exists():
        shutil.rmtree(dst)
    for rel, data in files.items():
        target = dst / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    shutil.copyfile(gdir / mf.MANIFEST, dst / mf.MANIFEST)
    (dst / mf.INSTALLED_MARKER).write_text(
        "This generated/ was copied into the package when vgt_sym was built; its geometry and\n"
        "derivation sources were checked then (they are not installed).\n"
    )


class BuildPyWithGenerated(build_py):
    """build_py, plus the checked copy of generated/ (not for editable installs, which read
    the checkout's generated/ directly)."""

    def run(self) -> None:
        super().run()
        if not getattr(self, "editable_mode", False):
            copy_generated(ROOT / "generated", Path(self.build_lib) / "vgt_sym" / INSTALLED_DIR)


setup(cmdclass={"build_py": BuildPyWithGenerated})
