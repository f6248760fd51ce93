"""Every number of the report at full precision, as JSON: run it before and after a change and
compare (``python bench/report_numbers.py before.json``; wall times excluded when comparing).

It is how "no result of the report moved" is checked across commits: the workspace summary,
both case resolutions (largest Eq. 19 cost, closest approach, sums of q and theta), and the 12
case runs (2 cases x fixed / ga-oracle / ga-causal x euler / semi_implicit, seed 0): max and
RMS error, largest force, drift, sums of q and F.
"""

from __future__ import annotations

import json
import sys

import numpy as np

import vgt_sym
from vgt_sym import cases, workspace


def numbers(model: vgt_sym.Model) -> dict:
    out = {}
    s = workspace.summary(model)
    out["workspace"] = {k: (float(v) if isinstance(v, int | float | np.floating) else str(v))
                        for k, v in s.items()}
    for case in ("case1", "case2"):
        task, res = cases.resolve_case(model, case)
        out[f"{case}_resolve"] = {"max_cost": res.max_cost, "min_margin": res.min_margin,
                                  "q_sum": float(np.sum(res.q)),
                                  "theta_sum": float(np.sum(res.theta))}
        for integ in ("euler", "semi_implicit"):
            for ctrl in ("fixed", "ga-oracle", "ga-causal"):
                r = cases.run_case(model, case, ctrl, integ, 0, resolved=(task, res))
                m = {k: v for k, v in r.metrics.items() if k != "wall_s"}
                m["q_sum"] = float(np.sum(r.sim.q))
                m["F_sum"] = float(np.sum(r.sim.F))
                out[f"{case}_{ctrl}_{integ}"] = m
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python bench/report_numbers.py OUT.json", file=sys.stderr)
        return 2
    with open(argv[0], "x") as fh:  # never overwrite an earlier record
        json.dump(numbers(vgt_sym.load()), fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
