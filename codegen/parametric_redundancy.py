"""The redundancy resolution's one-point functions in the parametric family (issue 10).

``vgt_p_joint_limit_cost`` and ``vgt_p_red_grid``, ``_f``, ``_g``, ``_gf``, ``_jg``, ``_h``,
``_eval``, ``_newton``, ``_rates``: the functions of codegen/redundancy_functions.py (Eq. 19,
its NLP pieces, the verification, the Newton polish, the rates by implicit differentiation),
built by the same :func:`~codegen.redundancy_functions.one_point_specs` from the parametric
inverse kinematics (``vgt_p_ik``, ``vgt_p_ik_mode``: :func:`codegen.build.compose` with the
parameters symbolic), with the stroke limits of Eq. 19 and of the constraints taken from the
parameter vector (entries ``s<i>_min``, ``s<i>_max`` of :data:`codegen.build.PARAM_NAMES`).
Each takes the baked function's inputs and then ``params`` (30,), so a
:class:`vgt_sym.ParametricModel` resolves a task at its own design with the same code path
(``vgt_sym.redundancy``) and no regeneration.
"""

from __future__ import annotations

import casadi as ca

from .build import PARAM_NAMES, FunctionSpec
from .redundancy_functions import one_point_specs

# The baked redundancy functions with a parametric form (runtime: vgt_sym.parametric).
COVERED = ("vgt_joint_limit_cost", "vgt_red_grid", "vgt_red_f", "vgt_red_g", "vgt_red_gf",
           "vgt_red_jg", "vgt_red_h", "vgt_red_eval", "vgt_red_newton", "vgt_red_rates")


def parametric_redundancy_specs(p: ca.SX, pose: ca.SX, ik: ca.SX, ik_mode: ca.SX,
                                p_doc: str) -> list[FunctionSpec]:
    """``vgt_p_<name>`` for each name of :data:`COVERED`; ``ik``, ``ik_mode``: the parametric
    inverse kinematics (SX in ``pose`` and ``p``, the parameter vector)."""
    lo = PARAM_NAMES.index("s1_min")
    hi = PARAM_NAMES.index("s1_max")
    specs = one_point_specs(pose, ik, ik_mode, p[lo:lo + 3], p[hi:hi + 3], prefix="vgt_p_",
                            p_in=p, p_doc=p_doc)
    assert tuple("vgt_" + s.function.name()[len("vgt_p_"):] for s in specs) == COVERED
    return specs
