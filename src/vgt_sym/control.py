"""Computed force control, paper Eqs. 20-21, in NumPy (for users' own loops and checks).

``F = M(q) (qddot_d + Kp e + Kv edot) + C(q, qdot)`` with ``e = q_d - q``. The printed Eq. 23
writes ``M^-1`` in place of ``M``; Eqs. 20-21 are implemented (``vgt-sym check-derivation``
reports the discrepancy, and that Eq. 22 does not follow from Eqs. 20-21: the closed loop is
``edd + Kv ed + Kp e = -M^-1 F_d``).

The compiled closed loop (controller + plant + integrator in C) is :mod:`vgt_sym.closed_loop`.
"""

from __future__ import annotations

import numpy as np

from .model import Model


def computed_force(model: Model, q, qd, q_d, qd_d, qdd_d, kp, kv) -> np.ndarray:
    """Actuator forces of Eqs. 20-21 for one state (3,) or a batch (N, 3).

    ``kp``, ``kv``: full 3x3 gain matrices, one (3, 3) for all states or one per state
    (N, 3, 3).
    """
    mass, bias = model.mc(q, qd)
    e = np.asarray(q_d) - np.asarray(q)
    ed = np.asarray(qd_d) - np.asarray(qd)
    qdd_ref = np.asarray(qdd_d) + np.einsum("...ij,...j->...i", kp, e) + np.einsum(
        "...ij,...j->...i", kv, ed)
    return np.einsum("...ij,...j->...i", mass, qdd_ref) + bias


def error_dynamics_residual(model: Model, q, e, ed, edd, fd, kp, kv) -> np.ndarray:
    """``edd + Kv ed + Kp e + M^-1 F_d``: zero along the exact closed loop (the derived form of
    the paper's Eq. 22)."""
    mass = model.mass_matrix(q)
    return (edd + np.einsum("...ij,...j->...i", kv, ed) + np.einsum("...ij,...j->...i", kp, e)
            + np.linalg.solve(mass, np.asarray(fd)[..., None])[..., 0])
