"""Computed force control, paper Eqs. 20-21, for users' own loops and checks.

``F = M(q) (qddot_d + Kp e + Kv edot) + C(q, qdot)`` with ``e = q_d - q``. The law has one
source: the generated ``vgt_cfc_force`` is the force output of the generated closed-loop steps
(codegen/ga_functions.py), so :func:`computed_force` returns bit for bit the force
:func:`vgt_sym.closed_loop.simulate` applies. The printed Eq. 23 writes ``M^-1`` in place of
``M``; Eqs. 20-21 are implemented (``vgt-sym check-derivation`` reports the discrepancy, and that
Eq. 22 does not follow from Eqs. 20-21: the closed loop is ``edd + Kv ed + Kp e = -M^-1 F_d``).

The compiled closed loop (controller + plant + integrator in C) is :mod:`vgt_sym.closed_loop`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .data import Data
from .errors import InvalidInputError
from .model import Model
from .validate import as_array, as_rows

FORCE = "vgt_cfc_force"


def computed_force(model: Model, q, qd, q_d, qd_d, qdd_d, kp, kv, *,
                   data: Data | None = None) -> np.ndarray:
    """Actuator forces of Eqs. 20-21 [N] for one state (3,) or a batch (N, 3).

    ``kp``, ``kv``: full 3x3 gain matrices, one (3, 3) for all states or one per state
    (N, 3, 3). Raises :class:`~vgt_sym.errors.NotAssembledError` for strokes that do not
    assemble. ``data``: where the model is evaluated to name a bad row (default: this
    thread's default data).
    """
    q_r, single = as_rows(q, 3, "q")
    n = q_r.shape[0]
    x = np.hstack([q_r, as_rows(qd, 3, "qd", rows=n)[0]])
    ref = np.hstack([as_rows(a, 3, name, rows=n)[0]
                     for a, name in ((q_d, "q_d"), (qd_d, "qd_d"), (qdd_d, "qdd_d"))])
    gains = []
    for k, name in ((kp, "kp"), (kv, "kv")):
        a = np.asarray(k)
        shape = (3, 3) if a.ndim == 2 else (n, 3, 3)
        gains.append(np.broadcast_to(as_array(k, shape, name), (n, 3, 3)))
    f = model.function(FORCE)
    if n == 1:
        out = np.asarray(f(x[0], ref[0], gains[0][0], gains[1][0])).reshape(1, 3)
    else:
        # (N, 3, 3) -> the map's 3 x 3N horizontal concatenation
        kp_h, kv_h = (ca.DM(g.transpose(1, 0, 2).reshape(3, 3 * n)) for g in gains)
        out = np.asarray(f.map(n)(ca.DM(x.T), ca.DM(ref.T), kp_h, kv_h)).T
    if not np.isfinite(out).all():
        # raises NotAssembledError naming the row
        model.passive(q_r if not single else q_r[0], data=data)
        raise InvalidInputError("computed_force: the force is not finite (gains too large?)")
    return out[0] if single else out
