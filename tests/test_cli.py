"""The vgt-sym command line, through its real entry point (issue 7 rows 4, 33-36; issue 9 item 5).

Exit codes: 0 ok, 1 a --strict mismatch or an internal error (traceback), 2 a user error (one
line on stderr, never a traceback; with --json also {"error", "kind"} on stdout).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vgt_sym
from vgt_sym import cli, validate
from vgt_sym import report as report_lib
from vgt_sym.cli import progress as progress_mod
from vgt_sym.cli.main import COMMAND_NAMES
from vgt_sym.cli.output import STAGING_PREFIX
from vgt_sym.closed_loop import disturbance

ROOT = Path(__file__).resolve().parent.parent
SUBCOMMANDS = ("check-derivation", "info", "workspace", "resolve", "run", "metrics", "sweep",
               "studies", "report")
WRITERS = ("workspace", "resolve", "run", "studies", "report")
FAST_RUN = ("run", "case1", "--dt", "0.002")  # a fixed-gain run of 3001 samples
FAST_GA = ("run", "case1", "--controller", "ga-causal", "--dt", "0.005")  # 0.01 diverges


def call(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_user_error(rc: int, out: str, err: str, *words: str, json_out: bool = False):
    """Exit 2, exactly one line on stderr (no traceback) holding ``words``."""
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in err and err.endswith("\n") and err.count("\n") == 1, err
    for w in words:
        assert w in err, (w, err)
    if json_out:
        doc = json.loads(out)
        assert set(doc) == {"error", "kind"} and doc["error"] in err
        return doc
    assert out == ""
    return None


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): digest(p) for p in sorted(d.rglob("*")) if p.is_file()}


def run_module(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vgt_sym.cli", *argv], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


# --- row 4: --out is a directory, nothing existing is overwritten without --force ----------------

def test_resolve_out_is_a_directory_and_never_overwrites(capsys, tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    mine = out / "case1_resolution.csv"
    mine.write_text("my own data\n")
    rc, o, e = call(capsys, "resolve", "case1", "--dt", "0.01", "--out", str(out))
    assert_user_error(rc, o, e, str(mine), "pass --force")
    assert mine.read_text() == "my own data\n"

    rc, o, e = call(capsys, "resolve", "case1", "--dt", "0.01", "--out", str(out), "--force",
                    "--format", "both", "--json")
    assert rc == 0, e
    info = json.loads(o)
    assert info["files"] == [str(mine), str(out / "case1_resolution.npz")]
    lines = mine.read_text().splitlines()
    assert lines[0].startswith("# units: s,m,m,rad") and lines[1].startswith("t,x,y,theta,s1")
    table = np.loadtxt(mine, delimiter=",", skiprows=2)
    npz = np.load(out / "case1_resolution.npz")
    assert table.shape == (601, 13) == (info["n_points"], 13)
    np.testing.assert_array_equal(table[:, 4], npz["s1"])  # the same data in both formats
    np.testing.assert_array_equal(table[:, 3], npz["theta"])
    assert sorted(p.name for p in out.iterdir()) == ["case1_resolution.csv",
                                                    "case1_resolution.npz"]


def test_resolve_text_output_and_refusal_before_any_file_of_both(capsys, tmp_path):
    rc, o, e = call(capsys, "resolve", "case2", "--dt", "0.01", "--out", str(tmp_path))
    assert rc == 0, e
    assert "largest cost" in o and "smallest distance to a limit" in o and "wall time" in o
    assert f"wrote {tmp_path / 'case2_resolution.csv'}" in o
    # --format both with the CSV present: refused, and the NPZ is not written either
    rc, o, e = call(capsys, "resolve", "case2", "--dt", "0.01", "--out", str(tmp_path),
                    "--format", "both")
    assert_user_error(rc, o, e, "case2_resolution.csv", "--force")
    assert not (tmp_path / "case2_resolution.npz").exists()


def test_run_out_writes_npz_csv_and_figures_named_by_integrator(capsys, tmp_path):
    rc, o, e = call(capsys, *FAST_RUN, "--out", str(tmp_path), "--json")
    assert rc == 0, e
    first = snapshot(tmp_path)
    stem = "case1_fixed_euler"
    assert set(first) == {f"{stem}.npz", f"{stem}.csv", f"{stem}_path.png",
                          f"{stem}_error.png", f"{stem}_force.png", f"{stem}_theta.png",
                          f"{stem}_resolution.png"}
    assert sorted(json.loads(o)["files"]) == sorted(str(tmp_path / n) for n in first)
    # the time series as CSV too, the same numbers as the NPZ
    npz = np.load(tmp_path / f"{stem}.npz")
    with (tmp_path / f"{stem}.csv").open() as fh:
        units, header = fh.readline(), fh.readline().strip().split(",")
    table = np.loadtxt(tmp_path / f"{stem}.csv", delimiter=",", skiprows=2)
    assert units.startswith("# units: s,") and header[:6] == ["t", "x_d", "y_d", "x", "y",
                                                              "error"]
    col = {c: table[:, i] for i, c in enumerate(header)}
    np.testing.assert_array_equal(col["t"], npz["t"])
    np.testing.assert_array_equal(col["error"], npz["error"])
    np.testing.assert_array_equal(np.column_stack([col["s1"], col["s2"], col["s3"]]), npz["q"])
    np.testing.assert_array_equal(col["F3"][:-1], npz["F"][:, 2])
    np.testing.assert_array_equal(col["Fd1"][:-1], npz["fd"][:, 0])
    assert np.isnan(col["F1"][-1])  # no step after the last sample

    # a second integrator into the same directory: new files, the first ones untouched
    rc, o, e = call(capsys, *FAST_RUN, "--integrator", "rk4", "--out", str(tmp_path))
    assert rc == 0, e
    both = snapshot(tmp_path)
    assert len(both) == 14 and all(both[k] == v for k, v in first.items())
    assert "case1_fixed_rk4_path.png" in both

    # the same run again: refused, nothing changed; with --force replaced
    rc, o, e = call(capsys, *FAST_RUN, "--out", str(tmp_path))
    assert_user_error(rc, o, e, f"{stem}.npz", "pass --force")
    assert snapshot(tmp_path) == both
    rc, o, e = call(capsys, *FAST_RUN, "--seed", "7", "--out", str(tmp_path), "--force")
    assert rc == 0, e
    assert digest(tmp_path / f"{stem}.npz") != first[f"{stem}.npz"]  # another disturbance


def test_run_refused_figure_moves_nothing_in(capsys, tmp_path):
    """A file of a figure's name (known only when the figures are made) is caught before any
    output is moved in: all or nothing, and no staging directory is left."""
    mine = tmp_path / "case1_fixed_euler_force.png"
    mine.write_bytes(b"not a figure of vgt-sym")
    rc, o, e = call(capsys, *FAST_RUN, "--out", str(tmp_path))
    assert_user_error(rc, o, e, str(mine), "pass --force")
    assert [p.name for p in tmp_path.iterdir()] == [mine.name]
    assert mine.read_bytes() == b"not a figure of vgt-sym"


def test_out_directory_made_by_a_failed_run_is_removed(capsys, tmp_path, monkeypatch):
    out = tmp_path / "new" / "dir"
    rc, o, e = call(capsys, "run", "case1", "--dt", "0.007", "--out", str(out))
    assert_user_error(rc, o, e, "dt = 0.007")
    assert not (tmp_path / "new").exists()
    from vgt_sym import figures

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(figures, "plot_case", full_disk)  # fails while writing into --out
    rc, o, e = call(capsys, *FAST_RUN, "--out", str(out))
    assert_user_error(rc, o, e, "No space left on device")
    assert not (tmp_path / "new").exists()


def test_stale_staging_directory_of_a_killed_run_is_removed(capsys, tmp_path):
    stale = tmp_path / f"{STAGING_PREFIX}999999999-abc"  # a pid that does not exist
    stale.mkdir()
    (stale / "half.npz").write_bytes(b"x")
    users = tmp_path / f"{STAGING_PREFIX}mine"  # not of the form vgt-sym makes: kept
    users.mkdir()
    rc, o, e = call(capsys, *FAST_RUN, "--out", str(tmp_path), "--quiet")
    assert rc == 0 and o == "" and e == ""
    assert not stale.exists() and users.is_dir()
    assert not any(p.name.startswith(f"{STAGING_PREFIX}9") for p in tmp_path.iterdir())


def test_workspace_and_report_refuse_existing_outputs_before_working(capsys, tmp_path):
    fig = tmp_path / "workspace.png"
    fig.write_bytes(b"mine")
    rc, o, e = call(capsys, "workspace", "--out", str(tmp_path))
    assert_user_error(rc, o, e, str(fig), "pass --force")
    rep = tmp_path / "report.md"
    rep.write_text("my notes")
    rc, o, e = call(capsys, "report", "--out", str(tmp_path), "--json")
    doc = assert_user_error(rc, o, e, str(rep), "pass --force", json_out=True)
    assert doc["kind"] == "OutputExistsError"
    assert fig.read_bytes() == b"mine" and rep.read_text() == "my notes"


def fake_sections(monkeypatch):
    """Two quick sections in place of the report's minute of studies (the plumbing is tested)."""
    def section_a(model, out_dir, progress):
        progress("a run", 0, 10)
        progress("a run", 10, 10)
        (out_dir / "a.png").write_bytes(b"png")
        return "## A\n\n![a](a.png)\n"

    def section_b(model, out_dir, progress):
        return "## B\n"

    monkeypatch.setattr(report_lib, "SECTIONS", [section_a, section_b])


def test_report_cli_writes_into_out_with_progress_and_json(capsys, tmp_path, monkeypatch):
    fake_sections(monkeypatch)
    out = tmp_path / "rep"
    rc, o, e = call(capsys, "report", "--out", str(out), "--json")
    assert rc == 0, e
    info = json.loads(o)
    assert info["report"] == str(out / "report.md")
    assert sorted(info["files"]) == [str(out / "a.png"), str(out / "report.md")]
    assert "## A" in (out / "report.md").read_text()
    # progress on stderr (not a terminal here: one line per step), nothing of it on stdout
    assert "report: section_a ..." not in e and "report: a ..." in e and "report: a run ..." in e
    rc, o, e = call(capsys, "report", "--out", str(out), "--quiet")
    assert_user_error(rc, o, e, "report.md", "--force")
    rc, o, e = call(capsys, "report", "--out", str(out), "--quiet", "--force")
    assert rc == 0 and o == "" and e == ""


def test_write_report_reports_through_the_callback_and_prints_nothing(capsys, tmp_path,
                                                                      monkeypatch, model):
    fake_sections(monkeypatch)
    seen = []
    path = report_lib.write_report(model, tmp_path, progress=lambda *a: seen.append(a))
    assert path == tmp_path / "report.md" and (tmp_path / "a.png").is_file()
    assert seen == [("a", 0, 1), ("a run", 0, 10), ("a run", 10, 10), ("a", 1, 1),
                    ("b", 0, 1), ("b", 1, 1)]
    assert capsys.readouterr() == ("", "")


# --- row 33: one rule for seeds ------------------------------------------------------------------

@pytest.mark.parametrize("seed", ["-1", str(2**63), "1.5", "x", "1e3"])
def test_bad_seed_is_one_line_naming_seed(capsys, seed):
    rc, o, e = call(capsys, *FAST_RUN, "--seed", seed)
    assert_user_error(rc, o, e, "--seed", "[0, 2**63 - 1]")


def test_largest_seed_runs_and_is_the_library_rule(capsys, model):
    big = validate.SEED_MAX
    rc, o, e = call(capsys, *FAST_GA, "--seed", str(big), "--json", "--quiet")
    assert rc == 0, e
    assert json.loads(o)["seed"] == big
    assert disturbance(3, big).shape == (3, 3)  # NumPy's generator takes the same range
    assert validate.as_seed(big) == big
    for bad in (-1, 2**63, 1.5, True):
        with pytest.raises(vgt_sym.InvalidInputError, match=r"\[0, 2\*\*63 - 1\]"):
            validate.as_seed(bad)


# --- row 34: bad paths and damaged inputs are one line, exit 2 -----------------------------------

def test_out_naming_a_file_is_refused(capsys, tmp_path):
    f = tmp_path / "existing"
    f.write_text("keep me")
    for argv in (FAST_RUN, ("workspace",), ("resolve", "case1"), ("report",)):
        rc, o, e = call(capsys, *argv, "--out", str(f))
        assert_user_error(rc, o, e, str(f), "not a directory")
    assert f.read_text() == "keep me"
    rc, o, e = call(capsys, "resolve", "case1", "--out", str(tmp_path / "q.csv"))
    assert_user_error(rc, o, e, "q.csv", "names a directory")
    assert not (tmp_path / "q.csv").exists()


def test_out_directory_with_a_file_suffix_is_a_directory(capsys, tmp_path):
    d = tmp_path / "DIR.csv"
    d.mkdir()
    rc, o, e = call(capsys, "resolve", "case1", "--dt", "0.01", "--out", str(d), "--quiet")
    assert rc == 0 and (d / "case1_resolution.csv").is_file()


def damaged(tmp_path: Path, how: str) -> Path:
    d = tmp_path / f"gen_{how}"
    shutil.copytree(ROOT / "generated", d)
    if how == "truncated_manifest":
        text = (d / "manifest.json").read_text()
        (d / "manifest.json").write_text(text[: len(text) // 2])
    elif how == "manifest_not_json":
        (d / "manifest.json").write_text("{")
    elif how == "no_manifest":
        (d / "manifest.json").unlink()
    return d


@pytest.mark.parametrize("how", ["truncated_manifest", "manifest_not_json", "no_manifest"])
def test_damaged_generated_directory_is_one_line(how, tmp_path):
    d = damaged(tmp_path, how)
    r = run_module("--generated", str(d), "info")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and str(d) in r.stderr
    r = run_module("info", "--generated", str(d), "--json")  # also after the subcommand
    assert r.returncode == 2 and json.loads(r.stdout)["kind"] == "GeneratedCodeError"


def test_generated_is_accepted_before_and_after_the_subcommand(capsys, tmp_path):
    d = tmp_path / "gen"
    shutil.copytree(ROOT / "generated", d)
    for argv in (("--generated", str(d), "info", "--json"), ("info", "--generated", str(d),
                                                             "--json")):
        # A copy without its geometry and codegen sources beside it loads, with the warning
        # that its staleness cannot be checked.
        with pytest.warns(RuntimeWarning, match="cannot check whether .* is stale"):
            rc, o, e = call(capsys, *argv)
        assert rc == 0, e
        assert json.loads(o)["generated_dir"] == str(d)


# --- row 35: --json on failure ------------------------------------------------------------------

def test_json_on_user_errors(capsys):
    for argv, kind in ((FAST_RUN + ("--seed", "-1"), "UsageError"),
                       (("run", "case3"), "UsageError"),
                       (("run",), "UsageError"),
                       (FAST_RUN + ("--bogus",), "UsageError"),
                       (("run", "case1", "--dt", "0.007"), "InvalidInputError")):
        rc, o, e = call(capsys, *argv, "--json")
        doc = assert_user_error(rc, o, e, json_out=True)
        assert doc["kind"] == kind, (argv, doc)


def test_internal_error_exits_1_with_traceback_and_json(capsys, monkeypatch):
    from vgt_sym import model_summary

    def broken(model):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(model_summary, "reference_values", broken)
    rc = cli.main(["info", "--json"])
    o, e = capsys.readouterr()
    assert rc == 1
    assert "Traceback" in e and "ZeroDivisionError: a bug" in e and "internal error" in e
    assert json.loads(o) == {"error": "a bug", "kind": "ZeroDivisionError"}


# --- row 36: no --out, no files ------------------------------------------------------------------

def test_workspace_json_without_out_writes_nothing(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, o, e = call(capsys, "workspace", "--json")
    assert rc == 0, e
    info = json.loads(o)
    assert info["theta_min_deg"] < 0 < info["theta_max_deg"] and "files" not in info
    assert list(tmp_path.iterdir()) == []


def test_no_out_no_files_in_every_subcommand_that_can_skip_them(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for argv in (FAST_RUN, ("resolve", "case1", "--dt", "0.01"), ("info",)):
        rc, o, e = call(capsys, *argv, "--quiet")
        assert rc == 0 and o == "", e
    assert list(tmp_path.iterdir()) == []


# --- bad --dt, argparse errors ------------------------------------------------------------------

@pytest.mark.parametrize("dt", ["0", "-0.001", "nan", "inf", "x", ""])
def test_bad_dt_is_one_line(capsys, dt):
    for argv in (("run", "case1"), ("resolve", "case2")):
        rc, o, e = call(capsys, *argv, "--dt", dt)
        assert_user_error(rc, o, e, "--dt", "seconds > 0")


def test_argparse_errors_exit_2_in_one_line(capsys):
    for argv, words in ((("run", "case3"), ("invalid choice", "case3")),
                        (("run",), ("case",)),
                        (("resolve", "case1", "--format", "xls"), ("--format",)),
                        (("nonsense",), ("nonsense",)),
                        ((), ("COMMAND",))):
        rc, o, e = call(capsys, *argv)
        assert_user_error(rc, o, e, *words, "--help")


def test_python_m_and_tracebacks_never_for_user_errors(tmp_path):
    r = run_module("run", "case1", "--seed", "-1")
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1
    f = tmp_path / "file"
    f.write_text("")
    r = run_module("workspace", "--out", str(f))
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1


# --- issue 9 item 5: --version, help, --json/--quiet everywhere, progress ------------------------

def test_version(capsys):
    rc, o, e = call(capsys, "--version")
    assert rc == 0 and o.strip() == f"vgt-sym {vgt_sym.__version__}"
    assert vgt_sym.__version__ == importlib.metadata.version("vgt_sym")
    r = run_module("--version")
    assert r.returncode == 0 and r.stdout.strip() == o.strip()


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_argument_has_help_without_backticks(capsys):
    parser = cli.build_parser()
    subs = _subparsers(parser)
    assert set(subs) == set(SUBCOMMANDS) == set(COMMAND_NAMES)
    for name, p in [("vgt-sym", parser), *subs.items()]:
        for a in p._actions:
            assert a.help and a.help != argparse.SUPPRESS, (name, a.dest)
        text = p.format_help()
        assert "`" not in text and "``" not in text, name
        assert p.description and "`" not in p.description, name
    for name in SUBCOMMANDS:
        rc, o, e = call(capsys, name, "--help")
        assert rc == 0 and "usage: vgt-sym" in o and "`" not in o


def test_json_quiet_on_every_subcommand_and_out_force_on_writers():
    subs = _subparsers(cli.build_parser())
    for name, p in subs.items():
        opts = {s for a in p._actions for s in a.option_strings}
        assert {"--json", "--quiet", "--generated"} <= opts, name
        assert ({"--out", "--force"} <= opts) == (name in WRITERS), name


def test_quiet_prints_nothing_and_info_json_is_si(capsys, model):
    rc, o, e = call(capsys, "info", "--quiet")
    assert rc == 0 and o == "" and e == ""
    rc, o, e = call(capsys, "info", "--json")
    info = json.loads(o)
    np.testing.assert_array_equal(info["M"], model.mc(info["q"], info["qd"])[0])
    np.testing.assert_array_equal(info["pose"], model.fk(info["q"]))


def test_ga_run_shows_progress_on_stderr_not_stdout(capsys):
    rc, o, e = call(capsys, *FAST_GA, "--json")
    assert rc == 0
    json.loads(o)  # stdout is the JSON document only
    assert "run: case1 ga-causal euler ..." in e
    rc, o, e = call(capsys, *FAST_GA, "--quiet")
    assert rc == 0 and o == "" and e == ""


def test_progress_lines_every_interval_when_not_a_terminal():
    clock = iter([0.0, 0.0, 1.0, 2.0, 6.0, 7.0, 12.5, 13.0, 20.0]).__next__
    stream = io.StringIO()
    rep = progress_mod.Reporter("run", stream=stream, interval=5.0, tty=False, clock=clock)
    rep("report", 0, 1)
    for done in (0, 10, 20, 30, 40, 50, 60):
        rep("ga", done, 100)
    rep("report", 1, 1)  # the enclosing step ends: no second line for it
    rep("next", 0, 1)
    lines = stream.getvalue().splitlines()
    assert lines == ["run: report ...", "run: ga ...", "run: ga: 30/100 (30 %), 6 s",
                     "run: ga: 50/100 (50 %), 12 s", "run: next ..."]


def test_progress_bar_on_a_terminal_and_silence_when_disabled():
    stream = io.StringIO()
    with progress_mod.Reporter("report", stream=stream, tty=True) as rep:
        step = rep.steps("case1 ga-oracle euler")
        for k in range(0, 101, 50):
            step(k, 100)
    text = stream.getvalue()
    assert "report: case1 ga-oracle euler" in text and "100/100" in text and "\r" in text
    quiet = io.StringIO()
    with progress_mod.Reporter("run", enabled=False, stream=quiet, tty=True) as rep:
        rep("x", 1, 2)
    assert quiet.getvalue() == ""
