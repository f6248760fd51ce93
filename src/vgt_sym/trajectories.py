"""Desired task-space trajectories of the tool point O2 (paper section 3, Eqs. 25-26).

The paper gives the forms of its two test trajectories but not their coefficients; the values used
here are the project's, fixed in ``docs/conventions.md`` (section "Trajectories"):

* Case 1 (paper Eq. 25): a closed curve of 6 s made of three pieces, each traversed with a cubic
  time law that starts and ends at rest -- ``T1`` the straight line P0 -> P1 (0-2 s), ``T2`` the
  straight line P1 -> P2 (2-4 s), ``T3`` the parabola ``y = K1 x^2 + K2 x + K3`` from P2 back to P0
  (4-6 s), with P0 = (-50, 250) mm, P1 = (50, 250) mm, P2 = (0, 310) mm and
  ``y = 310 mm - 0.024 mm^-1 x^2``.
* Case 2 (paper Eq. 26): the figure eight ``x = a0 sin t``, ``y = b0 sin t cos t + c0`` for
  ``t in [0, 2 pi]`` s, with a0 = b0 = 60 mm and c0 = 270 mm.

Everything is in SI units (s, m, m/s, m/s^2), as ``docs/conventions.md`` requires. Velocities and
accelerations of both cases are analytic (no numerical differentiation).

A :class:`TaskTrajectory` holds the samples ``t`` (N,), ``p``, ``v``, ``a`` (N, 2) of one desired
trajectory; its arrays are read-only copies. :func:`case1_eval` and :func:`case2_eval` evaluate
the two cases at arbitrary times; :func:`case1` and :func:`case2` sample them on ``t = k dt``.
:func:`from_callable` and :func:`from_arrays` build a trajectory from user data;
:func:`from_samples` from sampled positions whose missing velocities and accelerations come
from a C2 cubic spline (:func:`spline_derivatives`), and :func:`from_csv` from a user's CSV file
(``t,x,y[,vx,vy][,ax,ay]``, read by :mod:`vgt_sym.trajectory_csv` without evaluating anything).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InvalidInputError
from .trajectory_csv import read_table
from .validate import as_array, as_float, as_real, as_times, frozen

__all__ = (
    "CASE1_BREAKS",
    "CASE1_DURATION",
    "CASE1_K1",
    "CASE1_K2",
    "CASE1_K3",
    "CASE1_P0",
    "CASE1_P1",
    "CASE1_P2",
    "CASE2_A0",
    "CASE2_B0",
    "CASE2_C0",
    "CASE2_DURATION",
    "CASES",
    "TaskTrajectory",
    "case1",
    "case1_eval",
    "case2",
    "case2_eval",
    "from_arrays",
    "from_callable",
    "from_csv",
    "from_samples",
    "spline_derivatives",
    "uniform_step",
)

FloatArray = NDArray[np.float64]
#: ``fn(t) -> (p, v, a)``: ``t`` of shape (N,), each result of shape (N, 2), SI units.
TrajectoryFunction = Callable[[FloatArray], tuple[ArrayLike, ArrayLike, ArrayLike]]

# --- Case 1 (paper Eq. 25; coefficients from docs/conventions.md), in metres and seconds ----
CASE1_P0: tuple[float, float] = (-0.050, 0.250)
CASE1_P1: tuple[float, float] = (0.050, 0.250)
CASE1_P2: tuple[float, float] = (0.000, 0.310)
#: Parabola of T3, ``y = K1 x^2 + K2 x + K3``: 0.024 mm^-1 = 24 m^-1, 310 mm = 0.310 m.
CASE1_K1: float = -24.0
CASE1_K2: float = 0.0
CASE1_K3: float = 0.310
#: Start times of T1, T2, T3 and the end time of T3 (s).
CASE1_BREAKS: tuple[float, float, float, float] = (0.0, 2.0, 4.0, 6.0)
CASE1_DURATION: float = CASE1_BREAKS[-1]

# --- Case 2 (paper Eq. 26; coefficients from docs/conventions.md), in metres and seconds ----
CASE2_A0: float = 0.060
CASE2_B0: float = 0.060
CASE2_C0: float = 0.270
CASE2_DURATION: float = 2.0 * math.pi

# Times closer than this to a piece boundary of case 1 are taken to be on it (s). It absorbs the
# rounding of ``k * dt`` so that the boundary sample always gets the later piece's acceleration.
_T_SNAP = 1e-9
# Guard against accidental huge allocations (e.g. dt = 1e-12).
_MAX_SAMPLES = 100_000_000


def _samples(value: ArrayLike, n: int, what: str) -> FloatArray:
    """``value`` as finite real (n, 2) samples (validate.as_real); errors name ``what``."""
    arr = as_real(value, what)
    if arr.shape != (n, 2):
        raise InvalidInputError(
            f"{what} must have shape (N, 2) = ({n}, 2) to match t, got {arr.shape}"
        )
    return arr


@dataclass(frozen=True, eq=False)
class TaskTrajectory:
    """Samples of a desired tool-point trajectory in the task space (SI units).

    Attributes:
        t: times, shape (N,), s, strictly increasing, N >= 2.
        p: positions ``(x, y)`` of the tool point O2 in the base frame, shape (N, 2), m.
        v: velocities, shape (N, 2), m/s.
        a: accelerations, shape (N, 2), m/s^2.
        name: a label, e.g. ``"case1"``.
        source: where the samples come from (a CSV file's path, :func:`from_csv`), or None.
        lines: for a trajectory read from a file, the line number (1-based) of each sample in
            it, shape (N,), so that errors can name the line; None otherwise.

    The arrays are checked by :mod:`vgt_sym.validate` (real numbers only: no complex, bool,
    strings or None; finite; ``t`` strictly increasing, a repeated or decreasing time refused
    naming the first such sample), copied, converted to float64 and made read-only
    (``validate.frozen``), so a trajectory cannot change after it is built and the caller's
    arrays are left untouched. The instance is frozen; equality is identity (``eq=False``), since
    element-wise array comparison has no single truth value.

    See docs/conventions.md, section "Trajectories", and the paper's Eqs. 25-26.
    """

    t: FloatArray
    p: FloatArray
    v: FloatArray
    a: FloatArray
    name: str = "custom"
    source: str | None = None
    lines: NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise TypeError(f"TaskTrajectory.name must be a str, got {type(self.name).__name__}")
        if self.source is not None and not isinstance(self.source, str):
            raise TypeError("TaskTrajectory.source must be a str or None, got "
                            f"{type(self.source).__name__}")
        t = frozen(as_times(self.t, "TaskTrajectory.t"))
        n = t.shape[0]
        object.__setattr__(self, "t", t)
        for field in ("p", "v", "a"):
            arr = _samples(getattr(self, field), n, f"TaskTrajectory.{field}")
            object.__setattr__(self, field, frozen(arr))
        if self.lines is not None:
            lines = as_array(self.lines, (n,), "TaskTrajectory.lines")
            if not (lines == np.round(lines)).all() or (lines < 1).any():
                raise InvalidInputError("TaskTrajectory.lines must be line numbers >= 1")
            object.__setattr__(self, "lines", frozen(lines, np.int64))

    def where(self, k: int) -> str:
        """Names sample ``k`` for a message: its index (0-based), its line in the source file
        if there is one, its time [s] and its point [mm]."""
        k = int(k)
        line = (f" (line {int(self.lines[k])} of {self.source})"
                if self.lines is not None and self.source is not None else "")
        return (f"sample {k}{line} at t = {self.t[k]:.6g} s, (x, y) = "
                f"({self.p[k, 0] * 1e3:.6g}, {self.p[k, 1] * 1e3:.6g}) mm")

    def __len__(self) -> int:
        """Number of samples N."""
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` (s)."""
        return float(self.t[-1] - self.t[0])


def _check_step(dt: float, t_end: float) -> tuple[float, int]:
    """Validate ``dt`` and ``t_end``; return ``(dt, N)`` with ``N = round(t_end / dt) + 1``."""
    dt = as_float(dt, "dt", positive=True)
    t_end = as_float(t_end, "t_end", positive=True)
    steps = round(t_end / dt)
    if steps < 1:
        raise InvalidInputError(
            f"dt = {dt} s is too large for a duration of {t_end} s (need dt <= ~T)")
    if steps + 1 > _MAX_SAMPLES:
        raise InvalidInputError(
            f"dt = {dt} s over {t_end} s gives {steps + 1} samples, more than the limit "
            f"{_MAX_SAMPLES}; use a larger dt"
        )
    return dt, steps + 1


def _sample_times(dt: float, n: int) -> FloatArray:
    return np.arange(n, dtype=np.float64) * dt


def _cubic_rest_law(
    tau: FloatArray, duration: float | FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``s = 3 tau^2 - 2 tau^3`` and its first two time derivatives, ``tau = (t - t0) / T``.

    ``s(0) = 0``, ``s(1) = 1`` and ``ds/dt = 0`` at both ends: the piece starts and ends at rest.
    """
    s = tau * tau * (3.0 - 2.0 * tau)
    sd = 6.0 * tau * (1.0 - tau) / duration
    sdd = (6.0 - 12.0 * tau) / duration**2
    return s, sd, sdd


def case1_eval(t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Evaluate case 1 (paper Eq. 25) at times ``t`` (s), ``0 <= t <= 6``; analytic derivatives.

    Pieces (coefficients from conventions.md, section "Trajectories"), each with the cubic time law
    ``s(tau) = 3 tau^2 - 2 tau^3``, ``tau = (t - t_start) / 2 s``, so that each piece starts and
    ends at rest (its coordinates are cubics ``a t^3 + b t^2 + c t + d`` in ``t``, as in Eq. 25):

    * ``T1``, ``0 <= t < 2``: ``p = P0 + (P1 - P0) s``;
    * ``T2``, ``2 <= t < 4``: ``p = P1 + (P2 - P1) s``;
    * ``T3``, ``4 <= t <= 6``: ``x = x_P2 + (x_P0 - x_P2) s`` (0 -> -50 mm) and
      ``y = K1 x^2 + K2 x + K3`` with ``K1 = -24 m^-1`` (-0.024 mm^-1), ``K2 = 0``,
      ``K3 = 0.310 m``; by the chain rule ``y' = (2 K1 x + K2) x'`` and
      ``y'' = 2 K1 x'^2 + (2 K1 x + K2) x''``.

    Position and velocity are continuous at the piece boundaries (the velocity is zero there);
    the acceleration jumps. A time on a boundary (within 1e-9 s) belongs to the later piece, so
    ``a(2 s)`` and ``a(4 s)`` are the start accelerations of T2 and T3.

    Args:
        t: times, any shape, s.

    Returns:
        ``(p, v, a)``, each of shape ``t.shape + (2,)``, in m, m/s, m/s^2.

    Raises:
        InvalidInputError (a ValueError): if a time lies outside ``[0, 6]`` s, is not finite or
            not a real number.
    """
    t = as_real(t, "case1_eval: t")
    shape = t.shape
    t = t.ravel()
    t0, t1, t2, t3 = CASE1_BREAKS
    outside = (t < t0 - _T_SNAP) | (t > t3 + _T_SNAP)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise InvalidInputError(f"case1_eval: t must lie in [{t0}, {t3}] s, but sample {k} "
                                f"is t = {float(t[k])!r} s")
    piece = np.where(t < t1 - _T_SNAP, 0, np.where(t < t2 - _T_SNAP, 1, 2))
    starts = np.array(CASE1_BREAKS[:3])[piece]
    durations = np.diff(np.array(CASE1_BREAKS))[piece]
    tau = np.clip((t - starts) / durations, 0.0, 1.0)
    s, sd, sdd = _cubic_rest_law(tau, durations)

    corners = np.array([CASE1_P0, CASE1_P1, CASE1_P2, CASE1_P0], dtype=np.float64)
    start_p = corners[piece]  # (M, 2)
    delta = corners[piece + 1] - start_p
    p = start_p + delta * s[:, None]
    v = delta * sd[:, None]
    a = delta * sdd[:, None]

    # T3: x follows the cubic law, y is on the parabola (chain rule, analytic).
    on_t3 = piece == 2
    x, xd, xdd = p[on_t3, 0], v[on_t3, 0], a[on_t3, 0]
    slope = 2.0 * CASE1_K1 * x + CASE1_K2
    p[on_t3, 1] = (CASE1_K1 * x + CASE1_K2) * x + CASE1_K3
    v[on_t3, 1] = slope * xd
    a[on_t3, 1] = 2.0 * CASE1_K1 * xd * xd + slope * xdd
    out_shape = shape + (2,)
    return p.reshape(out_shape), v.reshape(out_shape), a.reshape(out_shape)


def case2_eval(t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Evaluate case 2, the figure eight of paper Eq. 26, at times ``t`` (s); analytic derivatives.

    ``x = a0 sin t``, ``y = b0 sin t cos t + c0 = (b0 / 2) sin 2t + c0`` with ``a0 = b0 = 0.060 m``
    and ``c0 = 0.270 m`` (docs/conventions.md); ``t`` is in seconds and the angular
    rate is 1 rad/s. Hence ``v = (a0 cos t, b0 cos 2t)`` and ``a = (-a0 sin t, -2 b0 sin 2t)``.
    The curve is 2 pi-periodic, so any finite ``t`` is accepted. Note that it does not start at
    rest: ``v(0) = (a0, b0)``.

    Args:
        t: times, any shape, s.

    Returns:
        ``(p, v, a)``, each of shape ``t.shape + (2,)``, in m, m/s, m/s^2.

    Raises:
        InvalidInputError (a ValueError): if a time is not finite or not a real number.
    """
    t = as_real(t, "case2_eval: t")
    st, ct = np.sin(t), np.cos(t)
    s2t, c2t = np.sin(2.0 * t), np.cos(2.0 * t)
    p = np.stack([CASE2_A0 * st, 0.5 * CASE2_B0 * s2t + CASE2_C0], axis=-1)
    v = np.stack([CASE2_A0 * ct, CASE2_B0 * c2t], axis=-1)
    a = np.stack([-CASE2_A0 * st, -2.0 * CASE2_B0 * s2t], axis=-1)
    return p, v, a


def from_callable(
    fn: TrajectoryFunction,
    t_end: float,
    dt: float = 1e-3,
    name: str = "custom",
) -> TaskTrajectory:
    """Sample ``fn`` on ``t = k dt``, ``k = 0 .. round(t_end / dt)``.

    There are ``N = round(t_end / dt) + 1`` samples; when ``dt`` does not divide ``t_end`` the
    last sample ``t[-1] = (N - 1) dt`` misses ``t_end`` by at most ``dt / 2`` (short or past).

    Args:
        fn: ``fn(t) -> (p, v, a)``, ``t`` of shape (N,), each result of shape (N, 2), SI units.
        t_end: nominal end time (s), > 0.
        dt: sample step (s), > 0.
        name: label of the trajectory.

    Raises:
        TypeError: if ``fn`` is not callable or does not return three arrays.
        InvalidInputError (a ValueError): on a bad ``dt``/``t_end`` (not a real number, not
            finite, not > 0) or results that are not finite real (N, 2) arrays.
    """
    if not callable(fn):
        raise TypeError(f"fn must be callable as fn(t) -> (p, v, a), got {type(fn).__name__}")
    dt, n = _check_step(dt, t_end)
    t = _sample_times(dt, n)
    out = fn(t)
    if not isinstance(out, (tuple, list)) or len(out) != 3:
        raise TypeError("fn(t) must return a tuple (p, v, a) of three (N, 2) arrays")
    p, v, a = out
    return TaskTrajectory(t=t, p=p, v=v, a=a, name=name)


def from_arrays(
    t: ArrayLike,
    p: ArrayLike,
    v: ArrayLike | None = None,
    a: ArrayLike | None = None,
    name: str = "custom",
    *,
    differentiate: bool = False,
) -> TaskTrajectory:
    """Build a trajectory from sampled arrays (SI units).

    Velocities and accelerations are required. If either is missing, this raises
    ``ValueError`` unless ``differentiate=True``; then each missing one is computed, without any
    smoothing, with ``numpy.gradient`` (second-order central differences inside, second-order
    one-sided differences at the two ends, ``edge_order=2``; non-uniform ``t`` is supported):
    ``v = gradient(p, t)`` and ``a = gradient(v, t)``, using the given ``v`` when there is one.
    Numerical differentiation amplifies noise in ``p`` (by about ``1 / dt`` for ``v`` and
    ``1 / dt^2`` for ``a``), and ``a`` computed from ``p`` (two passes) is markedly less accurate
    in the first and last two samples, so pass analytic ``v`` and ``a`` whenever they are known.

    Args:
        t: times (N,), s, strictly increasing.
        p: positions (N, 2), m.
        v: velocities (N, 2), m/s, or None.
        a: accelerations (N, 2), m/s^2, or None.
        name: label of the trajectory.
        differentiate: allow computing missing ``v``/``a`` with ``numpy.gradient``.

    Raises:
        InvalidInputError (a ValueError): if ``v``/``a`` is missing without
            ``differentiate=True``, on bad shapes, on values that are not finite real numbers,
            or on a repeated or decreasing time (naming the first such sample).
    """
    if v is not None and a is not None:
        return TaskTrajectory(t=t, p=p, v=v, a=a, name=name)
    missing = " and ".join(x for x, val in (("v", v), ("a", a)) if val is None)
    if not differentiate:
        raise InvalidInputError(
            f"from_arrays: {missing} not given. Velocities and accelerations are required; pass "
            "them (analytic values are best), or pass differentiate=True to compute the missing "
            "ones from p with numpy.gradient (no smoothing, amplifies noise)"
        )
    t_arr = as_times(t, "t")
    if t_arr.shape[0] < 3:
        raise InvalidInputError("from_arrays: differentiate=True needs at least 3 samples")
    n = t_arr.shape[0]
    p_arr = _samples(p, n, "from_arrays: p")
    if v is None:
        v = np.gradient(p_arr, t_arr, axis=0, edge_order=2)
    if a is None:
        v_arr = _samples(v, n, "from_arrays: v")
        a = np.gradient(v_arr, t_arr, axis=0, edge_order=2)
    return TaskTrajectory(t=t_arr, p=p_arr, v=v, a=a, name=name)


def case1(dt: float = 1e-3) -> TaskTrajectory:
    """Case 1 of the paper (Eq. 25), the closed curve P0 -> P1 -> P2 -> P0 of 6 s, sampled.

    Samples ``t = k dt``, ``k = 0 .. round(6 s / dt)`` (6001 samples at ``dt = 1 ms``), both ends
    included; ``dt`` must divide 6 s so that the last sample is the end point at rest. See
    :func:`case1_eval` for the pieces and docs/conventions.md for the coefficients.

    Raises:
        InvalidInputError (a ValueError): if ``dt`` is not a finite real number > 0 or does not
            divide 6 s (relative tolerance 1e-9).
    """
    dt, n = _check_step(dt, CASE1_DURATION)
    if abs((n - 1) * dt - CASE1_DURATION) > 1e-9 * CASE1_DURATION:
        raise InvalidInputError(
            f"case1: dt = {dt} s must divide the duration {CASE1_DURATION} s, so that the last "
            "sample is t = 6 s (the curve closes at rest there)"
        )
    return from_callable(case1_eval, CASE1_DURATION, dt, name="case1")


def case2(dt: float = 1e-3) -> TaskTrajectory:
    """Case 2 of the paper, the figure eight of Eq. 26 over ``t in [0, 2 pi]`` s, sampled.

    Samples ``t = k dt``, ``k = 0 .. round(2 pi / dt)``: ``N = round(2 pi / dt) + 1`` (6284 at
    ``dt = 1 ms``). Since ``dt`` does not divide ``2 pi`` in general, the last sample misses
    ``2 pi`` by at most ``dt / 2``; at ``dt = 1 ms`` it is ``t = 6.283 s``, about 0.185 ms short
    of ``2 pi``, so ``p[-1]`` differs from ``p[0]`` by about 16 um. See :func:`case2_eval` and
    docs/conventions.md, section "Trajectories".

    Raises:
        InvalidInputError (a ValueError): if ``dt`` is not a finite real number > 0.
    """
    return from_callable(case2_eval, CASE2_DURATION, dt, name="case2")


def spline_derivatives(t: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """First and second derivatives at the samples of the not-a-knot cubic spline through
    ``(t, y)`` (the default of SciPy's ``CubicSpline`` and of MATLAB's ``spline``).

    The spline is C2 (position, velocity and acceleration continuous) and interpolates every
    sample; "not-a-knot" makes its third derivative continuous at the second and the
    second-to-last sample too, so no end condition (such as "at rest" or "no acceleration") is
    imposed on a path that does not have it. With 3 samples it is the parabola through them,
    with 2 the straight line. Non-uniform ``t`` is supported. Solved in NumPy and plain Python
    (the tridiagonal system for the second derivatives, by the Thomas algorithm), so it needs
    no SciPy and gives the same bits everywhere.

    Args:
        t: times (N,), s, strictly increasing, N >= 2.
        y: values (N,) or (N, k) (e.g. positions [m]).

    Returns:
        ``(dy, ddy)`` of the shape of ``y``: ``dy/dt``, ``d2y/dt2`` at the samples.
    """
    t = as_times(t, "spline_derivatives: t")
    y = as_real(y, "spline_derivatives: y")
    if y.shape[:1] != t.shape or y.ndim > 2:
        raise InvalidInputError(f"spline_derivatives: y must have shape (N,) or (N, k) with "
                                f"N = {t.shape[0]}, got {y.shape}")
    shape = y.shape
    y = y.reshape(len(t), -1)
    n = len(t)
    h = np.diff(t)
    d = np.diff(y, axis=0) / h[:, None]  # slopes of the chords (n - 1, k)
    if n == 2:  # the straight line
        return np.repeat(d, 2, axis=0).reshape(shape), np.zeros(shape)
    if n == 3:  # the parabola through the three samples
        c = 2.0 * (d[1] - d[0]) / (h[0] + h[1])
        dy = np.stack([d[0] - 0.5 * c * h[0], d[0] + 0.5 * c * h[0], d[1] + 0.5 * c * h[1]])
        return dy.reshape(shape), np.repeat(c[None, :], 3, axis=0).reshape(shape)
    # Interior conditions (C2 at t_1 .. t_{n-2}) on the second derivatives m_i:
    #   h_{i-1} m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_i m_{i+1} = 6 (d_i - d_{i-1}),
    # with not-a-knot, (m_1 - m_0) / h_0 = (m_2 - m_1) / h_1 (and the same at the other end),
    # used to eliminate m_0 and m_{n-1}: a tridiagonal system in m_1 .. m_{n-2}.
    sub = h[:-1].copy()
    diag = 2.0 * (h[:-1] + h[1:])
    sup = h[1:].copy()
    rhs = 6.0 * (d[1:] - d[:-1])
    h0, h1 = h[0], h[1]
    diag[0] = (h0 + h1) * (h0 + 2.0 * h1) / h1
    sup[0] = (h1 * h1 - h0 * h0) / h1
    ha, hb = h[-2], h[-1]
    sub[-1] = (ha * ha - hb * hb) / ha
    diag[-1] = (ha + hb) * (2.0 * ha + hb) / ha
    m_in = _thomas(sub, diag, sup, rhs)
    m = np.empty_like(y)
    m[1:-1] = m_in
    m[0] = ((h0 + h1) * m[1] - h0 * m[2]) / h1
    m[-1] = ((ha + hb) * m[-2] - hb * m[-3]) / ha
    dy = np.empty_like(y)
    dy[:-1] = d - h[:, None] * (2.0 * m[:-1] + m[1:]) / 6.0
    dy[-1] = d[-1] + h[-1] * (m[-2] + 2.0 * m[-1]) / 6.0
    return dy.reshape(shape), m.reshape(shape)


def _thomas(sub: FloatArray, diag: FloatArray, sup: FloatArray, rhs: FloatArray) -> FloatArray:
    """Solve the tridiagonal system (row i: ``sub[i] x[i-1] + diag[i] x[i] + sup[i] x[i+1]``,
    ``sub[0]`` and ``sup[-1]`` unused) for every column of ``rhs`` (n, k), without pivoting:
    the spline's system is diagonally dominant except in its first and last row, which the
    elimination handles first and last. Python floats: about a microsecond per row."""
    n = len(diag)
    a, b, c = sub.tolist(), diag.tolist(), sup.tolist()
    cols = [rhs[:, j].tolist() for j in range(rhs.shape[1])]
    cp = [0.0] * n
    beta = b[0]
    for col in cols:
        col[0] /= beta
    cp[0] = c[0] / beta if n > 1 else 0.0
    for i in range(1, n):
        beta = b[i] - a[i] * cp[i - 1]
        cp[i] = c[i] / beta if i < n - 1 else 0.0
        ai = a[i]
        for col in cols:
            col[i] = (col[i] - ai * col[i - 1]) / beta
    for i in range(n - 2, -1, -1):
        ci = cp[i]
        for col in cols:
            col[i] -= ci * col[i + 1]
    return np.array(cols, dtype=np.float64).T.reshape(n, rhs.shape[1])


def from_samples(
    t: ArrayLike,
    p: ArrayLike,
    v: ArrayLike | None = None,
    a: ArrayLike | None = None,
    name: str = "custom",
    *,
    source: str | None = None,
    lines: ArrayLike | None = None,
) -> TaskTrajectory:
    """A trajectory from sampled positions, with smooth velocities and accelerations where they
    are not given (SI units): what :func:`from_csv` builds.

    Missing ``v`` is the derivative of the not-a-knot cubic spline through ``p``
    (:func:`spline_derivatives`); missing ``a`` is the derivative of the spline through the
    given ``v`` if there is one, else the second derivative of the spline through ``p``. So
    with ``p`` alone, ``(p, v, a)`` are exactly one C2 curve at the samples. Positions sampled
    from a smooth curve give errors of order ``dt^4`` (v) and ``dt^2`` (a) against the curve's
    derivatives; noise in ``p`` is amplified (as any derivative does), so pass measured or
    analytic ``v`` and ``a`` when they are known.

    Args:
        t: times (N,), s, strictly increasing, N >= 2.
        p: positions (N, 2), m.
        v, a: velocities (N, 2) [m/s] and accelerations (N, 2) [m/s^2], or None.
        name, source, lines: see :class:`TaskTrajectory`.
    """
    t_arr = as_times(t, "t")
    n = t_arr.shape[0]
    p_arr = _samples(p, n, "p")
    v_arr = _samples(v, n, "v") if v is not None else None
    a_arr = _samples(a, n, "a") if a is not None else None
    if v_arr is None:
        v_arr, from_p = spline_derivatives(t_arr, p_arr)
        if a_arr is None:
            a_arr = from_p
    if a_arr is None:
        a_arr = spline_derivatives(t_arr, v_arr)[0]
    return TaskTrajectory(t=t_arr, p=p_arr, v=v_arr, a=a_arr, name=name, source=source,
                          lines=lines)


def from_csv(path: str | Path) -> TaskTrajectory:
    """A user's trajectory from a CSV file (:mod:`vgt_sym.trajectory_csv`): a header
    ``t,x,y`` (s, m) with optional ``vx,vy`` (m/s) and ``ax,ay`` (m/s^2), one sample a line;
    missing velocities and accelerations from a cubic spline (:func:`from_samples`). Nothing in
    the file is evaluated; every field is checked, and errors name the line and the column.

    Raises:
        InvalidInputError: the file is missing, too large, not UTF-8 text, or a header, field
            or time is wrong (the message names the line, the column and how to fix it).
    """
    table = read_table(path)
    col = table.columns

    def pair(a: str, b: str):
        return np.column_stack([col[a], col[b]]) if a in col else None

    return from_samples(col["t"], pair("x", "y"), pair("vx", "vy"), pair("ax", "ay"),
                        name=table.name, source=str(table.path), lines=table.lines)


def uniform_step(traj: TaskTrajectory) -> float:
    """The one sample step dt [s] of ``traj``, which a closed-loop run needs; refuses times
    that are not uniformly spaced (the same rule as :class:`vgt_sym.closed_loop.Problem`:
    every step within ``1e-9 max(dt, 1 s)`` of the mean), naming the first offending sample."""
    steps = np.diff(traj.t)
    dt = float(steps.mean())
    tol = 1e-9 * max(dt, 1.0)
    off = np.abs(steps - dt) > tol
    if off.any():
        # name the first step that differs from the first one (the mean hides where)
        first = np.abs(steps - steps[0]) > tol
        k = int(np.flatnonzero(first if first.any() else off)[0])
        raise InvalidInputError(
            f"{traj.where(k + 1)} is {float(steps[k])!r} s after the sample before it, but the "
            f"first step is {float(steps[0])!r} s (mean {dt!r} s): a closed-loop run needs "
            f"uniformly spaced times (one control step dt); resample the path on "
            f"t = t0 + k dt (vgt-sym resolve accepts any strictly increasing t)")
    return dt


#: The paper's two test trajectories by name, each a function ``dt -> TaskTrajectory``.
CASES: MappingProxyType[str, Callable[..., TaskTrajectory]] = MappingProxyType(
    {"case1": case1, "case2": case2})
