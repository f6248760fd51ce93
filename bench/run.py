"""``make bench``: every benchmark of the project, each against its baseline in the same run.

Run from the repository root:
``.venv/bin/python bench/run.py [model|cores|redundancy|control ...]``.
Figures are wall-clock on whatever machine runs them; the README lists those measured on the
project's 2-core machine.
"""

from __future__ import annotations

import importlib
import os
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SUITES = ["model", "cores", "redundancy", "criteria", "control", "sdre", "sweep"]


def main(argv: list[str]) -> int:
    chosen = argv or SUITES
    print(f"# vgt_sym benchmarks ({platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()})")
    for name in chosen:
        try:
            mod = importlib.import_module(f"bench.bench_{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"bench.bench_{name}":
                print(f"\n## {name}: not available yet")
                continue
            raise
        print()
        for text in mod.run():
            print(text, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
