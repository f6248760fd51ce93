"""Controllers for :func:`vgt_sym.closed_loop.simulate`: who chooses the gains of Eq. 21.

Each class implements the small protocol :class:`vgt_sym.closed_loop.Controller`: a ``name``,
a ``divergence_hint`` and ``start(plant) -> advance(k0, k1)``. The computed force law
(Eqs. 20-21) and the plant are the same generated step for all of them.

* :class:`FixedGains` (Kp, Kv): the paper's fixed gains (docs/conventions.md's per case).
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
from collections.abc import Callable

import numpy as np

from . import ga
from .closed_loop import Plant
from .errors import InvalidInputError
from .ga import GAConfig
from .validate import as_array, as_seed, frozen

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
    ``"causal"`` (it predicts with none), replacing ``config.fitness`` when given; ``seed``: of
    the GA's generator, a whole number in [0, 2**63 - 1]. Needs ``Problem.p_task``.
    """

    divergence_hint = ("the discrete loop is unstable for gains the GA may choose; narrow "
                       "GAConfig.kp_bounds / kv_bounds, reduce dt, or use rk4")

    def __init__(self, config: GAConfig | None = None, *, fitness: str | None = None,
                 seed: int = 0):
        config = GAConfig() if config is None else config
        if not isinstance(config, GAConfig):
            raise InvalidInputError(f"config must be a vgt_sym.ga.GAConfig, not "
                                    f"{type(config).__name__}")
        if fitness is not None:
            config = dataclasses.replace(config, fitness=fitness)  # validated by GAConfig
        self.config = config
        self.seed = as_seed(seed)

    @property
    def name(self) -> str:
        return f"ga-{self.config.fitness}"

    def __repr__(self) -> str:
        return f"GA({self.config!r}, seed={self.seed})"

    def start(self, plant: Plant) -> Callable[[int, int], None]:
        return ga.start(plant, self.config, self.seed)


__all__ = ("EULER_HINT", "GA", "FixedGains", "GainSchedule", "StateFeedback")
