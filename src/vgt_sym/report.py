"""``vgt-sym report``: every study of the paper, written as one Markdown report with figures.

Sections are produced by functions ``section_*(model, out_dir, quiet) -> str``; a section whose
study is not available yet is left out with a line that says so.
"""

from __future__ import annotations

import time
from pathlib import Path

from .cli import model_table


def section_model(model, out_dir: Path, quiet: bool) -> str:
    return "## The model at a reference pose\n\n" + model_table(model) + "\n"


def section_derivation(model, out_dir: Path, quiet: bool) -> str:
    from . import derivation_check as dc

    table = dc.format_table(dc.check(model))
    return (
        "## Derivation check: the paper's printed formulas against the derivation\n\n"
        "Each printed formula (Appendix 1, Eqs. 5-6, 10-11, 14, 22-23) compared with the "
        "derivation, symbolically where SymPy decides it and numerically at 2000 random "
        "configurations inside the strokes. A mismatch shows the derived (correct) form.\n\n"
        + table + "\n"
    )


SECTIONS = [section_model, section_derivation]


def write_report(model, out_dir: Path, quiet: bool = False) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    parts = ["# vgt_sym: the paper's studies, reproduced\n",
             f"Model: `{model.generated_dir}` (geometry `{model.params.source}`, sha256 "
             f"`{model.params.sha256[:12]}`), backend {model.backend}.\n"]
    for section in SECTIONS:
        if not quiet:
            print(f"report: {section.__name__.removeprefix('section_')} ...", flush=True)
        parts.append(section(model, out_dir, quiet))
    parts.append(f"\n_Report made in {time.perf_counter() - t0:.1f} s._\n")
    path = out_dir / "report.md"
    path.write_text("\n".join(parts))
    return path


def cmd_report(args) -> int:
    from . import load

    path = write_report(load(args.generated), Path(args.out), quiet=args.quiet)
    if not args.quiet:
        print(f"report: wrote {path}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("report", help="run every study and write a Markdown report")
    p.add_argument("--out", default="out/report", help="output directory (default out/report)")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=cmd_report)
