"""Users' own trajectories and gains (issue 9, item 4): vgt-sym resolve/run --trajectory FILE,
--kp/--kv, trajectories.from_csv, cases.run_trajectory; the spline that fills in missing
velocities and accelerations; hostile CSV files refused in one line, exit 2.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vgt_sym import cases, cli, trajectories, workspace
from vgt_sym.errors import InfeasibleTaskError, InvalidInputError
from vgt_sym.figures import orientation_band
from vgt_sym.trajectory_csv import MAX_BYTES

# A circle of 20 mm radius about (0, 280) mm, once a second, sampled at 1 kHz: inside the
# workspace with every stroke far from its limits.
R, CX, CY, W = 0.02, 0.0, 0.28, 2 * np.pi


def circle(n: int = 1001, dt: float = 1e-3):
    t = np.arange(n) * dt
    p = np.column_stack([CX + R * np.cos(W * t), CY + R * np.sin(W * t)])
    v = np.column_stack([-R * W * np.sin(W * t), R * W * np.cos(W * t)])
    a = -W * W * (p - [CX, CY])
    return t, p, v, a


def write_csv(path: Path, header: str, table: np.ndarray) -> Path:
    with path.open("w") as fh:
        fh.write(header + "\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.17g")
    return path


@pytest.fixture
def circle_csv(tmp_path) -> Path:
    t, p, _, _ = circle()
    return write_csv(tmp_path / "circle.csv", "t,x,y", np.column_stack([t, p]))


def call(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_user_error(rc: int, out: str, err: str, *words: str) -> None:
    """Exit 2, one line on stderr (no traceback) holding every one of ``words``."""
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in err and err.endswith("\n") and err.count("\n") == 1, err
    for w in words:
        assert w in err, (w, err)


# --- the spline -----------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 4, 5, 9, 300])
def test_spline_is_scipys_not_a_knot_spline_on_uneven_times(n):
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(n)
    t = np.cumsum(rng.uniform(0.05, 1.0, n))
    y = rng.normal(size=(n, 2))
    dy, ddy = trajectories.spline_derivatives(t, y)
    ref = CubicSpline(t, y)  # bc_type="not-a-knot" is SciPy's default
    scale1, scale2 = np.abs(ref(t, 1)).max(), max(np.abs(ref(t, 2)).max(), 1.0)
    np.testing.assert_allclose(dy, ref(t, 1), rtol=0, atol=1e-12 * scale1)
    np.testing.assert_allclose(ddy, ref(t, 2), rtol=0, atol=1e-12 * scale2)


def test_spline_reproduces_a_cubic_exactly_and_a_1d_shape():
    """Not-a-knot is exact for cubics (no end condition bends them): a wrong end row fails."""
    t = np.array([0.0, 0.3, 0.5, 1.1, 1.4, 2.0])
    y = 2 * t**3 - t**2 + 0.5 * t - 1
    dy, ddy = trajectories.spline_derivatives(t, y)
    assert dy.shape == ddy.shape == t.shape
    np.testing.assert_allclose(dy, 6 * t**2 - 2 * t + 0.5, atol=1e-12)
    np.testing.assert_allclose(ddy, 12 * t - 2, atol=1e-12)


def test_from_samples_fills_in_what_is_missing_smoothly():
    t, p, v, a = circle()
    only_p = trajectories.from_samples(t, p)
    # derivatives of the curve: O(dt^4) in v, O(dt^2) in a inside, a little more at the ends
    assert np.abs(only_p.v - v).max() < 1e-7 and np.abs(only_p.a - a).max() < 1e-4
    assert np.abs(only_p.v - v)[5:-5].max() < 1e-10
    given_v = trajectories.from_samples(t, p, v)
    np.testing.assert_array_equal(given_v.v, v)  # given columns are kept as they are
    np.testing.assert_array_equal(given_v.a, trajectories.spline_derivatives(t, v)[0])
    both = trajectories.from_samples(t, p, v, a)
    np.testing.assert_array_equal(both.a, a)
    given_a = trajectories.from_samples(t, p, a=a)
    np.testing.assert_array_equal(given_a.v, only_p.v)
    np.testing.assert_array_equal(given_a.a, a)


# --- the Python API ---------------------------------------------------------------------------


def test_from_csv_reads_columns_in_any_order_with_comments_and_blank_lines(tmp_path):
    t, p, v, a = circle(50)
    path = tmp_path / "my path (v2).csv"
    with path.open("w", encoding="utf-8-sig") as fh:  # a byte-order mark, as Excel writes
        fh.write("# my own path\n\n Y , T ,x,ay,ax,vy,vx\n")
        for k in range(len(t)):
            fh.write(",".join(repr(float(c)) for c in (p[k, 1], t[k], p[k, 0], a[k, 1], a[k, 0],
                                                   v[k, 1], v[k, 0])) + "\n")
            if k == 10:
                fh.write("\n# a comment between samples\n")
    traj = trajectories.from_csv(path)
    assert traj.name == "my_path__v2_" and traj.source == str(path) and len(traj) == 50
    for got, want in ((traj.t, t), (traj.p, p), (traj.v, v), (traj.a, a)):
        np.testing.assert_array_equal(got, want)
    assert traj.lines[0] == 4 and traj.lines[11] == 17  # the line of each sample
    assert "sample 11 (line 17 of" in traj.where(11) and "mm" in traj.where(11)


def test_gain_matrix_rules():
    np.testing.assert_array_equal(cases.gain_matrix(5.0, "kp"), 5.0 * np.eye(3))
    nine = np.arange(9.0)
    np.testing.assert_array_equal(cases.gain_matrix(nine, "kp"), nine.reshape(3, 3))
    np.testing.assert_array_equal(cases.gain_matrix(nine.reshape(3, 3), "kp"),
                                  nine.reshape(3, 3))
    for bad in (-1.0, [1.0, 2.0], np.ones((9, 1)), np.nan, "10", True):
        with pytest.raises(InvalidInputError):
            cases.gain_matrix(bad, "kp")


def test_run_trajectory_api_forms_agree_and_refuse_what_does_not_apply(model, circle_csv):
    task = trajectories.from_csv(circle_csv)
    a = cases.run_trajectory(model, task, kp=2e4, kv=600)
    b = cases.run_case(model, task, kp=2e4 * np.eye(3), kv=[600, 0, 0, 0, 600, 0, 0, 0, 600])
    np.testing.assert_array_equal(a.sim.q, b.sim.q)
    np.testing.assert_array_equal(a.sim.Kp[0], 2e4 * np.eye(3))
    default = cases.run_trajectory(model, task, resolved=a.resolution)
    np.testing.assert_array_equal(default.sim.Kp[0], cases.DEFAULT_GAINS[0])
    np.testing.assert_array_equal(default.sim.Kv[0], cases.DEFAULT_GAINS[1])
    assert not np.array_equal(default.sim.q, a.sim.q)  # the gains do act
    assert a.case == "circle" and a.theta_error.shape == (len(task),)
    with pytest.raises(InvalidInputError, match="fixed"):
        cases.run_trajectory(model, task, "ga-causal", kp=1e3)
    with pytest.raises(InvalidInputError, match="own times"):
        cases.run_case(model, task, dt=1e-3)
    uneven = trajectories.from_samples(task.t ** 1.01, task.p)
    with pytest.raises(InvalidInputError, match="uniformly spaced"):
        cases.run_trajectory(model, uneven)


def test_case_runs_accept_gains(model):
    kp, kv = cases.FIXED_GAINS["case1"]
    resolved = cases.resolve_case(model, "case1", 0.002)
    base = cases.run_case(model, "case1", dt=0.002, resolved=resolved)
    same = cases.run_case(model, "case1", dt=0.002, resolved=resolved, kp=kp, kv=kv)
    other = cases.run_case(model, "case1", dt=0.002, resolved=resolved, kp=5e3)
    np.testing.assert_array_equal(base.sim.q, same.sim.q)
    assert not np.array_equal(base.sim.q, other.sim.q)


def test_resolved_theta_lies_in_the_band_the_resolution_figure_draws(model, circle_csv):
    task = trajectories.from_csv(circle_csv)
    res = cases.resolve_trajectory(model, task)
    lo, hi = orientation_band(model, res.p[::50])
    step = (workspace.orientation_range(model).theta_max
            - workspace.orientation_range(model).theta_min) / 720
    th = res.theta[::50]
    assert np.all((lo - step <= th) & (th <= hi + step)) and np.all(hi - lo > 0.1)


# --- through the command line -------------------------------------------------------------------


def test_circle_through_both_commands_equals_the_python_api(capsys, tmp_path, model,
                                                            circle_csv):
    out = tmp_path / "out"
    rc, o, e = call(capsys, "resolve", "--trajectory", str(circle_csv), "--out", str(out),
                    "--format", "npz", "--json")
    assert rc == 0, e
    info = json.loads(o)
    assert info["trajectory"] == str(circle_csv) and info["n_points"] == 1001
    task = trajectories.from_csv(circle_csv)
    res = cases.resolve_trajectory(model, task)
    saved = np.load(out / "circle_resolution.npz")
    np.testing.assert_array_equal(saved["theta"], res.theta)
    np.testing.assert_array_equal(np.column_stack([saved["s1"], saved["s2"], saved["s3"]]),
                                  res.q)

    # run through the real entry point (a fresh interpreter), figures named by the integrator
    r = subprocess.run([sys.executable, "-m", "vgt_sym.cli", "run", "--trajectory",
                        str(circle_csv), "--integrator", "semi_implicit", "--kp", "20000",
                        "--kv", "600,0,0,0,600,0,0,0,600", "--seed", "3", "--out", str(out),
                        "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    stem = "circle_fixed_semi_implicit"
    assert sorted(Path(f).name for f in info["files"]) == sorted(
        [f"{stem}.csv", f"{stem}.npz"] + [f"{stem}_{k}.png" for k in
                                          ("path", "error", "force", "theta", "resolution")])
    api = cases.run_trajectory(model, task, "fixed", "semi_implicit", 3, kp=2e4, kv=600)
    npz = np.load(out / f"{stem}.npz")
    for key, want in (("q", api.sim.q), ("qd", api.sim.qd), ("F", api.sim.F),
                      ("error", api.error), ("p_desired", task.p)):
        np.testing.assert_array_equal(npz[key], want)
    assert info["max_error_mm"] == api.metrics["max_error_mm"]
    assert info["Kp"] == (2e4 * np.eye(3)).tolist() and info["n_samples"] == 1001


def test_case2_samples_as_a_csv_resolve_and_run_as_case2(capsys, tmp_path):
    """A CSV holding case 2's samples and its analytic v and a gives case 2's resolution bit
    for bit, and with case 2's gains its run."""
    traj = trajectories.case2(0.002)
    path = write_csv(tmp_path / "eight.csv", "t,x,y,vx,vy,ax,ay",
                     np.column_stack([traj.t, traj.p, traj.v, traj.a]))
    a, b = tmp_path / "a", tmp_path / "b"
    assert call(capsys, "resolve", "case2", "--dt", "0.002", "--out", str(a), "--format",
                "npz")[0] == 0
    assert call(capsys, "resolve", "--trajectory", str(path), "--out", str(b), "--format",
                "npz")[0] == 0
    ra, rb = np.load(a / "case2_resolution.npz"), np.load(b / "eight_resolution.npz")
    assert set(ra.files) == set(rb.files) and len(ra.files) >= 13
    for key in ra.files:
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)

    rc1, o1, e1 = call(capsys, "run", "case2", "--dt", "0.002", "--out", str(a))
    rc2, o2, e2 = call(capsys, "run", "--trajectory", str(path), "--kp", "1000", "--kv", "900",
                       "--out", str(b))
    assert rc1 == rc2 == 0, (e1, e2)
    na, nb = np.load(a / "case2_fixed_euler.npz"), np.load(b / "eight_fixed_euler.npz")
    for key in na.files:
        np.testing.assert_array_equal(na[key], nb[key], err_msg=key)


def test_case_or_trajectory_exactly_one_and_options_that_do_not_apply(capsys, circle_csv):
    f = str(circle_csv)
    for argv, words in (
            (("run", "case1", "--trajectory", f), ("exactly one", "both")),
            (("resolve",), ("case", "--trajectory", "neither", "--help")),
            (("run", "--trajectory", f, "--dt", "0.002"), ("--dt", "own times")),
            (("run", "--trajectory", f, "--controller", "ga-causal", "--kp", "100"),
             ("--kp", "--controller fixed")),
            (("run", "--trajectory", f, "--kp", "1,2"), ("--kp", "nine", "not 2")),
            (("run", "--trajectory", f, "--kp", "x"), ("--kp", "not a number")),
            (("run", "--trajectory", f, "--kv", "nan"), ("--kv", "finite")),
            (("run", "--trajectory", f, "--kp", "-5"), ("--kp", ">= 0"))):
        rc, o, e = call(capsys, *argv)
        assert_user_error(rc, o, e, *words)


# --- hostile files ------------------------------------------------------------------------------

GOOD = "t,x,y\n0,0.02,0.28\n0.001,0.02,0.2801\n0.002,0.02,0.2802\n"
HOSTILE = {
    "missing column": ("t,x\n0,0.02\n0.001,0.02\n", ("missing column y", "t,x,y")),
    "unknown column": ("time,x,y\n0,0.02,0.28\n1,0.02,0.28\n", ("unknown column 'time'",)),
    "duplicate column": ("t,x,y,x\n0,0,0.28,0\n1,0,0.28,0\n", ("'x' appears twice",)),
    "half a pair": ("t,x,y,vx\n0,0,0.28,0\n1,0,0.28,0\n", ("'vx' without 'vy'",)),
    "no header": ("0,0.02,0.28\n0.001,0.02,0.28\n", ("line 1", "not column names")),
    "text": (GOOD + "0.003,abc,0.28\n", ("line 5", "column x", "'abc' is not a number")),
    "empty field": (GOOD + "0.003,,0.28\n", ("line 5", "column x", "empty")),
    "NaN": (GOOD + "0.003,0.02,nan\n", ("line 5", "column y", "not a finite number")),
    "inf": (GOOD + "0.003,-inf,0.28\n", ("column x", "not a finite number")),
    "overflow": (GOOD + "0.003,1e999,0.28\n", ("column x", "range of float64")),
    "formula": (GOOD + '0.003,"=SUM(A1:A3)",0.28\n', ("line 5", "spreadsheet formula",
                                                      "not evaluated")),
    "at-formula": (GOOD + "0.003,@A1,0.28\n", ("spreadsheet formula",)),
    "ragged": (GOOD + "0.003,0.02\n", ("line 5", "2 fields", "header has 3")),
    "decreasing t": ("t,x,y\n0,0.02,0.28\n0.002,0.02,0.28\n0.001,0.02,0.28\n",
                     ("line 4", "does not come after", "line 3", "strictly")),
    "repeated t": ("t,x,y\n0,0.02,0.28\n0,0.02,0.28\n", ("line 3", "does not come after")),
    "one sample": ("t,x,y\n0,0.02,0.28\n", ("1 sample", "at least 2")),
    "empty": ("", ("is empty",)),
    "only a header": ("t,x,y\n", ("0 samples",)),
    "millimetres": ("t,x,y\n0,20,280\n0.001,20,280.1\n", ("sample 0 (line 2", "outside the "
                                                          "reachable workspace",
                                                          "look like millimetres")),
    "binary": ("t,x,y\n0,0\x00,0\n", ("NUL",)),
}


@pytest.mark.parametrize("command", ["resolve", "run"])
@pytest.mark.parametrize("kind", sorted(HOSTILE))
def test_hostile_csv_is_one_line_exit_2(capsys, tmp_path, command, kind):
    text, words = HOSTILE[kind]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    out = tmp_path / "out"
    rc, o, e = call(capsys, command, "--trajectory", str(path), "--out", str(out))
    assert_user_error(rc, o, e, str(path), *words)
    assert not out.exists()  # refused before anything is written
    with pytest.raises(InvalidInputError) if kind != "millimetres" else \
            pytest.raises(InfeasibleTaskError):
        if kind == "millimetres":
            import vgt_sym

            cases.resolve_trajectory(vgt_sym.load(), trajectories.from_csv(path))
        else:
            trajectories.from_csv(path)


def test_not_utf8_huge_missing_and_directory_are_refused(capsys, tmp_path):
    latin = tmp_path / "latin.csv"
    latin.write_bytes(b"t,x,y\n0,0.02,0.28\n# caf\xe9\n")
    huge = tmp_path / "huge.csv"
    with huge.open("wb") as fh:  # sparse: nothing is written to the disk
        fh.truncate(MAX_BYTES + 1)
    for path, words in ((latin, ("line 3", "not UTF-8")),
                        (huge, ("bytes, more than the limit",)),
                        (tmp_path / "missing.csv", ("no such file",)),
                        (tmp_path, ("is a directory",))):
        rc, o, e = call(capsys, "resolve", "--trajectory", str(path))
        assert_user_error(rc, o, e, *words)


def test_path_leaving_the_workspace_names_the_first_sample_outside(capsys, tmp_path, model):
    t = np.arange(301) * 1e-3
    p = np.column_stack([np.linspace(0.0, 0.3, len(t)), np.full(len(t), 0.28)])
    path = write_csv(tmp_path / "away.csv", "t,x,y", np.column_stack([t, p]))
    k = int(np.flatnonzero(~workspace.contains(model, p))[0])
    assert 0 < k < len(t) - 1
    for command in ("resolve", "run"):
        rc, o, e = call(capsys, command, "--trajectory", str(path), "--json")
        assert rc == 2
        err = e.strip()
        assert f"sample {k} (line {k + 2} of {path})" in err, err
        assert f"t = {t[k]:.6g} s" in err and f"({p[k, 0] * 1e3:.6g}, 280) mm" in err
        assert "outside the reachable workspace" in err and "beyond its boundary R" in err
        assert f"{len(t) - k} of {len(t)} samples are outside" in err
        assert json.loads(o)["kind"] == "InfeasibleTaskError"


def test_resolution_infeasibility_is_named_as_a_sample_of_the_file(model, tmp_path,
                                                                   monkeypatch):
    """Where the workspace test does not decide (e.g. a geometry without the R1-R6 boundary),
    the resolution's own infeasibility error names the sample and its line too."""
    t = np.arange(5) * 1e-3
    p = np.column_stack([np.full(5, 0.0), [0.28, 0.28, 0.6, 0.6, 0.6]])
    path = write_csv(tmp_path / "jump.csv", "t,x,y", np.column_stack([t, p]))
    monkeypatch.setattr(cases, "check_workspace", lambda model, task, data=None: None)
    with pytest.raises(InfeasibleTaskError) as info:
        cases.resolve_trajectory(model, trajectories.from_csv(path))
    text = str(info.value)
    assert f"sample 2 (line 4 of {path}) at t = 0.002 s, (x, y) = (0, 600) mm" in text
    assert "task point" not in text and "3 infeasible points" in text


def test_run_refuses_uneven_times_that_resolve_accepts(capsys, tmp_path):
    t = np.array([0.0, 0.001, 0.002, 0.0035, 0.0045])
    p = np.column_stack([np.full(5, 0.02), 0.28 + 0.01 * t])
    path = write_csv(tmp_path / "uneven.csv", "t,x,y", np.column_stack([t, p]))
    rc, o, e = call(capsys, "run", "--trajectory", str(path))
    assert_user_error(rc, o, e, "sample 3 (line 5", "uniformly spaced", "resample")
    rc, o, e = call(capsys, "resolve", "--trajectory", str(path))
    assert rc == 0 and "resolve uneven: 5 points" in o
