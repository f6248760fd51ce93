"""``python -m codegen [--geometry FILE] [--out DIR]``: derive the model and write generated/.

Exit codes: 0 written; 2 refused before anything was derived or written (a geometry file that
breaks a rule, an OUT that is not absent, empty or a generated directory, an unwritable OUT),
with one line on stderr naming the file or the resolved OUT; 1 an internal error (traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from .geometry import GeometryError, load_geometry
from .outdir import OutDirError, prepare

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--geometry", default=str(ROOT / "codegen" / "geometry.toml"),
                    help="geometry TOML file (default: codegen/geometry.toml)")
    ap.add_argument("--out", default=str(ROOT / "generated"),
                    help="directory to (re)write: absent, empty or generated (default: generated)")
    args = ap.parse_args(argv)

    if os.environ.get("PYTHONHASHSEED") != "0":
        # SymPy's term order can follow string hashing; a fixed seed keeps the output identical.
        env = dict(os.environ, PYTHONHASHSEED="0")
        os.execve(sys.executable, [sys.executable, "-m", "codegen", *(argv or sys.argv[1:])], env)

    t0 = time.perf_counter()
    out = Path(args.out).resolve()
    # Everything that can refuse the run happens here, before the derivation (about 10 s).
    try:
        geo = load_geometry(args.geometry)
        staging = prepare(out)
    except (GeometryError, OutDirError) as exc:
        state = "was left as it was" if out.exists() else "was not created"
        print(f"codegen: refused ({out} {state}): {exc}", file=sys.stderr)
        return 2
    for path in staging.leftovers_removed:
        print(f"codegen: removed {path}, left by an interrupted run", file=sys.stderr)

    with staging:
        # Imported after validation so that a bad file is refused at once.
        from .build import build_functions, derive_all
        from .emit import relative_to, write_tree

        der = derive_all()
        specs = build_functions(der, geo)
        write_tree(staging.path, out, specs, der, geo)
        staging.commit()
    print(f"codegen: wrote {len(specs)} functions to {out} from "
          f"{relative_to(Path(geo.source).resolve(), Path.cwd())} "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
