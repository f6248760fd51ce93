"""The derivation check: it tells a correct formula from a wrong one, and its CLI contract."""

from __future__ import annotations

import json

import pytest

from vgt_sym import cli
from vgt_sym import derivation_check as dc


def _write(tmp_path, entries):
    lines = []
    for e in entries:
        lines.append("[[formula]]")
        lines += [f'{k} = "{v}"' for k, v in e.items()]
    path = tmp_path / "f.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_equivalent_forms_match_and_wrong_ones_do_not(model, tmp_path):
    path = _write(tmp_path, [
        # the derived a_theta, written differently from derivation.json's form
        {"id": "ok", "quantity": "passive_rates.a_theta", "printed": "-csc(alpha - theta)/(2*d)"},
        # c_beta's trig identity that SymPy may not decide: the numbers still decide it
        {"id": "ok2", "quantity": "passive_rates.c_beta",
         "printed": "cos(beta - gamma)/(s3*sin(beta - gamma))"},
        {"id": "bad", "quantity": "passive_rates.b_alpha",
         "printed": "-csc(beta - gamma)*csc(alpha - theta)*sin(beta - theta)/s2"},
        {"id": "vx", "quantity": "tool_velocity.V_x",
         "printed": "sdot1*cos(alpha) - s1*sin(alpha)*alpha_dot - d*sin(theta)*theta_dot"},
    ])
    res = {r.id: r for r in dc.check(model, path, n=300)}
    assert res["ok"].status == "match" and res["ok"].symbolic == "equal"
    assert res["ok2"].status == "match" and res["ok2"].max_rel_dev < 1e-12
    assert res["bad"].status == "mismatch" and res["bad"].max_rel_dev > 1e-3
    assert res["vx"].status == "match"


def test_paper_findings(model):
    """The printed formulas of the paper that the derivation contradicts (see the README)."""
    res = {r.id: r for r in dc.check(model, n=300)}
    wrong = sorted(k for k, r in res.items() if r.status == "mismatch")
    assert wrong == ["Eq10", "Eq11", "Eq14", "Eq22", "Eq23", "a_theta"]
    assert len(res) == 19
    for k in ("a_alpha", "b_alpha", "c_alpha", "b_beta", "c_beta", "b_gamma", "c_gamma",
              "b_theta", "c_theta"):
        assert res[k].max_rel_dev < 1e-12, k


def test_cli_json_and_strict(capsys, tmp_path):
    assert cli.main(["check-derivation", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {"id", "status", "max_abs_dev", "derived"} <= set(rows[0])
    assert cli.main(["check-derivation", "--strict"]) == 1
    good = _write(tmp_path, [{"id": "x", "quantity": "fk.x",
                              "printed": "s1*cos(alpha) + d*cos(theta) - b"}])
    assert cli.main(["check-derivation", "--strict", "--formulas", str(good)]) == 0
    assert "| x |" in capsys.readouterr().out


def test_bad_formula_file_is_refused(model, tmp_path):
    path = tmp_path / "f.toml"
    path.write_text('[[formula]]\nid = "x"\nprinted = "1"\n')
    with pytest.raises(ValueError, match="lacks the key 'quantity'"):
        dc.check(model, path)
