"""Controllers for :func:`vgt_sym.closed_loop.simulate`: who chooses the gains of Eq. 21.

Each class implements the small protocol :class:`vgt_sym.closed_loop.Controller`: a ``name``,
a ``divergence_hint`` and ``start(plant) -> advance(k0, k1)``. The computed force law
(Eqs. 20-21) and the plant are the same generated step for all of them.

* :class:`FixedGains` (Kp, Kv): the paper's fixed gains (docs/conventions.md's per case).
* :class:`LQR` (q_pos, q_vel, r): constant gains from the LQR of the exact-model CFC error
  dynamics (closed-form Riccati solution), run as fixed gains.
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
from collections.abc import Callable

import numpy as np

from . import ga
from .closed_loop import Plant
from .errors import InvalidInputError
from .ga import GAConfig
from .validate import as_array, as_float, as_seed, frozen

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

    Exposes ``Kp``, ``Kv`` (3, 3), ``P`` (6, 6: the CARE's solution for the state
    (e1, e2, e3, ed1, ed2, ed3)), ``K`` (3, 6) = [Kp, Kv] and ``poles`` (6,), the eigenvalues
    of A - B K [1/s]. Runs as :class:`FixedGains` (the same generated 500-step loop).
    """

    name = "lqr"

    def __init__(self, q_pos: float = 1e8, q_vel: float = 2e4, r: float = 1.0):
        self.q_pos = as_float(q_pos, "q_pos", positive=True)
        self.q_vel = as_float(q_vel, "q_vel", nonnegative=True)
        self.r = as_float(r, "r", positive=True)
        kp, kv, p = lqr_gains(self.q_pos, self.q_vel, self.r)
        if not (math.isfinite(kp) and math.isfinite(kv) and np.isfinite(p).all()):
            raise InvalidInputError(f"LQR weights q_pos = {self.q_pos}, q_vel = {self.q_vel}, "
                                    f"r = {self.r} overflow float64; choose weights nearer 1")
        super().__init__(np.eye(3) * kp, np.eye(3) * kv)
        eye = np.eye(3)
        self.P = frozen(np.block([[p[0, 0] * eye, p[0, 1] * eye], [p[1, 0] * eye,
                                                                    p[1, 1] * eye]]))
        self.K = frozen(np.hstack([self.Kp, self.Kv]))
        # roots of s^2 + kv s + kp, each three times (one pair per joint)
        root = np.sqrt(complex(kv * kv - 4.0 * kp))
        pair = np.array([(-kv - root) / 2.0, (-kv + root) / 2.0])
        poles = np.repeat(pair, 3)
        self.poles = frozen(poles.real if not poles.imag.any() else poles,
                            dtype=np.float64 if not poles.imag.any() else np.complex128)

    def __repr__(self) -> str:
        return f"LQR(q_pos={self.q_pos!r}, q_vel={self.q_vel!r}, r={self.r!r})"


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
    ``gains(plant, k, x) -> (Kp, Kv)`` ((3, 3) each) for step k at state ``x = (q, qdot)``; the
    plant then advances one generated step. (LQR/SDRE-style controllers fit here.)"""

    name = "state-feedback"
    divergence_hint = "the state-dependent gains made the loop unstable; reduce dt or use rk4"

    def gains(self, plant: Plant, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def start(self, plant: Plant) -> Callable[[int, int], None]:
        def advance(k0: int, k1: int) -> None:
            for k in range(k0, k1):
                x = plant.x[k]
                if not np.isfinite(x).all():
                    return  # simulate() reports the divergence
                kp, kv = self.gains(plant, k, x.copy())
                plant.step(k, as_array(kp, (3, 3), f"{self.name} Kp at step {k}"),
                           as_array(kv, (3, 3), f"{self.name} Kv at step {k}"))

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
        return ga.start(plant, self.config, self.seed)


__all__ = ("EULER_HINT", "GA", "LQR", "FixedGains", "GainSchedule", "StateFeedback", "lqr_gains")
