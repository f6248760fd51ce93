"""The redundancy resolution's generated functions (codegen/redundancy_functions.py) and the
runtime package around them: Eq. 19 once, no code generation at run time, checked inputs, safe
output files."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import vgt_sym
from tests import reference_model as ref
from tests.conftest import ROOT, random_q
from vgt_sym import compiled
from vgt_sym import redundancy as rd
from vgt_sym import trajectories as tr
from vgt_sym.errors import GeneratedCodeError, InvalidInputError, OutputExistsError
from vgt_sym.redundancy import resolver as rd_resolver

SRC = ROOT / "src" / "vgt_sym"


def eq19(q: np.ndarray, ref_params: dict) -> np.ndarray:
    """Eq. 19 written here from the paper: (1/n) sum_i ((q_i - q_i*) / (q_iM - q_im))^2."""
    g = ref_params["geometry"]
    lo = np.array([g[f"s{i}_min"] for i in (1, 2, 3)])
    hi = np.array([g[f"s{i}_max"] for i in (1, 2, 3)])
    return np.sum(((q - (lo + hi) / 2) / (hi - lo)) ** 2, axis=-1) / 3


def call(model, name: str, *args) -> list[np.ndarray]:
    out = model.function(name)(*args)
    out = out if isinstance(out, tuple | list) else [out]
    return [np.asarray(ca.DM(o)).ravel() for o in out]


@pytest.fixture(scope="module")
def optimum(model):
    """Interior optima (no stroke at a limit) of case 2: (theta, p, v, a)."""
    res = rd.resolve_trajectory(model, tr.case2(0.05))
    k = np.flatnonzero(res.active == 0)[::9]
    return res.theta[k], res.p[k], res.v[k], res.a[k]


# --- Eq. 19 has one source ----------------------------------------------------------------------


def test_joint_limit_cost_is_the_generated_eq19(model, ref_params):
    rng = np.random.default_rng(3)
    par = model.params
    q = rng.uniform(par.s_min - 0.05, par.s_max + 0.05, (500, 3))  # inside and outside the box
    np.testing.assert_allclose(rd.joint_limit_cost(model, q), eq19(q, ref_params),
                               rtol=1e-14, atol=0)
    one = rd.joint_limit_cost(model, q[7])
    assert isinstance(one, float) and one == pytest.approx(eq19(q[7], ref_params), rel=1e-14)
    assert rd.joint_limit_cost(model, q.reshape(5, 100, 3)).shape == (5, 100)
    q[3] = np.nan  # masked rows (NaN) give NaN, not an error
    assert np.isnan(rd.joint_limit_cost(model, q)[3])
    with pytest.raises(InvalidInputError):
        rd.joint_limit_cost(model, np.ones((4, 2)))
    with pytest.raises(InvalidInputError):
        rd.joint_limit_cost(model, np.array([True, False, True]))
    entry = {f["name"]: f for f in model.manifest["functions"]}["vgt_joint_limit_cost"]
    assert entry["ops_cse"] > 0 and entry["map"] == "vgt_joint_limit_cost_map"


def _check_nlp_point(model, ref_params, x, y, th, sig, lam, h=1e-5):
    p = np.array([x, y])

    def q_ref(t):
        return ref.ik(np.array([x, y, t]), ref_params)

    def phi_ref(t):
        return eq19(q_ref(t), ref_params)

    def dlag(t):  # d/dtheta of sigma Phi + lam . q, from the generated first derivatives
        return sig * call(model, "vgt_red_gf", t, p)[1][0] + lam @ call(
            model, "vgt_red_jg", t, p)[1]

    (phi,) = call(model, "vgt_red_f", th, p)
    (qg,) = call(model, "vgt_red_g", th, p)
    phi2, g = call(model, "vgt_red_gf", th, p)
    q3, dq = call(model, "vgt_red_jg", th, p)
    np.testing.assert_allclose(qg, q_ref(th), rtol=1e-13)
    assert phi[0] == pytest.approx(phi_ref(th), rel=1e-12, abs=1e-15)
    assert phi2[0] == phi[0] and np.array_equal(q3, qg)
    assert g[0] == pytest.approx((phi_ref(th + h) - phi_ref(th - h)) / (2 * h),
                                 rel=1e-6, abs=1e-9)
    np.testing.assert_allclose(dq, (q_ref(th + h) - q_ref(th - h)) / (2 * h),
                               rtol=1e-6, atol=1e-9)
    (hess,) = call(model, "vgt_red_h", th, p, sig, lam)
    assert hess[0] == pytest.approx((dlag(th + h) - dlag(th - h)) / (2 * h), rel=1e-6,
                                    abs=1e-8)
    # The grid function: Phi where every stroke is inside and the mode holds, else inf.
    (out,) = call(model, "vgt_red_grid", np.array([x, y, th]))
    par = model.params
    margin = np.minimum(qg - par.s_min, par.s_max - qg).min()
    in_mode = bool((call(model, "vgt_ik_mode", np.array([x, y, th]))[0] > 0).all())
    feas = margin if in_mode else min(margin, -1.0)
    assert out[1] == pytest.approx(feas, abs=1e-15)
    assert (out[0] == phi[0]) if feas >= 0 else out[0] == np.inf


def test_nlp_functions_agree_with_reference_ik_and_eq19(model, ref_params):
    """f, g, grad f, jac g, Hessian of the Lagrangian and the grid function, against the
    independent NumPy IK and Eq. 19 (derivatives by central differences)."""
    rng = np.random.default_rng(4)
    pose = model.fk(random_q(model, 40, seed=4))
    # Also orientations away from the states' own (strokes outside the box: grid gives inf).
    pose[::2, 2] += rng.uniform(-0.3, 0.3, len(pose[::2]))
    for (x, y, th), sig, lam in zip(pose, rng.uniform(0.5, 2, len(pose)),
                                    rng.normal(size=(len(pose), 3))):
        _check_nlp_point(model, ref_params, x, y, th, sig, lam)


def test_verification_newton_and_rates_functions(model, optimum):
    theta, p, v, a = optimum
    free = np.array([1.0, 0, 0, 0])
    for th, pk, vk, ak in zip(theta, p, v, a):
        q, mode, phi, g, g_th, dq = call(model, "vgt_red_eval", th, pk)
        assert np.all(mode > 0) and abs(g[0]) <= rd.KKT_TOL and g_th[0] > 0
        np.testing.assert_array_equal(q, call(model, "vgt_red_g", th, pk)[0])
        assert g_th[0] == pytest.approx(
            (call(model, "vgt_red_gf", th + 1e-5, pk)[1][0]
             - call(model, "vgt_red_gf", th - 1e-5, pk)[1][0]) / 2e-5, rel=1e-6)
        # Newton on dPhi/dtheta = 0 returns to the optimum from 1e-3 rad away ...
        th_n, resid = call(model, "vgt_red_newton", th + 1e-3, pk, free, 0.0)
        assert abs(th_n[0] - th) < 1e-11 and abs(resid[0]) < 1e-12
        # ... and on s_1 = target puts s_1 there.
        target = q[0] + 1e-4
        th_n, resid = call(model, "vgt_red_newton", th, pk, np.eye(4)[1], target)
        assert abs(call(model, "vgt_red_g", th_n[0], pk)[0][0] - target) < 1e-14

        # Rates: theta*(t) of the moving point p + v t + a t^2 / 2, by finite differences.
        def theta_star(t, pk=pk, vk=vk, ak=ak, th=th):
            return call(model, "vgt_red_newton", th, pk + vk * t + ak * t * t / 2, free,
                        0.0)[0][0]

        h = 1e-3
        t_m, t_0, t_p = theta_star(-h), theta_star(0.0), theta_star(h)
        q_r, qd, qdd, thd, thdd = call(model, "vgt_red_rates", th, pk, vk, ak, free)
        np.testing.assert_array_equal(q_r, q)
        assert thd[0] == pytest.approx((t_p - t_m) / (2 * h), rel=1e-5, abs=1e-8)
        assert thdd[0] == pytest.approx((t_p - 2 * t_0 + t_m) / h**2, rel=1e-3, abs=1e-5)
        jac = model.jacobian(q)
        np.testing.assert_allclose(jac @ qd, np.r_[vk, thd], atol=1e-12)


def test_serialized_backend_resolves_the_same(model):
    serialized = vgt_sym.load(backend="serialized")
    traj = tr.case2(0.05)
    a = rd.resolve_trajectory(model, traj)
    b = rd.resolve_trajectory(serialized, traj)
    assert a.stats["backend"] == "compiled" and b.stats["backend"] == "serialized"
    for name in ("theta", "q", "qd", "qdd", "cost"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-12, atol=1e-14)


# --- nothing is generated or compiled at run time -------------------------------------------------


def _modules(root: Path):
    for path in sorted(root.rglob("*.py")):
        yield path, ast.parse(path.read_text(), filename=str(path))


def _names(tree: ast.AST) -> set[str]:
    """Every name, attribute and imported name a module uses."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            out.add(node.id)
        elif isinstance(node, ast.Attribute):
            out.add(node.attr)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            out.update(a.name.split(".")[0] for a in node.names)
            if isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module.split(".")[0])
    return out


def test_no_runtime_code_generation_in_the_source():
    """No module of vgt_sym uses CasADi's CodeGenerator; the redundancy package compiles
    nothing, imports no argparse and prints nothing (its functions come from generated/)."""
    modules = list(_modules(SRC))
    assert len(modules) > 10
    for path, tree in modules:
        assert "CodeGenerator" not in _names(tree), path
    red = [m for m in modules if m[0].relative_to(SRC).parts[0] == "redundancy"]
    assert {p.name for p, _ in red} >= {"formulation.py", "methods.py", "verification.py",
                                         "io.py", "__init__.py"}
    for path, tree in red:
        names = _names(tree)
        for banned in ("compile_library", "compiled", "external", "tempfile", "argparse",
                       "print", "generate"):
            assert banned not in names, f"{path} uses {banned}"


def test_resolve_generates_and_compiles_nothing(monkeypatch):
    model = vgt_sym.load()  # its own library is compiled (or cached) here, before the guard

    def refuse(*args, **kwargs):
        raise AssertionError("code generated or compiled at run time")

    monkeypatch.setattr(compiled, "compile_library", refuse)
    monkeypatch.setattr(ca, "CodeGenerator", refuse)
    monkeypatch.setattr(ca, "external", refuse)
    res = rd.resolve_trajectory(model, tr.case2(0.1))  # a new model: a new resolver, solvers
    assert res.stats["backend"] == "compiled" and res.n_active == 0


def test_missing_generated_functions_are_named(model):
    class OldModel:  # a generated/ from before the redundancy functions were generated
        manifest = {"functions": [f for f in model.manifest["functions"]
                                  if not f["name"].startswith("vgt_red_")]}
        generated_dir = Path("/somewhere/generated")

    with pytest.raises(GeneratedCodeError, match=r"vgt_red_f.*make codegen"):
        rd_resolver.Resolver(OldModel(), None)


# --- inputs --------------------------------------------------------------------------------------


@pytest.mark.parametrize("t, k", [([0.0, 0.1, 0.1, 0.2], 2), ([0.0, 0.2, 0.1, 0.3], 2),
                                  ([0.3, 0.2, 0.1, 0.0], 1)])
def test_resolve_refuses_times_that_do_not_increase(model, t, k):
    p = np.tile([0.0, 0.27], (4, 1))
    z = np.zeros((4, 2))
    with pytest.raises(InvalidInputError, match="strictly increasing") as info:
        rd.resolve(model, t, p, z, z)
    assert f"t[{k}] = {t[k]!r} s follows t[{k - 1}] = {t[k - 1]!r} s" in str(info.value)


def test_resolve_refuses_non_real_inputs(model):
    z = np.zeros((2, 2))
    with pytest.raises(InvalidInputError, match="complex"):
        rd.resolve(model, [0.0, 0.1], np.array([[0, 0.27], [0, 0.27]], complex), z, z)
    with pytest.raises(InvalidInputError, match="grid_step"):
        rd.resolve(model, [0.0, 0.1], [[0, 0.27], [0, 0.27]], z, z, grid_step=math.radians(11))


# --- save ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_res(model):
    return rd.resolve_trajectory(model, tr.case2(0.1))


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_save_refuses_an_existing_file_unless_overwrite(tmp_path, small_res, suffix):
    path = tmp_path / f"mine{suffix}"
    path.write_text("the user's own data\n")
    with pytest.raises(OutputExistsError, match="overwrite"):
        rd.save(small_res, path)
    assert path.read_text() == "the user's own data\n"
    assert rd.save(small_res, path, overwrite=True) == path
    if suffix == ".csv":
        q = np.loadtxt(path, delimiter=",", skiprows=2)[:, 4:7]
    else:
        q = np.column_stack([np.load(path)[f"s{i}"] for i in (1, 2, 3)])
    np.testing.assert_array_equal(q, small_res.q)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary left


def test_save_is_atomic_and_checks_the_path(tmp_path, small_res, monkeypatch):
    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savetxt", broken)
    with pytest.raises(OSError, match="disk full"):
        rd.save(small_res, tmp_path / "q.csv")
    assert list(tmp_path.iterdir()) == []  # neither the file nor a temporary
    monkeypatch.undo()
    with pytest.raises(InvalidInputError, match="does not exist"):
        rd.save(small_res, tmp_path / "nowhere" / "q.csv")
    (tmp_path / "d.csv").mkdir()
    with pytest.raises(InvalidInputError, match="directory"):
        rd.save(small_res, tmp_path / "d.csv", overwrite=True)
