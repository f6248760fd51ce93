"""The one closed loop: one entry point for every controller, one result, one divergence error,
integrators from the manifest, inputs refused naming the argument (issue 7 rows 24-26), one seed
rule, and the GA library's structures checked field by field against ga.py's."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from vgt_sym import (
    BuildError,
    InvalidInputError,
    NotAssembledError,
    SimulationDivergedError,
    ga,
)
from vgt_sym.closed_loop import (
    Problem,
    Result,
    disturbance,
    integrators,
    simulate,
    task_error,
)
from vgt_sym.controllers import GA, FixedGains, GainSchedule, StateFeedback
from vgt_sym.ga import GAConfig

Q0 = np.array([0.27, 0.26, 0.38])
DIR = np.array([1.0, -1.0, 0.5])
KP = np.diag([1e4, 1e4, 1e4])
KV = np.diag([800.0, 800.0, 800.0])
SMALL_GA = GAConfig(population=6, generations=3)  # fast; the defaults are tested in test_ga


def reference(n: int = 120, dt: float = 1e-3, q0=Q0, amp: float = 0.01, w: float = 4.0):
    t = np.arange(n) * dt
    s, c = np.sin(w * t), np.cos(w * t)
    return (t, q0 + amp * np.outer(s, DIR), amp * w * np.outer(c, DIR),
            -amp * w**2 * np.outer(s, DIR))


def problem(model, n: int = 120, **kw) -> Problem:
    t, q, qd, qdd = reference(n)
    kw.setdefault("fd", disturbance(n - 1, 0))
    return Problem(t, q, qd, qdd, p_task=model.fk(q)[:, :2], **kw)


class HeldGains(StateFeedback):
    """A controller written as one new class: fixed gains, chosen step by step from Python."""

    name = "held"

    def __init__(self, kp, kv):
        self.kp, self.kv, self.seen = kp, kv, []

    def gains(self, plant, k, x):
        self.seen.append(k)
        return self.kp, self.kv


# --- one entry point, one result ---------------------------------------------------------------
def test_every_controller_runs_through_the_one_entry_point(model):
    pr = problem(model)
    n, m = len(pr.t), pr.n_steps
    runs = {"fixed": simulate(model, pr, FixedGains(KP, KV)),
            "schedule": simulate(model, pr, GainSchedule(np.broadcast_to(KP, (m, 3, 3)),
                                                         np.broadcast_to(KV, (m, 3, 3)))),
            "held": simulate(model, pr, HeldGains(KP, KV)),
            "ga-oracle": simulate(model, pr, GA(SMALL_GA, fitness="oracle", seed=1)),
            "ga-causal": simulate(model, pr, GA(SMALL_GA, fitness="causal", seed=1))}
    for name, r in runs.items():
        assert isinstance(r, Result) and r.controller == name
        assert r.q.shape == r.qd.shape == (n, 3) and r.F.shape == r.fd.shape == (m, 3)
        assert r.Kp.shape == r.Kv.shape == (m, 3, 3) and np.isfinite(r.F).all()
        assert r.integrator == "euler" and r.wall_s >= 0 and not r.left_strokes
        np.testing.assert_array_equal(np.r_[r.q[0], r.qd[0]], pr.x0)
        assert task_error(model, r, pr.p_task).max() < 1e-3
        with pytest.raises(ValueError):
            r.q[0, 0] = 1.0  # results are read-only
    # the same gains give the same run, bit for bit, whichever way they are supplied
    for name in ("schedule", "held"):
        for field in ("q", "qd", "F", "Kp", "Kv"):
            np.testing.assert_array_equal(getattr(runs[name], field), getattr(runs["fixed"], field))
    assert not runs["fixed"].gains_vary and runs["schedule"].gains_vary
    assert runs["ga-oracle"].gains_vary and runs["ga-oracle"].extra["horizon"] == 2
    assert not np.array_equal(runs["ga-oracle"].Kp, runs["ga-causal"].Kp)


def test_state_feedback_controllers_see_every_step_in_order(model):
    pr = problem(model, n=40)
    ctrl = HeldGains(KP, KV)
    seen = []
    simulate(model, pr, ctrl, progress=lambda k, total: seen.append((k, total)), chunk=15)
    assert ctrl.seen == list(range(pr.n_steps))
    assert seen == [(15, 39), (30, 39), (39, 39)]


def test_progress_chunks_do_not_change_a_fixed_gain_run(model):
    pr = problem(model, n=700)  # crosses the generated loop's 500-step chunk
    a = simulate(model, pr, FixedGains(KP, KV))
    b = simulate(model, pr, FixedGains(KP, KV), progress=lambda k, n: None, chunk=123)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.F, b.F)


def test_integrators_come_from_the_manifest(model):
    names = integrators(model)
    steps = [f["name"] for f in model.manifest["functions"]
             if f["name"].startswith("vgt_cfc_step_")]
    assert names == tuple(s.removeprefix("vgt_cfc_step_") for s in steps)
    assert set(names) == {"euler", "semi_implicit", "rk4"}
    finals = set()
    for name in names:
        r = simulate(model, problem(model), FixedGains(KP, KV), name)
        assert r.integrator == name
        finals.add(tuple(r.q[-1]))
    assert len(finals) == len(names)  # each is its own integrator
    with pytest.raises(InvalidInputError, match=r"integrator must be one of \['euler'"):
        simulate(model, problem(model), FixedGains(KP, KV), "leapfrog")


# --- one divergence error ----------------------------------------------------------------------
def test_fixed_gain_divergence_is_simulation_diverged(model):
    t, q, qd, qdd = reference(100, dt=5e-3)  # dt * Kv = 4: explicit Euler blows up
    with pytest.raises(SimulationDivergedError, match=r"diverged at t = .* fixed controller.*"
                                                      r"lower the gains"):
        simulate(model, Problem(t, q, qd, qdd), FixedGains(KP, KV))


def test_ga_divergence_is_simulation_diverged(model):
    """Issue 7 row 25: the GA's divergence is the same error as every other (it was
    NotAssembledError)."""
    t, q, qd, qdd = reference(200, dt=5e-3)
    pr = Problem(t, q, qd, qdd, p_task=model.fk(q)[:, :2])
    unstable = GAConfig(population=4, generations=1, kv_bounds=(1000.0, 2000.0))  # dt Kv >= 5
    with pytest.raises(SimulationDivergedError, match=r"diverged at t = .* ga-oracle controller"
                                                      r".*kv_bounds") as info:
        simulate(model, pr, GA(unstable, seed=1))
    assert not isinstance(info.value, NotAssembledError)


# --- issue 7 row 24: bad inputs named ----------------------------------------------------------
def test_bad_times_are_refused_naming_t(model):
    t, q, qd, qdd = reference(20)
    for bad, why in ((np.zeros(20), "strictly increasing"), (t[::-1].copy(), "strictly increasing"),
                     (np.r_[t[:10], t[10:] + 1e-4], "uniformly spaced"),
                     (np.r_[t[:-1], np.nan], "NaN")):
        with pytest.raises(InvalidInputError, match=rf"^t .*{why}|^t must be {why}"):
            Problem(bad, q, qd, qdd)


@pytest.mark.parametrize("which", ["Kp", "Kv"])
def test_nan_gains_are_refused_naming_the_gain(model, which):
    bad = np.array(KP if which == "Kp" else KV)
    bad[1, 2] = np.nan
    args = (bad, KV) if which == "Kp" else (KP, bad)
    with pytest.raises(InvalidInputError, match=rf"^{which} holds NaN"):
        FixedGains(*args)
    steps = np.broadcast_to(bad, (119, 3, 3))
    with pytest.raises(InvalidInputError, match=rf"^{which} holds NaN"):
        GainSchedule(*((steps, np.broadcast_to(KV, steps.shape)) if which == "Kp"
                       else (np.broadcast_to(KP, steps.shape), steps)))


def test_bad_disturbance_is_refused_naming_fd(model):
    fd = disturbance(119, 0)
    fd[5, 1] = np.nan
    with pytest.raises(InvalidInputError, match=r"^fd .*NaN"):
        problem(model, fd=fd)
    with pytest.raises(InvalidInputError, match=r"^fd .*shape \(120, 3\); expected \(119, 3\)"):
        problem(model, fd=disturbance(120, 0))


def test_bad_start_states_are_refused_naming_x0(model):
    x0 = np.r_[Q0, 0.0, 0.0, 0.0]
    with pytest.raises(InvalidInputError, match=r"^x0 .*shape \(3,\); expected \(6,\)"):
        problem(model, x0=Q0)
    with pytest.raises(InvalidInputError, match=r"^x0 .*NaN"):
        problem(model, x0=np.r_[np.nan, x0[1:]])
    pr = problem(model, x0=np.r_[0.25, 0.25, 0.60, 0.0, 0.0, 0.0])  # |s3 - s2| > 2b
    with pytest.raises(NotAssembledError, match=r"^x0 \(the start state\).*does not assemble"):
        simulate(model, pr, FixedGains(KP, KV))


def test_reference_rows_must_match_the_times(model):
    t, q, qd, qdd = reference(20)
    with pytest.raises(InvalidInputError, match=r"^qd_d has shape \(19, 3\); expected \(20, 3\)"):
        Problem(t, q, qd[:-1], qdd)
    with pytest.raises(InvalidInputError, match="^p_task"):
        Problem(t, q, qd, qdd, p_task=np.zeros((20, 3)))


# --- issue 7 row 25: GA settings named with their range ----------------------------------------
@pytest.mark.parametrize("setting, value, rule", [
    ("population", 30.5, "must be a whole number"), ("population", 1, r"\[2, 1000000\]"),
    ("bits", 40, r"\[1, 32\]"), ("generations", -1, r"\[0, 1000000\]"),
    ("p_mutation", 2.0, r"\[0, 1\]"), ("p_crossover", np.nan, "finite"),
    ("selective_pressure", 3.0, r"\[1, 2\]"), ("horizon", 0, r"\[1, 1000\]"),
    ("kp_bounds", (1.0, 0.0), "lo <= hi"), ("kv_bounds", (0.0, np.inf), "finite"),
    ("fitness", "psychic", "oracle"), ("shortcut", 1, "True or False"),
])
def test_invalid_ga_settings_name_the_setting_and_range(setting, value, rule):
    with pytest.raises(InvalidInputError, match=rf"GA setting {setting}.*{rule}"):
        GAConfig(**{setting: value})


def test_the_c_backstop_names_the_setting_too(model):
    """A configuration that reaches the C code unchecked is refused naming the setting."""
    lib = ga.library(model)
    cfg = ga._c_config(GAConfig(), 1, False)
    cfg.population = 1
    words = np.zeros(ga.n_words(GAConfig()), dtype=np.uint64)
    kp, kv = np.empty(9), np.empty(9)
    rc = lib.ga_decode(ctypes.byref(cfg), ga._ptr(words, ctypes.c_uint64), ga._ptr(kp),
                       ga._ptr(kv))
    with pytest.raises(InvalidInputError, match=r"invalid GA configuration: population must lie "
                                                r"in \[2, 1000000\]"):
        ga._check(rc, "decode", lib, cfg)


# --- issue 7 row 26: strokes leaving the box are flagged ---------------------------------------
def test_strokes_leaving_the_box_are_flagged(model):
    near = np.array([0.27, 0.26, model.params.s_max[2] - 0.002])  # 2 mm below the s3 limit
    t, q, qd, qdd = reference(300, q0=near, amp=0.0)
    calm = simulate(model, Problem(t, q, qd, qdd, fd=disturbance(299, 0)), FixedGains(KP, KV))
    assert not calm.left_strokes and calm.stroke_exit is None
    r = simulate(model, Problem(t, q, qd, qdd, fd=disturbance(299, 0, eta=1e3)),
                 FixedGains(KP, KV))
    assert r.left_strokes
    ex = r.stroke_exit
    out = (r.q < model.params.s_min) | (r.q > model.params.s_max)
    first = np.argwhere(out)[0]
    assert (ex.step, ex.stroke) == tuple(first) and ex.t == t[ex.step]
    assert ex.value == r.q[ex.step, ex.stroke] and ex.limit in (model.params.s_min[ex.stroke],
                                                                 model.params.s_max[ex.stroke])
    assert not out[: ex.step].any()
    assert f"s{ex.stroke + 1} = " in str(ex)


# --- seeds: one rule ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [-1, 2**63, 1.5, True, "3"])
def test_seeds_outside_the_rule_are_refused(seed):
    with pytest.raises(InvalidInputError, match="seed"):
        disturbance(10, seed)
    with pytest.raises(InvalidInputError, match="seed"):
        GA(seed=seed)


def test_the_largest_seed_is_accepted_and_seeds_matter(model):
    top = 2**63 - 1
    assert disturbance(5, top).shape == (5, 3)
    pr = problem(model, n=20)
    a = simulate(model, pr, GA(SMALL_GA, seed=top))
    b = simulate(model, pr, GA(SMALL_GA, seed=top - 1))
    assert a.extra["seed"] == top and not np.array_equal(a.Kp, b.Kp)
    assert not np.array_equal(disturbance(5, 0), disturbance(5, 1))


# --- the GA library's data layouts -------------------------------------------------------------
def test_the_layout_table_matches_the_ctypes_structures(model):
    table = ga.layout_table(ga.library(model))
    ga.check_layout(table)  # what library() does at load
    fields = [(s, f) for s, f, *_ in table if f]
    assert ("ga_config", "population") in fields and ("ga_problem", "step") in fields
    assert {s for s, *_ in table} == set(ga.STRUCTURES)


def _variant(base, fields):
    return type(base.__name__, (ctypes.Structure,), {"_fields_": fields})


def test_a_reordered_field_is_caught(model):
    table = ga.layout_table(ga.library(model))
    f = list(ga._Config._fields_)
    i = [name for name, _ in f].index("population")
    f[i], f[i + 1] = f[i + 1], f[i]  # population <-> generations: same size, same type
    reordered = _variant(ga._Config, f)
    with pytest.raises(BuildError, match=r"ga_config differs .* field 1: .* has population at "
                                         r"offset 4.*ga.py has generations at offset 4"):
        ga.check_layout(table, {**ga.STRUCTURES, "ga_config": reordered})


def test_a_retyped_or_missing_field_is_caught(model):
    table = ga.layout_table(ga.library(model))
    retyped = _variant(ga._State, [(n, ctypes.c_int64 if n == "has_prev" else t)
                                   for n, t in ga._State._fields_])
    with pytest.raises(BuildError, match="ga_state differs"):
        ga.check_layout(table, {**ga.STRUCTURES, "ga_state": retyped})
    short = _variant(ga._Problem, ga._Problem._fields_[:-1])
    last = ga._Problem._fields_[-1][0]  # the field the short copy lacks, named with its offset
    with pytest.raises(BuildError, match=f"ga_problem differs .* has {last} at offset "
                                         f"{getattr(ga._Problem, last).offset}"):
        ga.check_layout(table, {**ga.STRUCTURES, "ga_problem": short})
    with pytest.raises(BuildError, match="structures"):
        ga.check_layout(table, {k: v for k, v in ga.STRUCTURES.items() if k != "ga_state"})


def test_the_serialized_backend_runs_the_same_closed_loop(model):
    """Without the compiled library (no C compiler) the generated step runs in CasADi's own
    mapaccum: the same numbers (it used to fail looking up the compiled C loop)."""
    import vgt_sym

    serialized = vgt_sym.load(backend="serialized")
    pr = problem(model, n=700)
    a = simulate(serialized, pr, FixedGains(KP, KV), "semi_implicit")
    b = simulate(model, pr, FixedGains(KP, KV), "semi_implicit")
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-14)
    np.testing.assert_allclose(a.F, b.F, rtol=1e-12, atol=1e-10)
