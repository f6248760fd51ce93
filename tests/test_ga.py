"""The genetic-algorithm gain tuning (paper 2.3.3, Appendix 2): decoding, ranking and SUS,
the variation operators, the predictor, reproducibility, elitism and the closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from vgt_sym import InvalidInputError, ga
from vgt_sym.closed_loop import Problem, simulate, task_error
from vgt_sym.controllers import GA, FixedGains, GainSchedule
from vgt_sym.ga import GAConfig

Q0 = np.array([0.27, 0.26, 0.38])
AMP = 0.005  # m
W = 2 * np.pi  # rad/s
PHASE = np.array([0.0, 1.0, 2.0])
DT = 1e-3


def joint_sine(model, n: int, dt: float = DT):
    """ref (n, 9) of q_d = Q0 + AMP sin(W t + phase) with analytic rates, and p_task (n, 2)."""
    t = np.arange(n) * dt
    s, c = np.sin(W * t[:, None] + PHASE), np.cos(W * t[:, None] + PHASE)
    ref = np.hstack([Q0 + AMP * s, AMP * W * c, -AMP * W**2 * s])
    return ref, model.fk(ref[:, :3])[:, :2]


def disturbance(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-2.0, 2.0, size=(n, 3))


def at_rest(ref) -> np.ndarray:
    return np.r_[ref[0, :3], 0.0, 0.0, 0.0]


def problem(ref, p, fd, dt=DT, x0=None) -> Problem:
    """The closed-loop problem of a joint reference: fd (n, 3) samples, one per step used."""
    n = len(ref)
    return Problem(np.arange(n) * dt, ref[:, :3], ref[:, 3:6], ref[:, 6:], p_task=p,
                   fd=fd[: n - 1], x0=at_rest(ref) if x0 is None else x0)


def run_ga(model, ref, p, fd, integrator="euler", config=None, seed=0, **kw):
    return simulate(model, problem(ref, p, fd), GA(config, seed=seed), integrator, **kw)


# --- decoding ----------------------------------------------------------------------------------
def test_decode_maps_bit_strings_onto_the_bounds_exactly(model):
    cfg = GAConfig()
    kp, kv = ga.decode(model, np.zeros(cfg.n_bits, dtype=int), cfg)
    assert (kp == 0.0).all() and (kv == 0.0).all()
    kp, kv = ga.decode(model, np.ones(cfg.n_bits, dtype=int), cfg)
    assert (kp == 1e4).all() and (kv == 300.0).all()
    odd = GAConfig(kp_bounds=(0.1, 0.7), kv_bounds=(-3.3, 1.1))  # hi - lo + lo != hi in floats
    kp, kv = ga.decode(model, np.ones(odd.n_bits, dtype=int), odd)
    assert (kp == 0.7).all() and (kv == 1.1).all()
    kp, kv = ga.decode(model, np.zeros(odd.n_bits, dtype=int), odd)
    assert (kp == 0.1).all() and (kv == -3.3).all()


@pytest.mark.parametrize("gene, matrix, index", [(0, 0, (0, 0)), (5, 0, (1, 2)),
                                                 (9, 1, (0, 0)), (16, 1, (2, 1))])
def test_decode_is_monotone_gene_by_gene(model, gene, matrix, index):
    cfg = GAConfig()
    vals = []
    for v in range(256):
        bits = np.zeros(cfg.n_bits, dtype=int)
        bits[gene * 8:(gene + 1) * 8] = [(v >> (7 - j)) & 1 for j in range(8)]  # MSB first
        mats = ga.decode(model, bits, cfg)
        vals.append(mats[matrix][index])
        others = mats[matrix].copy()
        others[index] = 0.0
        assert not others.any() and not mats[1 - matrix].any()  # no other element moves
    vals = np.array(vals)
    hi = 1e4 if matrix == 0 else 300.0
    assert vals[0] == 0.0 and vals[-1] == hi
    assert (np.diff(vals) > 0).all()
    np.testing.assert_allclose(vals, hi * np.arange(256) / 255, rtol=1e-15, atol=0)


def test_pack_and_unpack_are_inverse(model):
    cfg = GAConfig(bits=11)  # genes straddle word boundaries
    bits = np.random.default_rng(0).integers(0, 2, size=(7, cfg.n_bits))
    words = ga.pack_bits(bits, cfg)
    assert words.shape == (7, ga.n_words(cfg))
    np.testing.assert_array_equal(ga.unpack_bits(words, cfg), bits)
    v = np.random.default_rng(1).integers(0, 2**11, size=18)
    bits1 = np.array([(x >> (10 - j)) & 1 for x in v for j in range(11)])
    kp, kv = ga.decode(model, bits1, cfg)
    np.testing.assert_allclose(np.r_[kp.ravel(), kv.ravel()] / np.r_[[1e4] * 9, [300.0] * 9],
                               v / 2047, rtol=1e-14)


# --- selection ---------------------------------------------------------------------------------
def test_rank_weights_are_linear_ranks_with_shared_ties(model):
    np.testing.assert_array_equal(ga.rank_weights(model, [3.0, 1.0, 2.0]), [0.0, 2.0, 1.0])
    np.testing.assert_array_equal(ga.rank_weights(model, [1.0, 1.0, 2.0]), [1.5, 1.5, 0.0])
    w = ga.rank_weights(model, [np.nan, np.inf, 0.5, 0.2])  # non-finite errors rank worst
    np.testing.assert_allclose(w, [1 / 3, 1 / 3, 4 / 3, 2.0])
    w = ga.rank_weights(model, np.random.default_rng(0).random(30), selective_pressure=1.5)
    assert w.sum() == pytest.approx(30) and w.min() == pytest.approx(0.5)


def test_sus_selects_floor_or_ceil_of_the_expected_count(model):
    rng = np.random.default_rng(0)
    for _ in range(50):
        n, nsel = int(rng.integers(2, 40)), int(rng.integers(1, 60))
        w = rng.random(n) * (rng.random(n) < 0.8)  # some zero weights
        w[0] += 0.1
        expected = nsel * w / w.sum()
        for u in rng.random(20):
            idx = ga.sus(model, w, nsel, u)
            assert len(idx) == nsel and (np.diff(idx) >= 0).all()
            counts = np.bincount(idx, minlength=n)
            assert (counts >= np.floor(expected - 1e-9)).all()
            assert (counts <= np.ceil(expected + 1e-9)).all()
            assert not counts[w == 0].any()


def test_sus_expected_counts_match_the_weights(model):
    rng = np.random.default_rng(1)
    w = rng.random(30) ** 2
    nsel, draws = 30, 4000
    counts = np.zeros(30)
    for u in rng.random(draws):
        counts += np.bincount(ga.sus(model, w, nsel, u), minlength=30)
    expected = nsel * w / w.sum()
    # each count is floor or ceil of its expectation, so its sd is at most 1/2 per draw
    np.testing.assert_allclose(counts / draws, expected, atol=4 * 0.5 / np.sqrt(draws))


# --- variation operators -----------------------------------------------------------------------
def test_mutation_flips_each_bit_with_the_configured_probability(model):
    cfg = GAConfig(p_crossover=0.0)
    n = 4000
    bits = np.random.default_rng(0).integers(0, 2, size=(n, cfg.n_bits))
    flips = ga.vary(model, bits, cfg, seed=3) != bits
    p = cfg.p_mutation
    assert flips.mean() == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / flips.size))
    per_bit = flips.mean(axis=0)  # every position alike
    assert np.abs(per_bit - p).max() < 5 * np.sqrt(p * (1 - p) / n)
    count = flips.sum(axis=1)  # Binomial(144, p): mean 7.2, variance 6.84
    assert count.mean() == pytest.approx(cfg.n_bits * p, abs=0.15)
    assert count.var() == pytest.approx(cfg.n_bits * p * (1 - p), rel=0.1)


def test_uniform_crossover_swaps_bits_within_pairs(model):
    cfg = GAConfig(p_mutation=0.0)
    n = 4000
    bits = np.random.default_rng(1).integers(0, 2, size=(n, cfg.n_bits))
    out = ga.vary(model, bits, cfg, seed=5)
    a, b, a2, b2 = bits[0::2], bits[1::2], out[0::2], out[1::2]
    np.testing.assert_array_equal(a + b, a2 + b2)  # every bit comes from one of the parents
    swapped = (a2 != a) & (a != b)
    crossed = swapped.any(axis=1)
    assert crossed.mean() == pytest.approx(0.4, abs=4 * np.sqrt(0.24 / (n // 2)))
    frac = swapped[crossed].sum() / (a != b)[crossed].sum()
    assert frac == pytest.approx(0.5, abs=0.01)
    odd = ga.vary(model, bits[:5], cfg, seed=5)  # an odd last individual has no partner
    np.testing.assert_array_equal(odd[4], bits[4])


def test_generator_is_reproducible(model):
    a = ga.random_u64(model, 12345, 100)
    np.testing.assert_array_equal(a, ga.random_u64(model, 12345, 100))
    assert not np.array_equal(a, ga.random_u64(model, 12346, 100))
    assert len(np.unique(a)) == 100


# --- the predictor -----------------------------------------------------------------------------
def _random_gains(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1e4, size=(n, 3, 3)), rng.uniform(0, 300, size=(n, 3, 3))


def _perturbed_states(ref, ks, seed: int):
    rng = np.random.default_rng(seed)
    return [np.r_[ref[k, :3] + rng.uniform(-1e-3, 1e-3, 3), ref[k, 3:6] + rng.uniform(-5e-3,
            5e-3, 3)] for k in ks]


@pytest.mark.parametrize("integrator", ["euler", "semi_implicit"])
@pytest.mark.parametrize("fitness", ["oracle", "causal"])
def test_shortcut_and_general_predictor_agree(model, integrator, fitness):
    n = 60
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 0)
    kp, kv = _random_gains(200, 1)
    ks = [0, 17, n - 2, n - 1]  # the last two clamp the target to the last sample
    for k, x in zip(ks, _perturbed_states(ref, ks, 2)):
        fast = ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, integrator,
                                    GAConfig(fitness=fitness, shortcut=True))
        slow = ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, integrator,
                                    GAConfig(fitness=fitness, shortcut=False))
        assert fast.min() > 0
        np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("integrator, horizon", [("euler", 2), ("euler", 3),
                                                 ("semi_implicit", 1), ("rk4", 1), ("rk4", 2)])
def test_general_predictor_is_h_generated_steps(model, integrator, horizon):
    """The fitness is |fk(q_{k+H})[:2] - p_task[k+H]| with q_{k+H} from H generated steps with
    the candidate gains, the predicted disturbance held, and indices clamped to the end."""
    n = 30
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 4)
    step = model.function(f"vgt_cfc_step_{integrator}")
    kp, kv = _random_gains(3, 5)
    for k, x in zip([3, n - 1], _perturbed_states(ref, [3, n - 1], 6)):
        for fitness in ("oracle", "causal"):
            cfg = GAConfig(fitness=fitness, horizon=horizon, shortcut=False)
            got = ga.predicted_fitness(model, ref, p, fd, x, k, kp, kv, DT, integrator, cfg)
            fd_pred = fd[k] if fitness == "oracle" else np.zeros(3)
            for i in range(3):
                xs = x.copy()
                for j in range(horizon):
                    r0, r1 = ref[min(k + j, n - 1)], ref[min(k + j + 1, n - 1)]
                    args = [xs, r0, r1] if integrator == "rk4" else [xs, r0]
                    xs = np.asarray(step(*args, kp[i], kv[i], fd_pred, DT)[0]).ravel()
                want = np.linalg.norm(model.fk(xs[:3])[:2] - p[min(k + horizon, n - 1)])
                assert got[i] == pytest.approx(want, rel=1e-12, abs=1e-16)


def test_causal_fitness_ignores_the_disturbance_oracle_does_not(model):
    n = 10
    ref, p = joint_sine(model, n)
    x = _perturbed_states(ref, [2], 0)[0]
    kp, kv = _random_gains(5, 0)
    fd = disturbance(n, 1)
    for fitness, same in (("causal", True), ("oracle", False)):
        cfg = GAConfig(fitness=fitness)
        a = ga.predicted_fitness(model, ref, p, fd, x, 2, kp, kv, DT, "euler", cfg)
        b = ga.predicted_fitness(model, ref, p, np.zeros((n, 3)), x, 2, kp, kv, DT, "euler", cfg)
        assert np.array_equal(a, b) == same


def test_horizon_choice(model):
    """The minimal horizon is read from the generated steps (where the position first depends
    on the gains)."""
    assert ga.min_horizon(model, "euler") == 2
    assert ga.min_horizon(model, "semi_implicit") == ga.min_horizon(model, "rk4") == 1
    assert GAConfig().horizon_for(model, "euler") == 2
    assert GAConfig(horizon=4).horizon_for(model, "rk4") == 4
    with pytest.raises(InvalidInputError, match="does not depend on the gains"):
        GAConfig(horizon=1).horizon_for(model, "euler")
    ref, p = joint_sine(model, 5)
    with pytest.raises(InvalidInputError, match="does not depend on the gains"):
        run_ga(model, ref, p, np.zeros((5, 3)), config=GAConfig(horizon=1))


# --- the GA at one step ------------------------------------------------------------------------
@pytest.mark.parametrize("integrator, fitness", [("euler", "oracle"), ("euler", "causal"),
                                                 ("rk4", "oracle")])
def test_elite_never_gets_worse_within_a_step(model, integrator, fitness):
    n = 50
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 2)
    x = _perturbed_states(ref, [10], 3)[0]
    cfg = GAConfig(fitness=fitness)
    res = ga.optimize_step(model, ref, p, fd, x, 10, DT, integrator, cfg, seed=7)
    assert res.trace.shape == (cfg.generations + 1,)
    assert (np.diff(res.trace) <= 0).all()
    assert res.trace[-1] == res.fitness < res.trace[0]
    # the returned gains are the elite: their fitness is the one reported, bit for bit
    again = ga.predicted_fitness(model, ref, p, fd, x, 10, res.Kp, res.Kv, DT, integrator, cfg)
    assert again[0] == res.fitness
    assert ((res.Kp >= 0) & (res.Kp <= 1e4)).all() and ((res.Kv >= 0) & (res.Kv <= 300)).all()
    # and better than any of a few hundred random gain sets (the GA evaluates 930)
    kp, kv = _random_gains(300, 8)
    rnd = ga.predicted_fitness(model, ref, p, fd, x, 10, kp, kv, DT, integrator, cfg)
    assert res.fitness <= np.median(rnd)


# --- the closed loop ---------------------------------------------------------------------------
def test_run_is_reproducible_bitwise_and_seed_dependent(model):
    n = 60
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 0)
    a = run_ga(model, ref, p, fd, seed=11)
    b = run_ga(model, ref, p, fd, seed=11)
    seen = []
    c = run_ga(model, ref, p, fd, seed=11, progress=lambda k, total: seen.append((k, total)),
               chunk=7)
    d = run_ga(model, ref, p, fd, seed=12)
    for name in ("q", "qd", "F", "Kp", "Kv"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(getattr(a, name), getattr(c, name))  # chunked == one call
    np.testing.assert_array_equal(a.extra["fitness"], c.extra["fitness"])
    assert not np.array_equal(a.Kp, d.Kp) and not np.array_equal(a.q, d.q)
    m = n - 1
    assert seen == [(min(k, m), m) for k in range(7, m + 7, 7)]
    assert a.q.shape == (n, 3) and a.F.shape == (m, 3) and a.Kp.shape == (m, 3, 3)
    assert a.gains_vary and a.controller == "ga-oracle" and a.extra["seed"] == 11
    assert a.extra["horizon"] == 2 and a.realtime_factor > 0
    np.testing.assert_array_equal(np.r_[a.q[0], a.qd[0]], at_rest(ref))


def test_seed_from_previous_is_an_option(model):
    n = 30
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 0)
    a = run_ga(model, ref, p, fd, seed=1)
    b = run_ga(model, ref, p, fd, seed=1, config=GAConfig(seed_from_previous=True))
    c = run_ga(model, ref, p, fd, seed=1, config=GAConfig(seed_from_previous=True),
               progress=lambda k, m: None, chunk=4)  # the previous elite is carried across chunks
    np.testing.assert_array_equal(a.Kp[0], b.Kp[0])  # step 0 has no previous elite
    assert not np.array_equal(a.Kp, b.Kp)
    np.testing.assert_array_equal(b.q, c.q)


@pytest.mark.parametrize("integrator", ["euler", "semi_implicit", "rk4"])
def test_closed_loop_is_the_plant_driven_by_the_chosen_gains(model, integrator):
    """Replaying the GA's per-step gains as a gain schedule through the same closed loop (the
    generated step with the real disturbance, in CasADi's mapaccum loop instead of the GA's C
    loop) gives the same states and forces, bit for bit: one plant."""
    n = 80
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 9)
    res = run_ga(model, ref, p, fd, integrator, seed=2)
    sim = simulate(model, problem(ref, p, fd), GainSchedule(res.Kp, res.Kv), integrator)
    for name in ("q", "qd", "F"):
        np.testing.assert_array_equal(getattr(res, name), getattr(sim, name))


def test_ga_tracks_better_than_fixed_gains_under_the_same_disturbance(model):
    n = 200
    ref, p = joint_sine(model, n)
    fd = disturbance(n, 0)
    res = run_ga(model, ref, p, fd, "euler", GAConfig(fitness="oracle"), seed=0)
    err_ga = task_error(model, res, p)
    kp, kv = np.diag([1e4] * 3), np.diag([800.0] * 3)  # case 1's fixed gains (docs/conventions.md)
    sim = simulate(model, problem(ref, p, fd), FixedGains(kp, kv))
    err_fixed = task_error(model, sim, p)
    rms = lambda e: np.sqrt(np.mean(e**2))  # noqa: E731
    assert rms(err_ga) < rms(err_fixed)
    assert err_ga[n // 2:].max() < err_fixed[n // 2:].max()
    # the predicted error the GA reports is what the plant then does (oracle, exact model):
    # fitness[k] predicts the error at k + 2
    np.testing.assert_allclose(res.extra["fitness"][:-1], err_ga[2:], rtol=1e-6, atol=1e-12)


def test_bad_inputs(model):
    ref, p = joint_sine(model, 10)
    fd = np.zeros((10, 3))
    with pytest.raises(InvalidInputError, match="p_task"):
        problem(ref, p[:5], fd)
    with pytest.raises(InvalidInputError, match="fd"):
        problem(ref, p, fd[:4])
    with pytest.raises(InvalidInputError, match="x0"):
        problem(ref, p, fd, x0=at_rest(ref)[:3])
    with pytest.raises(InvalidInputError, match="strictly increasing"):
        problem(ref, p, fd, dt=-1.0)
    with pytest.raises(InvalidInputError, match="integrator"):
        run_ga(model, ref, p, fd, "leapfrog")
    with pytest.raises(InvalidInputError, match="p_task"):  # the GA needs the task path
        simulate(model, Problem(np.arange(10) * DT, ref[:, :3], ref[:, 3:6], ref[:, 6:]), GA())
    with pytest.raises(ValueError, match="fitness"):
        GAConfig(fitness="psychic")
    with pytest.raises(ValueError, match="kp_bounds"):
        GAConfig(kp_bounds=(1.0, 0.0))
