"""Controllers for :func:`vgt_sym.closed_loop.simulate`: who chooses the gains of Eq. 21.

Each class implements the small protocol :class:`vgt_sym.closed_loop.Controller`: a ``name``,
a ``divergence_hint`` and ``start(plant) -> advance(k0, k1)``. The computed force law
(Eqs. 20-21) and the plant are the same generated step for all of them.

* :class:`FixedGains` (Kp, Kv): the paper's fixed gains (docs/conventions.md's per case).
* :class:`LQR` (q_pos, q_vel, r, r_force): constant gains from the LQR of the exact-model CFC
  error dynamics (closed-form Riccati solution), run as fixed gains.
* :class:`SDRE` (q_pos, q_vel, r, r_force, every): the State-Dependent Riccati Equation
  controller on the nonlinear model (:mod:`vgt_sym.sdre`): a CARE of the error dynamics
  frozen at the state, solved every ``every`` steps, its force expressed as gains of Eq. 21.
* :class:`GainSchedule` (Kp[k], Kv[k]): gains known in advance, one pair per step (e.g. to
  replay a GA run).
* :class:`StateFeedback`: the base of controllers that compute the gains from the state at each
  step (subclass it and write ``gains(plant, k, x)``); the plant advances one generated step at
  a time.
* :class:`GA` (config, fitness="oracle" | "causal", seed): gains tuned by the genetic algorithm
  at every step (paper 2.3.3, :mod:`vgt_sym.ga`), in C.

Example::

    import vgt_sym
    from vgt_sym.closed_loop import Problem, disturbance, simulate
    from vgt_sym.controllers import GA, FixedGains
    res = simulate(model, Problem(t, q_d, qd_d, qdd_d, p_task=p, fd=disturbance(len(t) - 1, 0)),
                   GA(fitness="causal", seed=0))
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from . import ga, sdre
from .closed_loop import Plant
from .errors import InvalidInputError
from .ga import GAConfig
from .validate import as_array, as_float, as_int, as_seed, frozen

EULER_HINT = ("the discrete loop is unstable for these gains (for explicit Euler roughly when "
              "dt * Kv > 2 or dt^2 * Kp is not small); reduce dt, lower the gains, or use rk4")


class FixedGains:
    """The same gain matrices ``Kp`` [1/s^2], ``Kv`` [1/s] (3, 3) at every step."""

    name = "fixed"
    divergence_hint = EULER_HINT

    def __init__(self, Kp, Kv):  # noqa: N803 - the paper's names
        self.Kp = frozen(as_array(Kp, (3, 3), "Kp"))
        self.Kv = frozen(as_array(Kv, (3, 3), "Kv"))

    def __repr__(self) -> str:
        return f"FixedGains(Kp={self.Kp.tolist()}, Kv={self.Kv.tolist()})"

    def start(self, plant: Plant) -> Callable[[int, int], None]:
        plant.hold_gains(self.Kp, self.Kv)
        return lambda k0, k1: plant.apply(k0, k1, self.Kp, self.Kv)


def lqr_gains(q_pos: float, q_vel: float, r: float) -> tuple[float, float, np.ndarray]:
    """Closed-form LQR of one joint's CFC error dynamics: ``(kp, kv, P)``, P (2, 2).

    With computed force control on the exact model (Eqs. 20-21) each joint's error
    ``x = (e, ed)`` obeys ``ed' = v``, ``v = edd = -u - (M^-1 F_d)``, u = kp e + kv ed the
    commanded correction of Eq. 21. As a double integrator ``x' = A x + B v`` (A = [[0, 1],
    [0, 0]], B = [[0], [1]]) with cost integral of ``q_pos e^2 + q_vel ed^2 + r v^2`` (v = -u,
    so the weight is on the commanded correction), the CARE
    ``A^T P + P A - P B r^-1 B^T P + Q = 0`` has the unique stabilising solution
    ``p12 = sqrt(q_pos r)``, ``p22 = sqrt(r (q_vel + 2 p12))``, ``p11 = p12 p22 / r``, so
    ``K = r^-1 B^T P = (sqrt(q_pos / r), sqrt(q_vel / r + 2 sqrt(q_pos / r)))`` and v = -K x,
    i.e. u = kp e + kv ed. (A closed form: no Riccati solver and no runtime dependency; the
    tests check it against SciPy's solve_continuous_are.)"""
    p12 = math.sqrt(q_pos * r)
    p22 = math.sqrt(r * (q_vel + 2.0 * p12))
    p = np.array([[p12 * p22 / r, p12], [p12, p22]])
    return p12 / r, p22 / r, p


def lqr_gains_weighted(q_pos: float, q_vel: float, weight: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`lqr_gains` with a weight matrix R (3, 3, symmetric > 0) on the commanded correction
    u: ``(Kp, Kv, P, eig)``, P (6, 6), eig (3, 2): the closed-loop poles per eigendirection of R.

    With A = [[0, I], [0, 0]], B = [[0], [I]] and Q = diag(q_pos I, q_vel I), every block of the
    CARE is a function of R, so in R's eigenbasis (R = V diag(lam) V^T) the problem splits into
    three scalar problems of weight lam_k: ``Kp = V diag(kp(lam)) V^T``, likewise Kv and the
    blocks of P (a closed form again; the tests check the Riccati residual)."""
    lam, vec = np.linalg.eigh(weight)
    parts = [lqr_gains(q_pos, q_vel, float(v)) for v in lam]

    def rebuild(values) -> np.ndarray:
        return (vec * np.asarray(values)) @ vec.T

    kp = rebuild([pt[0] for pt in parts])
    kv = rebuild([pt[1] for pt in parts])
    p = np.block([[rebuild([pt[2][i, j] for pt in parts]) for j in range(2)] for i in range(2)])
    eig = np.array([_pole_pair(pt[0], pt[1]) for pt in parts])
    return kp, kv, p, eig


def _pole_pair(kp: float, kv: float) -> np.ndarray:
    """The roots of s^2 + kv s + kp."""
    root = np.sqrt(complex(kv * kv - 4.0 * kp))
    return np.array([(-kv - root) / 2.0, (-kv + root) / 2.0])


def _real_if_real(poles: np.ndarray) -> np.ndarray:
    return frozen(poles.real if not poles.imag.any() else poles,
                  dtype=np.float64 if not poles.imag.any() else np.complex128)


def check_weights(q_pos: float, q_vel: float, r: float, r_force: float
                  ) -> tuple[float, float, float, float]:
    """The LQR/SDRE weights checked: q_pos > 0, q_vel >= 0, r > 0, r_force >= 0, finite."""
    return (as_float(q_pos, "q_pos", positive=True), as_float(q_vel, "q_vel", nonnegative=True),
            as_float(r, "r", positive=True), as_float(r_force, "r_force", nonnegative=True))


def _mass(mass, name: str = "mass") -> np.ndarray:
    """A mass matrix (3, 3): finite, symmetric, positive definite."""
    m = as_array(mass, (3, 3), name)
    if np.abs(m - m.T).max() > 1e-12 * max(np.abs(m).max(), 1.0) or \
            not np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0:
        raise InvalidInputError(f"{name} must be a symmetric positive definite mass matrix "
                                "[kg], e.g. model.mass_matrix(q)")
    return frozen(m)


class LQR(FixedGains):
    """Constant gains of Eq. 21 from an LQR on the exact-model CFC error dynamics.

    ``q_pos`` [1/m^2] weighs the position error e, ``q_vel`` [s^2/m^2] the velocity error ed,
    ``r`` [s^4/m^2] the commanded correction u = Kp e + Kv ed (an acceleration); the same
    weights on every joint (Q = diag(q_pos I, q_vel I), R = r I), so the joints decouple and
    ``Kp = sqrt(q_pos / r) I``, ``Kv = sqrt(q_vel / r + 2 sqrt(q_pos / r)) I``
    (:func:`lqr_gains`). Defaults q_pos = 1e8, q_vel = 2e4, r = 1: Kp = 1e4 I 1/s^2 (the
    paper's case-1 stiffness), Kv = 200 I 1/s (q_vel = 2 sqrt(q_pos r) makes each joint
    critically damped): a double pole at -100 1/s, against -12.7 and -787 1/s of the paper's
    case-1 pair (Kv = 800). ``q_vel`` may be 0 (Kv = sqrt(2 Kp), damping ratio 0.707).

    ``r_force`` [1/N^2] (default 0) weighs the feedback force ``M u`` the correction costs, the
    remedy for force peaks: the weight on u becomes ``R = r I + r_force M0^T M0`` with ``mass``
    = M0 (3, 3), the mass matrix the constant gains are designed at (required when
    r_force > 0; :func:`vgt_sym.cases.run_case` takes M(q_d(0)), where the run starts). The
    joints then couple and the gains come from :func:`lqr_gains_weighted` (a closed form in
    R's eigenbasis). With r_force = 0 nothing changes (the scalar closed form, bit for bit).

    Exposes ``Kp``, ``Kv`` (3, 3), ``P`` (6, 6: the CARE's solution for the state
    (e1, e2, e3, ed1, ed2, ed3)), ``K`` (3, 6) = [Kp, Kv], ``R`` (3, 3) and ``poles`` (6,),
    the eigenvalues of A - B K [1/s]. Runs as :class:`FixedGains` (the same generated 500-step
    loop).
    """

    name = "lqr"

    def __init__(self, q_pos: float = 1e8, q_vel: float = 2e4, r: float = 1.0,
                 r_force: float = 0.0, mass=None):
        self.q_pos, self.q_vel, self.r, self.r_force = check_weights(q_pos, q_vel, r, r_force)
        self.mass = None if mass is None else _mass(mass)
        overflow = InvalidInputError(
            f"LQR weights q_pos = {self.q_pos}, q_vel = {self.q_vel}, r = {self.r}, r_force = "
            f"{self.r_force} overflow float64; choose weights nearer 1")
        eye = np.eye(3)
        if self.r_force == 0.0:
            kp, kv, p = lqr_gains(self.q_pos, self.q_vel, self.r)
            if not (math.isfinite(kp) and math.isfinite(kv) and np.isfinite(p).all()):
                raise overflow
            super().__init__(eye * kp, eye * kv)
            self.P = frozen(np.block([[p[0, 0] * eye, p[0, 1] * eye], [p[1, 0] * eye,
                                                                        p[1, 1] * eye]]))
            self.R = frozen(eye * self.r)
            # roots of s^2 + kv s + kp, each three times (one pair per joint)
            poles = np.repeat(_pole_pair(kp, kv), 3)
        else:
            if self.mass is None:
                raise InvalidInputError("LQR with r_force > 0 needs mass, the mass matrix M0 "
                                        "(3, 3) [kg] the gains are designed at, e.g. "
                                        "model.mass_matrix(q_d[0])")
            weight = self.r * eye + self.r_force * (self.mass.T @ self.mass)
            kp_m, kv_m, p, eig = lqr_gains_weighted(self.q_pos, self.q_vel, weight)
            if not (np.isfinite(kp_m).all() and np.isfinite(kv_m).all()
                    and np.isfinite(p).all()):
                raise overflow
            super().__init__(kp_m, kv_m)
            self.P = frozen(p)
            self.R = frozen(weight)
            poles = eig.T.reshape(-1)
        self.K = frozen(np.hstack([self.Kp, self.Kv]))
        self.poles = _real_if_real(poles)

    def __repr__(self) -> str:
        more = "" if self.r_force == 0.0 else f", r_force={self.r_force!r}, mass=..."
        return f"LQR(q_pos={self.q_pos!r}, q_vel={self.q_vel!r}, r={self.r!r}{more})"


class GainSchedule:
    """Gains known in advance, one pair per step: ``Kp``, ``Kv`` (N - 1, 3, 3)."""

    name = "schedule"
    divergence_hint = EULER_HINT

    def __init__(self, Kp, Kv):  # noqa: N803
        self.Kp = frozen(as_array(Kp, (None, 3, 3), "Kp"))
        self.Kv = frozen(as_array(Kv, (self.Kp.shape[0], 3, 3), "Kv"))

    def start(self, plant: Plant) -> Callable[[int, int], None]:
        if self.Kp.shape[0] != plant.n_steps:
            raise InvalidInputError(f"Kp has {self.Kp.shape[0]} gain matrices; the problem has "
                                    f"{plant.n_steps} steps (one pair per step)")
        return lambda k0, k1: plant.apply(k0, k1, self.Kp[k0:k1], self.Kv[k0:k1])


class StateFeedback:
    """Base of controllers whose gains depend on the state: subclass it and define
    ``gains(plant, k, x) -> (Kp, Kv)`` ((3, 3) each) for step k at state ``x = (q, qdot)``, the
    state the controller sees (``plant.observed(k)``: the true state, or an encoder's reading,
    :mod:`vgt_sym.perturbation`); the plant then advances one generated step. (LQR/SDRE-style
    controllers fit here.)"""

    name = "state-feedback"
    divergence_hint = "the state-dependent gains made the loop unstable; reduce dt or use rk4"

    def gains(self, plant: Plant, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def start(self, plant: Plant) -> Callable[[int, int], None]:
        def advance(k0: int, k1: int) -> None:
            for k in range(k0, k1):
                x = plant.observed(k)  # what the sensors give (the state, or an encoder's)
                if not np.isfinite(x).all():
                    return  # simulate() reports the divergence
                kp, kv = self.gains(plant, k, x)
                plant.step(k, as_array(kp, (3, 3), f"{self.name} Kp at step {k}"),
                           as_array(kv, (3, 3), f"{self.name} Kv at step {k}"))

        return advance


class SDRE:
    """The State-Dependent Riccati Equation controller on the nonlinear model
    (:mod:`vgt_sym.sdre`).

    At each step the error dynamics are frozen at the state x = (q, qd): ``A(x) = [[0, I],
    [0, -M^-1 Cm]]``, ``B = [[0], [-I]]`` with the exact factorisation ``C = Cm(q, qd) qd``
    (:func:`vgt_sym.sdre.exact_factors`), the CARE with ``Q = diag(q_pos I, q_vel I)`` and
    ``R(x) = r I + r_force M^T M`` solved (:func:`vgt_sym.riccati.care`), and the force
    ``M qdd_d + Cm qd_d + M (Kp_w e + Kv_w ed)`` applied through the plant's computed force law
    as ``Kp = Kp_w``, ``Kv = Kv_w + M^-1 Cm`` (exactly that force). Weights as :class:`LQR`'s
    (the same defaults: at rest without friction the SDRE's gains are the LQR's).

    ``every`` (default 1): the CARE is solved every ``every`` steps and its ``Kp_w``, ``Kv_w``
    held in between; the factorisation (M, Cm, cheap) is refreshed at every step. ``factors``:
    a callable ``(q, qd) -> (M, Cm)`` replacing the exact one (another factorisation, or a
    model to compare with; default :func:`~vgt_sym.sdre.exact_factors` of the run's model).

    A run's ``Result.extra`` holds ``compute_s`` (N - 1,): the wall time of the controller's
    own computation per step [s] (factorisation, CARE, gains; not the plant),
    ``compute_cpu_s`` (N - 1,): the same in this thread's CPU time (without the time other
    processes took the core), and ``care_solves``, the number of CAREs solved. The loop is
    :class:`StateFeedback`'s (one generated ``Plant.step`` per step), without its per-step
    validation of gains the controller computes itself, and timed.
    """

    name = "sdre"
    divergence_hint = ("the SDRE's state-dependent gains made the sampled loop unstable; raise r "
                       "or r_force, reduce dt, or use rk4")

    def __init__(self, q_pos: float = 1e8, q_vel: float = 2e4, r: float = 1.0,
                 r_force: float = 0.0, every: int = 1, factors=None):
        self.q_pos, self.q_vel, self.r, self.r_force = check_weights(q_pos, q_vel, r, r_force)
        self.every = as_int(every, "every", minimum=1)
        if factors is not None and not callable(factors):
            raise InvalidInputError("factors must be a callable (q, qd) -> (M, Cm), not "
                                    f"{type(factors).__name__}")
        self.factors = factors

    def __repr__(self) -> str:
        return (f"SDRE(q_pos={self.q_pos!r}, q_vel={self.q_vel!r}, r={self.r!r}, "
                f"r_force={self.r_force!r}, every={self.every})")

    def gains_at(self, mass: np.ndarray, c_mat: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Kp_w, Kv_w, P)`` of the CARE frozen at a state with M = ``mass``, Cm = ``c_mat``."""
        return self._gains_at(mass, np.linalg.solve(mass, c_mat))

    def _gains_at(self, mass: np.ndarray, minv_c: np.ndarray):
        weight = sdre.weights_matrix(mass, self.r, self.r_force)
        return sdre.acceleration_gains(-minv_c, weight, self.q_pos, self.q_vel)

    def start(self, plant: Plant) -> Callable[[int, int], None]:
        factors = (self.factors if self.factors is not None
                   else sdre.exact_factors(plant.model, plant.data))
        times = np.full(plant.n_steps, np.nan)
        cpu = np.full(plant.n_steps, np.nan)
        plant.extra["compute_s"] = times
        plant.extra["compute_cpu_s"] = cpu
        state = {"kp_w": None, "kv_w": None, "solves": 0}
        clock, cpu_clock = time.perf_counter, time.thread_time
        nan = np.full((3, 3), np.nan)

        def advance(k0: int, k1: int) -> None:
            for k in range(k0, k1):
                x = plant.x[k]
                if not np.isfinite(x).all():
                    return  # simulate() reports the divergence
                t0, c0 = clock(), cpu_clock()
                mass, c_mat = factors(x[:3], x[3:])
                if not (np.isfinite(mass).all() and np.isfinite(c_mat).all()):
                    # a state that does not assemble: NaN gains give a NaN state, which
                    # simulate() reports as the divergence it is
                    plant.step(k, nan, nan)
                    return
                minv_c = np.linalg.solve(mass, c_mat)
                if state["kp_w"] is None or k % self.every == 0:
                    state["kp_w"], state["kv_w"], _ = self._gains_at(mass, minv_c)
                    state["solves"] += 1
                # Eq. 21's gains of the SDRE's force (sdre.force_law_gains)
                kp, kv = state["kp_w"], state["kv_w"] + minv_c
                times[k] = clock() - t0
                cpu[k] = cpu_clock() - c0
                plant.step(k, kp, kv)
            plant.extra["care_solves"] = state["solves"]

        return advance


class GA:
    """Gains chosen by the genetic algorithm at every step (paper 2.3.3, :mod:`vgt_sym.ga`).

    ``config``: the GA's settings (:class:`~vgt_sym.ga.GAConfig`, docs/conventions.md's by default);
    ``fitness``: ``"oracle"`` (the prediction knows this step's disturbance sample) or
    ``"causal"`` (it predicts with none), replacing ``config.fitness`` when given;
    ``objective``: what the fitness measures, ``"task"`` (the paper's: the predicted tool-point
    error) or ``"task+orientation"`` (and the orientation error, weighed by a length;
    :class:`~vgt_sym.ga.GAConfig`), replacing ``config.objective`` when given; ``seed``: of
    the GA's generator, a whole number in [0, 2**63 - 1]. Needs ``Problem.p_task``.
    """

    divergence_hint = ("the discrete loop is unstable for gains the GA may choose; narrow "
                       "GAConfig.kp_bounds / kv_bounds, reduce dt, or use rk4")

    def __init__(self, config: GAConfig | None = None, *, fitness: str | None = None,
                 objective: str | None = None, seed: int = 0):
        config = GAConfig() if config is None else config
        if not isinstance(config, GAConfig):
            raise InvalidInputError(f"config must be a vgt_sym.ga.GAConfig, not "
                                    f"{type(config).__name__}")
        if fitness is not None:
            config = dataclasses.replace(config, fitness=fitness)  # validated by GAConfig
        if objective is not None:
            config = dataclasses.replace(config, objective=objective)
        self.config = config
        self.seed = as_seed(seed)

    @property
    def name(self) -> str:
        # "ga-oracle" / "ga-causal" for the paper's objective, "+orientation" appended otherwise
        tail = "" if self.config.objective == "task" else "+orientation"
        return f"ga-{self.config.fitness}{tail}"

    def __repr__(self) -> str:
        return f"GA({self.config!r}, seed={self.seed})"

    def start(self, plant: Plant) -> Callable[[int, int], None]:
        if plant.parametric:
            raise InvalidInputError(
                "the GA controller runs the baked model in its own compiled loop (csrc/ga_cfc.c "
                "over the generated vgt_ga_* and vgt_cfc_step_*): it cannot run on a "
                "ParametricModel (model.with_params) nor with a payload, model_error, "
                "encoder_resolution or force_limit; use fixed, lqr or a StateFeedback "
                "controller, or regenerate the code for the design (make codegen GEOMETRY=FILE "
                "OUT=DIR) and vgt_sym.load(DIR)")
        return ga.start(plant, self.config, self.seed)


__all__ = ("EULER_HINT", "GA", "LQR", "SDRE", "FixedGains", "GainSchedule", "StateFeedback",
           "check_weights", "lqr_gains", "lqr_gains_weighted")
