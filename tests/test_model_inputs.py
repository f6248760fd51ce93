"""Input checks of the Model's public methods (issue 7, rows 19-23).

Each row of the issue has a test with its exact input, and next to it tests of the class of
fault: other inputs of the same kind. Every state here is evaluated singly or in small batches,
so the file runs in about a second.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from tests.conftest import random_q
from vgt_sym import InvalidInputError, Masked, NotAssembledError, OutOfStrokesError

Q = np.array([0.27, 0.26, 0.38])  # inside the paper's stroke box: assembles
QD = np.array([0.1, -0.2, 0.05])
F = np.array([1.0, -2.0, 0.5])

# Every public method that takes strokes (and maybe velocities, forces), with its arguments.
STROKE_METHODS = {
    "passive": ("q",),
    "fk": ("q",),
    "passive_rates": ("q",),
    "jacobian": ("q",),
    "jacobian_det": ("q",),
    "mass_matrix": ("q",),
    "bias": ("q", "qd"),
    "mc": ("q", "qd"),
    "passive_acc_bias": ("q", "qd"),
    "forward_dynamics": ("q", "qd", "F"),
    "kinetic_energy": ("q", "qd"),
}
GOOD = {"q": Q, "qd": QD, "F": F}


def _call(model, name, on_invalid="raise", **override):
    args = [override.get(a, GOOD[a]) for a in STROKE_METHODS[name]]
    return getattr(model, name)(*args, on_invalid=on_invalid)


def _batch(x, n=3):
    return np.tile(np.asarray(x, dtype=float), (n, 1))


def _outputs(value):
    """The arrays of a call's value: one array (or scalar), or the tuple of mc."""
    return list(value) if isinstance(value, tuple) else [value]


def _triangle_closes(a: float, b: float, c: float) -> bool:
    """Independent form of the strict triangle inequality: positive sides, the largest one
    shorter than the sum of the two others."""
    x, y, z = sorted((a, b, c))
    return x > 0 and z < x + y


# --- row 19: negative strokes assemble ---------------------------------------------------------


def test_row19_negative_strokes_do_not_assemble(model):
    q = [-0.25, -0.25, -0.37]
    assert not model.assembles(q)
    # The old test |cos| < 1 on the law-of-cosines cosines accepts it: that was the fault.
    assert (np.abs(model.closure(q)) < 1).all()
    with pytest.raises(NotAssembledError, match=r"s1 = -0.25 m, s2 = -0.25 m, s3 = -0.37 m "
                                                 r"are not positive lengths"):
        model.fk(np.array(q))
    with pytest.raises(NotAssembledError, match="not positive lengths"):
        model.fk(q)  # a list goes the general way, with the same answer


@pytest.mark.parametrize("name", sorted(STROKE_METHODS))
@pytest.mark.parametrize("q", [[-0.25, -0.25, -0.37], [-0.25, 0.25, 0.37], [0.25, -0.25, 0.37],
                               [0.27, 0.26, -0.38], [0.0, 0.26, 0.38], [0.27, 0.0, 0.38]])
def test_row19_every_method_refuses_or_masks_non_positive_strokes(model, name, q):
    q = np.array(q)
    bad = [f"s{i + 1} = {s} m" for i, s in enumerate(q) if not s > 0]
    with pytest.raises(NotAssembledError, match=bad[0]):
        _call(model, name, q=q)
    with pytest.raises(NotAssembledError, match=r"row 1 of 3"):
        _call(model, name, q=np.array([Q, q, Q]), qd=_batch(QD), F=_batch(F))
    out = _call(model, name, "mask", q=np.array([Q, q, Q]), qd=_batch(QD), F=_batch(F))
    assert out.valid.tolist() == [True, False, True]
    for o in _outputs(out.value):
        assert np.isnan(o[1]).all() and np.isfinite(o[[0, 2]]).all()


def test_row19_assembles_is_the_triangle_inequalities_with_positive_sides(model):
    """The class of fault: any sign pattern, zero, tiny and large strokes."""
    rng = np.random.default_rng(7)
    q = rng.uniform(-0.6, 0.6, size=(4000, 3))
    q[:50] *= 1e6  # large strokes that still close
    q[50:100, rng.integers(0, 3, 50)] = 0.0
    b2, d2 = 2 * model.params.b, 2 * model.params.d
    expect = np.array([_triangle_closes(b2, s2, s3) and _triangle_closes(s3, d2, s1)
                       for s1, s2, s3 in q])
    # Away from the border (where rounding may decide either way) the two forms agree.
    s1, s2, s3 = q.T
    gaps = np.stack([np.abs(s3 - s2) - b2, s2 + s3 - b2, np.abs(s3 - s1) - d2, s1 + s3 - d2])
    far = np.min(np.abs(gaps), axis=0) > 1e-9 * np.maximum(1, np.abs(q).max(axis=1))
    assert far.sum() > 3900 and expect[far].any() and (~expect[far]).any()
    got = model.assembles(q)
    np.testing.assert_array_equal(got[far], expect[far])
    # Every method agrees with assembles, row by row, in batches and for single states.
    for name in STROKE_METHODS:
        out = _call(model, name, "mask", q=q, qd=_batch(QD, len(q)), F=_batch(F, len(q)))
        np.testing.assert_array_equal(out.valid, got)
    for row in np.flatnonzero(~got)[:20]:
        assert not model.assembles(q[row])
        with pytest.raises(NotAssembledError, match="does not assemble"):
            model.fk(q[row])
    for row in np.flatnonzero(got)[:20]:
        assert model.assembles(q[row])
        phi = model.passive(q[row])
        assert np.abs(model.loop_residual(q[row], phi)).max() < 1e-9 * max(1, np.abs(q[row]).max())


def test_row19_huge_strokes(model):
    # Strokes of 100 km close (the triangles exist): assembles, fk is a real pose.
    q = np.array([1e5, 1e5, 1e5])
    assert model.assembles(q)
    assert np.abs(model.loop_residual(q, model.passive(q))).max() < 1e-6
    # Strokes so large that the squares overflow: said so, not "does not assemble".
    q = np.array([1e200, 1e200, 1e200])
    with pytest.raises(InvalidInputError, match="strokes this large overflow float64"):
        model.fk(q)
    assert not _call(model, "mc", "mask", q=q).valid
    # A stroke of 1e200 with two short ones does not close, and says which triangle.
    with pytest.raises(NotAssembledError, match=r"triangle \(A0, B0, B11\) needs"):
        model.fk(np.array([0.27, 0.26, 1e200]))


# --- row 20: ik with a NaN row under mask ------------------------------------------------------


def test_row20_ik_masks_a_nan_row(model):
    pose = model.fk(Q)
    batch = np.array([pose, [np.nan, 0.25, 0.0]])
    out = model.ik(batch, on_invalid="mask")
    assert isinstance(out, Masked)
    assert out.valid.tolist() == [True, False]
    np.testing.assert_array_equal(out.value[0], model.ik(pose))
    assert np.isnan(out.value[1]).all()


@pytest.mark.parametrize("bad", [[np.nan, 0.25, 0.0], [0.0, np.inf, 0.0], [0.0, 0.25, -np.inf],
                                 [1e200, 0.0, 0.0], [1e200, 1e200, 0.0], [0.0, -0.25, 0.0],
                                 [0.0, 0.40, 0.0]])
def test_row20_ik_class_every_invalid_pose_is_masked(model, bad):
    pose = model.fk(Q)
    out = model.ik(np.array([pose, bad, pose]), on_invalid="mask")
    assert out.valid.tolist() == [True, False, True]
    assert np.isnan(out.value[1]).all() and np.isfinite(out.value[[0, 2]]).all()
    single = model.ik(np.array(bad), on_invalid="mask")
    assert isinstance(single, Masked) and single.valid == np.False_ and single.value.shape == (3,)
    with pytest.raises((InvalidInputError, NotAssembledError, OutOfStrokesError)):
        model.ik(np.array(bad))


def test_row20_ik_errors_say_what_is_wrong(model):
    with pytest.raises(InvalidInputError, match=r"pose holds NaN .* row 1"):
        model.ik(np.array([model.fk(Q), [np.nan, 0.25, 0.0]]))
    with pytest.raises(OutOfStrokesError, match="overflow float64"):
        model.ik([1e200, 1e200, 0.0])
    with pytest.raises(NotAssembledError, match="assembly mode"):
        model.ik([0.0, -0.25, 0.0])


# --- row 21: NaN q under mask, huge qd ---------------------------------------------------------


def test_row21_mc_nan_q_under_mask_is_masked(model):
    out = model.mc(np.array([np.nan, 0.26, 0.38]), QD, on_invalid="mask")
    assert isinstance(out, Masked) and out.valid == np.False_
    m, c = out.value
    assert m.shape == (3, 3) and c.shape == (3,) and np.isnan(m).all() and np.isnan(c).all()
    out = model.mc(np.array([Q, [np.nan, 0.26, 0.38]]), _batch(QD, 2), on_invalid="mask")
    assert out.valid.tolist() == [True, False]
    np.testing.assert_array_equal(out.value[0][0], model.mc(Q, QD)[0])


def test_row21_mc_huge_qd_is_an_input_error(model):
    with pytest.raises(InvalidInputError, match=r"overflow float64 at qd = \[1e\+200, 0.0, 0.0\]"
                                                r" m/s") as err:
        model.mc(Q, [1e200, 0, 0])
    assert "does not assemble" not in str(err.value) and "singular" not in str(err.value)
    with pytest.raises(InvalidInputError, match="overflow float64 at qd"):
        model.mc(Q, np.array([1e200, 0, 0]))


@pytest.mark.parametrize("name", ["bias", "mc", "passive_acc_bias", "forward_dynamics",
                                  "kinetic_energy"])
def test_row21_class_huge_velocities_and_forces(model, name):
    huge = np.array([1e200, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match=r"overflow float64 at qd = \[1e\+200"):
        _call(model, name, qd=huge)
    out = _call(model, name, "mask", q=_batch(Q, 2), qd=np.array([QD, huge]), F=_batch(F, 2))
    assert out.valid.tolist() == [True, False]
    if name == "forward_dynamics":
        force = np.array([1.7e308, -1.7e308, 1.7e308])
        with pytest.raises(InvalidInputError, match=r"overflow float64 at F = \[1.7e\+308"):
            _call(model, name, F=force)


@pytest.mark.parametrize("name", sorted(STROKE_METHODS))
def test_row21_class_nan_inputs_name_the_argument(model, name):
    for arg in STROKE_METHODS[name]:
        for value in (np.nan, np.inf, -np.inf):
            x = GOOD[arg].copy()
            x[1] = value
            with pytest.raises(InvalidInputError, match=rf"^{arg} holds NaN or inf"):
                _call(model, name, **{arg: x})
            out = _call(model, name, "mask", **{arg: x})
            assert out.valid == np.False_
            assert all(np.isnan(o).all() for o in _outputs(out.value))


def test_row21_singular_configuration_is_named(model):
    # s3 - s2 just under 2b: the triangle (A0, B0, B11) closes, but cos beta rounds past 1.
    b2 = 2 * model.params.b
    q = next(q for eps in (5e-17, 1e-16, 2e-16, 3e-16)
             if model.assembles(q := np.array([0.27, 0.12, 0.12 + b2 - eps]))
             and abs(model.closure(q)[0]) > 1)
    with pytest.raises(NotAssembledError, match="singular configuration"):
        model.jacobian(q)
    assert not model.jacobian(q[None, :], on_invalid="mask").valid[0]


# --- row 22: complex, bool, strings, None, objects ---------------------------------------------

BAD_VALUES = {
    "complex": np.array([0.27, 0.26, 0.38]) + 1e-3j,
    "complex list": [0.27 + 0j, 0.26, 0.38],
    "bool": np.array([True, True, False]),
    "bool in a list": [0.27, True, 0.38],
    "None in a list": [0.27, None, 0.38],
    "object array": np.array([0.27, None, 0.38], dtype=object),
    "str": "0.27 0.26 0.38",
    "str list": ["0.27", "0.26", "0.38"],
    "str array": np.array(["0.27", "0.26", "0.38"]),
    "None": None,
    "dict": {"q": 1},
    "datetime": np.array(["2020-01-01"] * 3, dtype="datetime64[D]"),
    "huge int": [10**400, 1, 1],
}


@pytest.mark.parametrize("kind", sorted(BAD_VALUES))
def test_row22_non_real_input_is_refused(model, kind):
    bad = BAD_VALUES[kind]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: refused, not cast
        for name, args in STROKE_METHODS.items():
            for arg in args:
                for on_invalid in ("raise", "mask"):
                    with pytest.raises(InvalidInputError, match=rf"^{arg} "):
                        _call(model, name, on_invalid, **{arg: bad})
        for on_invalid in ("raise", "mask"):
            with pytest.raises(InvalidInputError, match="^pose "):
                model.ik(bad, on_invalid=on_invalid)
        for method in (model.assembles, model.in_strokes, model.closure):
            with pytest.raises(InvalidInputError, match="^q "):
                method(bad)
        with pytest.raises(InvalidInputError, match="^phi "):
            model.loop_residual(Q, bad)


def test_row22_messages_name_the_fault(model):
    with pytest.raises(InvalidInputError, match="complex numbers.*x.real"):
        model.fk(BAD_VALUES["complex"])
    with pytest.raises(InvalidInputError, match="booleans"):
        model.mc(Q, [True, False, False])
    with pytest.raises(InvalidInputError, match="holds None"):
        model.fk([0.27, None, 0.38])
    with pytest.raises(InvalidInputError, match="is None"):
        model.fk(None)
    with pytest.raises(InvalidInputError, match="holds a str"):
        model.fk(["0.27", "0.26", "0.38"])


def test_row22_class_shapes_are_checked_not_broadcast(model):
    for bad in (np.array([0.3]), np.zeros(4), np.zeros((3, 1)), np.zeros((2, 3, 3)), 0.3):
        with pytest.raises(InvalidInputError, match="shape"):
            model.fk(bad)
        with pytest.raises(InvalidInputError, match="shape"):
            model.mc(Q, bad)
    with pytest.raises(InvalidInputError, match="qd has 2 row"):
        model.mc(_batch(Q, 3), _batch(QD, 2))
    with pytest.raises(InvalidInputError, match="phi has shape"):
        model.loop_residual(_batch(Q, 3), np.zeros((2, 4)))
    with pytest.raises(InvalidInputError, match="tol"):
        model.in_strokes(Q, tol=True)
    assert model.fk(np.zeros((0, 3))).shape == (0, 3)


def test_single_fast_path_equals_general_path(model):
    """Views, other dtypes and lists take the general path; the values are the same."""
    wide = np.zeros(6)
    wide[::2] = Q
    for name in STROKE_METHODS:
        ref = _outputs(_call(model, name))
        variants = [
            {"q": wide[::2]},  # strided view
            {"q": Q.tolist()},
            {"q": Q.astype(np.longdouble)},
            {"q": Q[None, :]},  # a batch of one
            {"q": np.asfortranarray(_batch(Q, 2))[:1]},
        ]
        for override in variants:
            got = _outputs(_call(model, name, **override))
            for g, r in zip(got, ref, strict=True):
                np.testing.assert_array_equal(np.squeeze(g), r)
    q32 = Q.astype(np.float32)
    np.testing.assert_array_equal(model.fk(q32), model.fk(q32.astype(np.float64)))
    assert model.assembles(np.array([1, 1, 1])) and not model.assembles(np.array([1, 1, 0]))


# --- row 23: on_invalid -------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["bogus", "Mask", "", None, 1, True])
def test_row23_unknown_on_invalid_is_refused_everywhere(model, value):
    msg = r"on_invalid must be 'raise' or 'mask'"
    for name in STROKE_METHODS:
        with pytest.raises(InvalidInputError, match=msg):
            _call(model, name, value)  # one valid state: the fast path must not skip the check
        with pytest.raises(InvalidInputError, match=msg):
            _call(model, name, value, q=_batch(Q), qd=_batch(QD), F=_batch(F))
    with pytest.raises(InvalidInputError, match=msg):
        model.ik(model.fk(Q), on_invalid=value)
    with pytest.raises(InvalidInputError, match=msg):
        model.ik(model.fk(_batch(Q)), on_invalid=value)


# --- the masked result --------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(STROKE_METHODS))
def test_mask_returns_one_masked_whose_value_is_the_raise_value(model, name):
    q = random_q(model, 5, seed=3)
    kw = {"q": q, "qd": _batch(QD, len(q)), "F": _batch(F, len(q))}
    plain, masked = _call(model, name, **kw), _call(model, name, "mask", **kw)
    assert isinstance(masked, Masked) and masked.valid.dtype == bool
    assert masked.valid.shape == (len(q),) and masked.valid.all()
    assert type(masked.value) is type(plain)  # the tuple (M, C) for mc, else one array
    for m, p in zip(_outputs(masked.value), _outputs(plain), strict=True):
        np.testing.assert_array_equal(m, p)
    one, one_masked = _call(model, name), _call(model, name, "mask")
    assert isinstance(one_masked, Masked) and one_masked.valid == np.True_
    for m, p in zip(_outputs(one_masked.value), _outputs(one), strict=True):
        np.testing.assert_array_equal(m, p)


def test_mc_returns_a_tuple(model):
    assert isinstance(model.mc(Q, QD), tuple)
    assert isinstance(model.mc(_batch(Q), _batch(QD)), tuple)



def test_stroke_grid_size_is_a_whole_number(model):
    assert model.params.stroke_grid(2).shape == (8, 3)
    for n in (1, 2.5, True, "3", None):
        with pytest.raises(InvalidInputError, match="^n "):
            model.params.stroke_grid(n)
