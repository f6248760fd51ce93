"""vgt-sym sweep (issue 10 section 2): the spec, failed rows, the results directory, resume after
SIGINT and SIGKILL of the client, a killed worker on an external cluster, refusals, and rows
equal to the single commands' --json bit for bit."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.test_cli import assert_user_error, call
from vgt_sym import workspace
from vgt_sym.cases import run_case
from vgt_sym.cli.sweep import SweepProgress
from vgt_sym.errors import InvalidInputError, OutputExistsError
from vgt_sym.sweep import engine, spec, store, tasks

FAST = 'dt = 0.002\ncontroller = "fixed"\n'  # case 1 at 2 ms: a fixed-gain run of 3001 samples
SPEC_RUN = f"""[sweep]
study = "run"
[axes]
case = "case1"
{FAST}seed = {{ range = [0, N] }}
"""
# Tasks of about 80 ms on an idle machine (case 1 at 1 ms, fixed gains): 64 of them on two
# workers outlast the first part (written 1 s after the first row), so a kill lands mid-sweep.
SPEC_SLOWER = SPEC_RUN.replace("dt = 0.002", "dt = 0.001")


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def rows(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out).sort_values("task", ignore_index=True)


def sweep_cmd(spec_path: Path, out: Path, *more: str) -> list[str]:
    return [sys.executable, "-m", "vgt_sym.cli", "sweep", str(spec_path), "--out", str(out),
            "--quiet", *more]


def parts(out: Path) -> dict[str, tuple[int, int]]:
    """The part files of ``out`` with (inode, mtime_ns): unchanged files keep both."""
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in out.glob("part-*.parquet")}


def wait_for(cond, timeout: float = 60.0, what: str = "") -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, stack = set(), [pid]
    while stack:
        for c in children.get(stack.pop(), []):
            out.add(c)
            stack.append(c)
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# --- the spec ------------------------------------------------------------------------------------

def test_spec_product_points_and_hash():
    data = {"sweep": {"study": "run"},
            "axes": {"case": ["case1", "case2"], "controller": "fixed",
                     "seed": {"range": [0, 3]}, "b": {"linspace": [0.13, 0.15, 3]}}}
    s = spec.parse(data)
    assert s.n_tasks == 2 * 1 * 3 * 3
    pts = list(s.points())
    assert len(pts) == s.n_tasks and all(s.point(i) == p for i, p in enumerate(pts))
    assert len({json.dumps(p, sort_keys=True) for p in pts}) == s.n_tasks
    assert pts[0] == {"case": "case1", "controller": "fixed", "seed": 0, "b": 0.13}
    assert pts[-1]["b"] == 0.15 and pts[1]["b"] == pytest.approx(0.14)
    assert s.design_axes() == ("b",)
    # the hash: of the axes and values, not of the description; their order matters
    same = spec.parse({**data, "sweep": {"study": "run", "description": "x"}})
    assert same.sha256 == s.sha256
    flipped = dict(data, axes=dict(data["axes"], case=["case2", "case1"]))
    assert spec.parse(flipped).sha256 != s.sha256


def test_axis_table_is_every_keyword_of_run_case_and_every_design_parameter():
    import inspect

    from vgt_sym.param_rules import PARAM_NAMES
    from vgt_sym.redundancy import resolve

    table = spec.axis_table("run")
    kw = [n for n in inspect.signature(run_case).parameters if n not in spec.NOT_AXES]
    assert [n for n, a in table.items() if a.kind == "setting"] == kw
    assert {n for n, a in table.items() if a.kind == "design"} == set(PARAM_NAMES)
    res = spec.axis_table("resolve")
    assert {"case", "dt"} | (set(inspect.signature(resolve).parameters) - spec.NOT_AXES) == \
        {n for n, a in res.items() if a.kind == "setting"}
    assert {n for n, a in spec.axis_table("workspace").items() if a.kind == "setting"} == set()


@pytest.mark.parametrize("data, words", [
    ({"sweep": {"study": "runs"}}, ["sweep.study", "'run', 'resolve', 'workspace'"]),
    ({"sweep": {"study": "run", "studdy": 1}, "axes": {"case": "case1"}}, ["sweep.studdy"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1"}, "extra": {}}, ["'extra'"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "colour": [1]}},
     ["axes.colour", "controller", "m8"]),
    ({"sweep": {"study": "run"}, "axes": {"controller": "fixed"}}, ["needs the axis 'case'"]),
    ({"sweep": {"study": "run"}, "axes": {"case": ["case1", "case3"]}}, ["axes.case[1]", "case3"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "controller": "gaa"}}, ["ga-causal"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "seed": -1}}, ["axes.seed"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "seed": {"range": [0, 1.5]}}},
     ["range"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "seed": {"range": [0, 10**6]}}},
     ["10000"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "b": ["x"]}}, ["axes.b", "number"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "kp": [[1, 2]]}}, ["axes.kp", "nine"]),
    ({"sweep": {"study": "run"}, "axes": {"case": "case1", "dt": [0.001, "x"]}}, ["axes.dt"]),
    ({"sweep": {"study": "run"}, "axes": {"case": ["case1", "case1"]}}, ["twice"]),
    ({"sweep": {"study": "run"}, "axes": {"case": []}}, ["empty"]),
    ({"sweep": {"study": "workspace"},
      "axes": {"b": {"range": [0, 1000]}, "d": {"range": [0, 1000]}}}, ["200000"]),
    ({"sweep": {"study": "workspace"}, "axes": {"b": {"linspace": [0.1, 0.2, 0]}}},
     ["linspace"]),
])
def test_spec_refusals_name_the_field_and_what_is_allowed(data, words):
    with pytest.raises(InvalidInputError) as exc:
        spec.parse(data, "s.toml")
    text = str(exc.value)
    assert text.startswith("s.toml: ")
    for w in words:
        assert w in text, (w, text)


def test_spec_file_refusals(tmp_path):
    for content, word in ((b"\xff\xfe", "UTF-8"), (b"[sweep\n", "TOML"),
                          (b"x" * (spec.MAX_SPEC_BYTES + 1), "bytes")):
        p = tmp_path / "bad.toml"
        p.write_bytes(content)
        with pytest.raises(InvalidInputError, match=word):
            spec.load(p)
    with pytest.raises(InvalidInputError, match="no such"):
        spec.load(tmp_path / "missing.toml")


# --- a task is a row, a failure is a row ---------------------------------------------------------

def test_failed_design_is_a_row_with_its_error(model):
    row = tasks.evaluate(model, "workspace", {"b": 0.5})  # 2b > s2 + s3: never closes
    assert row["status"] == "failed" and row["error_kind"] == "InvalidInputError"
    assert "assembled" in row["error"] and "b = 0.5" in row["error"]
    assert "\n" not in row["error"]
    assert all(row[n] is None for n, _ in tasks.METRICS["workspace"])
    bad_case = tasks.evaluate(model, "run", {"case": "case1", "controller": "fixed",
                                             "kp": -1.0})
    assert bad_case["status"] == "failed" and "kp" in bad_case["error"]


# --- the engine on a LocalCluster: design axes, failures, the heat map ----------------------------

def test_workspace_design_sweep_on_a_local_cluster(model, tmp_path):
    text = ('[sweep]\nstudy = "workspace"\n[axes]\nb = [0.13, 0.15, 0.5]\n'
            'd = [0.12, 0.13]\n')
    sp = spec.load(write(tmp_path, text))
    out = tmp_path / "out"
    info = engine.run_sweep(sp, out, model=model, workers=2)
    assert (info["n_tasks"], info["computed"], info["failed"]) == (6, 6, 2)
    f = rows(out)
    assert list(f["task"]) == list(range(6)) and f["b"].dtype == np.float64
    failed = f[f["status"] == "failed"]
    assert set(failed["b"]) == {0.5} and failed["error"].str.contains("b = 0.5").all()
    for r in f[f["status"] == "ok"].itertuples():
        ref = workspace.summary(model.with_params(b=r.b, d=r.d))
        for n, _ in tasks.METRICS["workspace"]:
            if n not in tasks.TIMINGS:
                assert getattr(r, n) == ref[n], (r.b, r.d, n)  # bitwise
    assert f["manifest_sha256"].eq(tasks.manifest_sha256(model)).all()
    assert f["spec_sha256"].eq(sp.sha256).all() and f["vgt_sym_version"].notna().all()
    fig = Path(info["figure"])
    assert fig == out / "_figures" / "summary.png" and fig.read_bytes()[:4] == b"\x89PNG"
    # resume of a finished sweep computes nothing and finds the failures
    again = engine.run_sweep(sp, out, model=model, workers=1)
    assert (again["done_before"], again["computed"], again["failed"]) == (6, 0, 2)


# --- a row equals the single command's --json, bit for bit ----------------------------------------

def test_rows_equal_the_single_commands_json_bitwise(capsys, model, tmp_path):
    text = ('[sweep]\nstudy = "run"\n[axes]\ncase = ["case1", "case2"]\n'
            'controller = ["fixed", "lqr"]\nintegrator = ["euler", "semi_implicit"]\n'
            'dt = 0.002\nseed = [0, 7]\n')
    out = tmp_path / "run"
    rc, o, e = call(capsys, "sweep", str(write(tmp_path, text)), "--out", str(out),
                    "--workers", "2", "--json")
    assert rc == 0, e
    assert json.loads(o)["computed"] == 16
    f = rows(out)
    assert len(f) == 16 and (f["status"] == "ok").all()
    for r in f.iloc[[0, 5, 10, 15]].itertuples():
        rc, o, e = call(capsys, "run", r.case, "--controller", r.controller, "--integrator",
                        r.integrator, "--dt", repr(r.dt), "--seed", str(r.seed), "--json")
        single = json.loads(o)
        for n, _ in tasks.METRICS["run"]:
            if n not in tasks.TIMINGS:
                assert getattr(r, n) == single[n], (r.task, n)
    # resolve and workspace: the same rule
    text = '[sweep]\nstudy = "resolve"\n[axes]\ncase = ["case1", "case2"]\ndt = 0.002\n'
    out = tmp_path / "resolve"
    assert call(capsys, "sweep", str(write(tmp_path, text, "r.toml")), "--out", str(out),
                "--workers", "1", "--quiet")[0] == 0
    for r in rows(out).itertuples():
        single = json.loads(call(capsys, "resolve", r.case, "--dt", "0.002", "--json")[1])
        single["theta_min_deg"], single["theta_max_deg"] = single["theta_range_deg"]
        for n, _ in tasks.METRICS["resolve"]:
            if n not in tasks.TIMINGS:
                assert getattr(r, n) == single[n], (r.case, n)
    out = tmp_path / "workspace"
    empty = write(tmp_path, '[sweep]\nstudy = "workspace"\n[axes]\n', "w.toml")
    assert call(capsys, "sweep", str(empty), "--out", str(out), "--workers", "1",
                "--quiet")[0] == 0
    (r,) = rows(out).itertuples()
    single = json.loads(call(capsys, "workspace", "--json")[1])
    for n in ("theta_min_deg", "theta_max_deg", "area_mm2", "perimeter_mm"):
        assert getattr(r, n) == single[n], n


# --- resume after SIGINT and SIGKILL of the client ------------------------------------------------

@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_killed_client_resumes_without_recomputing_or_duplicating(tmp_path, sig):
    n = 64
    sp_path = write(tmp_path, SPEC_SLOWER.replace("N", str(n)))
    out = tmp_path / "out"
    proc = subprocess.Popen(sweep_cmd(sp_path, out, "--workers", "2"), start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: parts(out) or proc.poll() is not None, what="the first part")
        below = descendants(proc.pid)
        if sig == signal.SIGINT:  # Ctrl-C on a terminal: to the whole process group
            os.killpg(proc.pid, sig)
        else:  # the client alone: its workers must not outlive it
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    if sig == signal.SIGINT:
        assert "resume" in err and "Traceback" not in err, err
    # the cluster's worker processes end with their client, also after SIGKILL
    wait_for(lambda: not any(alive(p) for p in below), 30, "the workers to end")
    first = parts(out)
    done_before = len(rows(out))
    assert 0 < done_before < n, "interrupted too late to test resume"
    r = subprocess.run(sweep_cmd(sp_path, out, "--workers", "2", "--json"),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["done_before"] == done_before and info["computed"] == n - done_before
    f = rows(out)
    assert list(f["task"]) == list(range(n)) and list(f["seed"]) == list(range(n))
    assert (f["status"] == "ok").all()
    now = parts(out)
    assert all(now[name] == stamp for name, stamp in first.items())  # not rewritten
    assert not list(out.glob(store.TMP_PREFIX + "*"))


# --- refusals: another spec, a foreign directory; nothing of the user's is touched ----------------

def test_other_spec_or_foreign_directory_refused_and_left_alone(capsys, model, tmp_path):
    sp_path = write(tmp_path, SPEC_RUN.replace("N", "2"))
    out = tmp_path / "out"
    assert call(capsys, "sweep", str(sp_path), "--out", str(out), "--workers", "1",
                "--quiet")[0] == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "lock"}
    other = write(tmp_path, SPEC_RUN.replace("N", "3"), "other.toml")
    rc, o, e = call(capsys, "sweep", str(other), "--out", str(out), "--json")
    doc = assert_user_error(rc, o, e, "another sweep", "spec.toml", json_out=True)
    assert doc["kind"] == "OutputExistsError"
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "lock"} \
        == before
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    rc, o, e = call(capsys, "sweep", str(sp_path), "--out", str(mine))
    assert_user_error(rc, o, e, "not empty", "notes.txt")
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    # a foreign file put into a sweep directory: reported, never removed or overwritten
    (out / "mine.csv").write_text("x")
    (out / "_notes").mkdir()  # hidden from read_parquet: not reported
    info = engine.run_sweep(spec.load(sp_path), out, model=model, workers=1)
    assert info["computed"] == 0 and len(info["warnings"]) == 1 and "mine.csv" in \
        info["warnings"][0]
    assert (out / "mine.csv").read_text() == "x"
    # a summary figure replaced by the user's own file is left alone
    (out / "mine.csv").unlink()
    (out / "_figures" / "summary.png").write_bytes(b"user's")
    info = engine.run_sweep(spec.load(sp_path), out, model=model, workers=1)
    assert info["figure"] is None and (out / "_figures" / "summary.png").read_bytes() == b"user's"


def test_damaged_part_and_second_writer_refused(model, tmp_path):
    sp = spec.load(write(tmp_path, SPEC_RUN.replace("N", "2")))
    out = tmp_path / "out"
    with store.ResultsDir(out, sp, tasks.manifest_sha256(model)) as rd:
        with pytest.raises(OutputExistsError, match="another vgt-sym sweep is writing"):
            store.ResultsDir(out, sp, tasks.manifest_sha256(model)).__enter__()
        rd.add(0, tasks.evaluate(model, "run", sp.point(0)))
    assert len(rows(out)) == 1
    (out / "part-0000009-0123abcd.parquet").write_bytes(b"PAR1 damaged")
    with pytest.raises(OutputExistsError, match="damaged"):
        store.ResultsDir(out, sp, tasks.manifest_sha256(model)).__enter__()
    (out / "part-0000009-0123abcd.parquet").unlink()
    with pytest.raises(OutputExistsError, match="another generated model"):
        store.ResultsDir(out, sp, "0" * 64).__enter__()


# --- an external cluster: a real scheduler and two workers; one is killed mid-sweep ---------------

def test_external_scheduler_and_a_killed_worker(tmp_path):
    bin_dir = Path(sys.executable).parent
    sched_file = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen] = []
    logs = [open(tmp_path / f"log{i}.txt", "w") for i in range(3)]  # noqa: SIM115
    try:
        procs.append(subprocess.Popen(
            [str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=logs[0], stderr=subprocess.STDOUT))
        wait_for(lambda: sched_file.is_file() and sched_file.stat().st_size > 0, 60,
                 "the scheduler")
        address = json.loads(sched_file.read_text())["address"]
        for i in (1, 2):
            procs.append(subprocess.Popen(
                [str(bin_dir / "dask"), "worker", address, "--nthreads", "1", "--no-nanny",
                 "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}"],
                stdout=logs[i], stderr=subprocess.STDOUT))
        n = 48
        sp_path = write(tmp_path, SPEC_SLOWER.replace("N", str(n)))
        out = tmp_path / "out"
        client = subprocess.Popen(sweep_cmd(sp_path, out, "--scheduler", address, "--json"),
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(client)
        wait_for(lambda: parts(out) or client.poll() is not None, 90, "the first part")
        procs[1].kill()  # a worker dies while it runs a task; its task reruns on the other
        procs[1].wait()
        assert len(rows(out)) < n, "killed too late to test a rerun"
        o, e = client.communicate(timeout=120)
        assert client.returncode == 0, e
        assert json.loads(o)["computed"] == n
        f = rows(out)
        assert list(f["task"]) == list(range(n)) and (f["status"] == "ok").all()
        # --workers belongs to a local cluster
        r = subprocess.run(sweep_cmd(sp_path, tmp_path / "o2", "--scheduler", address,
                                     "--workers", "2"), capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2 and "--workers" in r.stderr
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for fh in logs:
            fh.close()


# --- progress -------------------------------------------------------------------------------------

def test_progress_lines_with_eta_when_not_a_terminal():
    buf, now = io.StringIO(), [0.0]
    p = SweepProgress(stream=buf, tty=False, interval=5.0, clock=lambda: now[0])
    p(10, 110, 0)  # 10 found from before
    for k, t in ((20, 1.0), (30, 6.0), (40, 7.0), (60, 12.0), (110, 13.0)):
        now[0] = t
        p(k, 110, 1)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("sweep: 10/110") and len(lines) == 4, lines
    assert "30/110" in lines[1] and "ETA 24 s" in lines[1]  # 20 tasks in 6 s: 80 left
    assert lines[-1].startswith("sweep: 110/110 (100 %), 1 failed") and "ETA" not in lines[-1]
    bar = io.StringIO()
    p = SweepProgress(stream=bar, tty=True)
    p(0, 4, 0)
    p(4, 4, 0)
    p.close()
    assert "4/4" in bar.getvalue()


def test_bad_workers_and_missing_spec_are_one_line(capsys, tmp_path):
    for argv, word in ((("--workers", "0"), "--workers"), (("--workers", "x"), "--workers")):
        rc, o, e = call(capsys, "sweep", str(write(tmp_path, "x")), "--out",
                        str(tmp_path / "o"), *argv)
        assert_user_error(rc, o, e, word)
    rc, o, e = call(capsys, "sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"))
    assert_user_error(rc, o, e, "none.toml")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("after_rename", [True, False])
def test_ctrl_c_inside_a_flush_neither_loses_nor_duplicates_a_row(model, tmp_path, monkeypatch,
                                                                  after_rename):
    sp = spec.load(write(tmp_path, SPEC_RUN.replace("N", "2")))
    out = tmp_path / "out"
    row = tasks.evaluate(model, "run", sp.point(0))
    real = os.replace

    def interrupted(src, dst):
        if after_rename:
            real(src, dst)
        monkeypatch.setattr(store.os, "replace", real)  # once
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        with store.ResultsDir(out, sp, tasks.manifest_sha256(model)) as rd:
            rd.add(0, row)
            monkeypatch.setattr(store.os, "replace", interrupted)
            rd.flush()
    f = rows(out)  # the exit's flush wrote the row if the interrupted one had not
    assert list(f["task"]) == [0]
    assert len(list(out.glob("part-*.parquet"))) == 1
