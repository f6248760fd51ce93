"""The plumbing every study shares: run, save, load checked against the model, the CLI and the
report's section (with a fake study: the real ones are tested in their own files)."""

from __future__ import annotations

import json
import sys
import types

import pytest

from vgt_sym import cli, report, studies
from vgt_sym.errors import InvalidInputError


@pytest.fixture()
def fake(monkeypatch):
    mod = types.ModuleType("vgt_sym.studies.fake")
    calls = []

    def compute(model, *, full=False, progress=None):
        calls.append(full)
        if progress is not None:
            progress(1, 2)
        det = float(model.jacobian_det([0.25, 0.25, 0.37]))
        return {"n": 3 if full else 1, "value": float("nan"), "det": det}

    def section(results):
        return f"### Fake\n\nn = {results['n']}, det J = {results['det']:.4f}\n"

    def figures(results, out_dir):
        path = out_dir / "fake.png"
        path.write_bytes(b"png")
        return [path]

    mod.compute, mod.section, mod.figures = compute, section, figures
    monkeypatch.setitem(sys.modules, "vgt_sym.studies.fake", mod)
    monkeypatch.setattr(studies, "STUDIES", ("fake",))
    return calls


def test_record_round_trips_and_is_checked_against_the_model(fake, model, tmp_path):
    rec = studies.run_study("fake", model, full=True)
    assert rec["study"] == "fake" and rec["full"] and rec["results"]["n"] == 3
    path = studies.save_results(rec, tmp_path / "fake.json")
    back = studies.load_results(path, model, "fake")
    assert back["results"]["value"] is None  # NaN saved as null: JSON has no NaN
    assert back["results"]["det"] == rec["results"]["det"]
    doc = json.loads(path.read_text())
    for key, value, words in (("model_sha256", "0" * 64, "another model"),
                              ("study", "other", "expected 'fake'"),
                              ("format", 99, "format is 99"),
                              ("results", [1], "must be a JSON object")):
        (tmp_path / "bad.json").write_text(json.dumps({**doc, key: value}))
        with pytest.raises(InvalidInputError, match=words):
            studies.load_results(tmp_path / "bad.json", model, "fake")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(InvalidInputError, match="not JSON"):
        studies.load_results(tmp_path / "junk.json", model, "fake")
    with pytest.raises(InvalidInputError, match="no study 'nope'"):
        studies.study("nope")


def test_studies_cli_writes_records_the_report_then_uses(fake, model, tmp_path, capsys):
    out = tmp_path / "st"
    assert cli.main(["studies", "--full", "--out", str(out), "--quiet"]) == 0
    assert fake == [True]
    assert {p.name for p in out.iterdir()} == {"fake.json", "fake.md", "fake.png"}
    assert "n = 3" in (out / "fake.md").read_text()
    assert cli.main(["studies", "--out", str(out), "--quiet"]) == 2  # nothing overwritten
    assert "pass --force" in capsys.readouterr().err
    assert cli.main(["studies", "--only", "nope", "--out", str(out)]) == 2
    assert "no study 'nope'" in capsys.readouterr().err
    # the report reads the full record instead of computing the quick form
    text = report.section_beyond(model, tmp_path, lambda *a: None, studies_dir=out)
    assert fake == [True] and "n = 3" in text and "full form" in text
    assert (tmp_path / "studies" / "fake.json").is_file()
    # without records it computes the quick form
    (tmp_path / "r2").mkdir()
    text = report.section_beyond(model, tmp_path / "r2", lambda *a: None)
    assert fake == [True, False] and "n = 1" in text and "quick form" in text


def test_report_refuses_a_bad_studies_record_before_working(fake, model, tmp_path, capsys,
                                                           monkeypatch):
    called = []
    monkeypatch.setattr(report, "SECTIONS", [lambda *a: called.append(1) or "## A\n"])
    studies_dir = tmp_path / "st"
    studies_dir.mkdir()
    (studies_dir / "fake.json").write_text('{"format": 1, "study": "fake"}')
    rc = cli.main(["report", "--out", str(tmp_path / "rep"), "--studies", str(studies_dir)])
    out, err = capsys.readouterr()
    assert rc == 2 and "fake.json" in err and "model_sha256" in err and called == []
    assert not (tmp_path / "rep" / "report.md").exists()
    rc = cli.main(["report", "--out", str(tmp_path / "rep"), "--studies",
                   str(tmp_path / "nope")])
    assert rc == 2 and "not a directory" in capsys.readouterr().err and called == []


def test_a_saved_record_keeps_the_order_of_the_studys_tables(fake, model, tmp_path):
    rec = studies.run_study("fake", model)
    rec["results"]["rows"] = {"zeta": 1, "alpha": 2, "mid": 3}
    back = studies.load_results(studies.save_results(rec, tmp_path / "fake.json"), model,
                                "fake")
    assert list(back["results"]["rows"]) == ["zeta", "alpha", "mid"]
