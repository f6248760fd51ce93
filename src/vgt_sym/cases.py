"""The paper's case studies (section 3): trajectory -> redundancy resolution -> closed loop.

``run_case(model, "case1", "fixed")`` runs one case with one controller: the task trajectory of
Eq. 25 or 26 (conventions.md's coefficients), its redundancy resolution (Eq. 19, IPOPT), and the
computed force control of Eqs. 20-21 on the plant ``M qdd + C = F + F_d`` with docs/conventions.md's
disturbance (seeded), fixed gains or gains tuned at every step by the genetic algorithm.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from . import trajectories
from .closed_loop import Problem, Result, disturbance, error_metrics, simulate
from .controllers import GA, FixedGains
from .data import Data, data_for
from .errors import InvalidInputError
from .model import Model
from .validate import frozen

CONTROLLERS = ("fixed", "ga-oracle", "ga-causal")
# docs/conventions.md: fixed gains per case, chosen by the paper by trial and error.
FIXED_GAINS = MappingProxyType({
    "case1": (frozen(np.diag([1e4, 1e4, 1e4])), frozen(np.diag([800.0, 800.0, 800.0]))),
    "case2": (frozen(np.diag([1e3, 1e3, 1e3])), frozen(np.diag([900.0, 900.0, 900.0]))),
})
# The paper's reported numbers (section 3), shown beside ours; errors in mm.
PAPER = MappingProxyType({
    ("case1", "fixed"): MappingProxyType({"max_error_mm": 0.2173, "rms_error_mm": 0.0896}),
    ("case1", "ga"): MappingProxyType({"max_error_mm": 0.0462, "rms_error_mm": 0.009556}),
    ("case2", "fixed"): MappingProxyType({"max_error_mm": 0.0712, "rms_error_mm": 0.044582}),
    ("case2", "ga"): MappingProxyType({"max_error_mm": 0.22, "rms_error_mm": 0.009}),
})


@dataclass(frozen=True)
class CaseRun:
    """One case with one controller: the task, the joint reference, the run and its metrics."""

    case: str
    controller: str
    integrator: str
    seed: int
    task: trajectories.TaskTrajectory
    sim: Result
    p_actual: np.ndarray  # (N, 2) tool point of the simulated robot [m]
    error: np.ndarray  # (N,) task-space position error [m]
    metrics: dict


def resolve_case(model: Model, case: str, dt: float = 1e-3, *, data: Data | None = None):
    """The task trajectory of ``case`` and its redundancy resolution (joint reference), with
    ``data``'s solvers (default: the model's default data of this thread)."""
    from .redundancy import resolve_trajectory

    if case not in trajectories.CASES:
        raise InvalidInputError(f"case must be one of {sorted(trajectories.CASES)}, not {case!r}")
    task = trajectories.CASES[case](dt)
    return task, resolve_trajectory(model, task, data=data)


def run_case(model: Model, case: str, controller: str = "fixed", integrator: str = "euler",
             seed: int = 0, dt: float = 1e-3, resolved=None, progress=None, *,
             data: Data | None = None) -> CaseRun:
    """Run one case study. ``resolved``: a (task, resolution) pair to reuse across runs;
    ``data``: the :class:`~vgt_sym.data.Data` used throughout (default: the model's default
    data of this thread)."""
    data = data_for(model, data)
    if controller not in CONTROLLERS:
        raise InvalidInputError(f"controller must be one of {CONTROLLERS}, not {controller!r}")
    t0 = time.perf_counter()
    task, res = resolved if resolved is not None else resolve_case(model, case, dt, data=data)
    n = len(task.t)
    # conventions.md: the robot at rest at q_d(0) (Problem's default start), the disturbance seeded
    problem = Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p, fd=disturbance(n - 1, seed))
    if controller == "fixed":
        ctrl = FixedGains(*FIXED_GAINS[case])
    else:
        ctrl = GA(fitness=controller.removeprefix("ga-"), seed=seed)
    # (a progress bar only for the GA: the fixed-gain run takes milliseconds in one call)
    sim = simulate(model, problem, ctrl, integrator,
                   progress=progress if controller != "fixed" else None, data=data)
    pose = model.fk(sim.q, data=data)
    p_actual = pose[:, :2]
    err = np.linalg.norm(p_actual - task.p, axis=1)
    m = error_metrics(err, sim)
    # The task fixes (x, y) only; how far the free orientation strays from the resolved one.
    m["max_theta_error_deg"] = float(np.degrees(np.abs(pose[:, 2] - res.theta).max()))
    m["wall_s"] = time.perf_counter() - t0
    return CaseRun(case, controller, integrator, seed, task, sim, p_actual, err, m)
