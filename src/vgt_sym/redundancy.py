"""Redundancy resolution of the VGT for a planar task (paper section 2.3.1, Eq. 19), with IPOPT.

The task fixes the tool point ``(x, y)``; the orientation ``theta`` of the top plate is free.
As in the paper (which uses MATLAB's ``fmincon``), the redundancy is resolved at position level
by minimizing the joint-limit-avoidance cost of **Eq. 19**::

    Phi(q) = (1/n) sum_i ((q_i - q_i*) / (q_iM - q_im))^2,   q* = (q_iM + q_im) / 2 (mid-stroke)

subject to the stroke limits ``s_min <= q <= s_max`` (and MODEL.md's assembly mode).

Formulation
-----------
The decision variable of point k is ``theta_k``: the closed-form inverse kinematics (Eqs. 1-6,
``model.symbolic("vgt_ik")``) maps the pose ``(x_k, y_k, theta_k)`` to ``q_k``, so the task
constraint ``fk(q)[:2] = p`` holds by construction (to round-off) and the only constraints
left are the strokes ``s_min <= q(theta_k, p_k) <= s_max`` and the assembly mode. The problem
is separable, and three ways to solve it give the same solution (``method``):

* ``"nlp"`` (default, fastest): one NLP for the whole trajectory in the N orientations, each
  bounded by the exact ends of its feasible interval, the thetas at which a stroke reaches its
  limit (found by bisection, then Newton on ``s_i(theta, p) = limit``). The stroke constraints
  are then exactly bounds on theta; IPOPT's KKT system is diagonal.
* ``"nlp-constrained"``: the same NLP with the 3 N stroke constraints written out, as in the
  paper's ``fmincon`` formulation (a 3 x 1 Jacobian block per point).
* ``"pointwise"``: one compiled one-point solver (with the stroke constraints) called point by
  point, warm started from the previous point's solution and multipliers.

bench/bench_redundancy.py measures all three (case 2 at 1 ms: the one NLP is about 70 times
faster than the point-by-point solves, whose cost is IPOPT's per-call overhead). IPOPT is
CasADi's ``nlpsol`` with exact derivatives from compiled one-point functions; a trajectory of
more than ``MAX_BLOCK`` points is solved as several equal NLPs (IPOPT's time per point grows
beyond about ten thousand variables, and the problem is separable anyway).

1. **Global basin** (Eq. 19 need not be convex in theta). Each point's cost is evaluated on a
   grid of theta that covers every orientation of the stroke box (:func:`_theta_range`; step
   ``grid_step``, 2 deg by default); infeasible grid points (a stroke outside its limits, or
   the other assembly mode) are discarded. IPOPT starts from the best feasible grid point,
   kept inside that point's feasible run (so also in the right assembly mode). A point whose
   grid has several local minima gets a one-point solve from each, and the best is kept. A
   point with no feasible grid point gets a 100 times finer grid near its least infeasible
   theta, then a one-point IPOPT solve; if that finds nothing inside the strokes,
   :class:`~vgt_sym.errors.InfeasibleTaskError` names the time and the point.
2. **Polish and verification.** IPOPT's solution is refined by Newton's method, to round-off,
   on the optimality condition ``g = dPhi/dtheta = 0`` (no stroke at a limit) or on
   ``s_i(theta, p) = limit`` (the stroke IPOPT put at its limit; ``q_i`` is then set to the
   limit itself, a change of at most ``LIMIT_TOL``), and the KKT conditions are checked at
   every point: stationarity and ``dg/dtheta > 0``, or the sign of the multiplier; every stroke
   inside its limits, exactly; the mode; and a cost no higher than the best grid point's. A
   point that fails is solved again alone; if it fails again, :class:`SolverError` says what
   IPOPT returned. Nothing is clipped.
3. **Rates by implicit differentiation** (paper: "Taking the first and second time derivatives
   gives us the feasible qdot(t) and qddot(t)"). With ``z = (x, y, theta)`` and the residual
   ``c(z) = g`` (free point) or ``c(z) = s_i - limit`` (active stroke), ``c(z(t)) = 0`` gives::

       theta_dot  = -(c_p pdot) / c_theta
       theta_ddot = -(c_p pddot + zdot^T c_zz zdot) / c_theta
       qdot  = (dq/dz) zdot,   qddot = (dq/dz) zddot + zdot^T (d2q/dz2) zdot

   built once per model with CasADi AD on the SX inverse kinematics (third derivatives of
   ``Phi(q(theta, p))`` for a free point) and evaluated in compiled code over all points.
   Where a stroke reaches or leaves its limit the optimal theta(t) has a kink: qdot jumps
   there (qddot has an impulse the samples cannot show). That is the position-level optimum
   of Eq. 19 itself, not round-off; ``Resolution.active`` tells where it happens.

The per-point functions are generated as C with CasADi and compiled once per model into the
same cache as the model's own library (:mod:`vgt_sym.compiled`); without a C compiler CasADi's
virtual machine evaluates them (about three times slower, same results).

Everything takes and returns NumPy arrays in SI units (m, rad, s); only the CLI prints mm.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import compiled
from .errors import InfeasibleTaskError, InvalidInputError, OutputExistsError, SolverError
from .evaluate import BatchEvaluator
from .model import Model

__all__ = [
    "GRID_STEP",
    "Resolution",
    "joint_limit_cost",
    "resolve",
    "resolve_trajectory",
    "save",
]

FloatArray = NDArray[np.float64]
Method = Literal["nlp", "nlp-constrained", "pointwise"]
METHODS = ("nlp", "nlp-constrained", "pointwise")

GRID_STEP = math.radians(2.0)  #: default theta step of the global grid search [rad]
IPOPT_TOL = 1e-10  #: IPOPT's ``tol`` (the result is then Newton-polished to round-off)
POLISH_MAX_STEP = 1e-6  #: rad: a polish that moves theta more than this is not a polish
KKT_TOL = 1e-12  #: |dPhi/dtheta| [1/rad] accepted as stationary after polishing
LIMIT_TOL = 1e-13  #: m: |s_i - limit| accepted as "at the limit" after polishing
COST_TOL = 1e-12  #: the refined cost may exceed the best grid cost by at most this
_CHUNK = 1024  # rows per call of the generated C maps
_NEWTON_STEPS = 3
_SOLVER_CACHE = 6  # NLP solvers kept per model (one per kind and block size)
MAX_BLOCK = 8192  #: most points in one NLP (IPOPT scales linearly up to about there)

# --- Eq. 19 --------------------------------------------------------------------------------


def joint_limit_cost(model: Model, q: ArrayLike) -> FloatArray | float:
    """Joint-limit-avoidance cost Phi(q) of Eq. 19 for strokes q, (3,) or (N, 3) [m]."""
    p = model.params
    a = np.asarray(q, dtype=float)
    r = (a - p.s_mid) / (p.s_max - p.s_min)
    out = np.mean(r * r, axis=-1)
    return float(out) if out.ndim == 0 else out


def _stroke_margin(model: Model, q: FloatArray) -> FloatArray:
    """Signed distance of each row of q to the nearest stroke limit [m] (< 0: outside)."""
    p = model.params
    return np.minimum(q - p.s_min, p.s_max - q).min(axis=-1)


# --- the result ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Resolution:
    """Resolved joint trajectory of a planar task (paper section 2.3.1, Eq. 19); SI units.

    Attributes:
        t: times (N,) [s].
        p, v, a: the task position, velocity, acceleration (N, 2) [m, m/s, m/s^2].
        theta, theta_d, theta_dd: the resolved plate orientation and its rates (N,)
            [rad, rad/s, rad/s^2].
        q, qd, qdd: strokes and their rates (N, 3) [m, m/s, m/s^2]; ``fk(q)[:, :2] == p`` to
            round-off, ``qd``/``qdd`` by implicit differentiation (module docstring).
        cost: Phi(q) of Eq. 19 (N,).
        margin: distance of the nearest stroke to its nearest limit (N,) [m], >= 0.
        active: (N,) int: 0 where no stroke is at a limit, ``-(i+1)`` where s_i is at s_min
            and ``+(i+1)`` where it is at s_max (then theta follows ``s_i = limit``).
        jumps: indices k where theta jumps between samples k and k+1 (the global minimizer
            changed basin); the rates are not the derivative of q across such a jump.
        method: ``"nlp"``, ``"nlp-constrained"`` or ``"pointwise"`` (:func:`resolve`).
        stats: solver statistics: IPOPT status and iterations, points retried, timings [s].
        wall_s: wall time of :func:`resolve` [s].
    """

    t: FloatArray
    p: FloatArray
    v: FloatArray
    a: FloatArray
    theta: FloatArray
    theta_d: FloatArray
    theta_dd: FloatArray
    q: FloatArray
    qd: FloatArray
    qdd: FloatArray
    cost: FloatArray
    margin: FloatArray
    active: NDArray[np.int8]
    jumps: NDArray[np.int64]
    method: str
    stats: dict = field(repr=False)
    wall_s: float

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def max_cost(self) -> float:
        """Largest Eq. 19 cost along the trajectory."""
        return float(self.cost.max())

    @property
    def min_margin(self) -> float:
        """Smallest distance of any stroke to a limit along the trajectory [m]."""
        return float(self.margin.min())

    @property
    def n_active(self) -> int:
        """Number of samples with a stroke at a limit."""
        return int(np.count_nonzero(self.active))

    def summary(self) -> dict:
        """Scalars for reports and the CLI's ``--json`` (mm where the key says so)."""
        return {
            "n_points": len(self),
            "method": self.method,
            "max_cost": self.max_cost,
            "mean_cost": float(self.cost.mean()),
            "min_margin_mm": self.min_margin * 1e3,
            "n_active": self.n_active,
            "active_strokes": sorted({int(abs(c)) for c in np.unique(self.active) if c}),
            "theta_range_deg": [float(np.degrees(self.theta.min())),
                                float(np.degrees(self.theta.max()))],
            "n_jumps": int(len(self.jumps)),
            "ipopt_status": self.stats.get("ipopt_status"),
            "ipopt_iterations": self.stats.get("ipopt_iterations"),
            "wall_s": self.wall_s,
        }


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


# --- per-model functions (built once, compiled, cached) -------------------------------------


def _symbolic_functions(model: Model) -> list[ca.Function]:
    """The one-point SX functions of the resolution, from the model's SX inverse kinematics."""
    par = model.params
    ik, mode = model.symbolic("vgt_ik"), model.symbolic("vgt_ik_mode")
    th = ca.SX.sym("theta")
    p = ca.SX.sym("p", 2)
    z = ca.vertcat(p, th)
    q = ik(z)
    s = mode(z)
    n = 3
    scale = 1.0 / (par.s_max - par.s_min)
    phi = ca.sumsqr((q - par.s_mid) * scale) / n  # Eq. 19
    g = ca.jacobian(phi, th)
    g_th = ca.jacobian(g, th)
    dq = ca.jacobian(q, th)
    margin = ca.mmin(ca.fmin(q - par.s_min, par.s_max - q))

    # Grid evaluation (pose as one row): the cost where feasible (else inf) and the signed
    # distance into the feasible set (< 0 outside; the other assembly mode counts as outside).
    pose = ca.SX.sym("pose", 3)
    feas = ca.if_else(ca.mmin(s) > 0, margin, ca.fmin(margin, -1.0))
    grid = ca.Function("vgt_red_grid", [pose],
                       [ca.substitute(ca.vertcat(ca.if_else(feas >= 0, phi, ca.inf), feas),
                                      z, pose)],
                       ["pose"], ["out"])

    # NLP pieces (one point): f, g, grad f, jac g, Hessian of the Lagrangian.
    sig = ca.SX.sym("sigma")
    lam = ca.SX.sym("lam", 3)
    hess = ca.jacobian(ca.jacobian(sig * phi + ca.dot(lam, q), th), th)
    fns = [
        ca.Function("vgt_red_f", [th, p], [phi]),
        ca.Function("vgt_red_g", [th, p], [q]),
        ca.Function("vgt_red_gf", [th, p], [phi, g]),
        ca.Function("vgt_red_jg", [th, p], [q, dq]),
        ca.Function("vgt_red_h", [th, p, sig, lam], [hess]),
    ]

    # Verification: everything the KKT check needs.
    ev = ca.Function("vgt_red_eval", [th, p], [q, s, phi, g, g_th, dq],
                     ["theta", "p"], ["q", "mode", "phi", "g", "g_theta", "dq_dtheta"])

    # Residual of the point's optimality condition: w = (1, 0, 0, 0) -> g = dPhi/dtheta;
    # w = e_{i+1} -> s_i - target (a stroke at its limit).
    w = ca.SX.sym("w", 4)
    target = ca.SX.sym("target")
    c = w[0] * g + ca.dot(w[1:], q) - target
    c_fun = ca.Function("c", [th, p, w, target], [c, ca.jacobian(c, th)])
    x = th
    for _ in range(_NEWTON_STEPS):
        cv, cd = c_fun(x, p, w, target)
        x = x - cv / cd
    cv, _ = c_fun(x, p, w, target)
    newton = ca.Function("vgt_red_newton", [th, p, w, target], [x, cv],
                         ["theta", "p", "w", "target"], ["theta_new", "residual"])

    # Rates by implicit differentiation of c(z(t)) = 0 (module docstring).
    pd = ca.SX.sym("pd", 2)
    pdd = ca.SX.sym("pdd", 2)
    c = w[0] * g + ca.dot(w[1:], q)
    cz = ca.jacobian(c, z)
    thd = -ca.mtimes(cz[:, :2], pd) / cz[2]
    zd = ca.vertcat(pd, thd)
    v = ca.SX.sym("v", 3)
    c2 = ca.substitute(ca.jtimes(ca.jtimes(c, z, v), z, v), v, zd)  # zd^T c_zz zd
    thdd = -(ca.mtimes(cz[:, :2], pdd) + c2) / cz[2]
    zdd = ca.vertcat(pdd, thdd)
    jq = ca.jacobian(q, z)
    q2 = ca.substitute(ca.jtimes(ca.jtimes(q, z, v), z, v), v, zd)  # zd^T q_zz zd
    rates = ca.Function("vgt_red_rates", [th, p, pd, pdd, w],
                        [q, ca.mtimes(jq, zd), ca.mtimes(jq, zdd) + q2, thd, thdd],
                        ["theta", "p", "pd", "pdd", "w"],
                        ["q", "qd", "qdd", "theta_d", "theta_dd"])
    return [grid, *fns, ev, newton, rates]


def _theta_range(model: Model, n: int = 17) -> tuple[float, float]:
    """An interval [rad] that holds every orientation theta of the stroke box.

    theta = fk(q)[2] on an n^3 grid of the box (vertices included), widened on both sides by
    twice the largest |grad theta| on the grid times the grid cell's half-diagonal: every q of
    the box is within a half-diagonal of a grid point. (For the paper's geometry the extremes,
    about -30.3 and 32.8 deg, are box vertices, so the grid has them exactly; the widening,
    about 5.5 deg, only adds a few grid points.)
    """
    par = model.params
    q = par.stroke_grid(n)
    # A geometry whose box does not assemble everywhere: only the grid points that do; near the
    # singular border |grad theta| grows without bound, so the widening is capped (a wider
    # interval only costs grid points, the IK feasibility test decides).
    q = q[model.assembles(q)]
    theta = model.fk(q)[:, 2]
    lip = np.linalg.norm(model.jacobian(q)[:, 2, :], axis=1).max()
    pad = min(2.0 * lip * 0.5 * np.linalg.norm((par.s_max - par.s_min) / (n - 1)),
              math.radians(15.0))
    return float(max(theta.min() - pad, -math.pi)), float(min(theta.max() + pad, math.pi))


_BATCHED = ("vgt_red_grid", "vgt_red_jg", "vgt_red_eval", "vgt_red_newton", "vgt_red_rates")


class _Resolver:
    """The compiled functions and IPOPT solvers of one model (see :func:`_resolver`)."""

    def __init__(self, model: Model):
        # A weak reference: the resolver is cached in a WeakKeyDictionary keyed by the model.
        self._model = weakref.ref(model)
        self.lock = threading.Lock()
        sx = {f.name(): f for f in _symbolic_functions(model)}
        self.backend = "serialized"
        funcs = sx
        maps: dict[str, ca.Function] = {}
        if model.backend == "compiled":
            lib = self._compile(list(sx.values()))
            if lib is not None:
                funcs = {name: ca.external(name, str(lib)) for name in sx}
                maps = {name: ca.external(f"{name}_map", str(lib)) for name in _BATCHED}
                self.backend = "compiled"
        self.f = funcs
        self.batch = {name: BatchEvaluator(funcs[name], maps.get(name), _CHUNK)
                      for name in _BATCHED}
        self._solvers: OrderedDict[tuple[str, int], ca.Function] = OrderedDict()
        self.theta_range = _theta_range(model)

    @property
    def model(self) -> Model:
        model = self._model()
        if model is None:  # pragma: no cover - the caller holds the model
            raise RuntimeError("the model of this resolver no longer exists")
        return model

    @staticmethod
    def _compile(functions: list[ca.Function]) -> Path | None:
        """Generate C for the functions (and chunked maps of the batched ones), compile it."""
        cg = ca.CodeGenerator("vgt_redundancy.c", {"with_header": False})
        for f in functions:
            cg.add(f)
            if f.name() in _BATCHED:
                cg.add(f.map(f"{f.name()}_map", "serial", _CHUNK, [], []))
        with tempfile.TemporaryDirectory() as tmp:
            cg.generate(tmp + "/")
            return compiled.compile_library(Path(tmp) / "vgt_redundancy.c")

    def solver(self, n: int, kind: str = "bounds") -> ca.Function:
        """IPOPT for the separable NLP of n points (cached; built in tens of ms).

        ``kind="bounds"``: variables theta (n) in [lbx, ubx], no other constraint (the bounds
        are the exact ends of each point's feasible interval). ``kind="constrained"``: also the
        stroke constraints ``s_min <= q(theta_k, p_k) <= s_max`` (3 n).
        """
        key = (kind, n)
        if key in self._solvers:
            self._solvers.move_to_end(key)
            return self._solvers[key]
        f = self.f
        x = ca.MX.sym("theta", n)
        pm = ca.MX.sym("p", 2 * n)
        pr = ca.reshape(pm, 2, n)
        fx = ca.sum2(f["vgt_red_f"].map(n)(x.T, pr))
        phi, grad = f["vgt_red_gf"].map(n)(x.T, pr)
        lam_f = ca.MX.sym("lam_f")
        # Exact derivatives from the compiled one-point functions, assembled sparsely.
        opts = {
            "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
            "ipopt.tol": IPOPT_TOL, "ipopt.mu_init": 1e-4, "ipopt.max_iter": 200,
            "ipopt.warm_start_init_point": "yes", "ipopt.bound_relax_factor": 0.0,
            "ipopt.honor_original_bounds": "yes",
            "grad_f": ca.Function("vgt_red_grad_f", [x, pm], [ca.sum2(phi), grad.T]),
            "calc_lam_p": False, "calc_lam_x": False, "no_nlp_grad": True,
        }
        nlp = {"x": x, "p": pm, "f": fx}
        if kind == "constrained":
            nlp["g"] = ca.vec(f["vgt_red_g"].map(n)(x.T, pr))
            q, dq = f["vgt_red_jg"].map(n)(x.T, pr)
            rows = np.arange(3 * n)
            jac_sp = ca.Sparsity.triplet(3 * n, n, rows.tolist(), (rows // 3).tolist())
            opts["jac_g"] = ca.Function("vgt_red_jac_g", [x, pm],
                                        [ca.vec(q), ca.MX(jac_sp, ca.vec(dq))])
            lam_g = ca.MX.sym("lam_g", 3 * n)
            lam3 = ca.reshape(lam_g, 3, n)
        elif kind == "bounds":
            lam_g = ca.MX.sym("lam_g", 0)
            lam3 = ca.DM.zeros(3, n)
        else:
            raise ValueError(kind)
        h = f["vgt_red_h"].map(n)(x.T, pr, lam_f, lam3)
        opts["hess_lag"] = ca.Function("vgt_red_hess_l", [x, pm, lam_f, lam_g],
                                       [ca.MX(ca.Sparsity.diag(n), h.T)])
        s = ca.nlpsol(f"vgt_red_{kind}{n}", "ipopt", nlp, opts)
        self._solvers[key] = s
        while len(self._solvers) > _SOLVER_CACHE:
            self._solvers.popitem(last=False)
        return s

    def grid(self, step: float) -> FloatArray:
        lo, hi = self.theta_range
        m = max(2, math.ceil((hi - lo) / step) + 1)
        return np.linspace(lo, hi, m)


_RESOLVERS: weakref.WeakKeyDictionary[Model, _Resolver] = weakref.WeakKeyDictionary()
_RESOLVERS_LOCK = threading.Lock()


def _resolver(model: Model) -> _Resolver:
    """The per-model resolver (functions compiled on first use, then cached beside the model)."""
    with _RESOLVERS_LOCK:
        r = _RESOLVERS.get(model)
        if r is None:
            r = _Resolver(model)
            _RESOLVERS[model] = r
        return r


# --- the steps ---------------------------------------------------------------------------


def _check_inputs(t, p, v, a) -> tuple[FloatArray, ...]:
    try:
        t = np.ascontiguousarray(t, dtype=float)
        arrs = [np.ascontiguousarray(x, dtype=float) for x in (p, v, a)]
    except (TypeError, ValueError) as exc:
        raise InvalidInputError("t, p, v, a must be numeric arrays") from exc
    if t.ndim != 1 or t.shape[0] < 1:
        raise InvalidInputError(f"t must have shape (N,), N >= 1; got {t.shape}")
    n = t.shape[0]
    for name, x in zip("pva", arrs):
        if x.shape != (n, 2):
            raise InvalidInputError(f"{name} has shape {x.shape}; expected (N, 2) = ({n}, 2), "
                                    "in SI units")
    for name, x in zip("tpva", (t, *arrs)):
        if not np.isfinite(x).all():
            raise InvalidInputError(f"{name} holds NaN or inf")
    return (t, *arrs)


@dataclass
class _Grid:
    """Grid search result per point: the start and the feasible run around it.

    ``inner_lo``/``inner_hi``: the first and last feasible theta of the run; ``outer_lo``/
    ``outer_hi``: the infeasible theta next to them (NaN if the run reaches the grid's end).
    """

    theta0: FloatArray
    cost0: FloatArray
    outer_lo: FloatArray
    inner_lo: FloatArray
    inner_hi: FloatArray
    outer_hi: FloatArray
    extra: list[tuple[int, float, float, float]]  # (k, theta0, lbx, ubx): other local minima
    n_fine: int  # points that needed the fine grid
    step: float  # grid step [rad]

    @property
    def lbx(self) -> FloatArray:
        """Bounds that keep IPOPT in the run (the bracketing infeasible grid thetas)."""
        return np.where(np.isnan(self.outer_lo), self.inner_lo - self.step, self.outer_lo)

    @property
    def ubx(self) -> FloatArray:
        return np.where(np.isnan(self.outer_hi), self.inner_hi + self.step, self.outer_hi)


def _grid_eval(res: _Resolver, p: FloatArray, th: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cost (inf where infeasible) and signed distance into the feasible set on (N, G) poses;
    ``th`` is (G,) or (N, G)."""
    n, g = p.shape[0], th.shape[-1]
    pose = np.empty((n, g, 3))
    pose[:, :, :2] = p[:, None, :]
    pose[:, :, 2] = th
    out = res.batch["vgt_red_grid"](pose.reshape(-1, 3))[0].reshape(n, g, 2)
    return out[..., 0], out[..., 1]


def _runs(cost: FloatArray, th: FloatArray, k0: NDArray) -> tuple[FloatArray, ...]:
    """(outer_lo, inner_lo, inner_hi, outer_hi) of the feasible run containing column k0."""
    n, g = cost.shape
    idx = np.arange(g)
    bad = ~np.isfinite(cost)
    left = np.where(bad & (idx < k0[:, None]), idx, -1).max(axis=1)
    right = np.where(bad & (idx > k0[:, None]), idx, g).min(axis=1)
    outer_lo = np.where(left >= 0, th[np.clip(left, 0, g - 1)], np.nan)
    outer_hi = np.where(right < g, th[np.clip(right, 0, g - 1)], np.nan)
    return outer_lo, th[left + 1], th[right - 1], outer_hi


def _local_minima(cost: FloatArray) -> NDArray[np.bool_]:
    """Grid local minima of each row among the feasible (finite) entries."""
    pad = np.full((cost.shape[0], 1), np.inf)
    c = np.hstack([pad, cost, pad])
    mid = c[:, 1:-1]
    return np.isfinite(mid) & (mid < c[:, :-2]) & (mid <= c[:, 2:])


def _grid_search(res: _Resolver, p: FloatArray, step: float) -> _Grid:
    """Eq. 19 on a theta grid over the orientation range of the stroke box, per point."""
    th = res.grid(step)
    h = th[1] - th[0]
    cost, feas = _grid_eval(res, p, th)
    k0 = np.argmin(cost, axis=1)
    n = len(p)
    cost0 = cost[np.arange(n), k0]
    theta0 = th[k0].copy()
    ends = [e.copy() for e in _runs(cost, th, k0)]
    extra: list[tuple[int, float, float, float]] = []
    loc = _local_minima(cost)
    for k in np.flatnonzero(loc.sum(axis=1) > 1):
        for j in np.flatnonzero(loc[k]):
            if j != k0[k]:
                olo, ilo, ihi, ohi = (e[0] for e in _runs(cost[k : k + 1], th, np.array([j])))
                extra.append((int(k), float(th[j]), float(ilo - h if np.isnan(olo) else olo),
                              float(ihi + h if np.isnan(ohi) else ohi)))
    none = np.flatnonzero(~np.isfinite(cost0))
    for k in none:
        # A feasible run narrower than the grid step, or none: a 100x finer grid there.
        j = int(np.argmax(feas[k]))
        fine = np.linspace(th[j] - h, th[j] + h, 201)
        c, f = _grid_eval(res, p[k : k + 1], fine)
        jf = int(np.argmin(c[0]))
        if np.isfinite(c[0, jf]):
            theta0[k], cost0[k] = fine[jf], c[0, jf]
            for e, v in zip(ends, _runs(c, fine, np.array([jf]))):
                e[k] = v[0]
        else:  # left to IPOPT (a one-point solve), from the least infeasible theta
            theta0[k] = fine[int(np.argmax(f[0]))]
            ends[0][k], ends[1][k], ends[2][k], ends[3][k] = fine[0], np.nan, np.nan, fine[-1]
    return _Grid(theta0, cost0, *ends, extra, len(none), float(h))


def _stroke_root(res: _Resolver, p: FloatArray, out: FloatArray, inn: FloatArray,
                 bisections: int = 4, newton: int = 6, passes: int = 3
                 ) -> tuple[FloatArray, NDArray]:
    """Where each point's feasible set ends between ``inn`` (feasible) and ``out``: the theta
    with ``s_i(theta, p) = limit`` for the first stroke i that leaves its limits there.

    Bisection on feasibility narrows the bracket; then a safeguarded Newton iteration solves
    ``s_i = limit`` to round-off for the stroke most outside at the infeasible end; if another
    stroke is outside at that root, it crosses first and the root is sought for it instead
    (up to ``passes`` times). Returns (theta, ok); not ok where the set ends otherwise (the
    assembly mode) or the iteration did not converge.
    """
    par = res.model.params
    jg = res.batch["vgt_red_jg"]
    a, b = out.copy(), inn.copy()  # a infeasible, b feasible
    for _ in range(bisections):
        mid = 0.5 * (a + b)
        good = _grid_eval(res, p, mid[:, None])[1][:, 0] >= 0
        b = np.where(good, mid, b)
        a = np.where(good, a, mid)
    x = a.copy()
    ok = np.zeros(len(p), dtype=bool)
    k = np.arange(len(p))  # rows still to do
    for _ in range(passes):
        q = jg(x[k, None].copy(), p[k])[0]
        viol = np.concatenate([par.s_min - q, q - par.s_max], axis=1)  # (m, 6)
        j = np.argmax(viol, axis=1)
        rows = np.arange(len(k))
        outside = viol[rows, j] > LIMIT_TOL
        ok[k[~outside]] = True
        a[k[outside]] = x[k[outside]]  # a stroke is outside at x: x is infeasible
        k, j = k[outside], j[outside]
        if not len(k):
            break
        rows = np.arange(len(k))
        i, upper = j % 3, j >= 3
        limit = np.where(upper, par.s_max[i], par.s_min[i])
        sign = np.where(upper, -1.0, 1.0)  # sign * (s_i - limit) >= 0 inside
        lo_b, hi_b = a[k], b[k]
        xk = 0.5 * (lo_b + hi_b)
        pk = p[k]
        for _ in range(newton):
            q, dq = jg(xk[:, None].copy(), pk)
            r = q[rows, i] - limit
            inside = sign * r >= 0
            hi_b = np.where(inside, xk, hi_b)
            lo_b = np.where(inside, lo_b, xk)
            with np.errstate(divide="ignore", invalid="ignore"):
                xn = xk - r / dq[rows, i]
            lo, hi = np.minimum(lo_b, hi_b), np.maximum(lo_b, hi_b)
            xk = np.where((xn >= lo) & (xn <= hi), xn, 0.5 * (lo_b + hi_b))
        q = jg(xk[:, None].copy(), pk)[0]
        converged = np.abs(q[rows, i] - limit) <= LIMIT_TOL
        x[k] = xk
        k = k[converged]  # verified on the next pass; the rest stay not ok
    done = np.flatnonzero(ok)
    mode = res.batch["vgt_red_eval"](x[done, None].copy(), p[done])[1]
    ok[done] = (mode > 0).all(axis=1)
    return x, ok


def _feasible_interval(res: _Resolver, p: FloatArray, grid: _Grid):
    """Exact ends [lo, hi] of each point's feasible run (``s_i(theta, p) = limit``), and ok."""
    n = len(p)
    known = ~(np.isnan(grid.outer_lo) | np.isnan(grid.outer_hi) | np.isnan(grid.inner_lo))
    k = np.flatnonzero(known)
    lo, hi = np.full(n, np.nan), np.full(n, np.nan)
    ok = np.zeros(n, dtype=bool)
    if len(k):
        x, good = _stroke_root(res, np.concatenate([p[k], p[k]]),
                               np.concatenate([grid.outer_lo[k], grid.outer_hi[k]]),
                               np.concatenate([grid.inner_lo[k], grid.inner_hi[k]]))
        m = len(k)
        lo[k], hi[k] = x[:m], x[m:]
        ok[k] = good[:m] & good[m:] & (lo[k] <= grid.theta0[k]) & (grid.theta0[k] <= hi[k])
    return lo, hi, ok


def _solve_one(res: _Resolver, pk: FloatArray, x0: float, lbx: float, ubx: float,
               lam_x0: float = 0.0, lam_g0: FloatArray | None = None):
    """One-point IPOPT solve with the stroke constraints: (theta, lam_g (3,), lam_x, status,
    iterations, success)."""
    s = res.solver(1, "constrained")
    par = res.model.params
    sol = s(x0=x0, p=pk, lbx=lbx, ubx=ubx, lbg=par.s_min, ubg=par.s_max,
            lam_x0=lam_x0, lam_g0=np.zeros(3) if lam_g0 is None else lam_g0)
    st = s.stats()
    return (float(sol["x"]), np.asarray(sol["lam_g"]).ravel(), float(sol["lam_x"]),
            st["return_status"], int(st["iter_count"]), bool(st["success"]))


def _solve_blocks(res: _Resolver, kind: str, x0: FloatArray, p: FloatArray, lbx: FloatArray,
                  ubx: FloatArray) -> tuple[FloatArray, dict[str, int], int]:
    """Solve the separable NLP in blocks of at most ``MAX_BLOCK`` points (equal sizes, the last
    padded with copies of its last point): IPOPT's time grows faster than linearly beyond a few
    thousand variables, while each block costs the same per point. Returns (theta, statuses
    with their counts, total iterations)."""
    par = res.model.params
    n = len(x0)
    nb = -(-n // MAX_BLOCK)
    size = -(-n // nb)
    theta = np.empty(n)
    statuses: dict[str, int] = {}
    iters = 0
    s = res.solver(size, kind)
    for start in range(0, n, size):
        idx = np.minimum(np.arange(start, start + size), n - 1)  # padding repeats the last
        kw = {}
        if kind == "constrained":
            kw = {"lbg": np.tile(par.s_min, size), "ubg": np.tile(par.s_max, size)}
        sol = s(x0=x0[idx], p=p[idx].ravel(), lbx=lbx[idx], ubx=ubx[idx], **kw)
        st = s.stats()
        stop = min(start + size, n)
        theta[start:stop] = np.asarray(sol["x"]).ravel()[: stop - start]
        statuses[st["return_status"]] = statuses.get(st["return_status"], 0) + 1
        iters += int(st["iter_count"])
    return theta, statuses, iters


def _where(t: FloatArray, p: FloatArray, k: int) -> str:
    return (f"task point {k} at t = {t[k]:.6g} s, (x, y) = ({p[k, 0] * 1e3:.6g}, "
            f"{p[k, 1] * 1e3:.6g}) mm")


def _raise_infeasible(res: _Resolver, t, p, k: int, n_bad: int, theta: float, status: str):
    q = res.model.symbolic("vgt_ik")(np.r_[p[k], theta]).full().ravel()
    par = res.model.params
    over = np.maximum(par.s_min - q, q - par.s_max)
    i = int(np.argmax(over))
    more = f" ({n_bad} infeasible points in all)" if n_bad > 1 else ""
    raise InfeasibleTaskError(
        f"{_where(t, p, k)} is outside the workspace: no orientation theta puts every stroke "
        f"inside [s_min, s_max] in MODEL.md's assembly mode (grid, finer grid, then IPOPT "
        f"returned {status}); the least infeasible theta = {math.degrees(theta):.4g} deg "
        f"needs s{i + 1} = {q[i]:.6g} m, {over[i] * 1e3:.3g} mm outside "
        f"[{par.s_min[i]}, {par.s_max[i]}] m{more}"
    )


def _cost_at(res: _Resolver, p: FloatArray, theta: FloatArray) -> FloatArray:
    return joint_limit_cost(res.model, res.batch["vgt_red_eval"](theta[:, None].copy(), p)[0])


def _polish(res: _Resolver, p: FloatArray, theta: FloatArray):
    """Newton on each point's optimality condition from IPOPT's theta, and the KKT check.

    Returns (theta, active, ok): ``active`` codes as in :class:`Resolution`; ``ok`` False
    where neither the free nor the one-stroke-at-a-limit conditions hold after polishing.
    """
    par = res.model.params
    n = len(theta)
    ev = res.batch["vgt_red_eval"]
    nt = res.batch["vgt_red_newton"]
    th_col = theta[:, None].copy()
    q0 = ev(th_col, p)[0]
    # 1) no stroke at a limit: g = dPhi/dtheta = 0 and dg/dtheta > 0.
    w_free = np.zeros((n, 4))
    w_free[:, 0] = 1.0
    th_u, _ = nt(th_col, p, w_free, np.zeros((n, 1)))
    q, mode, _, g, g_th, _ = ev(th_u, p)
    free = (((q >= par.s_min) & (q <= par.s_max)).all(axis=1) & (mode > 0).all(axis=1)
            & (np.abs(g[:, 0]) <= KKT_TOL) & (g_th[:, 0] > 0)
            & (np.abs(th_u[:, 0] - theta) <= POLISH_MAX_STEP))
    active = np.zeros(n, dtype=np.int8)
    th_out = np.where(free, th_u[:, 0], theta)
    ok = free.copy()
    # 2) the stroke nearest to a limit at IPOPT's solution is at that limit: s_i = limit.
    rest = np.flatnonzero(~free)
    if len(rest):
        ar = np.arange(len(rest))
        qr = q0[rest]
        d_lo, d_hi = qr - par.s_min, par.s_max - qr
        i = np.argmin(np.minimum(d_lo, d_hi), axis=1)
        upper = d_hi[ar, i] < d_lo[ar, i]
        target = np.where(upper, par.s_max[i], par.s_min[i])
        w = np.zeros((len(rest), 4))
        w[ar, i + 1] = 1.0
        th_a, resid = nt(theta[rest][:, None].copy(), p[rest], w, target[:, None].copy())
        qa, ma, _, ga, _, dqa = ev(th_a, p[rest])
        others = np.ones_like(qa, dtype=bool)
        others[ar, i] = False
        inside = (((qa >= par.s_min) & (qa <= par.s_max)) | ~others).all(axis=1)
        # Sign of the multiplier: moving to the feasible side must not decrease Phi.
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = ga[:, 0] / dqa[ar, i]
        sign_ok = np.where(upper, ratio <= 1e-9, ratio >= -1e-9)
        good = (inside & sign_ok & (ma > 0).all(axis=1) & (np.abs(resid[:, 0]) <= LIMIT_TOL)
                & (np.abs(th_a[:, 0] - theta[rest]) <= POLISH_MAX_STEP))
        th_out[rest] = np.where(good, th_a[:, 0], theta[rest])
        active[rest] = np.where(good, np.where(upper, i + 1, -(i + 1)), 0)
        ok[rest] = good
    return th_out, active, ok


def _rates(res: _Resolver, theta, active, p, v, a):
    """q, qd, qdd, theta_d, theta_dd by implicit differentiation (module docstring)."""
    n = len(theta)
    w = np.zeros((n, 4))
    w[np.arange(n), np.abs(active.astype(int))] = 1.0  # 0: g = 0; i+1: s_i = limit
    q, qd, qdd, thd, thdd = res.batch["vgt_red_rates"](theta[:, None].copy(), p, v, a, w)
    par = res.model.params
    at = np.flatnonzero(active)
    if len(at):  # the limit itself (the polish put s_i there to LIMIT_TOL: round-off)
        i = np.abs(active[at]).astype(int) - 1
        q[at, i] = np.where(active[at] > 0, par.s_max[i], par.s_min[i])
    return q, qd, qdd, thd[:, 0], thdd[:, 0]


def resolve(model: Model, t: ArrayLike, p: ArrayLike, v: ArrayLike, a: ArrayLike, *,
            method: Method = "nlp", grid_step: float = GRID_STEP) -> Resolution:
    """Resolve the redundancy of a planar task by minimizing Eq. 19 (paper section 2.3.1).

    Args:
        model: the loaded model.
        t: times (N,) [s] (to name points in errors and to detect jumps of theta).
        p, v, a: task position, velocity and acceleration of the tool point (N, 2)
            [m, m/s, m/s^2].
        method: ``"nlp"`` (default, fastest): one NLP in the N orientations, each bounded by
            the exact ends of its feasible interval (where a stroke reaches its limit);
            ``"nlp-constrained"``: one NLP with the 3 N stroke constraints
            ``s_min <= q(theta_k, p_k) <= s_max`` instead; ``"pointwise"``: one compiled
            one-point IPOPT solver (with the stroke constraints) called point by point, warm
            started from the previous point. All give the same solution.
        grid_step: step of the global theta grid [rad].

    Returns:
        A :class:`Resolution` with ``q``, ``qd``, ``qdd`` (N, 3) and the rest.

    Raises:
        InvalidInputError: bad shapes, NaN/inf, or a bad option.
        InfeasibleTaskError: a point that no orientation reaches with every stroke inside its
            limits (the message names the time and the point).
        SolverError: IPOPT did not solve a point (the message says what it returned).
    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise InvalidInputError(f"method must be one of {METHODS}, not {method!r}")
    if not (math.isfinite(grid_step) and 0 < grid_step <= math.radians(10)):
        raise InvalidInputError(f"grid_step = {grid_step} rad must be in (0, 10 deg]")
    t, p, v, a = _check_inputs(t, p, v, a)
    res = _resolver(model)
    with res.lock:
        return _resolve_locked(res, t, p, v, a, method, grid_step, t0)


def _resolve_locked(res: _Resolver, t, p, v, a, method: str, grid_step: float,
                    t0: float) -> Resolution:
    n = len(t)
    timings = {"setup": time.perf_counter() - t0}
    tic = time.perf_counter()
    grid = _grid_search(res, p, grid_step)
    stats: dict = {"backend": res.backend, "grid_points": len(res.grid(grid_step)),
                   "fine_grid_points": grid.n_fine,
                   "multi_start_points": len({e[0] for e in grid.extra})}

    # Points with no feasible grid orientation: a one-point IPOPT solve decides.
    infeasible = []
    for k in np.flatnonzero(~np.isfinite(grid.cost0)):
        th, _, _, status, _, success = _solve_one(res, p[k], grid.theta0[k], grid.lbx[k],
                                                  grid.ubx[k])
        pose = np.r_[p[k], th]
        q = res.model.symbolic("vgt_ik")(pose).full().ravel()
        mode = res.model.symbolic("vgt_ik_mode")(pose).full().ravel()
        if success and res.model.in_strokes(q, 0.0) and (mode > 0).all():
            grid.theta0[k], grid.cost0[k] = th, joint_limit_cost(res.model, q)
        else:
            infeasible.append((k, status))
    if infeasible:
        k, status = infeasible[0]
        _raise_infeasible(res, t, p, k, len(infeasible), grid.theta0[k], status)
    timings["grid"] = time.perf_counter() - tic

    tic = time.perf_counter()
    alone = np.zeros(n, dtype=bool)  # points solved alone after the NLP
    if method == "nlp":
        lo, hi, ok = _feasible_interval(res, p, grid)
        alone = ~ok
        stats["interval_fallback_points"] = int(alone.sum())
        lbx = np.where(ok, lo, grid.theta0)  # lbx == ubx: IPOPT treats it as a parameter
        ubx = np.where(ok, hi, grid.theta0)
        timings["interval"] = time.perf_counter() - tic
    if method in ("nlp", "nlp-constrained"):
        if method == "nlp":
            theta, statuses, iters = _solve_blocks(res, "bounds", grid.theta0, p, lbx, ubx)
        else:
            theta, statuses, iters = _solve_blocks(res, "constrained", grid.theta0, p,
                                                   grid.lbx, grid.ubx)
        worst = [st for st in statuses if st != "Solve_Succeeded"]
        stats.update(ipopt_status=worst[0] if worst else "Solve_Succeeded",
                     ipopt_iterations=iters, nlp_blocks=sum(statuses.values()))
    else:
        theta = np.empty(n)
        iters, statuses = 0, {}
        prev, lam_x, lam_g = None, 0.0, None
        lbx_all, ubx_all = grid.lbx, grid.ubx
        for k in range(n):
            lo_k, hi_k = lbx_all[k], ubx_all[k]
            warm = prev is not None and lo_k < prev < hi_k
            th, lam_g, lam_x, status, it, _ = _solve_one(
                res, p[k], prev if warm else grid.theta0[k], lo_k, hi_k,
                lam_x if warm else 0.0, lam_g if warm else None)
            theta[k] = prev = th
            iters += it
            statuses[status] = statuses.get(status, 0) + 1
        stats.update(ipopt_status=max(statuses, key=statuses.get), ipopt_iterations=iters)
    stats["ipopt_statuses"] = statuses
    timings["ipopt"] = time.perf_counter() - tic

    tic = time.perf_counter()
    theta, active, ok = _polish(res, p, theta)
    cost = _cost_at(res, p, theta)
    ok &= (cost <= grid.cost0 + COST_TOL) & ~alone  # the global basin of the grid search
    # Other grid local minima (several basins): each solved alone, the best kept.
    for k, th0, lo_k, hi_k in grid.extra:
        th = _solve_one(res, p[k], th0, lo_k, hi_k)[0]
        th_p, act_p, ok_p = _polish(res, p[k : k + 1], np.array([th]))
        c = _cost_at(res, p[k : k + 1], th_p)[0]
        if ok_p[0] and (c < cost[k] or not ok[k]):
            theta[k], active[k], cost[k], ok[k] = th_p[0], act_p[0], c, True
    # Points that are not verified yet: solved alone from the grid start.
    retried = np.flatnonzero(~ok)
    for k in retried:
        th, _, _, status, _, _ = _solve_one(res, p[k], grid.theta0[k], grid.lbx[k], grid.ubx[k])
        th_p, act_p, ok_p = _polish(res, p[k : k + 1], np.array([th]))
        c = _cost_at(res, p[k : k + 1], th_p)[0]
        if not (ok_p[0] and c <= grid.cost0[k] + COST_TOL):
            raise SolverError(
                f"IPOPT did not solve {_where(t, p, k)}: the trajectory solve returned "
                f"{stats['ipopt_status']}, the one-point solve {status} (theta = "
                f"{math.degrees(th):.6g} deg, cost {c:.6g}, best grid cost "
                f"{grid.cost0[k]:.6g}); the KKT conditions of Eq. 19 do not hold there"
            )
        theta[k], active[k], cost[k] = th_p[0], act_p[0], c
    stats["retried_points"] = int(len(retried))
    timings["polish"] = time.perf_counter() - tic

    tic = time.perf_counter()
    q, qd, qdd, thd, thdd = _rates(res, theta, active, p, v, a)
    cost = joint_limit_cost(res.model, q)
    margin = _stroke_margin(res.model, q)
    if (margin < 0).any():  # excluded by the checks above; never clipped
        k = int(np.argmin(margin))
        raise SolverError(f"{_where(t, p, k)}: a stroke is {-margin[k]:.3g} m past its limit")
    jumps = np.zeros(0, dtype=np.int64)
    if n > 1:
        dth = np.abs(np.diff(theta))
        expect = np.maximum(np.abs(thd[:-1]), np.abs(thd[1:])) * np.diff(t)
        jumps = np.flatnonzero(dth > 10 * expect + 1e-6).astype(np.int64)
    timings["rates"] = time.perf_counter() - tic
    wall = time.perf_counter() - t0
    timings["total"] = wall
    stats["timings"] = timings
    return Resolution(
        t=_ro(t.copy()), p=_ro(p.copy()), v=_ro(v.copy()), a=_ro(a.copy()),
        theta=_ro(theta), theta_d=_ro(thd), theta_dd=_ro(thdd),
        q=_ro(q), qd=_ro(qd), qdd=_ro(qdd), cost=_ro(cost), margin=_ro(margin),
        active=_ro(active), jumps=_ro(jumps), method=method, stats=stats, wall_s=wall,
    )


def resolve_trajectory(model: Model, traj, **kwargs) -> Resolution:
    """:func:`resolve` of a :class:`~vgt_sym.trajectories.TaskTrajectory`."""
    return resolve(model, traj.t, traj.p, traj.v, traj.a, **kwargs)


# --- output and CLI ------------------------------------------------------------------------

COLUMNS = ("t", "x", "y", "theta", "s1", "s2", "s3", "sd1", "sd2", "sd3", "sdd1", "sdd2", "sdd3")
UNITS = ("s", "m", "m", "rad", "m", "m", "m", "m/s", "m/s", "m/s", "m/s^2", "m/s^2", "m/s^2")


def save(resolution: Resolution, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write the joint trajectory as CSV (``.csv``) or NPZ (``.npz``), SI units.

    An existing file is replaced only with ``overwrite=True`` (else OutputExistsError).

    Columns (CSV) or arrays (NPZ): ``t, x, y, theta, s1..s3, sd1..sd3, sdd1..sdd3`` in
    s, m, m, rad, m, m/s, m/s^2. The CSV has one header line of names and a comment line of
    units before it (``# units: ...``); the NPZ also holds ``active`` and ``cost``.
    """
    path = Path(path)
    r = resolution
    table = np.column_stack([r.t, r.p, r.theta, r.q, r.qd, r.qdd])
    suffix = path.suffix.lower()
    if suffix in (".csv", ".npz") and path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists: pass --force (overwrite=True) to replace it")
    if suffix == ".csv":
        with path.open("w") as fh:
            fh.write("# units: " + ",".join(UNITS) + "\n" + ",".join(COLUMNS) + "\n")
            np.savetxt(fh, table, delimiter=",", fmt="%.17g")
    elif suffix == ".npz":
        np.savez(path, **{c: table[:, j] for j, c in enumerate(COLUMNS)},
                 active=r.active, cost=r.cost)
    else:
        raise InvalidInputError(f"{path}: the file name must end in .csv or .npz")
    return path
