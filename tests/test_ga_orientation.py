"""The GA's objective task+orientation (issue 11 sec. 3): its fitness against an independent
NumPy computation, the default objective unchanged bitwise, the drift it holds, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests import reference_model
from tests.conftest import GEOMETRY
from vgt_sym import InvalidInputError, cases, cli, ga
from vgt_sym.closed_loop import Problem, disturbance, simulate
from vgt_sym.controllers import GA, FixedGains
from vgt_sym.ga import GAConfig

DT = 1e-3
Q0 = np.array([0.27, 0.26, 0.38])
POSE = "task+orientation"


def joint_sine(model, n: int):
    """ref (n, 9): q_d = Q0 + 5 mm sin(2 pi t + phase), analytic rates; p_task (n, 2)."""
    t = np.arange(n) * DT
    w, ph = 2 * np.pi, np.array([0.0, 1.0, 2.0])
    s, c = np.sin(w * t[:, None] + ph), np.cos(w * t[:, None] + ph)
    ref = np.hstack([Q0 + 0.005 * s, 0.005 * w * c, -0.005 * w**2 * s])
    return ref, model.fk(ref[:, :3])[:, :2]


def gains(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1e4, (n, 3, 3)), rng.uniform(0, 300, (n, 3, 3))


def off_state(ref, k: int) -> np.ndarray:
    """A state a few mm and mm/s off the reference at k (so theta is visibly off theta_d)."""
    return np.r_[ref[k, :3] + np.array([2e-3, -1.5e-3, 1e-3]), ref[k, 3:6] + 0.01]


@pytest.fixture(scope="module")
def ref_params():
    return reference_model.load_params(GEOMETRY)


# --- the fitness is what the docstring says ---------------------------------------------------
@pytest.mark.parametrize("integrator, a", [("euler", 2.0), ("semi_implicit", 1.0)])
@pytest.mark.parametrize("band_deg", [0.0, 0.05])
def test_pose_fitness_matches_an_independent_numpy_computation(model, ref_params, integrator,
                                                                a, band_deg):
    """At Kp = Kv = 0 and at diagonal gains the predicted strokes are, by hand,
    q + a dt qd + dt^2 (qdd_d + M^-1 F_d + Kp e + Kv ed) (a = 2 at H = 2 for explicit Euler,
    1 at H = 1 for semi-implicit); the fitness is |p - p_d| + L max(|theta - theta_d| - band, 0)
    at k + H, evaluated here with the independent NumPy model (tests/reference_model.py)."""
    n, k = 40, 7
    h = int(a)
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 3)
    x = off_state(ref, k)
    length, band = 0.2, math.radians(band_deg)
    cfg = GAConfig(fitness="oracle", objective=POSE, orientation_length=length,
                   orientation_band=band)
    kp = np.stack([np.zeros((3, 3)), 4000 * np.eye(3), np.diag([100.0, 9000.0, 2500.0])])
    kv = np.stack([np.zeros((3, 3)), 150 * np.eye(3), np.diag([300.0, 0.0, 20.0])])
    got = ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, integrator, cfg)

    q, qd = x[:3], x[3:]
    e, ed = ref[k, :3] - q, ref[k, 3:6] - qd
    m_inv_fd = np.linalg.solve(reference_model.mass_matrix(q, ref_params), fd[k])
    theta_d = reference_model.fk(ref[k + h, :3], ref_params)[2]
    want = []
    for kp_i, kv_i in zip(kp, kv):
        q_pred = q + a * DT * qd + DT**2 * (ref[k, 6:] + m_inv_fd + kp_i @ e + kv_i @ ed)
        xp, yp, th = reference_model.fk(q_pred, ref_params)
        over = max(abs(th - theta_d) - band, 0.0)
        want.append(math.hypot(xp - p[k + h, 0], yp - p[k + h, 1]) + length * over)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-13)
    # the state is off by millirad: the orientation term is most of the fitness
    task = ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, integrator,
                                GAConfig(fitness="oracle"))
    assert (got > task + 1e-5).all()


def test_band_and_length_shape_the_orientation_term(model):
    """An orientation error inside the band costs nothing; outside it costs L per radian."""
    n, k = 20, 4
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 1)
    x = off_state(ref, k)
    kp, kv = gains(5, 2)
    task = ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, "euler", GAConfig())

    def pose(length, band):
        return ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, "euler",
                                    GAConfig(objective=POSE, orientation_length=length,
                                             orientation_band=band))
    wide = pose(0.128, 1.0)  # a band of a radian holds every candidate's orientation error
    assert np.array_equal(wide, task)
    one, two = pose(0.1, 0.0), pose(0.2, 0.0)
    np.testing.assert_allclose(two - task, 2 * (one - task), rtol=1e-9)
    assert (pose(0.1, 1e-4) < one).all()


def test_shortcut_and_general_predictor_agree_for_the_pose_objective(model):
    n = 50
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 0)
    kp, kv = gains(100, 1)
    for integrator in ("euler", "semi_implicit"):
        for k in (0, 21, n - 2, n - 1):  # the last two clamp the targets to the last sample
            x = off_state(ref, k)
            fast, slow = (ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, integrator,
                                               GAConfig(objective=POSE, shortcut=s))
                          for s in (True, False))
            np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-15)


# --- the default objective is the paper's fitness, unchanged bitwise ---------------------------
def test_default_run_is_the_baked_task_fitness_bitwise(model):
    """A default GA run's recorded fitness at every step is, bit for bit, the generated
    vgt_ga_fitness (through CasADi, not the GA library) of the gains it chose; the default
    objective is "task" (0 in the C configuration)."""
    assert GAConfig().objective == "task" and GA().config == GAConfig()
    assert ga._c_config(GAConfig(), 2, True).objective == 0
    n = 120
    ref, p = joint_sine(model, n)
    fd = disturbance(n - 1, 5)
    prob = Problem(np.arange(n) * DT, ref[:, :3], ref[:, 3:6], ref[:, 6:], p_task=p, fd=fd)
    res = simulate(model, prob, GA(fitness="oracle", seed=3), "euler")
    free, fit = model.function("vgt_ga_free_euler"), model.function("vgt_ga_fitness")
    x = np.hstack([res.q, res.qd])
    for k in range(n - 1):
        base, e, ed, dt2 = free(x[k], ref[k], fd[k], DT)
        kt = np.hstack([res.Kp[k].T, res.Kv[k].T])
        want = float(fit(kt, base, e, ed, dt2, p[min(k + 2, n - 1)]))
        assert res.extra["fitness"][k] == want, k
    same = simulate(model, prob, GA(fitness="oracle", objective="task", seed=3), "euler")
    assert np.array_equal(same.q, res.q) and np.array_equal(same.Kp, res.Kp)


@pytest.mark.parametrize("integrator", ["euler", "semi_implicit", "rk4"])
def test_pose_objective_with_zero_length_is_the_task_run_bitwise(model, integrator):
    """L = 0 makes the pose fitness |p - p_d| + 0: the same candidates rank alike, so the same
    random stream gives the same gains and states bit for bit (the C paths of the objective
    change nothing else)."""
    n = 80
    ref, p = joint_sine(model, n)
    prob = Problem(np.arange(n) * DT, ref[:, :3], ref[:, 3:6], ref[:, 6:], p_task=p,
                   fd=disturbance(n - 1, 2))
    cfg = GAConfig(generations=8)
    a = simulate(model, prob, GA(cfg, seed=11), integrator)
    b = simulate(model, prob, GA(GAConfig(generations=8, objective=POSE, orientation_length=0.0),
                                 seed=11), integrator)
    for name in ("q", "qd", "F", "Kp", "Kv"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.extra["fitness"], b.extra["fitness"])
    assert b.controller == "ga-oracle+orientation" and a.controller == "ga-oracle"


# --- the drift it holds ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def case1_start(model):
    """The first 1.2 s of case 1 (its resolution) as a closed-loop problem, seed 0."""
    task, res = cases.resolve_case(model, "case1")
    n = 1201
    prob = Problem(task.t[:n], res.q[:n], res.qd[:n], res.qdd[:n], p_task=task.p[:n],
                   fd=disturbance(n - 1, 0))
    return task, res, prob, n


@pytest.mark.parametrize("fitness", ["oracle", "causal"])
def test_pose_objective_holds_the_orientation_within_the_bound(model, case1_start, fitness):
    """Over the first 1.2 s of case 1 the paper's fitness lets theta drift beyond 0.1 deg;
    task+orientation keeps it under 0.1 deg and still tracks several times better than the
    fixed gains."""
    task, res, prob, n = case1_start
    drift, rms = {}, {}
    for obj in ("task", POSE):
        sim = simulate(model, prob, GA(fitness=fitness, objective=obj, seed=0), "euler")
        pose = model.fk(sim.q)
        drift[obj] = np.degrees(np.abs(pose[:, 2] - res.theta[:n]).max())
        rms[obj] = np.sqrt(np.mean(np.sum((pose[:, :2] - task.p[:n]) ** 2, axis=1)))
    sim = simulate(model, prob, FixedGains(*cases.FIXED_GAINS["case1"]), "euler")
    fixed_rms = np.sqrt(np.mean(np.sum((model.fk(sim.q)[:, :2] - task.p[:n]) ** 2, axis=1)))
    assert drift["task"] > 0.1, drift
    assert drift[POSE] < 0.1, drift
    assert rms[POSE] < fixed_rms / 4, (rms, fixed_rms)


# --- inputs ------------------------------------------------------------------------------------
def test_objective_settings_are_checked(model):
    with pytest.raises(InvalidInputError, match="objective"):
        GAConfig(objective="orientation")
    with pytest.raises(InvalidInputError, match="task\\+orientation' only"):
        GAConfig(orientation_length=0.1)
    with pytest.raises(InvalidInputError, match="task\\+orientation' only"):
        GAConfig(orientation_band=0.001)
    for name in ("orientation_length", "orientation_band"):
        with pytest.raises(InvalidInputError, match=f"{name} = -1.0"):
            GAConfig(objective=POSE, **{name: -1.0})
        with pytest.raises(InvalidInputError, match=name):
            GAConfig(objective=POSE, **{name: math.nan})
    assert GAConfig(objective=POSE).length_for(model) == model.params.d
    assert GAConfig(objective=POSE).band() == ga.ORIENTATION_BAND == math.radians(0.05)
    with pytest.raises(InvalidInputError, match="ga-oracle"):
        cases.run_case(model, "case1", "fixed", objective=POSE, dt=0.01)
    with pytest.raises(InvalidInputError, match="objective"):
        cases.run_case(model, "case1", "ga-oracle", objective="x", dt=0.01)


# --- the CLI -----------------------------------------------------------------------------------
FAST_GA = ("run", "case1", "--controller", "ga-causal", "--dt", "0.005")


def test_cli_fitness_task_orientation(capsys, tmp_path, model):
    """--fitness task+orientation runs the pose objective (the JSON says so and equals the
    library's run), writes files of its own name; the default is the paper's fitness."""
    rc = cli.main([*FAST_GA, "--fitness", POSE, "--json", "--out", str(tmp_path)])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert doc["fitness"] == POSE and doc["orientation_length_m"] == model.params.d
    run = cases.run_case(model, "case1", "ga-causal", dt=0.005, objective=POSE)
    assert doc["max_theta_error_deg"] == run.metrics["max_theta_error_deg"]
    assert doc["rms_error_mm"] == run.metrics["rms_error_mm"]
    assert (tmp_path / "case1_ga-causal+orientation_euler.csv").exists()
    rc = cli.main([*FAST_GA, "--json"])
    base = json.loads(capsys.readouterr().out)
    assert rc == 0 and base["fitness"] == "task"
    assert base["max_theta_error_deg"] > doc["max_theta_error_deg"]


def test_cli_fitness_is_refused_without_a_ga(capsys):
    for argv in (("run", "case1", "--dt", "0.01", "--fitness", POSE),
                 ("run", "case1", "--controller", "lqr", "--fitness", POSE)):
        rc = cli.main(list(argv))
        out, err = capsys.readouterr()
        assert rc == 2 and out == "" and err.count("\n") == 1 and "--fitness" in err, err
    rc = cli.main(["run", "case1", "--controller", "ga-oracle", "--fitness", "orientation"])
    out, err = capsys.readouterr()
    assert rc == 2 and "--fitness" in err and "task+orientation" in err


# --- the study ---------------------------------------------------------------------------------
def test_study_small_form(model, tmp_path):
    """A small form of the study (case 1, one seed, dt 2 ms): its rows are the runs
    cases.run_case gives, its summary their statistics, the section quotes them and the
    figures are written; task+orientation holds the drift the paper's fitness does not."""
    from vgt_sym.studies import ga_orientation as study

    res = study.compute(model, seeds=(0,), case_names=("case1",), dt=0.002, workers=2)
    json.dumps(res)  # plain JSON values
    runs = {(r["controller"], r["objective"]): r for r in res["runs"]}
    assert set(runs) == {("fixed", "-"), *((c, o) for c in study.CONTROLLERS
                                           for o in study.OBJECTIVES)}
    one = cases.run_case(model, "case1", "ga-causal", "euler", 0, dt=0.002, objective=POSE)
    row = runs[("ga-causal", POSE)]
    assert row["drift_deg"] == one.metrics["max_theta_error_deg"]
    assert row["rms_error_mm"] == one.metrics["rms_error_mm"]
    joint = np.linalg.norm(one.sim.q - one.resolution.q, axis=1).max() * 1e3
    assert row["max_joint_error_mm"] == joint
    for ctrl in study.CONTROLLERS:
        assert runs[(ctrl, POSE)]["drift_deg"] < study.DRIFT_GOAL_DEG
        assert runs[(ctrl, "task")]["drift_deg"] > study.DRIFT_GOAL_DEG
        assert runs[(ctrl, POSE)]["max_joint_error_mm"] < runs[(ctrl, "task")][
            "max_joint_error_mm"]
    for e in res["summary"]:
        # one seed: median = worst = the run's value
        r = runs[(e["controller"], e["objective"])]
        for k in study.METRICS:
            assert e[k]["median"] == e[k]["worst"] == r[k]
        if e["objective"] == POSE:
            f = runs[("fixed", "-")]["rms_error_mm"]
            t = runs[(e["controller"], "task")]["rms_error_mm"]
            assert e["rms_improvement_kept"]["median"] == pytest.approx(
                (f - r["rms_error_mm"]) / (f - t))
    assert res["worst_pose_drift_deg"] == max(runs[(c, POSE)]["drift_deg"]
                                              for c in study.CONTROLLERS)
    text = study.section(res)
    assert text.startswith("### ") and f"{res['worst_pose_drift_deg']:.3f} deg" in text
    assert f"{row['rms_error_mm']:.5f}" in text
    paths = study.figures(res, tmp_path)
    assert [p.name for p in paths] == ["ga_orientation_theta.png", "ga_orientation_scatter.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
