"""The parametric model: :meth:`vgt_sym.Model.with_params` (issue 10, section 1).

``make codegen`` writes, beside the baked functions (the default fast path, parameters folded
into the code), a parametric family ``vgt_p_<name>(..., p)`` from the same derivation with the
30 geometry and mass parameters as the input ``p`` (the order of ``vgt_params``:
:data:`~vgt_sym.param_rules.PARAM_NAMES`). ``model.with_params(b=0.15, m8=2.0)`` binds ``p``
once and returns a :class:`ParametricModel`: read-only, with the same methods as the
``Model`` for the functions of the family (:data:`COVERED`), its own ``params``, ``data=``
support, and no regeneration or compile.

Covered: every method of the ``Model`` but ``forward_dynamics_jacobian`` (``passive``,
``closure``, ``fk``, ``ik``, ``loop_residual``, ``passive_rates``, ``passive_acc_bias``,
``jacobian``, ``jacobian_det``, ``mass_matrix``, ``bias``, ``mc``, ``forward_dynamics``,
``inverse_dynamics``, ``task_acc_bias``, ``kinetic_energy``, and the NumPy ``assembles``,
``in_strokes``), :mod:`vgt_sym.workspace`, which needs no other function,
:func:`vgt_sym.closed_loop.simulate` with fixed, scheduled, LQR and state-feedback controllers
(the generated ``vgt_p_cfc_step_<integrator>``, controller and plant at these parameters), and
the redundancy resolution (:mod:`vgt_sym.redundancy`, ``cases.resolve_trajectory``, hence
``cases.run_case`` with those controllers): its one-point functions (:data:`REDUNDANCY`, Eq. 19
with this model's stroke limits) have parametric forms ``vgt_p_joint_limit_cost``,
``vgt_p_red_*`` (codegen/parametric_redundancy.py). Not covered (a ``KeyError`` naming the
family, or an error naming the fix): ``forward_dynamics_jacobian`` and everything built on the
baked-only functions (the GA): for those, regenerate the code for the parameters
(``make codegen GEOMETRY=... OUT=...``).
"""

from __future__ import annotations

import difflib
import hashlib
import threading
from types import MappingProxyType

import casadi as ca

from . import manifest as mf
from .errors import GeneratedCodeError, InvalidInputError
from .evaluate import CHUNK, BatchEvaluator, FunctionBuffer
from .model import Model, Params
from .param_rules import BODY_IDS, BODY_KEYS, PARAM_NAMES, check
from .validate import as_float, frozen

# The baked functions with a parametric form vgt_p_<name> (codegen/parametric.py's COVERED).
COVERED = ("vgt_passive", "vgt_closure", "vgt_fk", "vgt_ik", "vgt_ik_mode", "vgt_loop_residual",
           "vgt_passive_rates", "vgt_passive_acc_bias", "vgt_jacobian", "vgt_jacobian_det",
           "vgt_mass_matrix", "vgt_bias", "vgt_mc", "vgt_forward_dynamics",
           "vgt_inverse_dynamics", "vgt_task_acc_bias", "vgt_kinetic_energy")
# The redundancy resolution's one-point functions with a parametric form (their last input is
# the parameter vector, named params: p is the task point there;
# codegen/parametric_redundancy.py's COVERED).
REDUNDANCY = ("vgt_joint_limit_cost", "vgt_red_grid", "vgt_red_f", "vgt_red_g", "vgt_red_gf",
              "vgt_red_jg", "vgt_red_h", "vgt_red_eval", "vgt_red_newton", "vgt_red_rates")
COVERED = (*COVERED, *REDUNDANCY)


def parametric_name(name: str) -> str:
    """``vgt_fk`` -> ``vgt_p_fk``."""
    return "vgt_p_" + name[len("vgt_"):]


def _not_covered(name: str) -> KeyError:
    return KeyError(f"{name!r} is not in the parametric family (vgt_p_*: "
                    f"{', '.join(COVERED)}); for it, regenerate the code for these parameters "
                    f"(make codegen GEOMETRY=FILE OUT=DIR) and vgt_sym.load(DIR)")


class ParametricModel(Model):
    """A :class:`~vgt_sym.model.Model` over the parametric family at fixed parameters
    (module docstring). Build it with ``model.with_params(...)``; read-only."""

    def __init__(self, base: Model, values: dict[str, float]):
        """``base``: the loaded baked model; ``values``: every name of PARAM_NAMES, checked."""
        p = frozen([values[n] for n in PARAM_NAMES])
        params = Params(
            b=values["b"], d=values["d"],
            s_min=frozen([values[f"s{i}_min"] for i in (1, 2, 3)]),
            s_max=frozen([values[f"s{i}_max"] for i in (1, 2, 3)]),
            c=values["c"],
            bodies=MappingProxyType({bid: MappingProxyType({k: values[f"{k}{bid}"]
                                                            for k in BODY_KEYS})
                                     for bid in BODY_IDS}),
            source=f"{base.params.source} with_params",
            sha256=hashlib.sha256(p.tobytes()).hexdigest(),  # of the 30 float64 values
        )
        for name, value in (("params", params), ("p", p), ("base", base),
                            ("generated_dir", base.generated_dir), ("manifest", base.manifest),
                            ("backend", base.backend), ("_local", threading.local()),
                            ("_library", base._library), ("_driver", base._driver),
                            ("_parametric", with_params)):
            object.__setattr__(self, name, value)
        # The covered functions of q (without p) for users (model.function): CasADi wrappers
        # of the compiled vgt_p_* with p constant. The methods do not use them: their buffers
        # bind p once in the compiled function itself (no wrapper on the hot path).
        functions = {"vgt_params": ca.Function("vgt_params", [], [ca.DM(p)], [], ["params"])}
        for name in COVERED:
            f = base.function(parametric_name(name))
            ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
            functions[name] = ca.Function(name, ins, f.call([*ins, ca.DM(p)]),
                                          [f.name_in(i) for i in range(f.n_in() - 1)],
                                          f.name_out())
        object.__setattr__(self, "_functions", MappingProxyType(functions))
        object.__setattr__(self, "_symbolic", MappingProxyType({}))

    def __repr__(self) -> str:
        p = self.params
        return (f"<vgt_sym.ParametricModel b={p.b} d={p.d} strokes={p.s_min.tolist()}.."
                f"{p.s_max.tolist()} over the parametric family of {self.generated_dir}>")

    def function(self, name: str) -> ca.Function:
        """The covered function ``name`` of this model's parameters (a CasADi function of the
        baked function's inputs, p bound); ``vgt_params``: the parameter vector."""
        try:
            return self._functions[name]
        except KeyError:
            raise _not_covered(name) from None

    def symbolic(self, name: str) -> ca.Function:
        """The SX form of the covered ``name`` with this model's parameters as constants (the
        serialized ``vgt_p_<name>``, differentiable to any order, as :meth:`Model.casadi`)."""
        if name not in COVERED:
            raise _not_covered(name)
        f = self.base.symbolic(parametric_name(name))
        ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
        return ca.Function(name, ins, f.call([*ins, ca.DM(self.p)]),
                           [f.name_in(i) for i in range(f.n_in() - 1)], f.name_out())

    def _new_buffer(self, name: str) -> FunctionBuffer:
        """The compiled ``vgt_p_<name>`` with its last input, p, written once (the methods'
        fast path writes only the inputs before it)."""
        if name not in COVERED:
            raise _not_covered(name)
        buf = FunctionBuffer(self.base.function(parametric_name(name)))
        buf.inputs[-1][:] = self.p
        return buf

    def _new_batch(self, name: str) -> BatchEvaluator:
        """The compiled map of ``vgt_p_<name>`` with p bound once for every row."""
        if name not in COVERED:
            raise _not_covered(name)
        pname = parametric_name(name)
        f = self.base.function(pname)
        try:
            mapped = self.base.function(f"{pname}_map")
        except KeyError:
            return BatchEvaluator(f, None, CHUNK, fixed=(self.p,))
        return BatchEvaluator(f, mapped, int(self.manifest.get("map_chunk", 0)), fixed=(self.p,))

    def _threaded_spec(self, name: str):
        """The compiled ``vgt_p_<name>`` with p the same for every row (vgt_sym.parallel)."""
        if name not in COVERED:
            raise _not_covered(name)
        pname = parametric_name(name)
        return pname, self.base.function(pname), (self.p,)

    def values(self) -> dict[str, float]:
        """The parameters by name (PARAM_NAMES order)."""
        return dict(zip(PARAM_NAMES, self.p.tolist()))


def _values_of(model: Model) -> dict[str, float]:
    if isinstance(model, ParametricModel):
        return model.values()
    return dict(zip(PARAM_NAMES, mf.params_vector(model.manifest["geometry"]["params"])))


def with_params(model: Model, changes: dict) -> ParametricModel:
    """``model``'s parameters with ``changes`` applied, checked, over the parametric family
    (:meth:`vgt_sym.Model.with_params`)."""
    base = model.base if isinstance(model, ParametricModel) else model
    for key in changes:
        if key not in PARAM_NAMES:
            close = difflib.get_close_matches(key, PARAM_NAMES, n=1, cutoff=0.5)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise InvalidInputError(f"with_params: unknown parameter {key!r}; {hint}allowed: "
                                    f"{', '.join(PARAM_NAMES)}")
    names = {e["name"] for e in base.manifest["functions"]}
    missing = [parametric_name(n) for n in COVERED if parametric_name(n) not in names]
    if missing:
        raise GeneratedCodeError(
            f"{base.generated_dir} has no parametric family ({', '.join(missing[:3])}, ... "
            f"missing): it was generated by an older vgt_sym; regenerate it with "
            f"{mf.regenerate_command('GEOMETRY', base.generated_dir)}")
    values = _values_of(model)
    for key, x in changes.items():
        values[key] = as_float(x, f"with_params: {key}")
    check(values, frozenset(changes))
    return ParametricModel(base, values)


__all__ = ("COVERED", "REDUNDANCY", "ParametricModel", "with_params")
