"""The Monte-Carlo study (issue 10 section 3): its quick form, its statistics, and reading a
finished `make studies` sweep instead of computing."""

from __future__ import annotations

import json
from types import MappingProxyType

import numpy as np
import pandas as pd
import pytest

from tests.test_cli import call
from vgt_sym.cases import PAPER, run_case
from vgt_sym.studies import monte_carlo as mc
from vgt_sym.sweep import engine


@pytest.fixture(scope="module")
def quick(model, tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setattr(mc, "QUICK_SEEDS", 12)
    try:
        yield mc.compute(model, results_dir=tmp_path_factory.mktemp("none"))
    finally:
        mp.undo()


def test_quick_form_statistics_are_those_of_the_runs(model, quick):
    assert quick["source"] == "quick" and "no sweep results" in quick["why_quick"]
    assert [(g["case"], g["controller"]) for g in quick["groups"]] == \
        [("case1", "fixed"), ("case2", "fixed")]
    for g in quick["groups"]:
        assert g["n"] == g["n_ok"] == 12 and g["seeds"] == [0, 11] and not g["failed"]
        assert g["paper"] == dict(PAPER[(g["case"], "fixed")])
        for m, _, _ in mc.METRICS:
            s, v = g["stats"][m], np.array(g["values"][m])
            assert s["best"] <= s["median"] <= s["p95"] <= s["worst"] == v.max()
            assert s["median"] == np.median(v) and v[s["worst_seed"]] == s["worst"]
        # the worst seed's and seed 0's numbers are those of a single run, bit for bit
        worst = g["stats"]["max_error_mm"]["worst_seed"]
        single = run_case(model, g["case"], "fixed", seed=worst).metrics
        assert single["max_error_mm"] == g["stats"]["max_error_mm"]["worst"]
        zero = run_case(model, g["case"], "fixed", seed=0).metrics
        assert g["seed0"] == {m: zero[m] for m, _, _ in mc.METRICS}
        assert len(set(g["values"]["rms_error_mm"])) == 12  # the seeds differ


def test_section_and_figure_show_the_results(quick, tmp_path):
    text = mc.section(quick)
    assert text.startswith("### Monte-Carlo over disturbance seeds")
    for g in quick["groups"]:
        s = g["stats"]["max_error_mm"]
        assert f"{mc._fmt(s['median'])} / {mc._fmt(s['p95'])} / {mc._fmt(s['worst'])}" in text
        assert str(g["paper"]["max_error_mm"]) in text
    assert "Quick form" in text and "make studies" in text
    (path,) = mc.figures(quick, tmp_path)
    assert path.name == mc.FIGURE and path.read_bytes()[:4] == b"\x89PNG"


def test_a_finished_sweep_is_read_instead_of_computed(model, tmp_path, monkeypatch):
    small = MappingProxyType({"sweep": {"study": "run"},
                              "axes": {"case": ["case1"], "controller": ["fixed", "lqr"],
                                       "seed": {"range": [0, 2]}}})
    monkeypatch.setattr(mc, "FULL_SPEC", small)
    out = tmp_path / "monte_carlo"
    half = mc.full_spec()
    assert half.n_tasks == 4
    # unfinished: the quick form, saying why
    monkeypatch.setattr(mc, "QUICK_SEEDS", 2)
    engine.run_sweep(half, out, model=model, workers=1, figure=False)
    (next(out.glob("part-*.parquet"))).rename(out / ".moved-away")  # a part missing
    res = mc.compute(model, results_dir=out)
    assert res["source"] == "quick" and "unfinished" in res["why_quick"]
    (out / ".moved-away").unlink()
    full = mc.compute(model, full=True, results_dir=out, workers=1)  # resumes the sweep
    assert full["source"] == "full"
    read = mc.compute(model, results_dir=out)  # the report's call: reads, computes nothing
    assert read == {**full, "why_quick": ""}
    rows = pd.read_parquet(out)
    g = next(g for g in read["groups"] if g["controller"] == "lqr")
    assert g["values"]["rms_error_mm"] == \
        rows[rows["controller"] == "lqr"].sort_values("seed")["rms_error_mm"].tolist()
    assert g["paper"] is None and g["n"] == 2  # the paper has no LQR
    # results of another spec are not shown as this study's
    monkeypatch.setattr(mc, "FULL_SPEC", MappingProxyType({**small, "axes": {
        **small["axes"], "seed": {"range": [0, 3]}}}))
    assert "another spec" in mc.compute(model, results_dir=out)["why_quick"]


def test_vgt_sym_studies_writes_the_section_results_and_figure(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(mc, "FULL_SPEC", MappingProxyType({
        "sweep": {"study": "run"}, "axes": {"case": ["case2"], "controller": ["fixed"],
                                            "seed": {"range": [0, 3]}}}))
    rc, o, e = call(capsys, "studies", "--only", "monte_carlo", "--full", "--out", str(tmp_path),
                    "--workers", "1", "--json", "--quiet")
    assert rc == 0, e
    assert json.loads(o)["studies"]["monte_carlo"]["full"] is True
    record = json.loads((tmp_path / "monte_carlo.json").read_text())
    results = record["results"]
    assert record["study"] == "monte_carlo" and results["source"] == "full"
    assert results["groups"][0]["n"] == 3
    assert (tmp_path / "monte_carlo.md").read_text() == mc.section(results)
    assert (tmp_path / mc.FIGURE).read_bytes()[:4] == b"\x89PNG"
    # the sweep's rows: resumable, in DIR/monte_carlo/, readable by pandas
    assert len(pd.read_parquet(tmp_path / "monte_carlo")) == 3
    rc, o, e = call(capsys, "studies", "--only", "nosuch", "--out", str(tmp_path))
    assert rc == 2 and "nosuch" in e
