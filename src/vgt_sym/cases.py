"""The paper's case studies (section 3): trajectory -> redundancy resolution -> closed loop.

``run_case(model, "case1", "fixed")`` runs one case with one controller: the task trajectory of
Eq. 25 or 26 (the coefficients of docs/conventions.md), its redundancy resolution (Eq. 19,
IPOPT), and the computed force control of Eqs. 20-21 on the plant ``M qdd + C = F + F_d`` with
the conventions' disturbance (seeded), fixed gains or gains tuned at every step by the GA.

A user's own path goes the same way: ``run_trajectory(model, task, "fixed", kp=..., kv=...)``
(or ``run_case(model, task, ...)``) with a :class:`~vgt_sym.trajectories.TaskTrajectory`, e.g.
``trajectories.from_csv("path.csv")``; :func:`resolve_trajectory` resolves it, refusing a path
that leaves the workspace with the first sample outside named (:func:`check_workspace`).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike

from . import trajectories
from .closed_loop import Problem, Result, disturbance, error_metrics, simulate
from .controllers import GA, LQR, SDRE, FixedGains, check_weights
from .data import Data, data_for
from .errors import InfeasibleTaskError, InvalidInputError
from .model import Model
from .perturbation import Perturbation
from .validate import as_real, check_choice, frozen

#: The controllers of run_case / run_trajectory / vgt-sym run; "lqr": :class:`~.controllers.LQR`
#: (weights ``lqr=dict(q_pos=..., q_vel=..., r=..., r_force=...)``), "sdre":
#: :class:`~.controllers.SDRE` (``sdre=dict(q_pos=..., q_vel=..., r=..., r_force=...,
#: every=...)``); neither is in the paper's comparison.
CONTROLLERS = ("fixed", "ga-oracle", "ga-causal", "lqr", "sdre")
#: The controllers the report compares (the paper's).
REPORT_CONTROLLERS = ("fixed", "ga-oracle", "ga-causal")
# docs/conventions.md: fixed gains per case, chosen by the paper by trial and error.
FIXED_GAINS = MappingProxyType({
    "case1": (frozen(np.diag([1e4, 1e4, 1e4])), frozen(np.diag([800.0, 800.0, 800.0]))),
    "case2": (frozen(np.diag([1e3, 1e3, 1e3])), frozen(np.diag([900.0, 900.0, 900.0]))),
})
#: Gains of a user trajectory when none are given: case 1's, the paper's stiffer pair
#: (Kp = diag(10000) 1/s^2, Kv = diag(800) 1/s: closed-loop poles at about -12.7 and -787 1/s).
#: With explicit Euler they are stable for dt up to about 2.5 ms.
DEFAULT_GAINS = FIXED_GAINS["case1"]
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
    resolution: object = None  # the redundancy.Resolution that gave the joint reference
    theta_error: np.ndarray | None = None  # (N,) theta(q(t)) - theta_d(t) [rad]
    objective: str = "task"  # the GA's fitness ("task" or "task+orientation"); "task" otherwise


def gain_matrix(value: ArrayLike, name: str) -> np.ndarray:
    """A gain matrix (3, 3) of Eq. 21 from one number ``k`` (the diagonal ``k I``, ``k >= 0``),
    nine numbers (row by row) or a (3, 3) array; finite real numbers only. Kp in 1/s^2, Kv in
    1/s."""
    a = as_real(value, name)
    if a.size == 1:
        k = float(a.reshape(()))
        if k < 0:
            raise InvalidInputError(f"{name} = {k!r}: a diagonal gain must be >= 0 (a negative "
                                    "gain drives the error away)")
        return np.eye(3) * k
    if a.size == 9 and a.ndim in (1, 2) and (a.ndim == 1 or a.shape == (3, 3)):
        return a.reshape(3, 3).copy()
    raise InvalidInputError(f"{name} must be one number (a diagonal gain) or nine numbers "
                            f"(the 3 x 3 matrix row by row), got {a.size} of shape {a.shape}")


def check_workspace(model: Model, task: trajectories.TaskTrajectory, *,
                    data: Data | None = None) -> None:
    """Refuse (:class:`InfeasibleTaskError`) a task path with a sample outside the reachable
    workspace of the tool point (the region bounded by R1-R6, Eqs. 7-9), naming the first such
    sample (index, line of its file, time, point in mm), how far outside it is and the boundary
    piece it crosses, before any optimisation runs. (A geometry without the R1-R6 structure is
    left to the redundancy resolution, which names the first infeasible point too.)"""
    from . import workspace

    try:
        inside = workspace.contains(model, task.p, tol=1e-9, data=data)
    except workspace.BoundaryStructureError:
        return
    if inside.all():
        return
    bad = np.flatnonzero(~inside)
    k = int(bad[0])
    pk = task.p[k]
    dist = float(workspace.boundary_distance(model, pk[None, :], data=data)[0])
    pieces = workspace.reachable_boundary(model, 400, data=data)
    near = min(pieces, key=lambda n: float(np.min(np.hypot(*(pieces[n] - pk).T))))
    more = f"; {len(bad)} of {len(task)} samples are outside" if len(bad) > 1 else ""
    units = (" (x and y are in metres: values this large look like millimetres)"
             if np.abs(task.p).max() > 1.0 else "")
    raise InfeasibleTaskError(
        f"{task.where(k)} lies {dist * 1e3:.4g} mm outside the reachable workspace of the tool "
        f"point, beyond its boundary {near} ({workspace.PIECES[near].description}): no "
        f"orientation puts every stroke inside [s_min, s_max] there{more}{units}; "
        "vgt-sym workspace --out DIR draws the workspace")


_TASK_POINT = re.compile(r"task point (\d+) at t = \S+ s, \(x, y\) = \([^)]*\) mm")


def resolve_trajectory(model: Model, task: trajectories.TaskTrajectory, method: str = "nlp", *,
                       data: Data | None = None):
    """The redundancy resolution (Eq. 19) of a task path, after :func:`check_workspace`; an
    infeasible point the resolution finds is named as a sample of ``task`` (its line too)."""
    from . import redundancy

    if not isinstance(task, trajectories.TaskTrajectory):
        raise InvalidInputError(f"task must be a vgt_sym.trajectories.TaskTrajectory, not "
                                f"{type(task).__name__}")
    data = data_for(model, data)
    check_workspace(model, task, data=data)
    try:
        return redundancy.resolve_trajectory(model, task, method=method, data=data)
    except InfeasibleTaskError as exc:
        text = _TASK_POINT.sub(lambda m: task.where(int(m.group(1))), str(exc), count=1)
        raise InfeasibleTaskError(text) from None


def resolve_case(model: Model, case: str, dt: float = 1e-3, *, data: Data | None = None):
    """The task trajectory of ``case`` and its redundancy resolution (joint reference), with
    ``data``'s solvers (default: the model's default data of this thread)."""
    from .redundancy import resolve_trajectory

    if case not in trajectories.CASES:
        raise InvalidInputError(f"case must be one of {sorted(trajectories.CASES)}, not {case!r}")
    task = trajectories.CASES[case](dt)
    return task, resolve_trajectory(model, task, data=data)


def run_case(model: Model, case: str | trajectories.TaskTrajectory, controller: str = "fixed",
             integrator: str = "euler", seed: int = 0, dt: float | None = None, resolved=None,
             progress=None, *, kp: ArrayLike | None = None,
             kv: ArrayLike | None = None, lqr: dict | None = None,
             sdre: dict | None = None, blend: float = 0.0, objective: str = "task",
             payload: float = 0.0, model_error: float = 0.0,
             encoder_resolution: float | None = None, force_limit: float | None = None,
             data: Data | None = None) -> CaseRun:
    """Run one case study (``case`` "case1" or "case2", sampled at ``dt``, default 1 ms), or a
    user's :class:`~vgt_sym.trajectories.TaskTrajectory` (:func:`run_trajectory`; ``dt`` is
    then its own). ``resolved``: a (task, resolution) pair to reuse across runs. ``kp``, ``kv``:
    fixed gains instead of the case's (:func:`gain_matrix`; controller "fixed" only). ``lqr``:
    the weights of controller "lqr" (keys q_pos, q_vel, r, r_force; :class:`~.controllers.LQR`'s
    defaults for those not given; with r_force > 0 the gains are designed at M(q_d(0))).
    ``sdre``: those of controller "sdre" (the same keys and ``every``,
    :class:`~.controllers.SDRE`). ``blend``: start the case from rest by a time-law blend of
    this many seconds (:func:`~vgt_sym.start_blend.blended_case`: the same geometric path, the
    time law ramped from rest; 0, the default, is the paper's start). ``payload`` [kg]
    (carried by the plant at the top plate's centre of mass, unknown to the controller),
    ``model_error`` (the controller's masses and inertias times 1 + model_error),
    ``encoder_resolution`` [m] (the controller sees quantised strokes and their backward
    differences), ``force_limit`` [N] (actuator saturation):
    :class:`~vgt_sym.perturbation.Perturbation` (issue 11 section 4; not for the GA); all
    nominal: the exact-model run, bitwise. ``objective``: the GA's fitness, ``"task"`` (the
    paper's, default) or ``"task+orientation"`` (it also holds the resolved orientation;
    :class:`~vgt_sym.ga.GAConfig`), GA controllers only. ``data``: the
    :class:`~vgt_sym.data.Data` used throughout (default: the model's default data of this
    thread)."""
    data = data_for(model, data)
    if blend != 0 and (isinstance(case, trajectories.TaskTrajectory) or resolved is not None):
        raise InvalidInputError("blend applies to a case by name without resolved (it builds "
                                "the blended task and its resolution itself)")
    pert = _perturbation(controller, payload, model_error, encoder_resolution, force_limit)
    if isinstance(case, trajectories.TaskTrajectory):
        if dt is not None:
            raise InvalidInputError("dt is the sample step of a case; a TaskTrajectory has its "
                                    "own times")
        return run_trajectory(model, case, controller, integrator, seed, kp=kp, kv=kv, lqr=lqr,
                              sdre=sdre, resolved=resolved[1] if resolved is not None else None,
                              progress=progress, payload=payload, model_error=model_error,
                              encoder_resolution=encoder_resolution, force_limit=force_limit,
                              objective=objective, data=data)
    if controller not in CONTROLLERS:
        raise InvalidInputError(f"controller must be one of {CONTROLLERS}, not {controller!r}")
    if case not in FIXED_GAINS:
        raise InvalidInputError(f"case must be one of {sorted(FIXED_GAINS)} or a "
                                f"TaskTrajectory, not {case!r}")
    gains = _gains(controller, kp, kv, FIXED_GAINS[case], lqr, sdre)
    _check_objective(controller, objective)
    t0 = time.perf_counter()
    if blend != 0:
        from .start_blend import blended_case

        task = blended_case(case, blend, 1e-3 if dt is None else dt)
        res = resolve_trajectory(model, task, data=data)
    else:
        task, res = (resolved if resolved is not None
                     else resolve_case(model, case, 1e-3 if dt is None else dt, data=data))
    return _run(model, case, task, res, controller, integrator, seed, gains, progress, t0,
                data, pert, objective)


def run_trajectory(model: Model, task: trajectories.TaskTrajectory, controller: str = "fixed",
                   integrator: str = "euler", seed: int = 0, *, kp: ArrayLike | None = None,
                   kv: ArrayLike | None = None, lqr: dict | None = None,
                   sdre: dict | None = None, resolved=None,
                   progress=None, payload: float = 0.0, model_error: float = 0.0,
                   encoder_resolution: float | None = None, force_limit: float | None = None,
                   objective: str = "task", data: Data | None = None) -> CaseRun:
    """Run a user's task path in closed loop, as the cases run: its redundancy resolution
    (:func:`resolve_trajectory`, or ``resolved``, a Resolution of it to reuse), the robot at rest
    at q_d(0), the seeded disturbance, and fixed gains ``kp``, ``kv`` (:func:`gain_matrix`;
    default :data:`DEFAULT_GAINS`), the LQR's (``lqr``: its weights), the SDRE's (``sdre``)
    or the GA. The times
    must be uniformly spaced (:func:`~vgt_sym.trajectories.uniform_step`): the closed loop has
    one control step. ``payload``, ``model_error``, ``encoder_resolution``, ``force_limit``,
    ``objective`` and ``data``: as in :func:`run_case`."""
    data = data_for(model, data)
    pert = _perturbation(controller, payload, model_error, encoder_resolution, force_limit)
    if not isinstance(task, trajectories.TaskTrajectory):
        raise InvalidInputError(f"task must be a vgt_sym.trajectories.TaskTrajectory, not "
                                f"{type(task).__name__}")
    if controller not in CONTROLLERS:
        raise InvalidInputError(f"controller must be one of {CONTROLLERS}, not {controller!r}")
    t0 = time.perf_counter()
    gains = _gains(controller, kp, kv, DEFAULT_GAINS, lqr, sdre)
    _check_objective(controller, objective)
    trajectories.uniform_step(task)
    res = resolved if resolved is not None else resolve_trajectory(model, task, data=data)
    if len(res) != len(task) or not np.array_equal(res.t, task.t):
        raise InvalidInputError("resolved is the resolution of another trajectory (its times "
                                "differ from the task's)")
    return _run(model, task.name, task, res, controller, integrator, seed, gains, progress, t0,
                data, pert, objective)


def _check_objective(controller: str, objective: str) -> None:
    """The GA's objective is one of ga.OBJECTIVES, and other than "task" for a GA only."""
    from .ga import OBJECTIVES

    check_choice(objective, OBJECTIVES, "objective")
    if objective != "task" and not controller.startswith("ga"):
        raise InvalidInputError(f"objective {objective!r} is the GA's fitness: it applies to "
                                f"the controllers 'ga-oracle' and 'ga-causal', not "
                                f"{controller!r}")


def _perturbation(controller: str, payload, model_error, encoder_resolution,
                  force_limit) -> Perturbation:
    """The run's :class:`~vgt_sym.perturbation.Perturbation` (checked); refused for the GA,
    whose compiled loop runs the baked model, and for the SDRE, whose force law is computed
    from the true model's M and C (it would see through a model error)."""
    pert = Perturbation(payload, model_error, encoder_resolution, force_limit)
    if not pert.exact and (str(controller).startswith("ga") or controller == "sdre"):
        why = ("the GA runs the baked model in its own compiled loop (csrc/ga_cfc.c)"
               if str(controller).startswith("ga") else
               "the SDRE computes its force law from the true model's M and C")
        raise InvalidInputError(
            f"payload, model_error, encoder_resolution and force_limit apply to the fixed and "
            f"lqr controllers, not {controller!r}: {why}")
    return pert


_LQR_WEIGHTS = ("q_pos", "q_vel", "r", "r_force")
_SDRE_WEIGHTS = (*_LQR_WEIGHTS, "every")


def _gains(controller: str, kp, kv, default, lqr=None, sdre=None):
    """The fixed gains (Kp, Kv); the LQR's weights (checked; the LQR is built in :func:`_run`,
    where M(q_d(0)) is known); the SDRE controller; or None (the GA)."""
    for weights, name in ((lqr, "lqr"), (sdre, "sdre")):
        if weights is not None and controller != name:
            raise InvalidInputError(f"{name} holds the weights of the controller {name!r}, not "
                                    f"{controller!r}")
    if controller != "fixed":
        if kp is not None or kv is not None:
            raise InvalidInputError(f"kp and kv are fixed gains: they apply to the controller "
                                    f"'fixed', not {controller!r} (the GA, the LQR and the SDRE "
                                    "choose their own)")
        if controller not in ("lqr", "sdre"):
            return None
        keys = _LQR_WEIGHTS if controller == "lqr" else _SDRE_WEIGHTS
        given = lqr if controller == "lqr" else sdre
        weights = {} if given is None else given
        if not isinstance(weights, dict) or set(weights) - set(keys):
            raise InvalidInputError(f"{controller} must be a dict with keys among {keys}, not "
                                    f"{weights!r}")
        if controller == "sdre":
            return SDRE(**weights)
        defaults = {"q_pos": 1e8, "q_vel": 2e4, "r": 1.0, "r_force": 0.0}
        check_weights(**{**defaults, **weights})
        LQR(**{k: v for k, v in weights.items() if k != "r_force"})  # overflow, before resolving
        return dict(weights)
    return (default[0] if kp is None else gain_matrix(kp, "kp"),
            default[1] if kv is None else gain_matrix(kv, "kv"))


def lqr_for(model: Model, q_start: np.ndarray, weights: dict | None = None, *,
            data: Data | None = None) -> LQR:
    """The :class:`~.controllers.LQR` of a run that starts at strokes ``q_start``: with a force
    weight (``r_force`` > 0) its gains are designed at M(q_start), where the run starts (the
    case-2 force peak is there)."""
    weights = {} if weights is None else dict(weights)
    if weights.get("r_force", 0.0):
        return LQR(**weights, mass=model.mass_matrix(q_start, data=data))
    return LQR(**weights)


def _run(model: Model, name: str, task, res, controller: str, integrator: str, seed: int,
         gains, progress, t0: float, data: Data,
         perturbation: Perturbation | None = None, objective: str = "task") -> CaseRun:
    n = len(task.t)
    # docs/conventions.md: the robot at rest at q_d(0) (Problem's default start), the
    # disturbance seeded
    problem = Problem(task.t, res.q, res.qd, res.qdd, p_task=task.p, fd=disturbance(n - 1, seed))
    if controller == "fixed":
        ctrl = FixedGains(*gains)
    elif controller == "lqr":
        ctrl = lqr_for(model, problem.x0[:3], gains, data=data)
    elif controller == "sdre":
        ctrl = gains
    else:
        ctrl = GA(fitness=controller.removeprefix("ga-"), objective=objective, seed=seed)
    # (a progress bar for the GA and the SDRE, which take seconds; a fixed-gain or LQR run takes
    # milliseconds in one call)
    sim = simulate(model, problem, ctrl, integrator,
                   progress=progress if controller.startswith("ga") or controller == "sdre"
                   else None, data=data, perturbation=perturbation)
    pose = model.fk(sim.q, data=data)
    p_actual = pose[:, :2]
    err = np.linalg.norm(p_actual - task.p, axis=1)
    m = error_metrics(err, sim)
    # The task fixes (x, y) only; how far the free orientation strays from the resolved one.
    theta_error = pose[:, 2] - res.theta
    m["max_theta_error_deg"] = float(np.degrees(np.abs(theta_error).max()))
    m["wall_s"] = time.perf_counter() - t0
    theta_error.setflags(write=False)
    return CaseRun(name, controller, integrator, seed, task, sim, p_actual, err, m,
                   resolution=res, theta_error=theta_error, objective=objective)
