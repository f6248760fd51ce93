"""The one closed loop (closed_loop.simulate) with gains known in advance: integrator error
orders, the closed-loop error equation, and agreement with a plain NumPy loop."""

from __future__ import annotations

import numpy as np
import pytest

from vgt_sym import InvalidInputError, SimulationDivergedError
from vgt_sym.closed_loop import Problem, disturbance, metrics, simulate
from vgt_sym.control import computed_force
from vgt_sym.controllers import FixedGains, GainSchedule

Q0 = np.array([0.27, 0.26, 0.38])
DIR = np.array([1.0, -1.0, 0.5])
KP = np.diag([1e4, 1e4, 1e4])
KV = np.diag([800.0, 800.0, 800.0])


def error_dynamics_residual(model, q, e, ed, edd, fd, kp, kv) -> np.ndarray:
    """``edd + Kv ed + Kp e + M^-1 F_d``: zero along the exact closed loop (the derived form of
    the paper's Eq. 22), written here independently of the generated law."""
    mass = model.mass_matrix(q)
    return (edd + np.einsum("...ij,...j->...i", kv, ed) + np.einsum("...ij,...j->...i", kp, e)
            + np.linalg.solve(mass, np.asarray(fd)[..., None])[..., 0])


def run(model, t, q_d, qd_d, qdd_d, kp, kv, integrator="euler", fd=None, x0=None):
    """Fixed gains for (3, 3) matrices, a schedule for (N - 1, 3, 3)."""
    ctrl = FixedGains(kp, kv) if np.ndim(kp) == 2 else GainSchedule(kp, kv)
    return simulate(model, Problem(t, q_d, qd_d, qdd_d, fd=fd, x0=x0), ctrl, integrator)


def joint_reference(dt: float, t_end: float = 1.0, amp: float = 0.02, w: float = 3.0):
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    s, c = np.sin(w * t), np.cos(w * t)
    return (t, Q0 + amp * np.outer(s, DIR), amp * w * np.outer(c, DIR),
            -amp * w**2 * np.outer(s, DIR))


def _max_error(model, integrator, dt):
    t, q, qd, qdd = joint_reference(dt)
    sim = run(model, t, q, qd, qdd, KP, KV, integrator, x0=np.r_[q[0], qd[0]])
    return np.abs(sim.q - q).max()


@pytest.mark.parametrize("integrator", ["euler", "semi_implicit"])
def test_euler_error_falls_in_proportion_to_the_step(model, integrator):
    errs = [_max_error(model, integrator, dt) for dt in (1e-3, 5e-4, 2.5e-4)]
    for a, b in zip(errs, errs[1:]):
        assert 1.9 < a / b < 2.1


def test_rk4_error_falls_much_faster(model):
    errs = [_max_error(model, "rk4", dt) for dt in (1e-3, 5e-4, 2.5e-4)]
    assert errs[0] < _max_error(model, "euler", 1e-3) / 1e3
    for a, b in zip(errs, errs[1:]):
        assert a / b > 10  # fourth order: about 16


@pytest.mark.parametrize("integrator", ["euler", "semi_implicit"])
def test_closed_loop_error_equation_holds_on_simulated_data(model, integrator):
    """edd + Kv ed + Kp e = -M^-1 F_d (the derived Eq. 22), from the simulated states: with
    Euler the acceleration applied over step k is (qd[k+1] - qd[k]) / dt exactly."""
    dt = 1e-3
    t, q_d, qd_d, qdd_d = joint_reference(dt, t_end=0.5)
    fd = disturbance(len(t) - 1, seed=3)
    kp = np.array([[9e3, 500.0, 0.0], [0.0, 8e3, -300.0], [200.0, 0.0, 1e4]])  # full matrices
    kv = np.array([[700.0, 10.0, 0.0], [0.0, 600.0, 20.0], [-5.0, 0.0, 800.0]])
    sim = run(model, t, q_d, qd_d, qdd_d, kp, kv, integrator, fd=fd)
    qdd = np.diff(sim.qd, axis=0) / dt
    e, ed, edd = (q_d - sim.q)[:-1], (qd_d - sim.qd)[:-1], qdd_d[:-1] - qdd
    res = error_dynamics_residual(model, sim.q[:-1], e, ed, edd, fd, kp, kv)
    scale = np.abs(np.linalg.solve(model.mass_matrix(sim.q[:-1]), fd[..., None])).max()
    assert np.abs(res).max() < 1e-6 * scale
    # the force recorded is Eq. 20's (NumPy, from M and C) ...
    mass, bias = model.mc(sim.q[:-1], sim.qd[:-1])
    qdd_ref = qdd_d[:-1] + (q_d - sim.q)[:-1] @ kp.T + (qd_d - sim.qd)[:-1] @ kv.T
    f_numpy = np.einsum("nij,nj->ni", mass, qdd_ref) + bias
    np.testing.assert_allclose(sim.F, f_numpy, rtol=1e-10, atol=1e-9)
    # ... and the public law is the simulated one, bit for bit (one source)
    f_law = computed_force(model, sim.q[:-1], sim.qd[:-1], q_d[:-1], qd_d[:-1], qdd_d[:-1], kp, kv)
    np.testing.assert_array_equal(sim.F, f_law)
    k = 7
    np.testing.assert_array_equal(
        computed_force(model, sim.q[k], sim.qd[k], q_d[k], qd_d[k], qdd_d[k], kp, kv), sim.F[k])
    per_state = np.broadcast_to(kp, (len(t) - 1, 3, 3))
    np.testing.assert_array_equal(
        computed_force(model, sim.q[:-1], sim.qd[:-1], q_d[:-1], qd_d[:-1], qdd_d[:-1],
                       per_state, kv), sim.F)


def test_compiled_loop_agrees_with_numpy_loop(model):
    dt = 1e-3
    t, q_d, qd_d, qdd_d = joint_reference(dt, t_end=0.3)
    fd = disturbance(len(t) - 1, seed=1)
    kp_steps = np.random.default_rng(0).uniform(0, 1e4, size=(len(t) - 1, 3, 3))
    kv_steps = np.random.default_rng(1).uniform(0, 300, size=(len(t) - 1, 3, 3))
    sim = run(model, t, q_d, qd_d, qdd_d, kp_steps, kv_steps, "euler", fd=fd)
    q, qd = q_d[0].copy(), np.zeros(3)
    for k in range(len(t) - 1):
        mass, bias = model.mc(q, qd)
        e, ed = q_d[k] - q, qd_d[k] - qd
        force = mass @ (qdd_d[k] + kp_steps[k] @ e + kv_steps[k] @ ed) + bias
        qdd = np.linalg.solve(mass, force + fd[k] - bias)
        q, qd = q + dt * qd, qd + dt * qdd
        assert np.allclose(sim.F[k], force, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(sim.q[-1], q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.qd[-1], qd, rtol=0, atol=1e-10)


def test_fixed_gains_equal_tiled_per_step_gains(model):
    t, q_d, qd_d, qdd_d = joint_reference(1e-3, t_end=0.7)  # 700 steps: crosses a chunk edge
    fd = disturbance(len(t) - 1, seed=2)
    a = run(model, t, q_d, qd_d, qdd_d, KP, KV, "semi_implicit", fd=fd)
    b = run(model, t, q_d, qd_d, qdd_d, np.broadcast_to(KP, (len(t) - 1, 3, 3)).copy(),
            np.broadcast_to(KV, (len(t) - 1, 3, 3)).copy(), "semi_implicit", fd=fd)
    np.testing.assert_array_equal(a.q, b.q)
    m = metrics(model, a, model.fk(q_d)[:, :2])
    assert m["max_error_mm"] >= m["rms_error_mm"] > 0


def test_bad_simulation_inputs(model):
    t, q_d, qd_d, qdd_d = joint_reference(1e-3, t_end=0.01)
    with pytest.raises(InvalidInputError, match="integrator"):
        run(model, t, q_d, qd_d, qdd_d, KP, KV, "leapfrog")
    with pytest.raises(InvalidInputError, match=r"Kp has shape \(2, 2\); expected \(3, 3\)"):
        run(model, t, q_d, qd_d, qdd_d, np.eye(2), KV)
    with pytest.raises(InvalidInputError, match=r"fd .* has shape \(3, 3\); expected \(10, 3\)"):
        run(model, t, q_d, qd_d, qdd_d, KP, KV, fd=np.zeros((3, 3)))


def test_unstable_step_is_reported_not_returned_as_nan(model):
    t, q_d, qd_d, qdd_d = joint_reference(5e-3, t_end=0.5)  # dt * Kv = 4: explicit Euler blows up
    with pytest.raises(SimulationDivergedError, match="diverged at t = .* reduce dt"):
        run(model, t, q_d, qd_d, qdd_d, KP, KV, "euler")
