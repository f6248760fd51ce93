"""The derivation check: it tells a correct formula from a wrong one, refuses bad or hostile
formula files and derivation records without running anything, and its CLI contract."""

from __future__ import annotations

import json
import re
import shutil

import pytest
import sympy as sp

from vgt_sym import cli
from vgt_sym import derivation_check as dc
from vgt_sym.errors import FormulaFileError, GeneratedCodeError, UnsafeExpressionError
from vgt_sym.safe_expr import parse_formula, parse_srepr


def _write(tmp_path, entries, name="f.toml"):
    """A formula file of [[formula]] tables; values written as TOML basic strings."""
    lines = []
    for e in entries:
        lines.append("[[formula]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in e.items()]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _run(capsys, *argv):
    """(exit code, stdout, stderr) of the real CLI entry point."""
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _refused(capsys, path, *options):
    """Run check-derivation on ``path``: it must fail as a user error, one line, no traceback."""
    rc, out, err = _run(capsys, "check-derivation", *options, "--formulas", str(path))
    assert rc == 2, (rc, out, err)
    assert ERROR_LINE.match(err) and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


# one line on stderr: "vgt-sym: error: ..." (or "vgt-sym check-derivation: error: ...")
ERROR_LINE = re.compile(r"vgt-sym( check-derivation)?: error: \S")

CONTROL_OK = {"id": "F", "kind": "control", "quantity": "computed_force",
              "printed": "M*(qdd_d + Kp*e + Kv*ed) + C", "derived": "M*(qdd_d + Kp*e + Kv*ed) + C"}


# --- verdicts ----------------------------------------------------------------------------------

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
    for k in ("Eq22", "Eq23"):  # far off, not a round-off matter
        assert res[k].max_rel_dev > 0.1, k


def test_cli_json_and_strict(capsys, tmp_path):
    rc, out, _ = _run(capsys, "check-derivation", "--json")
    assert rc == 0
    rows = json.loads(out)
    assert {"id", "status", "max_abs_dev", "derived"} <= set(rows[0])
    assert _run(capsys, "check-derivation", "--strict")[0] == 1
    good = _write(tmp_path, [{"id": "x", "quantity": "fk.x",
                              "printed": "s1*cos(alpha) + d*cos(theta) - b"}])
    rc, out, _ = _run(capsys, "check-derivation", "--strict", "--formulas", str(good))
    assert rc == 0 and "| x |" in out


def test_json_is_strict_when_a_formula_is_not_finite(capsys, tmp_path):
    # log of a negative number is NaN at every sample: a mismatch, and still valid JSON
    path = _write(tmp_path, [{"id": "nan", "quantity": "fk.x", "printed": "log(-s1)"}])
    rc, out, _ = _run(capsys, "check-derivation", "--json", "--formulas", str(path))
    rows = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert rc == 0 and rows[0]["status"] == "mismatch" and rows[0]["max_abs_dev"] is None


# --- issue 7 row 5: formula strings are parsed, never evaluated --------------------------------

def _payloads(marker, x):
    """(formula string, the token the refusal must name); ``x`` is a symbol of the formula."""
    cmd = f"__import__('os').system('touch {marker}')"
    return [
        (cmd, "__import__"),
        (f"(lambda: {cmd})()", "lambda"),
        (f"{x} + {cmd}", "__import__"),
        (f"{x}.__class__", ".__class__"),
        ("().__class__.__base__.__subclasses__()", "__class__"),
        ("__builtins__", "__builtins__"),
        (f'{x}[0] + eval("{cmd}")', "[0]"),
        ("exec", "exec"),
        ("'touch'", "touch"),
    ]


@pytest.mark.parametrize("field", ["printed", "derived", "control printed"])
@pytest.mark.parametrize("case", range(len(_payloads("m", "x"))))
def test_hostile_formula_strings_are_refused_unrun(capsys, tmp_path, field, case):
    marker = tmp_path / "marker"
    payload, token = _payloads(marker, "s1" if field == "printed" else "e")[case]
    if field == "printed":
        entry = {"id": "evil", "quantity": "fk.x", "printed": payload}
    else:
        entry = dict(CONTROL_OK, id="evil",
                     **{"printed" if field == "control printed" else "derived": payload})
    err = _refused(capsys, _write(tmp_path, [entry]), "--json")
    assert "formula 'evil'" in err and token in err and "not allowed" in err
    assert not marker.exists()
    with pytest.raises(UnsafeExpressionError):
        dc.load_formulas(tmp_path / "f.toml")


@pytest.mark.parametrize("text, what", [
    ("9**9**9", "exponent"),
    ("((9**64)**64)**64", "bits"),
    ("((s1 + 1)**100)**100", "exponent"),
    ("s1**1e300", "exponent"),
    ("1" * 40, "digits"),
    ("sin(" + ",".join(["s1"] * 600) + ")", "nodes"),
    ("sin(" * 150 + "s1" + ")" * 150, "levels"),
    ("+".join(["s1"] * 150), "levels"),
    ("s1 + " * 500 + "1", "characters"),
])
def test_formula_size_is_bounded(text, what):
    """Short strings that would make SymPy compute for ever are refused before it starts."""
    with pytest.raises(FormulaFileError, match=what):
        parse_formula(text, {"s1": sp.Symbol("s1")}, "f: formula 'x' (printed)")


def test_symbolic_step_is_bounded_in_time(model, tmp_path, monkeypatch):
    """SymPy's simplify runs for minutes on this short formula: it is cut off ("undecided")
    and the numbers decide; the process's SIGALRM handler is left as it was."""
    import signal

    before = signal.getsignal(signal.SIGALRM)
    monkeypatch.setattr(dc, "SYMBOLIC_TIME_LIMIT_S", 0.5)
    path = _write(tmp_path, [{"id": "slow", "quantity": "fk.x",
                              "printed": "sin(alpha + beta + gamma + theta)**4*s1"}])
    (r,) = dc.check(model, path, n=100)
    assert r.symbolic == "undecided" and r.status == "mismatch"
    assert signal.getsignal(signal.SIGALRM) is before and signal.getitimer(
        signal.ITIMER_REAL)[0] == 0


# --- issue 7 row 6: derivation.json is read the same way ---------------------------------------

def _tampered_copy(model, tmp_path, key_path, value):
    gen = tmp_path / "gen"
    shutil.copytree(model.generated_dir, gen)
    rec = json.loads((gen / "derivation.json").read_text())
    node = rec
    for k in key_path[:-1]:
        node = node[k]
    node[key_path[-1]] = value
    (gen / "derivation.json").write_text(json.dumps(rec, indent=1))
    return gen


@pytest.mark.parametrize("key_path, shown, template", [
    (["fk", "x"], "fk.x", "__import__('os').system('touch {m}')"),
    (["fk", "x"], "fk.x", "Add(Symbol('b'), eval(\"__import__('os').system('touch {m}')\"))"),
    (["stages", "mass_matrix", 0, 0], "stages.mass_matrix[0][0]",
     "Symbol('x').__class__.__init__.__globals__['os'].system('touch {m}')"),
    (["passive_rates", "a_beta"], "passive_rates.a_beta",
     "Symbol('x', **{{'real': __import__('os').system('touch {m}')}})"),
    (["jacobian_det"], "jacobian_det", 3.5),
])
def test_tampered_derivation_record_is_refused_unrun(model, capsys, tmp_path, key_path, shown,
                                                     template):
    marker = tmp_path / "marker"
    value = template.format(m=marker) if isinstance(template, str) else template
    gen = _tampered_copy(model, tmp_path, key_path, value)
    rc, out, err = _run(capsys, "--generated", str(gen), "check-derivation", "--json")
    assert rc == 2 and "Traceback" not in err, (rc, err)
    assert not marker.exists()
    # today the check names the key; a future loader may refuse the altered file earlier
    assert shown in err or "derivation.json" in err, err
    with pytest.raises(GeneratedCodeError, match=r"derivation\.json: key '" + shown.replace(
            "[", r"\[").replace("]", r"\]") + "'"):
        dc.read_derivation(gen)
    assert not marker.exists()


def test_unreadable_derivation_record(model, tmp_path):
    gen = tmp_path / "gen"
    shutil.copytree(model.generated_dir, gen)
    (gen / "derivation.json").write_text('{"fk": ')
    with pytest.raises(GeneratedCodeError, match="not readable JSON"):
        dc.read_derivation(gen)
    (gen / "derivation.json").unlink()
    with pytest.raises(GeneratedCodeError, match="not found"):
        dc.read_derivation(gen)


# --- issue 7 row 30: a broken formula file is a user error (exit 2), not a mismatch (exit 1) ----

GOOD = {"id": "x", "quantity": "fk.x", "printed": "s1*cos(alpha) + d*cos(theta) - b"}


@pytest.mark.parametrize("entry, fragment", [
    (dict(GOOD, quantity="fk.z"), "unknown quantity 'fk.z'"),
    (dict(GOOD, printed="s4*cos(alpha)"), "unknown symbol 's4'"),
    (dict(GOOD, printed="s1 +* cos(alpha)"), "not a formula"),
    (dict(GOOD, printed="s1^2"), "write powers as **"),
    (dict(GOOD, printed="sin(s1, s2)"), "sin takes 1 argument"),
    (dict(GOOD, printed="e*s1"), "unknown symbol 'e'"),  # a control name in a kinematic row
    ({k: v for k, v in CONTROL_OK.items() if k != "derived"}, "lacks the key 'derived'"),
    ({k: v for k, v in GOOD.items() if k != "printed"}, "lacks the key 'printed'"),
    (dict(GOOD, printd="s1"), "unknown key 'printd' (did you mean 'printed'?)"),
    (dict(GOOD, kind="dynamic"), "kind 'dynamic'"),
    (dict(CONTROL_OK, kind="kinematic"), "needs kind = \"control\""),
    (dict(GOOD, derived="s1"), "'derived' is only for kind = \"control\""),
    (dict(CONTROL_OK, printed="M + C"), "not a valid expression"),
    (dict(CONTROL_OK, printed="Kp"), "is 3x3"),
    (dict(CONTROL_OK, printed="F*s1"), "unknown symbol 's1'"),
    (dict(GOOD, printed="sqrt(-1)*s1"), "complex values"),
    (dict(GOOD, printed="1/(s1 - s1)"), "infinite or undefined"),
    (dict(CONTROL_OK, printed="(M - M*1)**-1*e"), "not invertible"),
    (dict(GOOD, id="a|b"), "id 'a|b' must be"),
    (dict(GOOD, note="two\nlines"), "'note' must be one line"),
])
def test_bad_formula_rows_are_refused(capsys, tmp_path, entry, fragment):
    path = _write(tmp_path, [GOOD | {"id": "first"}, entry])
    for strict in ([], ["--strict"]):  # exit 2 either way: distinct from a mismatch's exit 1
        rc, out, err = _run(capsys, "check-derivation", *strict, "--formulas", str(path))
        assert rc == 2 and "Traceback" not in err
        assert str(path) in err and fragment in err, err
    if "id" in entry and entry["id"] != "a|b":
        assert f"formula '{entry['id']}'" in err


@pytest.mark.parametrize("text, fragment", [
    ('[[formula]]\nid = "x\n', "not valid TOML"),
    ('[[formula]]\nid = "x"\nquantity = "fk.x"\nprinted = 5\n', "'printed' must be a string"),
    ('[[formula]]\nid = "x"\nid = "y"\n', "not valid TOML"),
    ('[[formula]]\nid = 3\n', "'id' must be a string"),
    ('formula = "s1"\n', "'formula' must be [[formula]] tables"),
    ('[formula]\nid = "x"\n', "write [[formula]]"),
    ('title = "mine"\n[[formula]]\nid = "x"\nquantity = "fk.x"\nprinted = "s1"\n',
     "unknown top-level key 'title'"),
    ('[[formula]]\n' + '\n'.join(f'{k} = "{v}"' for k, v in GOOD.items()) * 2, "not valid TOML"),
    ('\n'.join(f'[[formula]]\n{k}' for k in ['id = "x"\nquantity = "fk.x"\nprinted = "s1"'] * 2),
     "formula id 'x' appears twice"),
])
def test_malformed_formula_files_are_refused(capsys, tmp_path, text, fragment):
    path = tmp_path / "f.toml"
    path.write_text(text)
    err = _refused(capsys, path)
    assert str(path) in err and fragment in err, err


def test_unreadable_formula_files_are_refused(capsys, tmp_path):
    assert "does not exist" in _refused(capsys, tmp_path / "missing.toml")
    assert "not a regular file" in _refused(capsys, tmp_path)
    binary = tmp_path / "b.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    assert "not UTF-8" in _refused(capsys, binary)
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * 200_000)
    assert "too large" in _refused(capsys, big)


def test_bad_formula_file_is_refused(model, tmp_path):
    path = tmp_path / "f.toml"
    path.write_text('[[formula]]\nid = "x"\nprinted = "1"\n')
    with pytest.raises(FormulaFileError, match="formula 'x' lacks the key 'quantity'"):
        dc.check(model, path)


# --- issue 7 row 31: a file that checks nothing is refused ------------------------------------

@pytest.mark.parametrize("text, fragment", [
    ("", "no formulas found"),
    ("# only a comment\n", "no formulas found"),
    ('[[formulas]]\nid = "x"\nquantity = "fk.x"\nprinted = "s1"\n',
     "unknown top-level key 'formulas' (the tables are [[formula]])"),
    ('[[Formula]]\nid = "x"\nquantity = "fk.x"\nprinted = "s1"\n', "unknown top-level key"),
])
@pytest.mark.parametrize("strict", [True, False])  # a check of nothing is an error either way
def test_file_without_formulas_is_an_error(capsys, tmp_path, text, fragment, strict):
    path = tmp_path / "f.toml"
    path.write_text(text)
    rc, out, err = _run(capsys, "check-derivation", *(["--strict"] if strict else []),
                        "--formulas", str(path))
    assert rc == 2 and fragment in err and "Traceback" not in err, (rc, out, err)
    assert str(path) in err and err.count("\n") == 1
    assert "no formulas found" in err and "must contain [[formula]] tables" in err
    assert "id, quantity and printed" in err


# --- issue 7 row 32: control rows are judged by the implementation, not by `derived` -----------

PAPER_EQ23 = "M**-1*(qdd_d + Kp*e + Kv*ed) + C"
PAPER_EQ22 = "edd + M**-1*Kv*ed + M**-1*Kp*e - w"


def test_control_rows_are_compared_with_the_implemented_law(model, tmp_path, capsys):
    rows = [
        # a wrong law that agrees with its own wrong `derived`: still a mismatch
        dict(CONTROL_OK, id="wrongF", printed=PAPER_EQ23, derived=PAPER_EQ23),
        dict(CONTROL_OK, id="wrongE", quantity="error_dynamics", printed=PAPER_EQ22,
             derived=PAPER_EQ22),
        # right laws, written otherwise, with a wrong `derived`: matches, the law is shown
        dict(CONTROL_OK, id="rightF", printed="M*qdd_d + M*Kp*e + M*Kv*ed + C",
             derived=PAPER_EQ23),
        dict(CONTROL_OK, id="rightE", quantity="error_dynamics", printed="edd + Kv*ed + Kp*e - w",
             derived=PAPER_EQ22),
        # a law that ignores the model's C
        dict(CONTROL_OK, id="noC", printed="M*(qdd_d + Kp*e + Kv*ed)",
             derived="M*(qdd_d + Kp*e + Kv*ed)"),
    ]
    res = {r.id: r for r in dc.check(model, _write(tmp_path, rows), n=300)}
    assert res["wrongF"].status == "mismatch" and res["wrongF"].max_rel_dev > 0.1
    assert res["wrongE"].status == "mismatch" and res["wrongE"].max_rel_dev > 0.1
    assert res["noC"].status == "mismatch"
    for k, q in (("rightF", "computed_force"), ("rightE", "error_dynamics")):
        assert res[k].status == "match" and res[k].max_rel_dev < 1e-11, res[k]
        assert res[k].derived == dc.IMPLEMENTED_LAW[q] and "ignored" in res[k].note
    assert res["wrongF"].derived == dc.IMPLEMENTED_LAW["computed_force"]
    rc, _, _ = _run(capsys, "check-derivation", "--strict", "--formulas",
                    str(_write(tmp_path, rows[:1], "g.toml")))
    assert rc == 1


def test_implemented_law_strings_are_the_implementation(model, tmp_path):
    """The forms shown as vgt_sym's law hold at the sampled states (and the shipped `derived`
    forms are those)."""
    rows = [dict(CONTROL_OK, id=q, quantity=q, printed=law, derived=law)
            for q, law in dc.IMPLEMENTED_LAW.items()]
    for r in dc.check(model, _write(tmp_path, rows), n=300):
        assert r.status == "match" and r.max_rel_dev < 1e-11 and r.note == "", r
    shipped = {f.quantity: f.derived for f in dc.load_formulas() if f.kind == "control"}
    assert shipped == dc.IMPLEMENTED_LAW


# --- the safe parsers build what SymPy's own parser builds -------------------------------------

def _strings(value, key=""):
    if isinstance(value, str):
        yield key, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _strings(v, f"{key}.{k}" if key else k)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _strings(v, f"{key}[{i}]")


def test_safe_parsers_agree_with_sympify_on_the_shipped_strings(model):
    """Every formula of the shipped file and every expression of derivation.json: the
    whitelist builders give exactly sympify's expression (sympify only here, on trusted text)."""
    syms = dc._symbols(sp)
    n_formulas = 0
    for f in dc.load_formulas():
        for text, expr in ((f.printed, f.printed_expr), (f.derived, f.derived_expr)):
            if text is None:
                continue
            want = sp.sympify(text, locals=syms[f.kind])
            assert sp.srepr(parse_formula(text, syms[f.kind], f.id)) == sp.srepr(want), f.id
            assert sp.srepr(expr) == sp.srepr(want), f.id
            n_formulas += 1
    assert n_formulas == 21
    raw = json.loads((model.generated_dir / "derivation.json").read_text())
    parsed = dict(_strings(dc.read_derivation(model.generated_dir)))
    n_expr = 0
    for key, text in _strings(raw):
        if any(key.startswith(t) for t in dc.TEXT_KEYS):
            assert parsed[key] == text
            continue
        want = sp.sympify(text)
        assert sp.srepr(parse_srepr(text, key)) == sp.srepr(want), key
        n_expr += 1
    assert n_expr >= 70  # today's derivation.json: 70 expressions and 8 prose strings


def test_missing_sympy_is_a_user_error_naming_the_extra(monkeypatch, capsys):
    """An installation without the optional SymPy: one line naming the extra, exit 2."""
    import sys

    from vgt_sym import cli

    monkeypatch.setitem(sys.modules, "sympy", None)  # `import sympy` now fails
    rc = cli.main(["check-derivation"])
    err = capsys.readouterr().err
    assert rc == 2 and "sympy" in err and "vgt_sym[codegen]" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
