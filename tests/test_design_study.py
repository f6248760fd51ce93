"""The design study (issue 10, section 3): vgt_sym.design's metrics of one design on the
parametric model, its optimisation, and the study module's quick form (compute, section,
figures)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vgt_sym import design, workspace
from vgt_sym.studies import design as study


@pytest.fixture(scope="module")
def quick(model) -> dict:
    """The study's quick form (3 x 3 designs and the optimisation; about 7 s)."""
    seen = []
    res = study.compute(model, progress=lambda done, total: seen.append((done, total)))
    res["_progress"] = seen
    return res


def test_paper_design_reproduces_the_known_figures(model):
    row = design.design_metrics(model, 0.142, 0.128, force=False)
    # |det J| over the paper's stroke box lies in [4.70, 10.58] 1/m (issue 10/11).
    assert round(row["min_abs_det_j"], 2) == 4.70 and round(row["max_abs_det_j"], 2) == 10.58
    det = np.abs(model.jacobian_det(model.params.stroke_grid(design.BOX_N)))
    assert (row["min_abs_det_j"], row["max_abs_det_j"]) == pytest.approx(
        (det.min(), det.max()), rel=1e-12)
    rng = workspace.orientation_range(model)
    assert row["theta_range_deg"] == pytest.approx(np.degrees(rng.theta_max - rng.theta_min),
                                                   rel=1e-12)
    assert row["area_mm2"] == pytest.approx(workspace.area_mm2(model), rel=1e-12)
    assert row["fully_assembled"] and row["inside"] == {"case1": True, "case2": True}
    assert row["errors"] == {}
    # The scaled condition number is at least 1 and bounded by |det| and norms as any cond.
    assert 1.0 <= row["max_cond_scaled"] < 100


def test_failing_designs_are_marked_not_raised(model):
    refused = design.design_metrics(model, 0.5, 0.128)  # 2b > s2 + s3: nothing assembles
    assert "cannot be assembled" in refused["errors"]["design"]
    assert refused["theta_range_deg"] is None and refused["area_mm2"] is None
    part = design.design_metrics(model, 0.142 * 0.85, 0.128 * 0.85)
    assert part["fully_assembled"] is False
    assert part["theta_range_deg"] is not None  # still a valid optimum over the box
    for key in ("area_mm2", "max_abs_det_j", "max_cond_scaled", "case1_max_force_N"):
        assert part[key] is None and part["errors"][key]
    assert "parallel singularity" in part["errors"]["max_abs_det_j"]
    json.dumps(refused), json.dumps(part)  # JSON values only


def test_quick_form_grid_and_paper_row(model, quick):
    n = study.QUICK_N
    assert len(quick["grid"]) == n * n and len(quick["b"]) == len(quick["d"]) == n
    assert quick["_progress"][-1][0] == quick["_progress"][-1][1] == n * n + 1
    assert quick["paper"] in quick["grid"]
    assert (quick["paper"]["b"], quick["paper"]["d"]) == pytest.approx(study.PAPER)
    assert quick["b"][0] == pytest.approx(0.142 * (1 - study.SPAN))
    assert quick["d"][-1] == pytest.approx(0.128 * (1 + study.SPAN))
    # Rows are ordered d-major (the figure's indexing).
    assert [r["d"] for r in quick["grid"][:n]] == [quick["d"][0]] * n
    json.dumps({k: v for k, v in quick.items() if k != "_progress"})


def test_the_optimum_is_feasible_and_beats_every_feasible_grid_design(quick):
    opt = quick["optima"][0]
    assert opt["success"]
    paper, check = quick["paper"], opt["check"]
    # The lifted objective is the true (non-smooth) orientation range at the optimum.
    assert opt["theta_range_deg"] == pytest.approx(check["theta_range_deg"], abs=1e-6)
    # The constraints hold in the non-smooth metrics too (area to its sampling error).
    assert check["fully_assembled"]
    assert check["area_mm2"] >= paper["area_mm2"] * (1 - 1e-5)
    assert check["max_abs_det_j"] <= paper["max_abs_det_j"] * (1 + 1e-8)
    assert check["theta_range_deg"] >= paper["theta_range_deg"]
    for lo, x, hi in ((0.142, opt["b"], 0.142), (0.128, opt["d"], 0.128)):
        assert lo * (1 - study.SPAN) * (1 - 1e-9) <= x <= hi * (1 + study.SPAN) * (1 + 1e-9)
    # No design of the grid that meets the constraints has a larger range (a local optimiser
    # that stopped short would fail here).
    for row in quick["grid"]:
        if (row["fully_assembled"] and row["area_mm2"] >= paper["area_mm2"]
                and row["max_abs_det_j"] <= paper["max_abs_det_j"]):
            assert row["theta_range_deg"] <= opt["theta_range_deg"] + 1e-6


def test_section_and_figures_come_from_the_results(quick, tmp_path):
    text = study.section(quick)
    assert text.startswith("### ")
    paper, opt = quick["paper"], quick["optima"][0]
    assert f"{paper['theta_range_deg']:.2f} deg" in text
    assert f"{paper['area_mm2']:.0f}" in text
    assert f"b = {opt['b'] * 1e3:.1f} mm" in text and opt["status"] in text
    changed = json.loads(json.dumps({k: v for k, v in quick.items() if k != "_progress"}))
    changed["paper"]["theta_range_deg"] = 12.3456
    assert "12.35 deg" in study.section(changed)
    paths = study.figures(quick, tmp_path)
    assert [p.name for p in paths] == ["design_heatmaps.png"]
    assert paths[0].stat().st_size > 10_000


def test_the_case1_force_column_is_the_run_on_each_design(model, quick):
    from vgt_sym import cases

    baked = cases.run_case(model, "case1", "fixed").metrics
    paper = quick["paper"]
    assert paper["case1_max_force_N"] == pytest.approx(baked["max_force_N"], rel=1e-12)
    assert paper["case1_max_error_mm"] == pytest.approx(baked["max_error_mm"], rel=1e-12)
    for row in quick["grid"]:
        if row["inside"].get("case1"):
            assert row["case1_max_force_N"] > 0 and "case1_max_force_N" not in row["errors"]
        else:
            assert row["case1_max_force_N"] is None and row["errors"]["case1_max_force_N"]
    # The designs differ (their masses are the paper's, their geometry is not).
    forces = {round(r["case1_max_force_N"], 9) for r in quick["grid"] if r["case1_max_force_N"]}
    assert len(forces) > 1
