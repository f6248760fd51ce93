"""Reachable and orientation workspaces of the VGT tool point O2 (paper section 2.1, Fig. 2).

Everything here takes and returns NumPy arrays in SI units (metres, radians); only
:func:`summary` (``*_deg``, ``*_mm*`` keys) and :func:`plot_workspace` use millimetres and
degrees, and they say so. Every function takes ``data=`` (a :class:`~vgt_sym.data.Data`, one per
thread; default: the model's default data of the calling thread): the model is evaluated in its
buffers, and the polygon, its distance index, the polar sides and the orientation range are
cached in it (computed once per Data).

Reachable workspace: boundary curves R1-R6 (paper Eqs. 7-9)
------------------------------------------------------------
The reachable workspace is ``W = {O2(q) : q in the stroke box}``, the box being
``s_min <= q <= s_max`` (every configuration of the box assembles and none is singular: with
the paper's strokes ``|s3 - s2| < 2b < s2 + s3`` and ``|s3 - s1| < 2d < s1 + s3`` hold
strictly, so ``sin(gamma - beta) != 0`` and ``sin(alpha - theta) != 0`` in Eq. 14).

Derivation (the printed Eq. 7 is garbled; this is the form that the geometry gives). The
mechanism is two triangles (conventions.md): (A0, B0, B11) with sides 2b, s2, s3 and (A0, B11, A11)
with sides s3, 2d, s1, A0 = (-b, 0), B0 = (b, 0).

* From (A0, B0, B11): ``cos(beta) = (s3^2 + 4 b^2 - s2^2) / (4 b s3)``, and
  ``B11 = B0 + s2 (cos(gamma), sin(gamma)) = (s2 cos(gamma) + b, s2 sin(gamma))`` (Eqs. 1-2).
  ``beta`` depends on s2 and s3 only, and grows strictly with s2
  (``d beta / d s2 = s2 / (2 b s3 sin(beta)) > 0``).
* From (A0, B11, A11): ``cos(alpha - beta) = (s1^2 + s3^2 - 4 d^2) / (2 s1 s3)`` (Eqs. 3-4).
* O2 is the midpoint of A11 B11 (Eqs. 5-6), so ``O2 - A0 = ((A11 - A0) + (B11 - A0)) / 2`` and
  ``|O2 - A0|^2 = (s1^2 + s3^2 + 2 s1 s3 cos(alpha - beta)) / 4``, i.e. (Apollonius' median
  theorem)::

      (x + b)^2 + y^2 = r(s1, s3)^2 = (s1^2 + s3^2) / 2 - d^2                  (Eq. 7, 9)

  The printed Eq. 7 divides the left-hand side by ``s1^2 + s3^2``; the correct form has
  ``(s1^2 + s3^2) / 2`` on the right, as the printed Eq. 9 does.
* The polar angle of O2 about A0 is ``psi = beta(s2, s3) + phi(s1, s3)``, where ``phi`` is the
  angle at A0 of the triangle (A0, B11, O2) with sides s3, d, r:
  ``cos(phi) = (s3^2 + r^2 - d^2) / (2 s3 r)``, ``0 < phi < pi`` (A11 left of the diagonal).
* Also ``|O2 - B11| = d`` always, so with s2 and s3 fixed (B11 fixed) O2 moves on the circle of
  radius d about B11 as s1 varies::

      (x - X_B11)^2 + (y - Y_B11)^2 = d^2                                       (Eq. 8)

So r depends on (s1, s3) only and s2 only turns O2 about A0: for fixed (s1, s3) the s2 stroke
sweeps the arc ``psi in [beta(s2_min, s3), beta(s2_max, s3)] + phi(s1, s3)`` at radius
``r(s1, s3)``. In polar coordinates about A0 the workspace is therefore
``{(r, psi) : r_min <= r <= r_max, Psi_lo(r) <= psi <= Psi_hi(r)}`` with ``Psi_hi(r)`` the
maximum of ``beta(s2_max, s3) + phi(s1, s3)`` over the level curve ``s1^2 + s3^2 = 2 (r^2 +
d^2)`` of the (s1, s3) rectangle (and ``Psi_lo`` the minimum with ``s2_min``); each circle about
A0 meets W in one arc. Its boundary consists of

* the arcs ``r = r_max`` and ``r = r_min``: s1 and s3 both at max (both at min), s2 free --
  **R1** / **R2**, circles about A0 of radius ``R_sp`` with
  ``R_sp^2 = (s1_max/min^2 + s3_max/min^2) / 2 - d^2`` (the corrected Eq. 7);
* the two sides ``psi = Psi_hi(r)`` (s2 = s2_max, the left side) and ``psi = Psi_lo(r)``
  (s2 = s2_min, the right side). For the paper's geometry the extremum over each level curve
  lies at an end of it (s1 or s3 at a limit, never inside: a fold of a face would be a seventh
  curve; ``tests/test_workspace.py`` checks this over the whole family of level curves), so each
  side is two curves:

  - **R3**: s2 = s2_max, s3 = s3_min, s1 free: the circle of radius d about
    ``B11(s2_max, s3_min)`` (Eq. 8 with the "max" values);
  - **R5**: s1 = s1_max, s2 = s2_max, s3 free: the polar curve
    ``r(s3)^2 = (s1_max^2 + s3^2) / 2 - d^2``, ``psi = beta(s2_max, s3) + phi(s1_max, s3)``
    (Eq. 9 with "max"; the paper leaves implicit that s2 is at its limit too);
  - **R4**: s2 = s2_min, s3 = s3_max, s1 free: the circle of radius d about
    ``B11(s2_min, s3_max)`` (Eq. 8 with "min");
  - **R6**: s1 = s1_min, s2 = s2_min, s3 free: the polar curve of Eq. 9 with "min".

The six pieces are the images under the forward kinematics of six edges of the stroke box that
form a closed cycle through six of its eight vertices -- the "silhouette" of the box; the other
two vertices, (s1_max, s2_min, s3_min) and (s1_min, s2_max, s3_max), map inside W (they are the
extremes of theta, see below). Counter-clockwise the boundary runs
R1 (s2 up) -> R5 (s3 down) -> R3 (s1 down) -> R2 (s2 down) -> R6 (s3 up) -> R4 (s1 up).

Orientation workspace (paper Fig. 2)
------------------------------------
:func:`orientation_map` is the paper's direct search: at each point of an x-y grid, the poses
``(x, y, theta)`` of a theta grid go through the compiled, batched inverse kinematics
(``Model.ik(..., on_invalid="mask")``: a solution in the assembly mode with every stroke
in its limits), and the first and last feasible theta are refined by vectorized bisection.
:func:`orientation_range` gives the overall range of theta over the workspace by bounded
optimization of ``theta = fk(q)[2]`` over the stroke box (IPOPT, multi-start, on the model's
differentiable CasADi function), checked against the box vertices and a grid.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .data import Data, data_for
from .errors import SolverError, VgtError
from .model import Model

__all__ = (
    "BOUNDARY_ORDER",
    "PIECES",
    "OrientationMap",
    "OrientationRange",
    "Piece",
    "area_mm2",
    "boundary_distance",
    "boundary_strokes",
    "contains",
    "orientation_map",
    "orientation_range",
    "plot_workspace",
    "reachable_boundary",
    "reachable_polygon",
    "summary",
)

FloatArray = NDArray[np.float64]

#: Default number of points per boundary piece of :func:`reachable_polygon` (the chord error of
#: the polygon is then below 1e-8 m).
POLYGON_N = 4000


class Piece(NamedTuple):
    """One boundary curve: the image of the box edge from vertex ``start`` to vertex ``end``.

    A vertex is written per stroke as ``"min"`` or ``"max"``; exactly one stroke (``free``,
    0-based) differs between ``start`` and ``end``.
    """

    start: tuple[str, str, str]
    end: tuple[str, str, str]
    free: int
    description: str


_L, _H = "min", "max"

#: The six boundary pieces R1-R6 (paper Eqs. 7-9) in counter-clockwise order.
PIECES: MappingProxyType[str, Piece] = MappingProxyType({
    "R1": Piece((_H, _L, _H), (_H, _H, _H), 1,
                "s1 = s1_max, s3 = s3_max, s2 free: circle about A0 (Eq. 7, max)"),
    "R5": Piece((_H, _H, _H), (_H, _H, _L), 2,
                "s1 = s1_max, s2 = s2_max, s3 free: polar curve about A0 (Eq. 9, max)"),
    "R3": Piece((_H, _H, _L), (_L, _H, _L), 0,
                "s2 = s2_max, s3 = s3_min, s1 free: circle of radius d about B11 (Eq. 8, max)"),
    "R2": Piece((_L, _H, _L), (_L, _L, _L), 1,
                "s1 = s1_min, s3 = s3_min, s2 free: circle about A0 (Eq. 7, min)"),
    "R6": Piece((_L, _L, _L), (_L, _L, _H), 2,
                "s1 = s1_min, s2 = s2_min, s3 free: polar curve about A0 (Eq. 9, min)"),
    "R4": Piece((_L, _L, _H), (_H, _L, _H), 0,
                "s2 = s2_min, s3 = s3_max, s1 free: circle of radius d about B11 (Eq. 8, min)"),
})
#: Names of the pieces in the order the closed boundary traverses them (counter-clockwise).
BOUNDARY_ORDER: tuple[str, ...] = tuple(PIECES)


def _cache(data: Data) -> dict:
    """The workspace results cached in ``data`` (a Model is read-only, so they live in its
    Data: one per thread, like every other per-call state)."""
    return data._workspace


def _vertex(model: Model, v: tuple[str, str, str]) -> FloatArray:
    p = model.params
    return np.array([p.s_min[i] if c == _L else p.s_max[i] for i, c in enumerate(v)])


# --- reachable workspace -------------------------------------------------------------------


class BoundaryStructureError(VgtError):
    """The R1-R6 description of the boundary does not hold for this geometry."""


def require_full_assembly(model: Model, n: int = 9, *, data: Data | None = None) -> None:
    """The six-edge boundary R1-R6 holds where the whole stroke box assembles (as for the
    paper's geometry); elsewhere part of the border is the singular set, not a stroke limit."""
    grid = model.params.stroke_grid(n)
    ok = model.assembles(grid)
    if not ok.all():
        raise BoundaryStructureError(
            f"the boundary curves R1-R6 (Eqs. 7-9) assume that the whole stroke box assembles, "
            f"but {100 * (1 - ok.mean()):.1f}% of it does not for this geometry (e.g. q = "
            f"{grid[~ok][0].tolist()} m); the orientation range and map are still computed, "
            f"and the area is then estimated from the orientation map's grid")


def boundary_strokes(model: Model, n: int = 400, *,
                     data: Data | None = None) -> dict[str, FloatArray]:
    """Strokes q (n, 3) [m] along each box edge whose image is a boundary piece R1-R6.

    Keys in :data:`BOUNDARY_ORDER` (counter-clockwise); each edge is sampled uniformly from its
    ``start`` to its ``end`` vertex (see :data:`PIECES`), both included.
    """
    if n < 2:
        raise ValueError(f"n must be at least 2, not {n}")
    require_full_assembly(model, data=data)
    out = {}
    for name, piece in PIECES.items():
        a, b = _vertex(model, piece.start), _vertex(model, piece.end)
        q = np.repeat(a[None, :], n, axis=0)
        q[:, piece.free] = np.linspace(a[piece.free], b[piece.free], n)  # ends exact
        out[name] = q
    return out


def reachable_boundary(model: Model, n: int = 400, *,
                       data: Data | None = None) -> dict[str, FloatArray]:
    """Boundary curves R1-R6 (paper Eqs. 7-9) of the reachable workspace of O2, in metres.

    Returns ``{name: (n, 2) array of (x, y)}`` in the counter-clockwise order of
    :data:`BOUNDARY_ORDER` (R1, R5, R3, R2, R6, R4); the last point of each piece is the first
    of the next. Each piece is the forward kinematics (Eqs. 5-6) of a box edge, see
    :data:`PIECES` and the module docstring for the derivation:
    R1/R2 satisfy ``(x + b)^2 + y^2 = (s1^2 + s3^2)/2 - d^2`` at (max, max)/(min, min) (Eq. 7),
    R3/R4 ``|O2 - B11| = d`` with B11 fixed by (s2, s3) at (max, min)/(min, max) (Eq. 8),
    R5/R6 the same radius law with s1 at max/min and s3 free (Eq. 9).
    """
    return {name: model.fk(q, data=data)[:, :2].copy()
            for name, q in boundary_strokes(model, n, data=data).items()}


def reachable_polygon(model: Model, n: int = POLYGON_N, *,
                      data: Data | None = None) -> FloatArray:
    """The reachable-workspace boundary as a closed counter-clockwise polygon (K, 2) [m].

    The pieces of :func:`reachable_boundary` (``n`` points each) joined in order, without the
    repeated joints; the first vertex is repeated at the end (``K = 6 (n - 1) + 1``).
    """
    key = ("polygon", n)
    data = data_for(model, data)
    cache = _cache(data)
    if key not in cache:
        pieces = reachable_boundary(model, n, data=data)
        poly = np.concatenate([c[:-1] for c in pieces.values()] + [pieces["R1"][:1]])
        poly.setflags(write=False)
        cache[key] = poly
    return cache[key]


def _shoelace(poly: FloatArray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def area_mm2(model: Model, n: int = POLYGON_N, *, data: Data | None = None) -> float:
    """Area of the reachable workspace [mm^2] (shoelace formula on :func:`reachable_polygon`)."""
    return _shoelace(reachable_polygon(model, n, data=data)) * 1e6


def _segment_dist2(p: FloatArray, a: FloatArray, seg: FloatArray) -> FloatArray:
    """Squared distances of points p (..., 2) to segments a + t seg, t in [0, 1] (broadcast)."""
    px, py = p[..., 0] - a[..., 0], p[..., 1] - a[..., 1]
    sx, sy = seg[..., 0], seg[..., 1]
    seg2 = sx * sx + sy * sy
    t = np.clip((px * sx + py * sy) / np.where(seg2 > 0, seg2, 1.0), 0.0, 1.0)
    dx, dy = px - t * sx, py - t * sy
    return dx * dx + dy * dy


def _distance_index(model: Model, n: int, group: int = 80, *,
                    data: Data | None = None) -> tuple[FloatArray, ...]:
    """The polygon's segments in groups of ``group``, with each group's chord and the largest
    distance of the group's vertices from it (for the bound of :func:`boundary_distance`)."""
    key = ("distance_index", n, group)
    data = data_for(model, data)
    cache = _cache(data)
    if key not in cache:
        poly = reachable_polygon(model, n, data=data)
        ngroups = -(-(len(poly) - 1) // group)
        pad = np.concatenate([poly, np.repeat(poly[-1:], ngroups * group + 1 - len(poly), 0)])
        fine_a = np.stack([pad[i * group:(i + 1) * group] for i in range(ngroups)])
        fine_b = np.stack([pad[i * group + 1:(i + 1) * group + 1] for i in range(ngroups)])
        chord_a, chord_b = pad[0:-1:group], pad[group::group]
        dev = np.sqrt(_segment_dist2(fine_b, chord_a[:, None], (chord_b - chord_a)[:, None]))
        cache[key] = (fine_a, fine_b - fine_a, chord_a, chord_b - chord_a, dev.max(axis=1))
    return cache[key]


def boundary_distance(model: Model, xy: ArrayLike, n: int = POLYGON_N, *,
                      data: Data | None = None) -> FloatArray:
    """Unsigned distance [m] from each point (N, 2) to the boundary polygon.

    Exact distance to :func:`reachable_polygon`, found through a coarse polygon (every
    ``group``-th vertex) and a bound on how far the fine polygon strays from it.
    """
    pts = np.atleast_2d(np.asarray(xy, dtype=float))
    fine_a, fine_seg, chord_a, chord_seg, dev = _distance_index(model, n, data=data)
    out = np.empty(len(pts))
    chunk = max(1, 4_000_000 // len(chord_a))
    for i in range(0, len(pts), chunk):
        p = pts[i:i + chunk]
        dc = np.sqrt(_segment_dist2(p[:, None, :], chord_a, chord_seg))  # (m, groups)
        j = np.argmin(dc, axis=1)  # the exact distance to the nearest group is an upper bound
        upper = np.sqrt(_segment_dist2(p[:, None, :], fine_a[j], fine_seg[j]).min(axis=1))
        pi, gi = np.nonzero(dc - dev <= upper[:, None] + 1e-15)
        d2 = _segment_dist2(p[pi, None, :], fine_a[gi], fine_seg[gi]).min(axis=1)
        best = np.full(len(p), np.inf)
        np.minimum.at(best, pi, d2)
        out[i:i + chunk] = np.sqrt(best)
    return out


def _polar_sides(model: Model, n: int, *, data: Data | None = None) -> tuple[FloatArray, ...]:
    """Polar description of W about A0 (module docstring): r_min, r_max and the tabulated
    sides ``psi = Psi_lo(r)`` (R6 + R4) and ``psi = Psi_hi(r)`` (R3 + R5), r increasing."""
    key = ("polar", n)
    data = data_for(model, data)
    cache = _cache(data)
    if key not in cache:
        pc = reachable_boundary(model, n, data=data)
        b = model.params.b
        right = np.concatenate([pc["R6"][:-1], pc["R4"]])
        left = np.concatenate([pc["R3"][::-1][:-1], pc["R5"][::-1]])
        out = []
        for side in (right, left):
            r = np.hypot(side[:, 0] + b, side[:, 1])
            psi = np.arctan2(side[:, 1], side[:, 0] + b)
            if not np.all(np.diff(r) > 0):
                raise RuntimeError("a side of the workspace is not monotone in r about A0; the "
                                   "R1-R6 structure of the module docstring does not hold")
            out += [r, psi]
        r_lo, psi_lo, r_hi, psi_hi = out
        slope = max(np.max(np.abs(np.diff(psi_lo) / np.diff(r_lo))),
                    np.max(np.abs(np.diff(psi_hi) / np.diff(r_hi))))
        cache[key] = (r_lo[0], r_lo[-1], r_lo, psi_lo, r_hi, psi_hi, float(slope))
    return cache[key]


def contains(model: Model, xy: ArrayLike, tol: float = 0.0, n: int = POLYGON_N, *,
             data: Data | None = None) -> NDArray:
    """True where the point(s) ``xy`` [m], (2,) or (N, 2), lie in the reachable workspace.

    Exact polar test about A0 (module docstring): ``r_min <= r <= r_max`` (R2, R1 of Eq. 7) and
    ``Psi_lo(r) <= psi <= Psi_hi(r)``, the sides R6 + R4 and R3 + R5 (Eqs. 8-9) tabulated with
    ``n`` points per piece (interpolation error below 1e-9 m for the default ``n``). With
    ``tol > 0``, points within ``tol`` metres of the boundary polygon also count as inside.
    """
    pts = np.asarray(xy, dtype=float)
    single = pts.ndim == 1
    pts = np.atleast_2d(pts)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy has shape {np.shape(xy)}; expected (2,) or (N, 2) in metres")
    r_min, r_max, r_lo, psi_lo, r_hi, psi_hi, slope = _polar_sides(model, n, data=data)
    b = model.params.b
    r = np.hypot(pts[:, 0] + b, pts[:, 1])
    psi = np.arctan2(pts[:, 1], pts[:, 0] + b)
    rc = np.clip(r, r_min, r_max)
    lo, hi = np.interp(rc, r_lo, psi_lo), np.interp(rc, r_hi, psi_hi)
    inside = (r >= r_min) & (r <= r_max) & (psi >= lo) & (psi <= hi)
    if tol > 0:
        # Necessary condition for being within tol of W, then the exact distance check.
        slack = np.arcsin(np.minimum(1.0, tol / np.maximum(r, tol))) + 2 * slope * tol + 1e-9
        cand = (~inside & (r >= r_min - tol) & (r <= r_max + tol)
                & (psi >= lo - slack) & (psi <= hi + slack))
        if cand.any():
            inside[cand] = boundary_distance(model, pts[cand], n, data=data) <= tol
    return bool(inside[0]) if single else inside


# --- orientation range ---------------------------------------------------------------------


class OrientationRange(NamedTuple):
    """Overall range of the top-plate orientation theta over the workspace [rad], with the
    strokes [m] at which each extreme is reached."""

    theta_min: float
    theta_max: float
    q_min: FloatArray
    q_max: FloatArray


# NamedTuple's generated __new__ cannot resolve this module's string annotations: give it types.
OrientationRange.__new__.__annotations__.update(q_min=np.ndarray, q_max=np.ndarray)


CLOSURE_MARGIN = 1e-9  # keep |cos| < 1: strictly assembled, away from the singular border


def _theta_solver(model: Model, sign: float) -> ca.Function:
    q = ca.SX.sym("q", 3)
    theta = model.symbolic("vgt_fk")(q)[2]
    opts = {
        "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
        "ipopt.tol": 1e-12, "ipopt.bound_relax_factor": 0.0,
        "ipopt.honor_original_bounds": "yes", "show_eval_warnings": False,
    }
    # The closure cosines keep the search where the mechanism assembles: for a geometry whose
    # stroke box does not assemble everywhere, an extreme may lie on that border.
    cosines = model.symbolic("vgt_closure")(q)
    return ca.nlpsol("vgt_theta_extreme", "ipopt",
                     {"x": q, "f": sign * theta, "g": cosines}, opts)


def _kkt_box_ok(model: Model, q: FloatArray, sign: float, tol: float = 1e-9, *,
                data: Data | None = None) -> bool:
    """First-order optimality of ``min sign * theta`` over the box at q (projected gradient)."""
    p = model.params
    g = sign * model.jacobian(q, data=data)[2]
    at_lo = q <= p.s_min + tol
    at_hi = q >= p.s_max - tol
    free = ~(at_lo | at_hi)
    return bool(np.all(g[at_lo] >= -1e-9) and np.all(g[at_hi] <= 1e-9)
                and np.all(np.abs(g[free]) <= 1e-7))


def orientation_range(model: Model, n_starts: int = 3, *,
                      data: Data | None = None) -> OrientationRange:
    """Range ``[theta_min, theta_max]`` [rad] of the top plate over the whole workspace.

    The paper (section 2.1) reports about [-30.3 deg, 32.9 deg]. Computed as
    ``min / max theta = fk(q)[2]`` (Eqs. 1-4) over the stroke box by IPOPT (bounds kept exactly,
    gradients from the model's CasADi function) from ``n_starts^3`` starts on a grid of the box;
    the best of those, of the 8 box vertices and of a 21^3 grid is taken, and it must satisfy the
    box KKT conditions (:class:`~vgt_sym.errors.SolverError` otherwise). For the paper's
    geometry both extremes are box vertices where every stroke is at a limit.
    """
    key = ("orientation_range", n_starts)
    data = data_for(model, data)
    cache = _cache(data)
    if key in cache:
        return cache[key]
    p = model.params
    lo, hi = np.asarray(p.s_min, float), np.asarray(p.s_max, float)
    axes = [np.linspace(lo[i], hi[i], max(n_starts, 1) + 2)[1:-1] for i in range(3)]
    starts = np.array(list(itertools.product(*axes)))
    starts = starts[model.assembles(starts)]
    verts = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
    grid = p.stroke_grid(21)
    result = []
    for sign in (1.0, -1.0):
        solver = _theta_solver(model, sign)
        cands = [verts, grid]
        for x0 in starts:
            sol = solver(x0=x0, lbx=lo, ubx=hi, lbg=-1 + CLOSURE_MARGIN, ubg=1 - CLOSURE_MARGIN)
            if solver.stats()["success"]:
                cands.append(np.clip(np.asarray(sol["x"], float).ravel(), lo, hi)[None])
        cands = np.concatenate(cands)
        cands = cands[model.assembles(cands)]
        vals = sign * model.fk(cands, data=data)[:, 2]
        k = int(np.argmin(vals))
        q = cands[k].copy()
        on_closure_border = np.max(np.abs(model.closure(q, data=data))) > 1 - 1e-6
        if not on_closure_border and not _kkt_box_ok(model, q, sign, data=data):
            raise SolverError(f"orientation extreme ({'min' if sign > 0 else 'max'}) at q = "
                              f"{q.tolist()} m fails the box KKT conditions")
        q.setflags(write=False)
        result.append((float(model.fk(q, data=data)[2]), q))
    out = OrientationRange(result[0][0], result[1][0], result[0][1], result[1][1])
    cache[key] = out
    return out


# --- orientation workspace (direct search, Fig. 2) -------------------------------------------


@dataclass(frozen=True)
class OrientationMap:
    """Feasible orientation interval at each point of an x-y grid (paper Fig. 2).

    ``theta_min``, ``theta_max`` [rad] and ``n_intervals`` have shape ``(ny, nx)`` and are indexed
    ``[iy, ix]`` (point ``(x[ix], y[iy])``); NaN (and ``n_intervals == 0``) where no theta of the
    search grid is feasible. ``n_intervals`` counts the separate runs of feasible theta on the
    search grid (1 where the feasible set is one interval). ``theta`` is that search grid.
    """

    x: FloatArray
    y: FloatArray
    theta_min: FloatArray
    theta_max: FloatArray
    n_intervals: NDArray[np.int64]
    theta: FloatArray

    @property
    def capability(self) -> FloatArray:
        """Orientation capability ``theta_max - theta_min`` [rad] (NaN where unreachable)."""
        return self.theta_max - self.theta_min

    @property
    def reachable(self) -> NDArray[np.bool_]:
        """True where some orientation was found feasible."""
        return np.isfinite(self.theta_min)


def _feasible(model: Model, xy: FloatArray, theta: FloatArray,
              data: Data) -> NDArray[np.bool_]:
    """Whether each pose (xy[i], theta[i]) has an IK solution within the strokes."""
    if len(xy) == 0:
        return np.zeros(0, bool)
    return model.ik(np.column_stack([xy, theta]), on_invalid="mask", data=data).valid


def _bisect(model: Model, xy: FloatArray, good: FloatArray, bad: FloatArray,
            tol: float, data: Data) -> FloatArray:
    """Move ``good`` (feasible) and ``bad`` (infeasible) theta together to within ``tol``."""
    good, bad = good.copy(), bad.copy()
    while len(good) and np.max(np.abs(good - bad)) > tol:
        mid = 0.5 * (good + bad)
        ok = _feasible(model, xy, mid, data)
        good = np.where(ok, mid, good)
        bad = np.where(ok, bad, mid)
    return good


def orientation_map(model: Model, nx: int = 121, ny: int = 121, ntheta: int = 241, *,
                    xlim: tuple[float, float] | None = None,
                    ylim: tuple[float, float] | None = None,
                    tol: float = 1e-10, chunk: int = 1_000_000,
                    data: Data | None = None) -> OrientationMap:
    """Orientation workspace by direct search (paper Fig. 2), through the compiled model.

    On an ``nx`` x ``ny`` grid over ``xlim`` x ``ylim`` [m] (default: the bounding box of the
    reachable workspace), every pose ``(x, y, theta)`` of ``ntheta`` orientations spanning
    :func:`orientation_range` (padded by 0.5 deg, so the end orientations are infeasible
    everywhere) goes through the batched ``Model.ik(..., on_invalid="mask")``: feasible means
    an IK solution in conventions.md's assembly mode with every stroke in its limits. The first and
    last feasible orientation of each point are then refined by vectorized bisection against
    their infeasible grid neighbours to ``tol`` rad: the returned ends are feasible, and
    ``tol`` beyond them lies an infeasible orientation. Points whose feasible interval is
    narrower than the grid step may be missed (NaN) -- they lie within a fraction of a
    millimetre of the boundary, where the capability tends to zero.
    """
    if min(nx, ny) < 2 or ntheta < 3:
        raise ValueError("need nx, ny >= 2 and ntheta >= 3")
    if xlim is None or ylim is None:
        try:
            poly = reachable_polygon(model, data=data)
        except BoundaryStructureError:  # bounding box of a dense sampling instead, padded
            p = model.params
            q = np.random.default_rng(0).uniform(p.s_min, p.s_max, (200_000, 3))
            poly = model.fk(q[model.assembles(q)], data=data)[:, :2]
            poly = np.vstack([poly.min(axis=0) - 2e-3, poly.max(axis=0) + 2e-3])
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        xlim = xlim if xlim is not None else (float(lo[0]), float(hi[0]))
        ylim = ylim if ylim is not None else (float(lo[1]), float(hi[1]))
    x = np.linspace(*xlim, nx)
    y = np.linspace(*ylim, ny)
    rng = orientation_range(model, data=data)
    pad = np.radians(0.5)
    theta = np.linspace(rng.theta_min - pad, rng.theta_max + pad, ntheta)
    xx, yy = np.meshgrid(x, y)  # (ny, nx): [iy, ix]
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    npts = len(pts)
    valid = np.zeros((npts, ntheta), bool)
    rows = max(1, chunk // ntheta)
    for i in range(0, npts, rows):
        p = pts[i:i + rows]
        poses = np.empty((len(p), ntheta, 3))
        poses[..., :2] = p[:, None, :]
        poses[..., 2] = theta[None, :]
        valid[i:i + rows] = model.ik(poses.reshape(-1, 3), on_invalid="mask",
                                     data=data).valid.reshape(len(p), ntheta)
    anyv = valid.any(axis=1)
    runs = (np.count_nonzero(np.diff(valid.astype(np.int8), axis=1) == 1, axis=1)
            + valid[:, 0]).astype(np.int64)
    first = np.argmax(valid, axis=1)
    last = ntheta - 1 - np.argmax(valid[:, ::-1], axis=1)
    tmin = np.full(npts, np.nan)
    tmax = np.full(npts, np.nan)
    idx = np.flatnonzero(anyv)
    f, la, pxy = first[idx], last[idx], pts[idx]
    # The padded grid ends are infeasible, so first >= 1 and last <= ntheta - 2; guard anyway.
    lo_bad = theta[np.maximum(f - 1, 0)]
    hi_bad = theta[np.minimum(la + 1, ntheta - 1)]
    tmin[idx] = _bisect(model, pxy, theta[f], lo_bad, tol, data)
    tmax[idx] = _bisect(model, pxy, theta[la], hi_bad, tol, data)
    shape = (ny, nx)
    return OrientationMap(x=x, y=y, theta_min=tmin.reshape(shape), theta_max=tmax.reshape(shape),
                          n_intervals=runs.reshape(shape), theta=theta)


# --- summary and figure ---------------------------------------------------------------------


def summary(model: Model, *, data: Data | None = None) -> dict:
    """Workspace figures of merit (degrees and millimetres where the key says so).

    ``theta_min_deg``/``theta_max_deg`` and ``q_theta_min``/``q_theta_max`` [m] from
    :func:`orientation_range` (paper section 2.1: about [-30.3, 32.9] deg), ``area_mm2`` of the
    reachable workspace (R1-R6, Eqs. 7-9), its extent and perimeter [mm], the ends of the pieces
    [mm], and ``grid_theta_*_deg`` from a 41^3 grid of the stroke box as a check.
    """
    p = model.params
    rng = orientation_range(model, data=data)
    try:
        poly = reachable_polygon(model, data=data)
    except BoundaryStructureError as exc:
        return _summary_without_boundary(model, rng, str(exc), data)
    th = model.fk(p.stroke_grid(41), data=data)[:, 2]
    pieces = reachable_boundary(model, 2, data=data)
    return {
        "theta_min_deg": float(np.degrees(rng.theta_min)),
        "theta_max_deg": float(np.degrees(rng.theta_max)),
        "q_theta_min": rng.q_min.tolist(),
        "q_theta_max": rng.q_max.tolist(),
        "grid_theta_min_deg": float(np.degrees(th.min())),
        "grid_theta_max_deg": float(np.degrees(th.max())),
        "area_mm2": area_mm2(model, data=data),
        "perimeter_mm": float(np.sum(np.hypot(*np.diff(poly, axis=0).T)) * 1e3),
        "x_range_mm": (float(poly[:, 0].min() * 1e3), float(poly[:, 0].max() * 1e3)),
        "y_range_mm": (float(poly[:, 1].min() * 1e3), float(poly[:, 1].max() * 1e3)),
        "piece_ends_mm": {k: (v * 1e3).tolist() for k, v in pieces.items()},
    }


def _summary_without_boundary(model: Model, rng: OrientationRange, why: str,
                              data: Data) -> dict:
    """Summary for a geometry without the R1-R6 structure: area from the reachable cells of a
    fine orientation map (direct search), so it is an estimate to about the cell size."""
    omap = orientation_map(model, 241, 241, 121, data=data)
    cell = (omap.x[1] - omap.x[0]) * (omap.y[1] - omap.y[0])
    return {
        "theta_min_deg": float(np.degrees(rng.theta_min)),
        "theta_max_deg": float(np.degrees(rng.theta_max)),
        "q_theta_min": rng.q_min.tolist(),
        "q_theta_max": rng.q_max.tolist(),
        "area_mm2": float(omap.reachable.sum() * cell * 1e6),
        "area_method": "grid estimate (241 x 241 cells)",
        "boundary": why,
    }


def plot_workspace(model: Model, out_dir: str | Path, *, nx: int = 161, ny: int = 161,
                   ntheta: int = 241, filename: str = "workspace.png",
                   data: Data | None = None) -> Path:
    """Write the workspace figure (paper Fig. 2) to ``out_dir/filename`` and return its path.

    Left: the boundary curves R1-R6 (Eqs. 7-9) of the reachable workspace, labelled, over the
    images of random stroke-box configurations. Middle: the orientation capability
    ``theta_max - theta_min`` [deg] of :func:`orientation_map` as a colour image over x-y [mm]
    (the paper's right panel; colour map cividis, perceptually uniform), clipped to the
    boundary: grid cells that the direct search found no interval for but that the workspace
    reaches (within a cell of the boundary, where the interval is narrower than the search's
    theta step) are shown at 0, the capability at the boundary itself. Right: the orientation
    workspace in 3-D, the surfaces theta_max(x, y) and theta_min(x, y) [deg] coloured by theta
    (viridis). Uses the Agg backend.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / filename
    try:
        pieces = reachable_boundary(model, 300, data=data)
        poly = reachable_polygon(model, data=data)
    except BoundaryStructureError:
        pieces, poly = {}, None
    omap = orientation_map(model, nx, ny, ntheta, data=data)
    rng = orientation_range(model, data=data)
    p = model.params
    q = np.random.default_rng(0).uniform(p.s_min, p.s_max, (4000, 3))
    xy = model.fk(q[model.assembles(q)], data=data)[:, :2] * 1e3
    colors = plt.get_cmap("tab10").colors

    fig = plt.figure(figsize=(19, 6.8), layout="constrained")
    ax1 = fig.add_subplot(1, 3, 1)
    ax1.scatter(xy[:, 0], xy[:, 1], s=1, c="0.75", label="O2(q), random q in stroke box")
    for (name, c), col in zip(pieces.items(), colors, strict=False):
        c = c * 1e3
        ax1.plot(c[:, 0], c[:, 1], lw=2, color=col, label=f"{name}: {PIECES[name].description}")
        m = c[len(c) // 2]
        ax1.annotate(name, m, fontsize=12, weight="bold", color=col,
                     xytext=(4, 4), textcoords="offset points")
    ax1.set_aspect("equal")
    ax1.set_xlabel("x [mm]")
    ax1.set_ylabel("y [mm]")
    area = summary(model, data=data)["area_mm2"]
    ax1.set_title(f"Reachable workspace of O2 (Eqs. 7-9), area {area:.0f} mm$^2$")
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1)

    ax2 = fig.add_subplot(1, 3, 2)
    cap = np.degrees(omap.capability)
    if poly is not None:
        # Cells the search found nothing in but that reach into the workspace: their interval
        # is narrower than the theta step (it closes to a point on the boundary), so 0; the
        # image is then clipped to the boundary, leaving no white seam along it.
        xx, yy = np.meshgrid(omap.x, omap.y)
        cell = float(np.hypot(omap.x[1] - omap.x[0], omap.y[1] - omap.y[0]))
        gap = ~np.isfinite(cap)
        near = np.zeros_like(gap)
        near[gap] = contains(model, np.column_stack([xx[gap], yy[gap]]), tol=cell, data=data)
        cap = np.where(near, 0.0, cap)
    im = ax2.pcolormesh(omap.x * 1e3, omap.y * 1e3, cap, shading="nearest", cmap="cividis",
                        vmin=0.0)
    if poly is not None:
        clip = PathPatch(MplPath(poly * 1e3), transform=ax2.transData, facecolor="none",
                         edgecolor="none")
        ax2.add_patch(clip)
        im.set_clip_path(clip)
    for c in pieces.values():
        ax2.plot(c[:, 0] * 1e3, c[:, 1] * 1e3, "k", lw=1)
    fig.colorbar(im, ax=ax2, shrink=0.7,
                 label="orientation capability theta_max - theta_min [deg]")
    ax2.set_aspect("equal")
    ax2.set_xlabel("x [mm]")
    ax2.set_ylabel("y [mm]")
    ax2.set_title("Orientation capability (direct search, Fig. 2 right)")

    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    step = max(1, int(np.ceil(max(nx, ny) / 80)))  # about 80 x 80 facets per surface
    xs, ys = omap.x[::step] * 1e3, omap.y[::step] * 1e3
    xx3, yy3 = np.meshgrid(xs, ys)
    norm = Normalize(np.degrees(rng.theta_min), np.degrees(rng.theta_max))
    for arr, alpha in ((omap.theta_min, 1.0), (omap.theta_max, 0.8)):
        z = np.degrees(arr[::step, ::step])
        ax3.plot_surface(xx3, yy3, z, cmap="viridis", norm=norm, rstride=1, cstride=1,
                         linewidth=0, antialiased=False, alpha=alpha)
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="viridis"), ax=ax3, shrink=0.6,
                 pad=0.08, label="theta [deg]")
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("theta [deg]", labelpad=8)
    ax3.set_title(f"Orientation workspace: theta between theta_min(x, y) (lower sheet)\nand "
                  f"theta_max(x, y) (upper sheet); theta in [{np.degrees(rng.theta_min):.2f}, "
                  f"{np.degrees(rng.theta_max):.2f}] deg")
    ax3.view_init(elev=18, azim=-120)  # from the base's far side: both sheets in view
    ax3.set_box_aspect(None, zoom=0.88)  # room for the z label inside the axes
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
