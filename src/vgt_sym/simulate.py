"""The closed loop in compiled code: computed force control (Eqs. 20-21), the plant
``M qdd + C = F + F_d`` (MODEL.md, Eq. 24), and the integrator, stepped inside C.

Each step is the generated ``vgt_cfc_step_<integrator>`` function (explicit and semi-implicit
Euler apply the force of the step's start over the step, as a sampled controller does; RK4
integrates the continuous closed loop, the control law evaluated at every stage); the generated
``vgt_cfc_step_<integrator>_acc`` runs ``sim_chunk`` of them in one C loop (CasADi
``mapaccum``), so a 6000-step run costs a dozen calls from Python. The gains may be fixed or
change at every step (full 3x3 matrices); the disturbance sequence is an input, drawn by
:func:`disturbance` from a seeded generator (MODEL.md: uniform in [-2, 2] N per component,
a new draw every step).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidInputError, SimulationDivergedError
from .model import Model

INTEGRATORS = ("euler", "semi_implicit", "rk4")


def disturbance(n_steps: int, seed: int, eta: float = 2.0) -> np.ndarray:
    """(n_steps, 3) disturbance forces, each component uniform in [-eta, eta] N (MODEL.md)."""
    return np.random.default_rng(seed).uniform(-eta, eta, size=(n_steps, 3))


@dataclass(frozen=True)
class SimResult:
    """One closed-loop run. ``q``, ``qd``: (N, 3) states at the samples of ``t`` (state k is
    at t[k]); ``F``: (N-1, 3) forces applied over step k; ``fd``: (N-1, 3) disturbance."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    F: np.ndarray
    fd: np.ndarray
    integrator: str
    wall_s: float
    extra: dict = field(default_factory=dict)


def _gains(k, n: int, name: str) -> np.ndarray:
    """(n, 3, 3) per-step gain matrices from a fixed (3, 3) or a per-step (n, 3, 3) array."""
    a = np.asarray(k, dtype=float)
    if a.shape == (3, 3):
        return np.broadcast_to(a, (n, 3, 3))
    if a.shape == (n, 3, 3):
        return a
    raise InvalidInputError(f"{name} must have shape (3, 3) or ({n}, 3, 3), not {a.shape}")


def simulate(
    model: Model,
    t: np.ndarray,
    q_d: np.ndarray,
    qd_d: np.ndarray,
    qdd_d: np.ndarray,
    kp,
    kv,
    integrator: str = "euler",
    fd: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> SimResult:
    """Track the joint reference (q_d, qd_d, qdd_d) sampled at the uniform times ``t``.

    The robot starts at ``x0`` (default: at rest at q_d(0), MODEL.md). ``fd``: (N-1, 3)
    disturbance forces, one per step (default none). Returns the N states and N-1 forces.
    """
    if integrator not in INTEGRATORS:
        raise InvalidInputError(f"integrator must be one of {INTEGRATORS}, not {integrator!r}")
    t = np.asarray(t, dtype=float)
    n = t.shape[0]
    steps = np.diff(t)
    dt = float(steps.mean()) if n > 1 else 0.0
    if n < 2 or np.max(np.abs(steps - dt)) > 1e-9 * max(dt, 1.0):
        raise InvalidInputError("t must hold at least 2 uniformly spaced samples")
    ref = np.concatenate([np.asarray(a, dtype=float).reshape(n, 3) for a in (q_d, qd_d, qdd_d)],
                         axis=1)
    if not np.isfinite(ref).all():
        raise InvalidInputError("the joint reference holds NaN or inf")
    m = n - 1
    kp_s = _gains(kp, m, "Kp")
    kv_s = _gains(kv, m, "Kv")
    fd = np.zeros((m, 3)) if fd is None else np.asarray(fd, dtype=float)
    if fd.shape != (m, 3):
        raise InvalidInputError(f"fd must have shape ({m}, 3), one row per step, not {fd.shape}")
    x = np.r_[ref[0, :3], 0.0, 0.0, 0.0] if x0 is None else np.asarray(x0, dtype=float)

    acc = model.function(f"vgt_cfc_step_{integrator}_acc")
    chunk = acc.size2_in(1)
    buf, trigger = acc.buffer()
    # Column-major (r x c*K) blocks of CasADi == row-major (K, c, r): matrices transposed.
    kp_t = np.ascontiguousarray(kp_s.transpose(0, 2, 1))
    kv_t = np.ascontiguousarray(kv_s.transpose(0, 2, 1))
    n_pad = -m % chunk

    def pad(a):
        a = np.ascontiguousarray(a)
        return np.concatenate([a, np.repeat(a[-1:], n_pad, axis=0)]) if n_pad else a

    per_step = {"ref": pad(ref[:m]), "ref_next": pad(ref[1:]), "Kp": pad(kp_t),
                "Kv": pad(kv_t), "Fd": pad(fd), "dt": np.full(m + n_pad, dt)}
    inputs = [per_step[acc.name_in(i)] for i in range(1, acc.n_in())]
    x_out = np.empty((m + n_pad, 6))
    f_out = np.empty((m + n_pad, 3))
    x_cur = np.array(x, dtype=float)
    t0 = time.perf_counter()
    for k0 in range(0, m + n_pad, chunk):
        sl = slice(k0, k0 + chunk)
        buf.set_arg(0, memoryview(x_cur))
        for i, a in enumerate(inputs, start=1):
            buf.set_arg(i, memoryview(a[sl].reshape(-1)))
        buf.set_res(0, memoryview(x_out[sl].reshape(-1)))
        buf.set_res(1, memoryview(f_out[sl].reshape(-1)))
        trigger()
        x_cur = x_out[k0 + chunk - 1].copy()
    wall = time.perf_counter() - t0
    states = np.vstack([x[None, :], x_out[:m]])
    check_finite(states, t, dt, integrator)
    return SimResult(t=t, q=states[:, :3], qd=states[:, 3:], F=f_out[:m], fd=fd,
                     integrator=integrator, wall_s=wall)


def check_finite(states: np.ndarray, t: np.ndarray, dt: float, integrator: str) -> None:
    """Raise :class:`SimulationDivergedError` if the closed loop blew up (NaN/inf states, or
    strokes with which the mechanism no longer assembles)."""
    bad = ~np.isfinite(states).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise SimulationDivergedError(
            f"the closed loop diverged at t = {t[k]:.4g} s (step {k}) with the {integrator} "
            f"integrator and dt = {dt:g} s: the discrete loop is unstable for these gains (for "
            f"explicit Euler roughly when dt * Kv > 2 or dt^2 * Kp is not small); reduce dt, "
            f"lower the gains, or use rk4")


def task_error(model: Model, sim: SimResult, p_task: np.ndarray) -> np.ndarray:
    """(N,) task-space position error |(x, y)(q(t)) - (x_d, y_d)(t)| of the tool point [m]."""
    pose = model.fk(sim.q)
    return np.linalg.norm(pose[:, :2] - np.asarray(p_task), axis=1)


def metrics(model: Model, sim: SimResult, p_task: np.ndarray) -> dict:
    """MODEL.md's error metrics in millimetres (max and RMS over every sample, t = 0
    included) and the largest actuator force."""
    return error_metrics(task_error(model, sim, p_task), sim)


def error_metrics(err: np.ndarray, sim: SimResult) -> dict:
    """:func:`metrics` from an already computed (N,) task-space error [m]."""
    return {
        "max_error_mm": float(err.max() * 1e3),
        "rms_error_mm": float(np.sqrt(np.mean(err**2)) * 1e3),
        "max_force_N": float(np.abs(sim.F).max()),
        "sim_wall_s": sim.wall_s,
    }
