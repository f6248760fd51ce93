"""Tests of the reachable and orientation workspaces (paper section 2.1, Eqs. 7-9, Fig. 2)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

import vgt_sym
from vgt_sym import workspace as ws

PAD = math.radians(0.5)


@pytest.fixture(scope="module")
def model() -> vgt_sym.Model:
    return vgt_sym.load()


@pytest.fixture(scope="module")
def omap(model: vgt_sym.Model) -> ws.OrientationMap:
    return ws.orientation_map(model, 41, 41, 121)


def _box_samples(model: vgt_sym.Model, n: int, seed: int, beta: float | None = None):
    p = model.params
    rng = np.random.default_rng(seed)
    u = rng.uniform(size=(n, 3)) if beta is None else rng.beta(beta, beta, size=(n, 3))
    return p.s_min + (p.s_max - p.s_min) * u


def _face_samples(model: vgt_sym.Model, n: int, seed: int) -> np.ndarray:
    """Random q on each of the 6 faces of the stroke box, plus its 8 vertices."""
    p = model.params
    out = []
    for i, lim in itertools.product(range(3), (p.s_min, p.s_max)):
        q = _box_samples(model, n, seed + i)
        q[:, i] = lim[i]
        out.append(q)
    out.append(np.array(list(itertools.product(*zip(p.s_min, p.s_max, strict=True)))))
    return np.concatenate(out)


def _outward_points(model: vgt_sym.Model, offset: float, n: int = 41):
    """Boundary points (away from the piece ends) and their outward unit normals."""
    pts, nrm = [], []
    for c in ws.reachable_boundary(model, n).values():
        tang = np.gradient(c, axis=0)
        nn = np.column_stack([tang[:, 1], -tang[:, 0]])  # CCW polygon: right normal is outward
        nn /= np.linalg.norm(nn, axis=1)[:, None]
        pts.append(c[2:-2])
        nrm.append(nn[2:-2])
    pts, nrm = np.concatenate(pts), np.concatenate(nrm)
    return pts + offset * nrm


def _feasible_on_grid(model: vgt_sym.Model, xy: np.ndarray, theta: np.ndarray) -> np.ndarray:
    poses = np.empty((len(xy), len(theta), 3))
    poses[..., :2] = xy[:, None, :]
    poses[..., 2] = theta
    return model.ik(poses.reshape(-1, 3), on_invalid="mask").valid.reshape(len(xy), len(theta))


# --- reachable workspace: the pieces R1-R6 ---------------------------------------------------


def test_pieces_are_box_edges_in_a_closed_cycle(model: vgt_sym.Model) -> None:
    pieces = ws.reachable_boundary(model, 50)
    assert tuple(pieces) == ws.BOUNDARY_ORDER == ("R1", "R5", "R3", "R2", "R6", "R4")
    assert sorted(pieces) == [f"R{i}" for i in range(1, 7)]
    names = list(pieces)
    for a, b in zip(names, names[1:] + names[:1], strict=True):
        assert ws.PIECES[a].end == ws.PIECES[b].start
        np.testing.assert_array_equal(pieces[a][-1], pieces[b][0])
    for name, q in ws.boundary_strokes(model, 50).items():
        piece = ws.PIECES[name]
        fixed = [i for i in range(3) if i != piece.free]
        assert np.ptp(q[:, fixed], axis=0).max() == 0.0
        assert np.all(np.diff(q[:, piece.free]) != 0)
        assert model.in_strokes(q).all() and model.assembles(q).all()
        assert pieces[name].shape == (50, 2)
    poly = ws.reachable_polygon(model, 50)
    assert poly.shape == (6 * 49 + 1, 2)
    np.testing.assert_array_equal(poly[0], poly[-1])
    assert ws._shoelace(poly) > 0  # counter-clockwise


def test_pieces_satisfy_eqs_7_to_9(model: vgt_sym.Model) -> None:
    """R1/R2, R5/R6: (x+b)^2 + y^2 = (s1^2 + s3^2)/2 - d^2; R3/R4: |O2 - B11| = d (B11 fixed)."""
    b, d = model.params.b, model.params.d
    strokes = ws.boundary_strokes(model, 200)
    for name, xy in ws.reachable_boundary(model, 200).items():
        q = strokes[name]
        r2 = (xy[:, 0] + b) ** 2 + xy[:, 1] ** 2
        np.testing.assert_allclose(r2, (q[:, 0] ** 2 + q[:, 2] ** 2) / 2 - d**2, atol=1e-14)
        gamma = model.passive(q)[:, 2]
        b11 = np.column_stack([q[:, 1] * np.cos(gamma) + b, q[:, 1] * np.sin(gamma)])
        np.testing.assert_allclose(np.linalg.norm(xy - b11, axis=1), d, atol=1e-14)
        if name in ("R1", "R2"):  # a circle about A0: constant radius
            assert np.ptp(r2) < 1e-15
        if name in ("R3", "R4"):  # a circle about one fixed B11
            assert np.ptp(b11, axis=0).max() < 1e-15


def test_side_extremes_lie_at_level_curve_ends(model: vgt_sym.Model) -> None:
    """The claim behind R3-R6: along each level curve s1^2 + s3^2 = c of a face s2 = limit, the
    polar angle of O2 about A0 is extreme at an end of the curve (no fold inside the face)."""
    p, b = model.params, model.params.b
    lo, hi = p.s_min, p.s_max
    for c in np.linspace(lo[0] ** 2 + lo[2] ** 2, hi[0] ** 2 + hi[2] ** 2, 60)[1:-1]:
        s3 = np.linspace(np.sqrt(max(c - hi[0] ** 2, lo[2] ** 2)),
                         np.sqrt(min(c - lo[0] ** 2, hi[2] ** 2)), 801)
        s1 = np.sqrt(c - s3**2)
        for s2, pick, name in ((hi[1], np.argmax, "max"), (lo[1], np.argmin, "min")):
            xy = model.fk(np.column_stack([s1, np.full_like(s1, s2), s3]))[:, :2]
            psi = np.arctan2(xy[:, 1], xy[:, 0] + b)
            k = int(pick(psi))
            assert k in (0, len(psi) - 1), (c, name, k)
            # which end: s2_max side -> s3_min (R3) at small r, s1_max (R5) at large r, etc.
            expected_end = 0 if name == "max" else len(psi) - 1
            assert k == expected_end


# --- reachable workspace: against a dense sampling -----------------------------------------


def test_every_reachable_point_is_inside(model: vgt_sym.Model) -> None:
    q = np.concatenate([_box_samples(model, 100_000, 1), _box_samples(model, 50_000, 2, 0.3),
                        _face_samples(model, 5_000, 3)])
    xy = model.fk(q)[:, :2]
    assert ws.contains(model, xy, tol=1e-9).all()
    assert ws.boundary_distance(model, xy[:2000]).min() >= 0.0
    # The polygon itself (matplotlib's point-in-polygon) agrees on the interior samples.
    inner = xy[:20_000][ws.boundary_distance(model, xy[:20_000]) > 1e-6]
    assert MplPath(ws.reachable_polygon(model)).contains_points(inner).all()


def test_contains_agrees_with_polygon(model: vgt_sym.Model) -> None:
    poly = ws.reachable_polygon(model)
    g = np.random.default_rng(4).uniform(poly.min(0) - 0.01, poly.max(0) + 0.01, (20_000, 2))
    got = ws.contains(model, g)
    far = ws.boundary_distance(model, g) > 1e-7
    np.testing.assert_array_equal(got[far], MplPath(poly).contains_points(g[far]))
    assert 0.3 < got.mean() < 0.7
    assert ws.contains(model, g[0]) == got[0]
    with_tol = ws.contains(model, g, tol=1e-3)
    np.testing.assert_array_equal(with_tol, got | (ws.boundary_distance(model, g) <= 1e-3))


def test_points_outside_have_no_ik(model: vgt_sym.Model) -> None:
    """Boundary points pushed 0.5 mm outward: no orientation on a 0.01 deg grid is feasible."""
    out = _outward_points(model, 5e-4)
    assert ws.boundary_distance(model, out).min() > 0.49e-3
    assert not ws.contains(model, out).any()
    rng = ws.orientation_range(model)
    theta = np.arange(rng.theta_min - PAD, rng.theta_max + PAD, math.radians(0.01))
    assert not _feasible_on_grid(model, out, theta).any()
    # Beyond the orientation range nothing is feasible anywhere (the range is global).
    wide = np.radians(np.arange(-90.0, 90.0, 0.5))
    wide = wide[(wide < rng.theta_min) | (wide > rng.theta_max)]
    assert not _feasible_on_grid(model, out, wide).any()


def test_boundary_is_touched(model: vgt_sym.Model) -> None:
    """Sampled reachable points come within 2 mm of every point of every piece, and boundary
    points pushed 0.5 mm inward are reachable (some orientation on a 0.02 deg grid)."""
    xy = model.fk(_box_samples(model, 60_000, 5, 0.5))[:, :2]
    for name, c in ws.reachable_boundary(model, 100).items():
        d2 = ((c[:, None, :] - xy[None, :, :]) ** 2).sum(-1)
        assert np.sqrt(d2.min(axis=1)).max() < 2e-3, name
    inward = _outward_points(model, -5e-4)
    assert ws.contains(model, inward).all()
    rng = ws.orientation_range(model)
    theta = np.arange(rng.theta_min, rng.theta_max, math.radians(0.02))
    assert _feasible_on_grid(model, inward, theta).any(axis=1).all()


def test_area(model: vgt_sym.Model) -> None:
    """Shoelace area of the polygon = the polar integral of (Psi_hi - Psi_lo) r dr."""
    a = ws.area_mm2(model)
    r_min, r_max, r_lo, psi_lo, r_hi, psi_hi, _ = ws._polar_sides(model, ws.POLYGON_N)
    r = np.linspace(r_min, r_max, 200_001)
    f = (np.interp(r, r_hi, psi_hi) - np.interp(r, r_lo, psi_lo)) * r
    polar = float(np.sum((f[1:] + f[:-1]) / 2 * np.diff(r))) * 1e6
    assert a == pytest.approx(polar, rel=1e-6)
    assert a == pytest.approx(ws.area_mm2(model, 1000), rel=1e-6)
    # Monte Carlo over the bounding box, through the polygon test.
    poly = ws.reachable_polygon(model)
    lo, hi = poly.min(0), poly.max(0)
    g = np.random.default_rng(6).uniform(lo, hi, (400_000, 2))
    mc = ws.contains(model, g).mean() * np.prod(hi - lo) * 1e6
    assert a == pytest.approx(mc, rel=0.01)


# --- orientation range ---------------------------------------------------------------------


def test_orientation_range(model: vgt_sym.Model) -> None:
    rng = ws.orientation_range(model)
    p = model.params
    for q, th in ((rng.q_min, rng.theta_min), (rng.q_max, rng.theta_max)):
        assert model.in_strokes(q, tol=0.0)
        assert model.fk(q)[2] == pytest.approx(th, abs=1e-15)
    q = np.concatenate([_box_samples(model, 100_000, 7), _face_samples(model, 5_000, 8),
                        np.stack(np.meshgrid(*[np.linspace(p.s_min[i], p.s_max[i], 31)
                                               for i in range(3)], indexing="ij"),
                                 -1).reshape(-1, 3)])
    th = model.fk(q)[:, 2]
    assert th.min() >= rng.theta_min - 1e-14
    assert th.max() <= rng.theta_max + 1e-14
    # Both extremes are box vertices; the paper reports about [-30.3, 32.9] deg.
    np.testing.assert_array_equal(rng.q_min, [p.s_max[0], p.s_min[1], p.s_min[2]])
    np.testing.assert_array_equal(rng.q_max, [p.s_min[0], p.s_max[1], p.s_max[2]])
    assert math.degrees(rng.theta_min) == pytest.approx(-30.3, abs=0.01)
    assert math.degrees(rng.theta_max) == pytest.approx(32.9, abs=0.1)  # we get 32.82 deg
    assert ws._kkt_box_ok(model, rng.q_min, 1.0) and ws._kkt_box_ok(model, rng.q_max, -1.0)


# --- orientation map ------------------------------------------------------------------------


def test_orientation_map_shapes(omap: ws.OrientationMap, model: vgt_sym.Model) -> None:
    assert omap.x.shape == (41,) and omap.y.shape == (41,)
    for a in (omap.theta_min, omap.theta_max, omap.capability, omap.n_intervals):
        assert a.shape == (41, 41)
    ok = omap.reachable
    assert 0.3 < ok.mean() < 0.8
    np.testing.assert_array_equal(np.isnan(omap.theta_max), ~ok)
    assert (omap.n_intervals[ok] == 1).all() and (omap.n_intervals[~ok] == 0).all()
    assert (omap.capability[ok] >= 0).all()
    rng = ws.orientation_range(model)
    assert np.nanmin(omap.theta_min) >= rng.theta_min
    assert np.nanmax(omap.theta_max) <= rng.theta_max


def test_orientation_map_ends(omap: ws.OrientationMap, model: vgt_sym.Model) -> None:
    """Interval ends are feasible, 1e-8 rad beyond them is not, and in between is feasible."""
    xx, yy = np.meshgrid(omap.x, omap.y)
    ok = omap.reachable
    xy = np.column_stack([xx[ok], yy[ok]])
    lo, hi = omap.theta_min[ok], omap.theta_max[ok]

    def feas(th: np.ndarray) -> np.ndarray:
        return model.ik(np.column_stack([xy, th]), on_invalid="mask").valid

    assert feas(lo).all() and feas(hi).all()
    assert not feas(lo - 1e-8).any() and not feas(hi + 1e-8).any()
    for t in np.linspace(0, 1, 11):
        assert feas(lo + t * (hi - lo)).all()


def test_orientation_map_vs_reachable(omap: ws.OrientationMap, model: vgt_sym.Model) -> None:
    """Cells with an orientation lie in R1-R6; cells deeper than 2 mm inside have one."""
    xx, yy = np.meshgrid(omap.x, omap.y)
    xy = np.column_stack([xx.ravel(), yy.ravel()])
    ok = omap.reachable.ravel()
    assert ws.contains(model, xy[ok], tol=1e-9).all()
    inside = ws.contains(model, xy)
    deep = inside & (ws.boundary_distance(model, xy) > 2e-3)
    assert ok[deep].all()
    # Capability tends to zero at the border (paper section 2.1) and peaks inside.
    cap = omap.capability.ravel()
    near = ok & (ws.boundary_distance(model, xy) < 1e-3)
    assert np.degrees(cap[near]).max() < 5.0
    assert np.degrees(np.nanmax(cap)) > 55.0


def test_summary_and_plot(model: vgt_sym.Model, tmp_path) -> None:
    s = ws.summary(model)
    for k in ("theta_min_deg", "theta_max_deg", "area_mm2", "q_theta_min", "q_theta_max"):
        assert k in s
    assert s["theta_min_deg"] <= s["grid_theta_min_deg"] + 1e-12
    assert s["theta_max_deg"] >= s["grid_theta_max_deg"] - 1e-12
    assert s["area_mm2"] == pytest.approx(ws.area_mm2(model))
    path = ws.plot_workspace(model, tmp_path / "fig", nx=31, ny=31, ntheta=61)
    assert path.is_file() and path.suffix == ".png" and path.stat().st_size > 10_000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
