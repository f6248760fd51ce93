"""The controllers study (issue 11 section 2): a reduced form of its compute, checked for the
properties its section states; section and figure from those results."""

from __future__ import annotations

import numpy as np
import pytest

from vgt_sym.studies import controllers as study


@pytest.fixture(scope="module")
def small(model):
    # the quick form without the GA (its runs are the report's and test_ga's), one SDRE seed
    # and a three-point lqr sweep: a few seconds
    calls = []
    res = study.run_study(model, {"fixed": 2, "lqr": 1, "ga-oracle": 0, "ga-causal": 0,
                                  "sdre": 1}, (0.0, 1.0, 100.0), ("case2",), (10.0,), 10,
                          progress=lambda d, t: calls.append((d, t)))
    return res, calls


def test_results_shape_and_progress(small):
    res, calls = small
    assert calls[-1][0] == calls[-1][1] == len(calls)
    for case in study.CASES:
        per = res["cases"][case]
        assert list(per) == ["fixed", "lqr", "sdre"]
        assert [r["seed"] for r in per["fixed"]["runs"]] == [0, 1]
        for block in per.values():
            for key in study.METRICS:
                s = block["summary"][key]
                vals = [r[key] for r in block["runs"]]
                assert s["worst"] == max(vals) and min(vals) <= s["median"] <= s["worst"]
                assert np.isfinite(vals).all() and min(vals) > 0
            for r in block["runs"]:
                assert r["rms_force_N"] <= r["max_force_N"]
                assert r["rms_error_mm"] <= r["max_error_mm"]
        sd = per["sdre"]["summary"]
        assert 0 < sd["ctrl_cpu_median_us"]["median"] <= sd["ctrl_cpu_p99_us"]["median"]
        # the compiled loops are far cheaper per step than the SDRE's Python step
        assert per["fixed"]["summary"]["step_us"]["median"] < per["sdre"]["summary"][
            "step_us"]["median"]


def test_force_weight_trades_peak_for_error(small):
    res, _ = small
    for case in study.CASES:
        rows = res["sweep"][case]["lqr"]
        assert [r["r_force"] for r in rows] == res["sweep_values"]["lqr"] == [0.0, 1.0, 100.0]
        # r_force = 0 is the default LQR run of seed 0
        assert rows[0]["max_error_mm"] == res["cases"][case]["lqr"]["runs"][0]["max_error_mm"]
        peaks = [r["max_force_N"] for r in rows]
        errors = [r["max_error_mm"] for r in rows]
        assert peaks == sorted(peaks, reverse=True) and errors == sorted(errors)
    # the case-2 start peak falls several-fold with the weight
    c2 = res["sweep"]["case2"]["lqr"]
    assert c2[-1]["max_force_N"] < 0.3 * c2[0]["max_force_N"]
    assert res["sweep"]["case2"]["sdre"] and not res["sweep"]["case1"]["sdre"]


def test_section_and_figure(small, tmp_path):
    res, _ = small
    text = study.section(res)
    assert text.startswith("### ")
    fixed2 = res["cases"]["case2"]["fixed"]["summary"]["max_force_N"]["median"]
    assert f"{fixed2:.1f} N" in text
    sd = res["cases"]["case1"]["sdre"]["summary"]["max_error_mm"]
    assert f"{sd['median']:.4f} ({sd['worst']:.4f})" in text
    paths = study.figures(res, tmp_path)
    assert [p.name for p in paths] == ["controllers_force_weight.png"]
    assert paths[0].stat().st_size > 10_000
