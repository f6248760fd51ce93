"""``python -m codegen [--geometry FILE] [--out DIR]``: derive the model and write generated/."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from .geometry import GeometryError, load_geometry

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__)
    ap.add_argument("--geometry", default=str(ROOT / "codegen" / "geometry.toml"))
    ap.add_argument("--out", default=str(ROOT / "generated"))
    args = ap.parse_args(argv)

    if os.environ.get("PYTHONHASHSEED") != "0":
        # SymPy's term order can follow string hashing; a fixed seed keeps the output identical.
        env = dict(os.environ, PYTHONHASHSEED="0")
        os.execve(sys.executable, [sys.executable, "-m", "codegen", *(argv or sys.argv[1:])], env)

    t0 = time.perf_counter()
    try:
        geo = load_geometry(args.geometry)
    except GeometryError as exc:
        print(f"codegen: refused: {exc}", file=sys.stderr)
        print("codegen: generated/ was left as it was", file=sys.stderr)
        return 2

    # Imported after validation so that a bad file is refused at once.
    from . import derive
    from .build import build_functions, derive_all
    from .emit import replace_dir_atomically, write_tree

    der = derive_all()
    specs = build_functions(der, derive.parameter_values(geo))
    source = Path(geo.source).resolve()
    try:
        rel_source = str(source.relative_to(ROOT))
    except ValueError:
        rel_source = str(source)
    replace_dir_atomically(
        Path(args.out), lambda tmp: write_tree(tmp, specs, der, geo, rel_source)
    )
    print(f"codegen: wrote {len(specs)} functions to {args.out} "
          f"from {rel_source} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
