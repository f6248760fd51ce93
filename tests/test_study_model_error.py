"""The model-error study (issue 11 section 4): a reduced form of compute, checked for what its
results must satisfy, its section formatted from them and its figure written."""

from __future__ import annotations

import json

import pytest

from vgt_sym.studies import model_error as me


@pytest.fixture(scope="module")
def results(model):
    small = {"seeds": [0, 1], "payload": [2.0], "model_error": [-0.3, 0.3],
             "encoder_resolution": [1e-4], "force_limit": [4.25, 50.0]}
    seen = []
    res = me.compute(model, progress=lambda k, n: seen.append((k, n)), spec=small)
    assert seen[-1] == (2 * 7 * 2, 2 * 7 * 2)
    return res


def test_results_are_json_and_consistent(results):
    json.dumps(results)
    for case, rows in results["cases"].items():
        assert [r["kind"] for r in rows][0] == "exact"
        for r in rows:
            for key, stat in r.items():
                if isinstance(stat, dict):
                    assert stat["median"] <= stat["worst"], (case, r["kind"], key)
        by = {(r["kind"], r["value"]): r for r in rows}
        exact = by[("exact", None)]
        # a 50 N limit is never reached in case 1 (peak 6 N): the exact numbers
        if case == "case1":
            assert by[("force_limit", 50.0)]["max_error_mm"] == exact["max_error_mm"]
            assert exact["max_force_N"]["worst"] < 7.0
            r = by[("force_limit", 4.25)]
            assert r["max_force_N"]["worst"] <= 4.25
            assert r["parabola_max_mm"]["median"] > 3 * r["line1_max_mm"]["median"]
        # an unknown payload makes tracking worse; the error is monotone in the model error
        assert by[("payload", 2.0)]["rms_error_mm"]["median"] > exact["rms_error_mm"]["median"]
        assert (by[("model_error", -0.3)]["rms_error_mm"]["median"]
                > exact["rms_error_mm"]["median"]
                > by[("model_error", 0.3)]["rms_error_mm"]["median"])


def test_the_verdict_follows_from_the_rows(results):
    v = results["verdict"]
    rows = results["cases"]["case1"]
    labels = [me._label(r) for r in rows]
    assert set(v["all"]) == set(v["max"]) & set(v["rms"]) & set(v["shape"])
    assert v["closest"] in labels
    for r in rows:
        close = abs(r["max_error_mm"]["median"] / me.PAPER_CASE1["max_error_mm"] - 1) <= 0.25
        assert (me._label(r) in v["max"]) == close


def test_section_and_figure(results, tmp_path):
    text = me.section(results)
    assert text.startswith("### ")
    exact = results["cases"]["case1"][0]
    assert f"{exact['max_error_mm']['median']:.4f}" in text
    assert "0.2173" in text and "2.48" in text
    assert ("no single candidate" in text) == (not results["verdict"]["all"])
    paths = me.figures(results, tmp_path)
    assert [p.name for p in paths] == ["model_error.png"] and paths[0].stat().st_size > 10_000
