"""Verification of a resolved point: the KKT conditions of Eq. 19 and the stroke limits.

A point is accepted only if, after the Newton polish, either

* no stroke is at a limit: every stroke inside ``[s_min, s_max]`` exactly, conventions.md's assembly
  mode, stationarity ``|dPhi/dtheta| <= KKT_TOL`` and ``d2Phi/dtheta2 > 0`` (a minimum); or
* one stroke is at a limit: ``|s_i - limit| <= LIMIT_TOL``, the others inside, the mode, and
  the sign of the multiplier (moving to the feasible side does not decrease Phi);

and in both cases the polish moved theta by at most ``POLISH_MAX_STEP``. Nothing is clipped: a
stroke outside its limits in the final trajectory is a :class:`~vgt_sym.errors.SolverError`, a
point that no orientation reaches an :class:`~vgt_sym.errors.InfeasibleTaskError`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..errors import InfeasibleTaskError, SolverError
from ..model import Model, Params
from .formulation import FloatArray, stroke_margin

POLISH_MAX_STEP = 1e-6  #: rad: a polish that moves theta more than this is not a polish
KKT_TOL = 1e-12  #: |dPhi/dtheta| [1/rad] accepted as stationary after polishing
LIMIT_TOL = 1e-13  #: m: |s_i - limit| accepted as "at the limit" after polishing
COST_TOL = 1e-12  #: the refined cost may exceed the best grid cost by at most this
SIGN_TOL = 1e-9  #: the multiplier's sign test allows this much of the wrong sign


def free_optimum(par: Params, q: FloatArray, mode: FloatArray, g: FloatArray,
                 g_theta: FloatArray, step: FloatArray) -> NDArray[np.bool_]:
    """Where a point with no stroke at a limit is a verified minimum of Eq. 19 (see module);
    ``g``, ``g_theta``: dPhi/dtheta and d2Phi/dtheta2 (N,); ``step``: the polish's move (N,)."""
    return (((q >= par.s_min) & (q <= par.s_max)).all(axis=1) & (mode > 0).all(axis=1)
            & (np.abs(g) <= KKT_TOL) & (g_theta > 0) & (np.abs(step) <= POLISH_MAX_STEP))


def limit_optimum(par: Params, q: FloatArray, mode: FloatArray, g: FloatArray,
                  dq_i: FloatArray, i: NDArray, upper: NDArray[np.bool_], residual: FloatArray,
                  step: FloatArray) -> NDArray[np.bool_]:
    """Where a point with stroke ``i`` at its upper (``upper``) or lower limit is a verified
    minimum (see module); ``dq_i``: ds_i/dtheta (N,); ``residual``: s_i - limit (N,) [m]."""
    others = np.ones_like(q, dtype=bool)
    others[np.arange(len(q)), i] = False
    inside = (((q >= par.s_min) & (q <= par.s_max)) | ~others).all(axis=1)
    # Sign of the multiplier: moving to the feasible side must not decrease Phi.
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = g / dq_i
    sign_ok = np.where(upper, ratio <= SIGN_TOL, ratio >= -SIGN_TOL)
    return (inside & sign_ok & (mode > 0).all(axis=1) & (np.abs(residual) <= LIMIT_TOL)
            & (np.abs(step) <= POLISH_MAX_STEP))


def where(t: FloatArray, p: FloatArray, k: int) -> str:
    """Names task point k for an error message (time and point in mm)."""
    return (f"task point {k} at t = {t[k]:.6g} s, (x, y) = ({p[k, 0] * 1e3:.6g}, "
            f"{p[k, 1] * 1e3:.6g}) mm")


def check_strokes(model: Model, t: FloatArray, p: FloatArray, q: FloatArray) -> FloatArray:
    """The stroke margins (N,) [m] of the final trajectory; a stroke past its limit (excluded by
    the checks before, never clipped) is a :class:`SolverError` naming the point."""
    margin = stroke_margin(model, q)
    if (margin < 0).any():
        k = int(np.argmin(margin))
        raise SolverError(f"{where(t, p, k)}: a stroke is {-margin[k]:.3g} m past its limit")
    return margin


def infeasible_error(model: Model, t: FloatArray, p: FloatArray, k: int, n_bad: int,
                     theta: float, status: str) -> InfeasibleTaskError:
    """The error for point k, which no orientation reaches (the least infeasible ``theta``)."""
    q = model.symbolic("vgt_ik")(np.r_[p[k], theta]).full().ravel()
    par = model.params
    over = np.maximum(par.s_min - q, q - par.s_max)
    i = int(np.argmax(over))
    more = f" ({n_bad} infeasible points in all)" if n_bad > 1 else ""
    return InfeasibleTaskError(
        f"{where(t, p, k)} is outside the workspace: no orientation theta puts every stroke "
        f"inside [s_min, s_max] in conventions.md's assembly mode (grid, finer grid, then IPOPT "
        f"returned {status}); the least infeasible theta = {math.degrees(theta):.4g} deg "
        f"needs s{i + 1} = {q[i]:.6g} m, {over[i] * 1e3:.3g} mm outside "
        f"[{par.s_min[i]}, {par.s_max[i]}] m{more}"
    )
