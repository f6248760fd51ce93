"""The model at a reference pose: the numbers of ``vgt-sym info`` and of the report's first table.

:func:`reference_values` evaluates the forward kinematics (Eqs. 1-4), the passive angles, the
Jacobian determinant (Eq. 14, derived form) and the dynamics ``M(q)``, ``C(q, qdot)`` (Eq. 18)
at one configuration, in SI units; :func:`model_table` formats them as Markdown (mm and deg for
reading).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .model import Model

REFERENCE_Q = (0.25, 0.25, 0.37)  # m: a pose near the middle of the paper's workspace
REFERENCE_QD = (0.1, -0.2, 0.05)  # m/s: a stroke rate at which C(q, qdot) is not trivial


def reference_values(model: Model, q: ArrayLike = REFERENCE_Q,
                     qd: ArrayLike = REFERENCE_QD) -> dict:
    """The model at strokes ``q`` [m] and rates ``qd`` [m/s], SI units, JSON-ready.

    Keys: ``generated_dir``, ``geometry``, ``backend``, ``q`` [m], ``qd`` [m/s], ``pose``
    (x [m], y [m], theta [rad]), ``passive`` (alpha, beta, gamma, theta [rad]), ``det_J``
    [rad/m], ``M`` [kg], ``C`` [N], ``eig_M`` [kg], ``vgt_mc_ops_cse``, ``vgt_mc_ops_tree``.
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    mass, bias = model.mc(q, qd)
    ops = {f["name"]: f for f in model.manifest["functions"]}["vgt_mc"]
    return {
        "generated_dir": str(model.generated_dir),
        "geometry": str(model.params.source),
        "backend": model.backend,
        "q": q.tolist(),
        "qd": qd.tolist(),
        "pose": np.asarray(model.fk(q)).tolist(),
        "passive": np.asarray(model.passive(q)).tolist(),
        "det_J": float(model.jacobian_det(q)),
        "M": np.asarray(mass).tolist(),
        "C": np.asarray(bias).tolist(),
        "eig_M": np.linalg.eigvalsh(mass).tolist(),
        "vgt_mc_ops_cse": ops["ops_cse"],
        "vgt_mc_ops_tree": ops["ops_tree"],
    }


def model_table(model: Model, q: ArrayLike = REFERENCE_Q) -> str:
    """A short Markdown table of the model at strokes ``q`` [m] (lengths in mm, angles in deg)."""
    v = reference_values(model, q)
    pose = np.asarray(v["pose"])
    rows = [
        ("q = (s1, s2, s3) [m]", v["q"]),
        ("pose (x, y) [mm], theta [deg]", np.r_[pose[:2] * 1e3, np.degrees(pose[2])]),
        ("(alpha, beta, gamma, theta) [deg]", np.degrees(v["passive"])),
        ("det J (Eq. 14, derived) [rad/m]", v["det_J"]),
        ("M(q) [kg]", v["M"]),
        (f"C(q, qdot) [N] at qdot = {v['qd']} m/s", v["C"]),
        ("eig M [kg]", v["eig_M"]),
    ]
    lines = ["| quantity | value |", "|---|---|"]
    # precision=6 as np.set_printoptions(precision=6) gave before, without changing the
    # process-wide print options of the caller.
    for name, val in rows:
        text = np.array2string(np.asarray(val, dtype=float), separator=", ", precision=6,
                               suppress_small=False).replace("\n", "")
        lines.append(f"| {name} | `{text}` |")
    lines.append(f"| vgt_mc cost | {v['vgt_mc_ops_cse']} operations after CSE "
                 f"({v['vgt_mc_ops_tree']} as expression trees) |")
    lines.append(f"| backend | {v['backend']} |")
    return "\n".join(lines)


__all__ = ("REFERENCE_Q", "REFERENCE_QD", "model_table", "reference_values")
