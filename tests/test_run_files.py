"""A run's saved files: every metric recomputable from them alone, bitwise; hostile files
refused naming the fault."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vgt_sym import cli, run_files
from vgt_sym.cases import run_case
from vgt_sym.errors import InvalidInputError

KEYS = ("max_error_mm", "rms_error_mm", "max_force_N", "rms_force_N", "max_theta_error_deg")


@pytest.fixture(scope="module")
def run(model):
    return run_case(model, "case1", "fixed", "semi_implicit", seed=3, dt=0.002)


@pytest.mark.parametrize("fmt", ["csv", "npz"])
def test_metrics_from_the_file_equal_the_runs_bitwise(run, tmp_path, fmt):
    path = tmp_path / f"r.{fmt}"
    (run_files.save_csv if fmt == "csv" else run_files.save_npz)(run, path)
    got = run_files.metrics_of(run_files.load_run(path))
    assert {k: got[k] for k in KEYS} == {k: run.metrics[k] for k in KEYS}


def test_saved_drift_is_the_orientation_of_the_saved_strokes(model, run, tmp_path):
    arrays = run_files.load_run(run_files.save_npz(run, tmp_path / "r.npz"))
    with np.load(tmp_path / "r.npz") as z:
        q = z["q"]
    theta = model.fk(q)[:, 2]
    np.testing.assert_allclose(arrays["theta_d"] + arrays["theta_error"], theta, atol=1e-15)


def test_metrics_cli_prints_what_run_printed(capsys, tmp_path):
    argv = ["run", "case2", "--dt", "0.002", "--controller", "lqr", "--seed", "5", "--json",
            "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    ran = json.loads(capsys.readouterr().out)
    for suffix in ("csv", "npz"):
        path = tmp_path / f"case2_lqr_euler.{suffix}"
        assert cli.main(["metrics", str(path), "--json"]) == 0
        got = json.loads(capsys.readouterr().out)
        assert {k: got[k] for k in KEYS} == {k: ran[k] for k in KEYS}


def _csv_lines(run, tmp_path):
    return run_files.save_csv(run, tmp_path / "ok.csv").read_text().splitlines()


@pytest.mark.parametrize("damage, words", [
    (lambda lines: lines[:1] + [lines[1].replace("theta_error", "dtheta")] + lines[2:],
     "no column 'theta_error'"),
    (lambda lines: lines[:5] + ["1,2,abc"] + lines[6:], "not a number"),
    (lambda lines: lines[:5] + [lines[5].replace(lines[5].split(",")[3], "nan", 1)]
     + lines[6:], "not finite"),
    (lambda lines: lines[:2], "at least 2 samples"),
    (lambda lines: [], "empty"),
])
def test_damaged_csv_is_refused_naming_the_fault(run, tmp_path, damage, words):
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(damage(_csv_lines(run, tmp_path))) + "\n")
    with pytest.raises(InvalidInputError, match=words):
        run_files.load_run(bad)


def test_hostile_npz_is_refused_unrun(tmp_path):
    evil = tmp_path / "evil.npz"
    np.savez(evil, t=np.array([object()], dtype=object))  # loading it would unpickle
    with pytest.raises(InvalidInputError, match="evil.npz"):
        run_files.load_run(evil)
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(InvalidInputError, match="not a readable NPZ"):
        run_files.load_run(tmp_path / "junk.npz")
    (tmp_path / "r.txt").write_text("t\n")
    with pytest.raises(InvalidInputError, match="ends in .csv or .npz"):
        run_files.load_run(tmp_path / "r.txt")
    with pytest.raises(InvalidInputError, match="not a file"):
        run_files.load_run(tmp_path)


def test_oversized_file_is_refused_unread(run, tmp_path, monkeypatch):
    path = run_files.save_csv(run, tmp_path / "big.csv")
    monkeypatch.setattr(run_files, "MAX_BYTES", 100)
    with pytest.raises(InvalidInputError, match="more than the 100"):
        run_files.load_run(path)


def test_metrics_cli_refuses_a_bad_file_with_exit_2(capsys, tmp_path):
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    assert cli.main(["metrics", str(tmp_path / "x.csv")]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "no column 't'" in err
