"""What the redundancy resolution optimises (paper section 2.3.1, Eq. 19), and its result.

The cost is **Eq. 19**, the joint-limit-avoidance cost::

    Phi(q) = (1/n) sum_i ((q_i - q_i*) / (q_iM - q_im))^2,   q* = (q_iM + q_im) / 2 (mid-stroke)

It is generated once, in ``codegen/redundancy_functions.py`` (``vgt_joint_limit_cost``, and
inside every ``vgt_red_*`` function); :func:`joint_limit_cost` evaluates the generated function.
The decision variable of point k is the plate orientation ``theta_k``: the inverse kinematics
maps ``(x_k, y_k, theta_k)`` to ``q_k``, so the task holds by construction and the constraints
left are the strokes ``s_min <= q(theta_k, p_k) <= s_max`` and the assembly mode, either
as bounds on theta (the exact ends of each point's feasible interval) or as 3 constraints per
point (:func:`nlp_solver`). :func:`theta_range` bounds every orientation of the stroke box.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..data import Data
from ..model import Model
from ..validate import as_rows

FloatArray = NDArray[np.float64]

IPOPT_TOL = 1e-10  #: IPOPT's ``tol`` (the result is then Newton-polished to round-off)
COST_FUNCTION = "vgt_joint_limit_cost"  #: the generated Eq. 19
NLP_FUNCTIONS = ("vgt_red_f", "vgt_red_g", "vgt_red_gf", "vgt_red_jg", "vgt_red_h")


def joint_limit_cost(model: Model, q: ArrayLike, *,
                     data: Data | None = None) -> FloatArray | float:
    """Joint-limit-avoidance cost Phi(q) of Eq. 19 for strokes q, (3,) or (N, 3) [m].

    Evaluates the generated ``vgt_joint_limit_cost`` (one row, or its C map over a batch) in
    ``data`` (default: the model's default data of this thread); a NaN row gives a NaN cost
    (masked IK results can be passed as they are).
    """
    a = np.asarray(q)
    lead = a.shape[:-1]
    flat = a.reshape(-1, 3) if a.ndim > 2 and a.shape[-1] == 3 else q  # (..., 3) as rows
    rows, single = as_rows(flat, 3, "q", finite=False)
    out = model._eval(COST_FUNCTION, rows, single=single, data=data)[0][:, 0]
    return float(out[0]) if single else out.reshape(lead)


def stroke_margin(model: Model, q: FloatArray) -> FloatArray:
    """Signed distance of each row of q to the nearest stroke limit [m] (< 0: outside)."""
    p = model.params
    return np.minimum(q - p.s_min, p.s_max - q).min(axis=-1)


def theta_range(model: Model, n: int = 17, *, data: Data | None = None) -> tuple[float, float]:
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
    theta = model.fk(q, data=data)[:, 2]
    lip = np.linalg.norm(model.jacobian(q, data=data)[:, 2, :], axis=1).max()
    pad = min(2.0 * lip * 0.5 * np.linalg.norm((par.s_max - par.s_min) / (n - 1)),
              math.radians(15.0))
    return float(max(theta.min() - pad, -math.pi)), float(min(theta.max() + pad, math.pi))


def nlp_solver(functions: Mapping[str, ca.Function], n: int, kind: str) -> ca.Function:
    """IPOPT (CasADi ``nlpsol``) for the separable NLP of n points (built in tens of ms).

    Variables theta (n) in [lbx, ubx], parameters p (2 n), cost sum_k Phi(q(theta_k, p_k)).
    ``kind="bounds"``: no other constraint (the bounds are the exact ends of each point's
    feasible interval); ``kind="constrained"``: also the stroke constraints
    ``s_min <= q(theta_k, p_k) <= s_max`` (3 n). The exact derivatives come from the generated
    one-point functions in ``functions`` (:data:`NLP_FUNCTIONS`), mapped over the points and
    assembled sparsely: nothing is generated or compiled here.
    """
    f = functions
    x = ca.MX.sym("theta", n)
    pm = ca.MX.sym("p", 2 * n)
    pr = ca.reshape(pm, 2, n)
    fx = ca.sum2(f["vgt_red_f"].map(n)(x.T, pr))
    phi, grad = f["vgt_red_gf"].map(n)(x.T, pr)
    lam_f = ca.MX.sym("lam_f")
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
    return ca.nlpsol(f"vgt_red_{kind}{n}", "ipopt", nlp, opts)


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
            round-off, ``qd``/``qdd`` by implicit differentiation
            (:mod:`vgt_sym.redundancy.methods`).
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
