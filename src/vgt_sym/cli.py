"""The ``vgt-sym`` command line: one subcommand per study of the paper.

``vgt-sym check-derivation``  the paper's printed formulas against the derivation
``vgt-sym info``              the model at a reference pose (what was generated, what it costs)
``vgt-sym workspace``         reachable and orientation workspace (Fig. 2)
``vgt-sym resolve CASE``      redundancy resolution of a case trajectory (Eq. 19, IPOPT)
``vgt-sym run CASE``          computed force control of a case (Eqs. 20-24)
``vgt-sym report``            every study, written as a Markdown report with figures
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REFERENCE_Q = (0.25, 0.25, 0.37)  # m: a pose near the middle of the paper's workspace


def _load(args):
    from . import load

    return load(args.generated)


def cmd_check_derivation(args) -> int:
    from . import derivation_check as dc

    results = dc.check(_load(args), args.formulas)
    if args.json:
        print(dc.as_json(results))
    else:
        print(dc.format_table(results))
    if args.strict and any(r.status == "mismatch" for r in results):
        return 1
    return 0


def model_table(model, q=REFERENCE_Q) -> str:
    """A short Markdown table of the model at strokes q."""
    q = np.asarray(q, dtype=float)
    qd = np.array([0.1, -0.2, 0.05])
    pose = model.fk(q)
    phi = np.degrees(model.passive(q))
    mass, bias = model.mc(q, qd)
    np.set_printoptions(precision=6, suppress=False)
    rows = [
        ("q = (s1, s2, s3) [m]", q),
        ("pose (x, y) [mm], theta [deg]", np.r_[pose[:2] * 1e3, np.degrees(pose[2])]),
        ("(alpha, beta, gamma, theta) [deg]", phi),
        ("det J (Eq. 14, derived) [rad/m]", model.jacobian_det(q)),
        ("M(q) [kg]", mass),
        (f"C(q, qdot) [N] at qdot = {qd.tolist()} m/s", bias),
        ("eig M [kg]", np.linalg.eigvalsh(mass)),
    ]
    lines = ["| quantity | value |", "|---|---|"]
    for name, val in rows:
        text = np.array2string(np.asarray(val), separator=", ").replace("\n", "")
        lines.append(f"| {name} | `{text}` |")
    ops = {f["name"]: f for f in model.manifest["functions"]}
    mc = ops["vgt_mc"]
    lines.append(f"| vgt_mc cost | {mc['ops_cse']} operations after CSE "
                 f"({mc['ops_tree']} as expression trees) |")
    lines.append(f"| backend | {model.backend} |")
    return "\n".join(lines)


def cmd_info(args) -> int:
    model = _load(args)
    print(f"# vgt_sym model from {model.generated_dir} (geometry {model.params.source})\n")
    print(model_table(model))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vgt-sym", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--generated", type=Path, default=None,
                    help="generated/ directory (default: the repository's, or $VGT_SYM_GENERATED)")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("check-derivation", help="compare the paper's formulas with the derivation")
    p.add_argument("--formulas", type=Path, default=None,
                   help="TOML file of printed formulas (default: the paper's, shipped)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--strict", action="store_true", help="exit 1 if any formula mismatches")
    p.set_defaults(func=cmd_check_derivation)

    p = sub.add_parser("info", help="the model at a reference pose")
    p.set_defaults(func=cmd_info)

    for register in _extra_commands():
        register(sub)
    return ap


def _extra_commands():
    """Subcommands that live with their studies (imported lazily, so each costs nothing)."""
    from . import studies

    return studies.COMMANDS


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Exception as exc:  # noqa: BLE001 - one clear line for the user, not a traceback
        from .errors import VgtError

        if isinstance(exc, VgtError | FileNotFoundError | ImportError):
            print(f"vgt-sym: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["main", "build_parser", "model_table"]
