"""The parametric model (issue 10, section 1): model.with_params over the generated vgt_p_*.

At the geometry file's parameters it equals the baked model to 1e-14 relative; at other
parameters it equals the baked model regenerated for them (one `python -m codegen` run in a
module fixture, loaded with the serialized backend so that nothing is compiled) to 1e-12.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

import vgt_sym
from codegen import build as cg_build
from codegen import parametric as cg_parametric
from codegen import parametric_redundancy as cg_parametric_redundancy
from codegen.geometry import GeometryError, load_geometry
from tests.conftest import GEOMETRY
from vgt_sym import param_rules, parametric
from vgt_sym.parametric import ParametricModel

# Another design: every kind of parameter changed (geometry, strokes, friction, masses, inertias,
# centres of mass); the stroke box still assembles everywhere.
OTHER = {"b": 0.15, "d": 0.125, "s1_min": 0.2, "s2_max": 0.35, "s3_min": 0.33, "s3_max": 0.44,
         "c": 35.0, "m2": 0.35, "I4": 0.9e-3, "rho_c5": 0.07, "m8": 1.6, "I8": 4e-3,
         "rho_c8": 0.05}
TOML_KEYS = {"b": ("geometry", "b"), "d": ("geometry", "d"), "c": ("friction", "c")}


def _toml_with(values: dict[str, float]) -> str:
    """The geometry file with ``values`` (PARAM_NAMES keys) substituted, written out plainly."""
    geo = load_geometry(GEOMETRY)
    full = dict(zip(cg_build.PARAM_NAMES, cg_build.param_vector(geo)))
    full.update(values)
    lines = ["[geometry]"]
    lines += [f"{k} = {full[k]!r}" for k in ("b", "d", "s1_min", "s1_max", "s2_min", "s2_max",
                                              "s3_min", "s3_max")]
    lines += ["[friction]", f"c = {full['c']!r}"]
    for bid in param_rules.BODY_IDS:
        lines += [f"[bodies.{bid}]"] + [f"{k} = {full[f'{k}{bid}']!r}"
                                         for k in param_rules.BODY_KEYS]
    return "\n".join(lines) + "\n"


def _states(model, n=300, seed=3):
    rng = np.random.default_rng(seed)
    q = rng.uniform(model.params.s_min, model.params.s_max, size=(n, 3))
    q = q[model.assembles(q)]
    return q, rng.uniform(-0.5, 0.5, q.shape), rng.uniform(-20, 20, q.shape)


METHODS = ("passive", "closure", "fk", "passive_rates", "passive_acc_bias", "jacobian",
           "jacobian_det", "mass_matrix", "bias", "mc", "forward_dynamics", "inverse_dynamics",
           "task_acc_bias", "kinetic_energy")


def _args(name, q, qd, f):
    n = {"bias": 2, "mc": 2, "kinetic_energy": 2, "passive_acc_bias": 2, "task_acc_bias": 2,
         "forward_dynamics": 3, "inverse_dynamics": 3}.get(name, 1)
    return (q, qd, f)[:n]


def _max_rel(a, b) -> float:
    """Largest difference per state relative to the largest entry of that state's output."""
    a, b = np.asarray(a).reshape(len(a), -1), np.asarray(b).reshape(len(b), -1)
    scale = np.max(np.abs(a), axis=1, keepdims=True)
    return float(np.max(np.abs(a - b) / scale))


def _compare(baked, param, q, qd, f, tol):
    for name in METHODS:
        args = _args(name, q, qd, f)
        want, got = getattr(baked, name)(*args), getattr(param, name)(*args)
        want = want if isinstance(want, tuple) else (want,)
        got = got if isinstance(got, tuple) else (got,)
        for w, g in zip(want, got, strict=True):
            assert _max_rel(w, g) <= tol, name
        # One state through the single-state fast path, the same numbers.
        one = getattr(param, name)(*[a[0] for a in args])
        one = one if isinstance(one, tuple) else (one,)
        for o, g in zip(one, got):
            np.testing.assert_array_equal(o, g[0])
    pose = baked.fk(q)
    np.testing.assert_allclose(param.ik(pose), baked.ik(pose), rtol=tol, atol=0)
    # Residuals at perturbed angles (nonzero), relative to the size of the terms (~0.3 m).
    phi = baked.passive(q) + 1e-3
    np.testing.assert_allclose(param.loop_residual(q, phi), baked.loop_residual(q, phi),
                               rtol=0, atol=tol * 0.3)
    np.testing.assert_array_equal(np.sign(param.function("vgt_ik_mode")(pose[0]).full()),
                                  np.sign(baked.function("vgt_ik_mode")(pose[0]).full()))


def test_the_family_and_its_order_match_codegen(model):
    assert param_rules.PARAM_NAMES == cg_build.PARAM_NAMES
    assert parametric.COVERED == cg_parametric.COVERED + cg_parametric_redundancy.COVERED
    names = {e["name"] for e in model.manifest["functions"]}
    assert {parametric.parametric_name(n) for n in parametric.COVERED} <= names
    pm = model.with_params()
    # p in the order of the compiled vgt_params: the baked parameters, every one.
    np.testing.assert_array_equal(pm.p, model.function("vgt_params")().popitem()[1].full().ravel())
    np.testing.assert_array_equal(pm.function("vgt_params")()["params"].full().ravel(), pm.p)


def test_equals_the_baked_model_at_the_file_parameters(model):
    pm = model.with_params()
    assert isinstance(pm, ParametricModel) and pm.base is model
    q, qd, f = _states(model)
    _compare(model, pm, q, qd, f, 1e-14)


def test_equals_the_regenerated_baked_model_at_other_parameters(model, regenerated):
    pm = model.with_params(**OTHER)
    p = regenerated.params
    assert (pm.params.b, pm.params.d, pm.params.c) == (p.b, p.d, p.c)
    np.testing.assert_array_equal(pm.params.s_min, p.s_min)
    np.testing.assert_array_equal(pm.params.s_max, p.s_max)
    assert {k: dict(v) for k, v in pm.params.bodies.items()} == \
        {k: dict(v) for k, v in p.bodies.items()}
    q, qd, f = _states(regenerated, seed=4)
    _compare(regenerated, pm, q, qd, f, 1e-12)
    # And it is not the baked model of the file (the parameters are really used).
    assert _max_rel(model.mass_matrix(q), pm.mass_matrix(q)) > 1e-3


def test_its_own_params_decide_assembly_and_strokes(model):
    pm = model.with_params(b=0.16)
    # s2 + s3 = 0.30 m: triangle (A0, B0, B11) closes for 2b = 0.284 m, not for 2b = 0.32 m.
    q = np.array([0.2, 0.1, 0.2])
    assert model.assembles(q) and not pm.assembles(q)
    with pytest.raises(vgt_sym.NotAssembledError, match="2b = 0.32"):
        pm.fk(q)
    masked = pm.fk(np.stack([q, q + [0, 0.05, 0]]), on_invalid="mask")
    assert masked.valid.tolist() == [False, True]
    narrow = model.with_params(s1_max=0.3)
    pose = model.fk(np.array([0.33, 0.3, 0.4]))
    assert model.in_strokes(model.ik(pose))
    with pytest.raises(vgt_sym.OutOfStrokesError, match=r"\[0.21, 0.3\]"):
        narrow.ik(pose)


def test_with_params_chains_and_is_read_only(model):
    a = model.with_params(b=0.15).with_params(d=0.12)
    b = model.with_params(b=0.15, d=0.12)
    np.testing.assert_array_equal(a.p, b.p)
    assert a.base is model
    with pytest.raises(AttributeError, match="read-only"):
        a.p = None
    with pytest.raises(vgt_sym.InvalidInputError, match="belongs to another model"):
        a.fk(np.array([0.3, 0.3, 0.4]), data=b.data())


def test_casadi_form_is_differentiable_and_equal(model):
    import casadi as ca

    pm = model.with_params(**OTHER)
    q = np.array([0.3, 0.3, 0.4])
    f = pm.casadi("vgt_fk")
    np.testing.assert_allclose(f(q).full().ravel(), pm.fk(q), rtol=1e-14)
    x = ca.SX.sym("q", 3)
    jac = ca.Function("j", [x], [ca.jacobian(f(x), x)])
    np.testing.assert_allclose(jac(q).full(), pm.jacobian(q), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("changes, message", [
    ({"bb": 0.1}, r"unknown parameter 'bb'; did you mean 'b'\? allowed: b, d, s1_min"),
    ({"mass2": 0.1}, "unknown parameter 'mass2'.*allowed: .*m2, I2, rho_c2"),
    ({"b": float("nan")}, "b = nan must be finite"),
    ({"b": True}, "must be a real number"),
    ({"b": "0.1"}, "must be a real number"),
    ({"d": 0.0}, r"d = 0.0 must be > 0"),
    ({"b": 11.0}, "at most 10 m"),
    ({"s1_min": 0.35}, "s1_min = 0.35 must be smaller than s1_max = 0.342"),
    ({"c": -1.0}, "c = -1.0 must be >= 0"),
    ({"m3": 0.0}, "m3 = 0.0 must be > 0 .*rod of s1"),
    ({"rho_c8": 0.3}, r"rho_c8 = 0.3 .*rho_c <= 2 d = 0.256"),
    ({"I2": 1.0}, r"I2 = 1.0 .*I <= m L\^2"),
    ({"d": 0.05}, r"rho_c8 = 0.142 \(unchanged; adjust it too\).*2 d = 0.1 m"),
    ({"b": 0.5}, r"cannot be assembled anywhere in the stroke box.*\|s3 - s2\| < 2b < s2 \+ s3"),
])
def test_refuses_what_the_geometry_file_refuses(model, tmp_path, changes, message):
    with pytest.raises(vgt_sym.InvalidInputError, match=message):
        model.with_params(**changes)
    # The same values in a geometry file: codegen refuses them too (same rules).
    if all(k in param_rules.PARAM_NAMES for k in changes) and \
            all(type(v) is float for v in changes.values()):
        bad = tmp_path / "bad.toml"
        bad.write_text(_toml_with(changes))
        with pytest.raises(GeometryError):
            load_geometry(bad)


def test_at_the_rules_edge_both_accept(model, tmp_path):
    edge = {"rho_c8": 2 * 0.128, "I2": 0.3 * 0.342**2, "c": 0.0}
    model.with_params(**edge)
    good = tmp_path / "edge.toml"
    good.write_text(_toml_with(edge))
    load_geometry(good)


def test_functions_outside_the_family_are_named(model):
    pm = model.with_params(b=0.15)
    q, qd = np.array([0.3, 0.3, 0.4]), np.zeros(3)
    with pytest.raises(KeyError, match="not in the parametric family.*make codegen"):
        pm.forward_dynamics_jacobian(q, qd, np.zeros(3))
    with pytest.raises(KeyError, match="not in the parametric family"):
        pm.function("vgt_cfc_force")
    with pytest.raises(KeyError, match="not in the parametric family"):
        pm.casadi("vgt_cfc_step_euler")


def test_threads_with_their_own_data_give_the_serial_results(model):
    models = [model.with_params(), model.with_params(**OTHER), model.with_params(b=0.15)]
    q, qd, _ = _states(model, n=200, seed=5)
    want = [[m.mc(row, v) for row, v in zip(q, qd)] for m in models]
    want_batch = [m.mc(q, qd) for m in models]
    errors: list[BaseException] = []

    def work(k: int) -> None:
        try:
            m = models[k % 3]
            data = m.data()
            for _ in range(3):
                got = [m.mc(row, v, data=data) for row, v in zip(q, qd)]
                for (wm, wc), (gm, gc) in zip(want[k % 3], got):
                    np.testing.assert_array_equal(gm, wm)
                    np.testing.assert_array_equal(gc, wc)
                bm, bc = m.mc(q, qd, data=data)
                np.testing.assert_array_equal(bm, want_batch[k % 3][0])
                np.testing.assert_array_equal(bc, want_batch[k % 3][1])
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[0]


def test_an_old_generated_directory_is_refused_with_the_fix(model, monkeypatch):
    funcs = [e for e in model.manifest["functions"] if not e["name"].startswith("vgt_p_")]
    fake = dict(model.manifest, functions=funcs)

    class Old:
        manifest = fake
        generated_dir = Path("/x/generated")

    with pytest.raises(vgt_sym.GeneratedCodeError, match="no parametric family.*make codegen"):
        parametric.with_params(Old(), {"b": 0.15})


def test_workspace_runs_on_the_parametric_model(model, regenerated):
    """vgt_sym.workspace needs only covered functions (fk, closure, jacobian) and params: the
    reachable area and the orientation range of OTHER equal the regenerated model's (the range
    is an IPOPT optimum: to its tolerance; its extremes sit at corners of the stroke box)."""
    from vgt_sym import workspace

    pm = model.with_params(**OTHER)
    assert workspace.area_mm2(pm) == pytest.approx(workspace.area_mm2(regenerated), rel=1e-12)
    assert workspace.area_mm2(pm) != pytest.approx(workspace.area_mm2(model), rel=1e-3)
    got, want = workspace.orientation_range(pm), workspace.orientation_range(regenerated)
    assert (got.theta_min, got.theta_max) == pytest.approx((want.theta_min, want.theta_max),
                                                           rel=1e-9)
    np.testing.assert_allclose(got.q_max, want.q_max, atol=1e-9)


# --- the parametric closed loop (vgt_p_cfc_step_*) -----------------------------------------------
def _rel(a, b) -> float:
    """Largest difference relative to the largest entry (a whole run's array)."""
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(a)))


def _joint_problem(model, n=1500, seed=0):
    """A joint reference inside the stroke box of ``model`` (no redundancy resolution: the
    closed loop alone is compared), sinusoids of the three strokes, with the conventions'
    disturbance."""
    from vgt_sym.closed_loop import Problem, disturbance

    lo, hi = model.params.s_min, model.params.s_max
    mid, amp = (lo + hi) / 2, 0.3 * (hi - lo) / 2
    w, ph = np.array([3.0, 4.0, 5.0]), np.array([0.0, 1.0, 2.0])
    t = np.arange(n) * 1e-3
    arg = np.outer(t, w) + ph
    q = mid + amp * np.sin(arg)
    assert model.assembles(q).all()
    return Problem(t, q, amp * w * np.cos(arg), -amp * w**2 * np.sin(arg),
                   p_task=model.fk(q)[:, :2], fd=disturbance(n - 1, seed))


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_closed_loop_equals_the_baked_one_at_the_file_parameters(model, case):
    """A whole case run with the paper's fixed gains: the parametric step (controller and plant
    at the file's parameters) equals the baked step to 1e-12 relative, every integrator."""
    from vgt_sym import cases
    from vgt_sym.closed_loop import Problem, disturbance, simulate
    from vgt_sym.controllers import FixedGains

    task, res = cases.resolve_case(model, case)
    pr = Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p,
                 fd=disturbance(len(task.t) - 1, 0))
    pm = model.with_params()
    for integrator in ("euler", "semi_implicit", "rk4"):
        a = simulate(model, pr, FixedGains(*cases.FIXED_GAINS[case]), integrator)
        b = simulate(pm, pr, FixedGains(*cases.FIXED_GAINS[case]), integrator)
        for field in ("q", "qd", "F"):
            assert _rel(getattr(a, field), getattr(b, field)) <= 1e-12, (integrator, field)
        assert not a.extra and not b.extra


def test_closed_loop_equals_the_regenerated_model_at_other_parameters(model, regenerated):
    """At OTHER the parametric closed loop equals the regenerated model's baked steps (CasADi's
    VM there) to 1e-12, for fixed gains, per-step gains and a state-feedback controller, every
    integrator; and it is not the file's model's run."""
    from vgt_sym.closed_loop import simulate
    from vgt_sym.controllers import LQR, FixedGains, GainSchedule, StateFeedback

    class Held(StateFeedback):
        name = "held"

        def gains(self, plant, k, x):
            return np.diag([4e3, 5e3, 6e3]), np.diag([300.0, 350.0, 400.0])

    pm = model.with_params(**OTHER)
    pr = _joint_problem(pm)
    kp, kv = np.diag([4e3, 5e3, 6e3]), np.diag([300.0, 350.0, 400.0])
    m = pr.n_steps
    for integrator in ("euler", "semi_implicit", "rk4"):
        for ctrl in (FixedGains(kp, kv), LQR(),
                     GainSchedule(np.broadcast_to(kp, (m, 3, 3)), np.broadcast_to(kv, (m, 3, 3)))):
            a = simulate(regenerated, pr, ctrl, integrator)
            b = simulate(pm, pr, ctrl, integrator)
            for field in ("q", "qd", "F"):
                assert _rel(getattr(a, field), getattr(b, field)) <= 1e-12, (integrator, field)
    # one generated step at a time (Plant.step) gives the 500-step C loop's run, bit for bit
    fixed = simulate(pm, pr, FixedGains(kp, kv), "semi_implicit")
    held = simulate(pm, pr, Held(), "semi_implicit")
    np.testing.assert_array_equal(held.q, fixed.q)
    np.testing.assert_array_equal(held.F, fixed.F)
    # the file's model on the same problem is another run (the parameters are really used)
    assert _rel(simulate(model, pr, FixedGains(kp, kv)).F, b.F) > 1e-3


def test_the_ga_is_refused_on_a_parametric_model(model):
    from vgt_sym.closed_loop import simulate
    from vgt_sym.controllers import GA
    from vgt_sym.ga import GAConfig

    pm = model.with_params(b=0.145)
    with pytest.raises(vgt_sym.InvalidInputError,
                       match="GA controller runs the baked model.*ParametricModel.*make codegen"):
        simulate(pm, _joint_problem(pm, n=50), GA(GAConfig(population=6, generations=2)))


def test_the_carried_states_of_codegen_and_loader_agree(model):
    from codegen import emit
    from vgt_sym import loader

    assert dict(loader.CARRIED) == emit.CARRIED
    names = {e["name"]: e for e in model.manifest["functions"]}
    for integrator in ("euler", "semi_implicit", "rk4"):
        e = names[f"vgt_p_cfc_step_{integrator}"]
        assert e["accumulated"] == f"vgt_p_cfc_step_{integrator}_acc"
        assert [a["name"] for a in e["inputs"]][-3:] == ["F_max", "p_ctrl", "p_plant"]
