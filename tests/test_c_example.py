"""examples/c: the plain-C program built by `make c-example` and `make c-static` (issue 9 item 2).

The Makefile targets themselves are run (into a temporary C_OUT), the program's output is parsed
and checked against the Python model: line 1 (the contract: M row by row, then C) at 1e-12
relative, and the further "label: numbers" lines against the same quantities computed in Python.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from tests.conftest import ROOT
from vgt_sym.control import computed_force

Q = np.array([0.25, 0.25, 0.37])
QD = np.array([0.1, -0.2, 0.05])
RTOL = 1e-12

pytestmark = pytest.mark.skipif(not (shutil.which("make") and shutil.which("cc")),
                                reason="needs make and a C compiler (cc)")


def _make(target: str, out) -> subprocess.CompletedProcess:
    proc = subprocess.run(["make", "-s", target, f"C_OUT={out}"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Both targets, built once (the generated C is compiled once, into one object)."""
    out = tmp_path_factory.mktemp("c-example")
    example = _make("c-example", out)
    static = _make("c-static", out)
    return out, example, static


def _lines(stdout: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    first, *rest = stdout.splitlines()
    labelled = {}
    for line in rest:
        label, _, numbers = line.rpartition(": ")
        assert label and label not in labelled, line
        labelled[label] = np.array([float(v) for v in numbers.split()])
    return np.array([float(v) for v in first.split()]), labelled


def test_first_line_is_m_row_by_row_then_c(built, model):
    _, example, _ = built
    numbers, _ = _lines(example.stdout)
    assert numbers.shape == (12,)
    mass, bias = model.mc(Q, QD)
    np.testing.assert_allclose(numbers[:9], mass.reshape(-1), rtol=RTOL, atol=0)
    np.testing.assert_allclose(numbers[9:], bias, rtol=RTOL, atol=0)


def test_the_other_outputs_match_python(built, model):
    _, example, _ = built
    _, out = _lines(example.stdout)
    force = np.array([10.0, -5.0, 20.0])
    qdd = out["forward_dynamics qdd [m/s^2] at F = (10, -5, 20) N"]
    np.testing.assert_allclose(qdd, model.forward_dynamics(Q, QD, force), rtol=RTOL)
    np.testing.assert_allclose(out["inverse_dynamics F [N] of that qdd"], force, rtol=RTOL)

    # One step of computed force control towards q_d = q + (1, -1, 1) mm, case-1 gains.
    kp, kv = 1e4 * np.eye(3), 800.0 * np.eye(3)
    q_d = Q + np.array([1e-3, -1e-3, 1e-3])
    f_ctrl = computed_force(model, Q, QD, q_d, np.zeros(3), np.zeros(3), kp, kv)
    np.testing.assert_allclose(out["control F [N] (Eq. 20 by vgt_inverse_dynamics)"], f_ctrl,
                               rtol=RTOL)
    step = model.function("vgt_cfc_step_euler")
    ref = np.r_[q_d, np.zeros(6)]
    x = np.r_[Q, QD]
    x_next, f_step = (np.asarray(v).ravel() for v in step(x, ref, kp, kv, np.zeros(3), 1e-3))
    np.testing.assert_allclose(out["cfc_step_euler F [N]"], f_step, rtol=RTOL)
    np.testing.assert_allclose(out["cfc_step_euler x_next [m, m/s]"], x_next, rtol=RTOL)

    for _ in range(1000):
        x = np.asarray(step(x, ref, kp, kv, np.zeros(3), 1e-3)[0]).ravel()
    (err,) = out["max |q_d - q| [m] after 1000 steps (1 s)"]
    assert 0 < err < 1e-6  # the closed loop converges (poles at -12.7 and -787 1/s)
    np.testing.assert_allclose(err, np.abs(q_d - x[:3]).max(), rtol=1e-9)


def test_example_compiles_without_warnings(built):
    _, example, static = built
    # -Wall -Wextra -pedantic on the example (the generated C is compiled -std=c99 only).
    assert "warning" not in example.stderr + static.stderr


def test_static_library_links_and_gives_the_same_output(built):
    out, example, static = built
    lib = out / "libvgt_model.a"
    members = subprocess.run(["ar", "t", str(lib)], capture_output=True, text=True, check=True)
    assert members.stdout.split() == ["vgt_model.o"]
    assert (out / "vgt_example_static").is_file()
    assert static.stdout == example.stdout


def test_bench_option_times_every_function_and_bad_arguments_are_refused(built):
    out, _, _ = built
    exe = str(out / "vgt_example")
    proc = subprocess.run([exe, "--bench"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    timed = {line.split(" ")[0]: float(line.rpartition(": ")[2])
             for line in proc.stdout.splitlines()}
    assert set(timed) == {"vgt_mc", "vgt_forward_dynamics", "vgt_inverse_dynamics",
                          "vgt_task_acc_bias", "vgt_forward_dynamics_jac", "vgt_cfc_step_euler"}
    assert all(v > 0 for v in timed.values())
    bad = subprocess.run([exe, "--frobnicate"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "usage:" in bad.stderr and not bad.stdout


@pytest.mark.skipif(shutil.which("c++") is None, reason="needs a C++ compiler (c++)")
def test_the_example_compiles_as_cpp_against_the_c_object(built):
    """vgt_model.h declares its functions extern "C": C++ code links the C-compiled object."""
    out, example, _ = built
    exe = out / "vgt_example_cpp"
    cmd = ["c++", "-O2", "-std=c++11", "-Wall", "-Wextra", "-pedantic", "-x", "c++",
           f"-I{ROOT / 'generated'}", str(ROOT / "examples" / "c" / "vgt_example.c"), "-x", "none",
           str(out / "vgt_model.o"), "-o", str(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "warning" not in proc.stderr, proc.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and run.stdout == example.stdout
