"""Tests of the desired trajectories (paper Eqs. 25-26; conventions.md, section "Trajectories")."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import vgt_sym.trajectories as tr
from vgt_sym.errors import InvalidInputError

DT = 1e-3


@pytest.fixture(scope="module")
def c1() -> tr.TaskTrajectory:
    return tr.case1(DT)


@pytest.fixture(scope="module")
def c2() -> tr.TaskTrajectory:
    return tr.case2(DT)


def _boundary_indices() -> list[int]:
    """Sample indices of the piece boundaries of case 1 (t = 2 s and 4 s)."""
    return [round(tb / DT) for tb in tr.CASE1_BREAKS[1:3]]


# --- sampling ------------------------------------------------------------------------------


def test_sample_counts_and_times(c1: tr.TaskTrajectory, c2: tr.TaskTrajectory) -> None:
    assert len(c1) == 6001 and c1.t.shape == (6001,)
    assert len(c2) == 6284 and c2.t.shape == (6284,)
    for traj in (c1, c2):
        assert traj.p.shape == traj.v.shape == traj.a.shape == (len(traj), 2)
        np.testing.assert_array_equal(traj.t, np.arange(len(traj)) * DT)
    assert c1.t[0] == 0.0 and c1.t[-1] == pytest.approx(6.0, abs=1e-12)
    # Case 2: the last sample falls just short of 2 pi, by less than dt / 2.
    assert 0.0 < 2.0 * math.pi - c2.t[-1] < DT / 2
    assert c1.name == "case1" and c2.name == "case2"
    assert tr.CASES == {"case1": tr.case1, "case2": tr.case2}


def test_arrays_read_only_and_frozen(c1: tr.TaskTrajectory) -> None:
    for arr in (c1.t, c1.p, c1.v, c1.a):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        c1.name = "other"  # type: ignore[misc]


def test_caller_arrays_are_copied() -> None:
    t = np.linspace(0.0, 1.0, 5)
    p = np.zeros((5, 2))
    traj = tr.TaskTrajectory(t=t, p=p, v=p, a=p)
    assert t.flags.writeable and p.flags.writeable
    p[0, 0] = 1.0
    assert traj.p[0, 0] == 0.0


# --- case 1 --------------------------------------------------------------------------------


def test_case1_rest_and_closed(c1: tr.TaskTrajectory) -> None:
    p0 = np.array(tr.CASE1_P0)
    np.testing.assert_allclose(c1.p[0], p0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c1.p[-1], p0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c1.p[-1], c1.p[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(c1.v[0], 0.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c1.v[-1], 0.0, rtol=0, atol=1e-15)


def test_case1_corners_and_continuity(c1: tr.TaskTrajectory) -> None:
    a_max = float(np.max(np.abs(c1.a)))
    for k, corner in zip(_boundary_indices(), (tr.CASE1_P1, tr.CASE1_P2), strict=True):
        np.testing.assert_allclose(c1.p[k], corner, rtol=0, atol=1e-15)
        np.testing.assert_allclose(c1.v[k], 0.0, rtol=0, atol=1e-15)
        # v = 0 at the boundary: neighbours on both sides move by at most a_max dt^2 / 2.
        for j in (k - 1, k + 1):
            assert np.all(np.abs(c1.p[j] - c1.p[k]) <= 0.5 * a_max * DT**2 * 1.001)
            assert np.all(np.abs(c1.v[j] - c1.v[k]) <= a_max * DT * 1.001)


@pytest.mark.parametrize("tb", tr.CASE1_BREAKS[1:3])
def test_case1_one_sided_limits(tb: float) -> None:
    h = 1e-7
    p, v, _ = tr.case1_eval(np.array([tb - h, tb, tb + h]))
    np.testing.assert_allclose(p[0], p[1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(p[2], p[1], rtol=0, atol=1e-15)
    # v = 0 on the boundary and grows like |a| h on either side (|a| < 0.5 m/s^2 here).
    np.testing.assert_array_equal(v[1], 0.0)
    np.testing.assert_allclose(v, 0.0, rtol=0, atol=0.5 * h)


def test_case1_pieces_lie_on_their_curves(c1: tr.TaskTrajectory) -> None:
    t, p = c1.t, c1.p
    t1 = t <= 2.0
    np.testing.assert_allclose(p[t1, 1], 0.250, rtol=0, atol=1e-15)
    t2 = (t >= 2.0) & (t <= 4.0)
    d = np.subtract(tr.CASE1_P2, tr.CASE1_P1)
    rel = p[t2] - np.array(tr.CASE1_P1)
    np.testing.assert_allclose(rel[:, 0] * d[1] - rel[:, 1] * d[0], 0.0, rtol=0, atol=1e-15)
    t3 = t >= 4.0
    x = p[t3, 0]
    np.testing.assert_allclose(p[t3, 1], 0.310 - 24.0 * x**2, rtol=0, atol=1e-15)
    assert np.all(np.diff(x) <= 0.0) and x[0] == 0.0 and x[-1] == pytest.approx(-0.050)


def test_parabola_passes_through_p2_and_p0() -> None:
    def y(x: float) -> float:
        return tr.CASE1_K1 * x**2 + tr.CASE1_K2 * x + tr.CASE1_K3

    assert y(tr.CASE1_P2[0]) == pytest.approx(tr.CASE1_P2[1], abs=1e-15)
    assert y(tr.CASE1_P0[0]) == pytest.approx(tr.CASE1_P0[1], abs=1e-15)
    # In millimetres, as docs/conventions.md writes it: y(-50 mm) = 310 - 0.024 * 2500 = 250 mm.
    assert 310.0 - 0.024 * (-50.0) ** 2 == pytest.approx(250.0)


def test_case1_eval_rejects_out_of_range() -> None:
    with pytest.raises(ValueError, match=r"\[0\.0, 6\.0\]"):
        tr.case1_eval(np.array([6.1]))
    with pytest.raises(ValueError, match="NaN"):
        tr.case1_eval(np.array([np.nan]))
    p, v, a = tr.case1_eval(1.0)
    assert p.shape == v.shape == a.shape == (2,)


# --- derivatives against finite differences --------------------------------------------------


def _check_derivatives(traj: tr.TaskTrajectory, exclude: list[int], rtol: float) -> None:
    """Central differences of p and v against the analytic v and a, at interior samples."""
    p, v, a, dt = traj.p, traj.v, traj.a, DT
    k = np.arange(1, len(traj) - 1)
    # Acceleration jumps at the piece boundaries: skip the samples whose stencil straddles one.
    k = k[~np.isin(k, exclude)]
    v_fd = (p[k + 1] - p[k - 1]) / (2.0 * dt)
    a_fd = (v[k + 1] - v[k - 1]) / (2.0 * dt)
    a_fd2 = (p[k + 1] - 2.0 * p[k] + p[k - 1]) / dt**2
    v_scale = float(np.max(np.abs(v)))
    a_scale = float(np.max(np.abs(a)))
    np.testing.assert_allclose(v_fd, v[k], rtol=0, atol=rtol * v_scale)
    np.testing.assert_allclose(a_fd, a[k], rtol=0, atol=rtol * a_scale)
    np.testing.assert_allclose(a_fd2, a[k], rtol=0, atol=100 * rtol * a_scale)


def test_case1_derivatives_match_finite_differences(c1: tr.TaskTrajectory) -> None:
    # Truncation error of the central difference: dt^2 / 6 * |jerk| ~ 1e-7 relative here.
    _check_derivatives(c1, _boundary_indices(), rtol=1e-5)


def test_case2_derivatives_match_finite_differences(c2: tr.TaskTrajectory) -> None:
    _check_derivatives(c2, [], rtol=1e-5)


def test_case2_closed_and_values(c2: tr.TaskTrajectory) -> None:
    p_start = np.array([0.0, tr.CASE2_C0])
    np.testing.assert_allclose(c2.p[0], p_start, rtol=0, atol=1e-15)
    p_end, _, _ = tr.case2_eval(2.0 * math.pi)
    np.testing.assert_allclose(p_end, p_start, rtol=0, atol=1e-15)
    # The last sample is short of 2 pi: the gap is at most |v| times the time shortfall.
    shortfall = 2.0 * math.pi - c2.t[-1]
    gap = np.linalg.norm(c2.p[-1] - c2.p[0])
    assert gap <= np.max(np.linalg.norm(c2.v, axis=1)) * shortfall * 1.001
    assert gap < 2e-5
    np.testing.assert_allclose(c2.v[0], [tr.CASE2_A0, tr.CASE2_B0], rtol=1e-15)
    # Extent of the figure eight: |x| <= a0, |y - c0| <= b0 / 2.
    assert np.max(np.abs(c2.p[:, 0])) == pytest.approx(tr.CASE2_A0, rel=1e-6)
    assert np.max(np.abs(c2.p[:, 1] - tr.CASE2_C0)) == pytest.approx(tr.CASE2_B0 / 2, rel=1e-6)


# --- construction from user data -------------------------------------------------------------


def test_from_callable_matches_case2() -> None:
    traj = tr.from_callable(tr.case2_eval, 2.0 * math.pi, dt=0.01, name="eight")
    ref = tr.case2(0.01)
    assert traj.name == "eight" and len(traj) == len(ref) == 629
    np.testing.assert_array_equal(traj.p, ref.p)


def test_from_arrays_requires_derivatives() -> None:
    t = np.linspace(0.0, 1.0, 11)
    p = np.zeros((11, 2))
    with pytest.raises(ValueError, match="differentiate=True"):
        tr.from_arrays(t, p)
    with pytest.raises(ValueError, match="a not given"):
        tr.from_arrays(t, p, v=p)
    traj = tr.from_arrays(t, p, v=p, a=p, name="still")
    assert traj.name == "still" and len(traj) == 11


def test_from_arrays_differentiate_uses_gradient() -> None:
    ref = tr.case2(0.01)
    traj = tr.from_arrays(ref.t, ref.p, differentiate=True)
    # Second-order differences at dt = 10 ms: error ~ dt^2 |jerk| / 3 at the two edges.
    np.testing.assert_allclose(traj.v, ref.v, rtol=0, atol=3e-4 * np.max(np.abs(ref.v)))
    # a = gradient(gradient(p)): good inside, a few percent off in the first/last two samples.
    a_scale = np.max(np.abs(ref.a))
    np.testing.assert_allclose(traj.a[2:-2], ref.a[2:-2], rtol=0, atol=3e-4 * a_scale)
    np.testing.assert_allclose(traj.a, ref.a, rtol=0, atol=3e-2 * a_scale)
    # A given v is kept and only a is computed.
    traj_v = tr.from_arrays(ref.t, ref.p, v=ref.v, differentiate=True)
    np.testing.assert_array_equal(traj_v.v, ref.v)
    # Second-order edges are exact for a quadratic p.
    t = np.linspace(0.0, 1.0, 7)
    p = np.stack([t**2, 3.0 * t], axis=1)
    quad = tr.from_arrays(t, p, differentiate=True)
    np.testing.assert_allclose(quad.v, np.stack([2.0 * t, 3.0 + 0.0 * t], axis=1), atol=1e-12)
    np.testing.assert_allclose(quad.a, np.stack([2.0 + 0.0 * t, 0.0 * t], axis=1), atol=1e-9)


# --- bad inputs ------------------------------------------------------------------------------


@pytest.mark.parametrize("factory", [tr.case1, tr.case2])
@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_bad_dt_rejected(factory, dt: float) -> None:
    with pytest.raises(InvalidInputError, match=r"dt = .* must be (finite|> 0)"):
        factory(dt)


@pytest.mark.parametrize("dt", [True, "0.001", None, 1e-3 + 0j])
def test_non_numeric_dt_rejected(dt: object) -> None:
    with pytest.raises(InvalidInputError, match="dt = .* must be a real number"):
        tr.case1(dt)  # type: ignore[arg-type]


def test_case1_dt_must_divide_duration() -> None:
    with pytest.raises(ValueError, match="must divide the duration"):
        tr.case1(0.007)
    assert len(tr.case1(0.5)) == 13
    with pytest.raises(ValueError, match="too large"):
        tr.case1(100.0)
    with pytest.raises(ValueError, match="more than the limit"):
        tr.case1(1e-12)


def test_task_trajectory_validation() -> None:
    t = np.linspace(0.0, 1.0, 4)
    ok = np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"TaskTrajectory\.p must have shape \(N, 2\) = \(4, 2\)"):
        tr.TaskTrajectory(t=t, p=np.zeros((4, 3)), v=ok, a=ok)
    with pytest.raises(ValueError, match=r"TaskTrajectory\.a must have shape"):
        tr.TaskTrajectory(t=t, p=ok, v=ok, a=np.zeros((3, 2)))
    with pytest.raises(InvalidInputError, match=r"TaskTrajectory\.t has shape \(4, 1\); expected"):
        tr.TaskTrajectory(t=t[:, None], p=ok, v=ok, a=ok)
    with pytest.raises(ValueError, match="strictly increasing"):
        tr.TaskTrajectory(t=t[::-1], p=ok, v=ok, a=ok)
    with pytest.raises(ValueError, match="at least 2 samples"):
        tr.TaskTrajectory(t=t[:1], p=ok[:1], v=ok[:1], a=ok[:1])
    bad = ok.copy()
    bad[1, 1] = np.nan
    with pytest.raises(InvalidInputError, match=r"TaskTrajectory\.v holds NaN .* \(1, 1\)"):
        tr.TaskTrajectory(t=t, p=ok, v=bad, a=ok)
    with pytest.raises(InvalidInputError, match="TaskTrajectory.p holds complex numbers"):
        tr.TaskTrajectory(t=t, p=ok + 1j, v=ok, a=ok)
    with pytest.raises(TypeError, match="name must be a str"):
        tr.TaskTrajectory(t=t, p=ok, v=ok, a=ok, name=3)  # type: ignore[arg-type]


def test_from_callable_bad_function() -> None:
    with pytest.raises(TypeError, match="callable"):
        tr.from_callable(42, 1.0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"tuple \(p, v, a\)"):
        tr.from_callable(lambda t: np.zeros((t.size, 2)), 1.0)  # type: ignore[arg-type, return-value]
    with pytest.raises(ValueError, match=r"TaskTrajectory\.v must have shape"):
        tr.from_callable(
            lambda t: (np.zeros((t.size, 2)), np.zeros(t.size), np.zeros((t.size, 2))), 1.0
        )
    with pytest.raises(InvalidInputError, match="t_end = -1.0 must be > 0"):
        tr.from_callable(tr.case2_eval, -1.0)


# --- issue 7: one validator for the trajectory constructors ---------------------------------


@pytest.mark.parametrize(("t", "k"), [([0.0, 0.1, 0.1, 0.3], 2), ([0.0, 0.2, 0.1, 0.3], 2),
                                      ([0.0, 0.1, 0.2, 0.2], 3), ([0.3, 0.2, 0.1, 0.0], 1)])
def test_repeated_or_decreasing_time_names_the_first_bad_sample(t, k) -> None:
    z = np.zeros((4, 2))
    ours = rf"TaskTrajectory\.t must be strictly increasing, but TaskTrajectory\.t\[{k}\] = "
    with pytest.raises(InvalidInputError, match=rf"{ours}{t[k]!r} s follows .*\[{k - 1}\]"):
        tr.TaskTrajectory(t=np.array(t), p=z, v=z, a=z)
    with pytest.raises(InvalidInputError, match=ours):
        tr.from_arrays(t, z, v=z, a=z)
    with pytest.raises(InvalidInputError, match=rf"^t must be strictly increasing, but t\[{k}\] "
                                                rf"= {t[k]!r} s follows t\[{k - 1}\]"):
        tr.from_arrays(t, z, differentiate=True)


_NOT_REAL = {
    "complex": np.zeros((4, 2)) + 0j,
    "bool": np.zeros((4, 2), dtype=bool),
    "bool in a list": [[0.0, 0.0], [True, 0.0], [0.0, 0.0], [0.0, 0.0]],
    "None in a list": [[0.0, 0.0], [None, 0.0], [0.0, 0.0], [0.0, 0.0]],
    "str": np.full((4, 2), "0"),
    "None": None,
}


@pytest.mark.parametrize("kind", sorted(_NOT_REAL))
def test_trajectory_values_must_be_real_numbers(kind) -> None:
    bad = _NOT_REAL[kind]
    t = np.linspace(0.0, 1.0, 4)
    z = np.zeros((4, 2))
    for field in ("p", "v", "a"):
        kw = {"p": z, "v": z, "a": z, field: bad}
        with pytest.raises(InvalidInputError, match=rf"^TaskTrajectory\.{field} "):
            tr.TaskTrajectory(t=t, **kw)
    with pytest.raises(InvalidInputError, match=r"^from_arrays: p "):
        tr.from_arrays(t, bad, differentiate=True)
    with pytest.raises(InvalidInputError, match=r"^TaskTrajectory\.v "):
        tr.from_callable(lambda s: (np.zeros((s.size, 2)), bad, np.zeros((s.size, 2))), 0.003)


@pytest.mark.parametrize("t", [np.array([0.0, 1.0, 2.0]) + 0j, np.array([False, True]),
                               [0.0, None, 1.0], ["0", "1"], [0.0, np.nan, 1.0]])
def test_trajectory_times_must_be_finite_real_numbers(t) -> None:
    n = len(t)
    z = np.zeros((n, 2))
    with pytest.raises(InvalidInputError, match=r"^TaskTrajectory\.t "):
        tr.TaskTrajectory(t=t, p=z, v=z, a=z)
    for fn in (tr.case1_eval, tr.case2_eval):
        with pytest.raises(InvalidInputError, match=r"_eval: t "):
            fn(t)


def test_case1_eval_names_the_time_out_of_range() -> None:
    with pytest.raises(InvalidInputError, match=r"sample 2 is t = 7.5 s"):
        tr.case1_eval([1.0, 2.0, 7.5, -1.0])
