"""The State-Dependent Riccati Equation (SDRE) of the tracking error, from the generated model.

The plant is ``M(q) qdd + C(q, qd) = F + F_d`` (Eq. 18 with the conventions' disturbance). In
the model ``C(q, 0) = 0`` and C is a quadratic form in qd plus the viscous friction
``c qd``, so it factors exactly as a matrix times qd (:func:`exact_factors`):

    C(q, qd) = Cm(q, qd) qd,   Cm(q, qd) = (dC/dqd(q, qd) + dC/dqd(q, 0)) / 2,

the factorisation linear in qd (the bilinear form of C's velocity products, plus friction).
With the tracking error ``e = q_d - q`` (Eq. 21's sign) and the force

    F = M qdd_d + Cm qd_d + M w

(w an acceleration the controller commands), the error obeys exactly

    d/dt (e, ed) = A(x) (e, ed) + B w - (0, M^-1 F_d),
    A(x) = [[0, I], [0, -M^-1 Cm]],   B = [[0], [-I]],

the state-dependent coefficient form of the SDRE. ``w`` minimises the integral of
``q_pos |e|^2 + q_vel |ed|^2 + r |w|^2 + r_force |M w|^2`` frozen at x: R(x) = r I + r_force
M^T M (r weighs the commanded correction, as the LQR's r; r_force the feedback force M w in N),
``w = R^-1 B^T ... = Kp_w e + Kv_w ed`` from the CARE's P. In the plant's computed force law
(Eqs. 20-21, ``F = M (qdd_d + Kp e + Kv ed) + C``) this force is exactly the gains

    Kp = Kp_w,   Kv = Kv_w + M^-1 Cm(q, qd)

(:func:`force_law_gains`), so the SDRE runs through the same generated plant step as every
controller. Where A(x) is constant (Cm = 0: no friction, at rest) and M does not vary, the SDRE
is the LQR of :class:`vgt_sym.controllers.LQR`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .data import Data, data_for
from .model import Model
from .riccati import care
from .validate import frozen

_EYE = frozen(np.eye(3))
_ZERO = frozen(np.zeros((3, 3)))
_B = frozen(np.vstack([_ZERO, -_EYE]))
_DIAG3 = (0, 1, 2)  # the diagonal of the position block of Q
_DIAG6 = (3, 4, 5)  # of the velocity block


def exact_factors(model: Model, data: Data | None = None
                  ) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """``factors(q, qd) -> (M, Cm)``, (3, 3) each, from the generated ``vgt_mc`` of ``model``
    (baked or parametric) through ``data``'s buffer: M(q) and the exact factor Cm(q, qd) with
    ``Cm qd = C(q, qd)``.

    C is quadratic plus linear in qd (velocity products and viscous friction; C(q, 0) = 0), so
    polarisation gives Cm's columns exactly (up to rounding) from 12 evaluations of C:
    ``Cm e_j = (C(q, qd + e_j) - C(q, qd - e_j)) / 4 + (C(q, e_j) - C(q, -e_j)) / 4``
    (the first difference is 2 B(qd, e_j) + c e_j for the bilinear form B, the second c e_j).
    """
    buf = data_for(model, data).single("vgt_mc")
    q_in, qd_in = buf.inputs[:2]  # a parametric model's third input, p, is bound already
    mass, bias = buf.outputs
    rows = np.vstack([_EYE, -_EYE])  # +e_j, -e_j

    def factors(q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q_in[:] = q
        qd_in[:] = qd
        buf()
        m = np.array(mass)
        cs = np.empty((4, 3, 3))  # C(qd + e_j), C(qd - e_j), C(e_j), C(-e_j): column j
        for j in range(6):
            qd_in[:] = qd + rows[j]
            buf()
            cs[j // 3, :, j % 3] = bias
            qd_in[:] = rows[j]
            buf()
            cs[2 + j // 3, :, j % 3] = bias
        return m, ((cs[0] - cs[1]) + (cs[2] - cs[3])) / 4.0

    return factors


def weights_matrix(mass: np.ndarray, r: float, r_force: float) -> np.ndarray:
    """R = r I + r_force M^T M: the weight of the commanded acceleration w, r on w itself
    [s^4/m^2], r_force on the force M w it costs [1/N^2]."""
    if r_force == 0.0:
        return r * _EYE
    return r * _EYE + r_force * (mass.T @ mass)


def acceleration_gains(a22: np.ndarray, weight: np.ndarray, q_pos: float, q_vel: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Kp_w, Kv_w, P)`` of the SDRE frozen at one state: the CARE (:func:`~.riccati.care`)
    of ``A = [[0, I], [0, a22]]``, ``B = [[0], [-I]]``, ``Q = diag(q_pos I, q_vel I)``,
    ``R = weight``; ``w = R^-1 (P21 e + P22 ed)``."""
    a = np.zeros((6, 6))
    a[:3, 3:] = _EYE
    a[3:, 3:] = a22
    q = np.zeros((6, 6))
    q[_DIAG3, _DIAG3] = q_pos
    q[_DIAG6, _DIAG6] = q_vel
    p = care(a, _B, q, weight)
    k = np.linalg.solve(weight, p[3:, :])  # -R^-1 B^T P = R^-1 [P21, P22]
    return k[:, :3], k[:, 3:], p


def force_law_gains(kp_w: np.ndarray, kv_w: np.ndarray, mass: np.ndarray, c_mat: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The gains of Eqs. 20-21 whose force ``M (qdd_d + Kp e + Kv ed) + C`` equals the SDRE's
    ``M qdd_d + Cm qd_d + M (Kp_w e + Kv_w ed)``: ``Kp = Kp_w``, ``Kv = Kv_w + M^-1 Cm``
    (C = Cm qd, ed = qd_d - qd)."""
    return kp_w, kv_w + np.linalg.solve(mass, c_mat)


__all__ = ("acceleration_gains", "exact_factors", "force_law_gains", "weights_matrix")
