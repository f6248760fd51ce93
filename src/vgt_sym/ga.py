"""Computed force control with the gains chosen by a genetic algorithm at every step.

Paper section 2.3.3 and Appendix 2, with ``conventions.md``'s settings: at every control step a GA
searches all 18 elements of ``Kp`` and ``Kv`` (8 bits each: a 144-bit chromosome), population
30, 30 generations, uniform crossover with probability 0.4, bit mutation with probability 0.05,
stochastic universal sampling and elitism, with ``[Kp]_ij in [0, 10000]`` and
``[Kv]_ij in [0, 300]``. The chosen gains drive the computed force law (paper Eqs. 20-21) for that
step, and the plant ``M qdd + C = F + F_d`` (Eq. 24) advances one step.

The paper does not say what the fitness ("the Euclidian norm of the trajectory error") is
evaluated on; a controller can only *predict* the error its gains cause, so here:

* **Fitness**: ``|fk(q_pred)[:2] - p_d(t_{k+H})|``, the task-space error of the tool point
  predicted ``H`` steps ahead with the candidate gains held and the model of the plant (which is
  the plant itself: the computed force law uses the exact ``M``, ``C``).
* **Horizon H**: the first future position the gains affect. With explicit Euler (the paper's
  integrator) ``q_{k+1} = q_k + dt qd_k`` does not depend on the gains, so ``H = 2``:
  ``x_{k+1} = step(x_k, ref_k, K, Fd)``, ``x_{k+2} = step(x_{k+1}, ref_{k+1}, K, Fd)``. With
  semi-implicit Euler and RK4 the gains act on ``q_{k+1}``, so ``H = 1``. A larger ``H`` may be
  chosen (``GAConfig.horizon``); a smaller one is refused, since the fitness would then not
  depend on the gains.
* **Disturbance in the prediction** (``GAConfig.fitness``): ``"oracle"`` predicts with this
  step's sample ``F_d,k`` (held over the horizon) -- which no real controller knows, but which is
  the most favourable reading of the paper; ``"causal"`` predicts with ``F_d = 0``.
* **End of the trajectory**: references and targets beyond the last sample are clamped to it
  (``p_task[min(k + H, N - 1)]``, ``ref[min(k + j, N - 1)]``).
* **Objective** (``GAConfig.objective``): ``"task"`` is the above, the paper's. It sees (x, y)
  only, so the orientation, which the task leaves free, random-walks away from the resolved
  one (0.3-1.9 deg over seeds 0-2 in cases 1 and 2) and the strokes with it (1-6 mm from
  their reference). ``"task+orientation"`` scores
  ``|p - p_d| + L max(|theta - theta_d| - band, 0)`` at ``k + H``, ``theta_d`` the
  orientation of the joint reference (``fk(q_d)``: the resolved one). ``L``
  (``orientation_length``, default the top plate's half-width ``d``) turns an angle into the
  length it moves the plate's ends A11, B11 by, so with ``band = 0`` the fitness bounds the
  position error of every point of the plate (to first order); a sum rather than a root of
  squares, so an orientation error costs ``L`` per radian even while the task error is
  large (the start of case 2). ``band`` (``orientation_band``, default 0.05 deg) leaves the
  orientation free inside it: a GA that must also hit theta_d exactly searches a point
  instead of a line of the gains' reach and loses much of its task accuracy (without the
  band, L = d: drift 0.03-0.04 deg but case 1's RMS error 3-11 times the paper's fitness's,
  seeds 0-2; a root of squares ``sqrt(|e_p|^2 + (L e_theta)^2)`` behaved alike), while with
  the band it hits the task line anywhere inside ``theta_d +- band`` and leans on the
  orientation only at the band's edge. Over seeds 0-11 it keeps theta within 0.078 deg and
  93-99 % of the GA's RMS improvement over the fixed gains (the study
  ``vgt_sym.studies.ga_orientation``, which also holds the sweep that chose L and the band).

Operators (in C, ``csrc/ga_cfc.c``): the errors map to selection weights by linear ranking
with selective pressure 2 (MATLAB GA toolbox ``ranking``: worst 0, best 2, ties share their mean
weight), stochastic universal sampling (``sus``) selects as many parents as the population,
shuffled, consecutive pairs are crossed with probability 0.4 (each bit swapped with probability
1/2), every bit of every offspring flips with probability 0.05, and the best individual found
so far at this step replaces the worst offspring, so the elite never gets worse. The initial
population is random at every step (the paper computes gains "randomly in different domains
without depending on the previous outcomes"); ``seed_from_previous=True`` puts the previous
step's elite into it. Random numbers: xoshiro256** seeded with splitmix64 from ``seed`` (a whole
number in [0, 2**63 - 1]), so a run is reproducible bitwise; the caller draws the disturbance
(so fixed-gain and GA runs can see the same one).

The prediction is generated code (``codegen/ga_functions.py``; the C file holds only the random
numbers, the operators and the loop). For explicit Euler with ``H = 2`` (and semi-implicit Euler
with ``H = 1``) it has a closed form, because the computed force law with the exact model makes
``qdd_k = qdd_d + Kp e + Kv edot + M(q_k)^-1 F_d,pred``: ``q_pred = q_k + a dt qd_k + dt^2 qdd_k``
(``a = 2``, resp. ``1``): the generated ``vgt_ga_free_<integrator>`` computes what does not
depend on the gains once per step and ``vgt_ga_fitness`` scores one candidate
(``GAConfig.shortcut``, on by default). Every other case steps the plant's generated
``vgt_cfc_step_<integrator>`` ``H`` times per candidate and scores it with
``vgt_ga_task_error``; both give the same fitness to round-off (tested). The C code receives the
plant's step and the closed form by address (ga_problem), so it names no integrator; its
structures are defined once, in ``csrc/ga_cfc.h``, and checked field by field against the
ctypes ones here when the library is loaded (:func:`check_layout`).

Cost (one core, explicit Euler, defaults): about 6 microseconds per generation and 0.2 ms per
control step, so a 6 s run at ``dt = 1 ms`` takes about 1.2 s (5x faster than real time); RK4
has no closed-form predictor and runs at about 0.8x real time.

Example (the one closed loop, :func:`vgt_sym.closed_loop.simulate`, with the GA controller)::

    import vgt_sym
    from vgt_sym.closed_loop import Problem, disturbance, simulate
    from vgt_sym.controllers import GA
    model = vgt_sym.load()
    problem = Problem(t, q_d, qd_d, qdd_d, p_task=p, fd=disturbance(len(t) - 1, seed=0))
    res = simulate(model, problem, GA(fitness="causal", seed=0))  # res.Kp[k], res.extra
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Literal

import numpy as np

from . import compiled
from .closed_loop import STEP_PREFIX, Plant, gain_delay, integrators
from .data import Data, data_for
from .errors import BuildError, GeneratedCodeError, InvalidInputError
from .model import Model
from .validate import as_array, as_float, as_int, as_seed, check_choice

__all__ = (
    "GAConfig",
    "StepResult",
    "decode",
    "library",
    "min_horizon",
    "n_words",
    "optimize_step",
    "pack_bits",
    "predicted_fitness",
    "random_u64",
    "rank_weights",
    "start",
    "sus",
    "unpack_bits",
    "vary",
)

CSRC = Path(__file__).resolve().parent / "csrc" / "ga_cfc.c"
ABI_VERSION = 3
N_GENES = 18
MAX_BITS = 32
MAX_WORDS = (N_GENES * MAX_BITS + 63) // 64
FitnessInfo = Literal["oracle", "causal"]
#: What a candidate's fitness measures (GAConfig.objective): the task-space error of the tool
#: point alone (the paper's), or that and the orientation error weighed by a length.
OBJECTIVES = ("task", "task+orientation")
#: The default tolerance band of the objective task+orientation [rad]: an orientation error up
#: to it costs nothing (half of the 0.1 deg the GA is to hold; see the module docstring).
ORIENTATION_BAND = math.radians(0.05)
Objective = Literal["task", "task+orientation"]

_ERRORS = MappingProxyType({
    -1: "invalid GA configuration", -2: "out of memory",
    -3: "the generated code has an unexpected interface (rerun `make codegen`)",
    -4: "invalid arguments"})


def min_horizon(model: Model, integrator: str) -> int:
    """The first future sample whose position the gains affect (2 for explicit Euler, 1 for
    semi-implicit Euler and RK4), read from the generated step of ``integrator``."""
    check_choice(integrator, integrators(model), "integrator")
    return gain_delay(model, integrator)


# The settings' ranges (csrc/ga_cfc.c checks the same, as a backstop, and names the setting).
LIMITS = MappingProxyType({"bits": (1, MAX_BITS), "population": (2, 1_000_000),
                           "generations": (0, 1_000_000), "horizon": (1, 1000)})


@dataclass(frozen=True)
class GAConfig:
    """Settings of the GA (defaults: paper Appendix 2 and ``docs/conventions.md``), each checked on
    construction (:class:`~vgt_sym.errors.InvalidInputError` naming the setting and its range).

    ``generations`` counts the offspring generations after the random initial population, so a
    step evaluates ``population * (generations + 1)`` candidates (930 by default).
    ``horizon=None`` is :func:`min_horizon` of the integrator. ``selective_pressure`` is that of
    the linear ranking (1: uniform, 2: worst never selected). ``shortcut`` uses the closed-form
    predictor where it is exact (explicit Euler with H = 2, semi-implicit Euler with H = 1).
    ``objective``: ``"task"`` (the paper's fitness, the predicted ``|p - p_d|``) or
    ``"task+orientation"`` (``sqrt(|p - p_d|^2 + (L (theta - theta_d))^2)``, ``theta_d`` the
    orientation of the joint reference, i.e. the resolved one); ``orientation_length`` is
    ``L`` [m], finite >= 0, ``None``: the model's ``d``, the top plate's half-width (see the
    module docstring). It is refused with ``"task"``, where it would have no effect.
    """

    bits: int = 8
    population: int = 30
    generations: int = 30
    p_crossover: float = 0.4
    p_mutation: float = 0.05
    kp_bounds: tuple[float, float] = (0.0, 1e4)
    kv_bounds: tuple[float, float] = (0.0, 300.0)
    fitness: FitnessInfo = "oracle"
    horizon: int | None = None
    seed_from_previous: bool = False
    selective_pressure: float = 2.0
    shortcut: bool = True
    objective: Objective = "task"
    orientation_length: float | None = None
    orientation_band: float | None = None

    def __post_init__(self) -> None:
        for name in ("bits", "population", "generations"):
            lo, hi = LIMITS[name]
            as_int(getattr(self, name), f"GA setting {name}", minimum=lo, maximum=hi)
        for name in ("p_crossover", "p_mutation"):
            p = as_float(getattr(self, name), f"GA setting {name}")
            if not 0.0 <= p <= 1.0:
                raise InvalidInputError(f"GA setting {name} = {p} must lie in [0, 1]")
        for name in ("kp_bounds", "kv_bounds"):
            b = getattr(self, name)
            if not isinstance(b, tuple | list) or len(b) != 2:
                raise InvalidInputError(f"GA setting {name} = {b!r} must be a pair (lo, hi)")
            lo = as_float(b[0], f"GA setting {name}[0]")
            hi = as_float(b[1], f"GA setting {name}[1]")
            if not lo <= hi:
                raise InvalidInputError(f"GA setting {name} = {(lo, hi)} must have lo <= hi")
        check_choice(self.fitness, ("oracle", "causal"), "GA setting fitness")
        if self.horizon is not None:
            lo, hi = LIMITS["horizon"]
            as_int(self.horizon, "GA setting horizon (or None)", minimum=lo, maximum=hi)
        for name in ("seed_from_previous", "shortcut"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidInputError(f"GA setting {name} = {getattr(self, name)!r} must be "
                                        "True or False")
        sp = as_float(self.selective_pressure, "GA setting selective_pressure")
        if not 1.0 <= sp <= 2.0:
            raise InvalidInputError(f"GA setting selective_pressure = {sp} must lie in [1, 2]")
        check_choice(self.objective, OBJECTIVES, "GA setting objective")
        for name, unit, default in (("orientation_length", "m", "the top plate's half-width d"),
                                    ("orientation_band", "rad", "0.05 deg")):
            value = getattr(self, name)
            if value is None:
                continue
            if self.objective == "task":
                raise InvalidInputError(
                    f"GA setting {name} shapes the orientation's part of the fitness: it "
                    "applies to objective='task+orientation' only (or leave it None)")
            v = as_float(value, f"GA setting {name}")
            if not v >= 0.0:
                raise InvalidInputError(f"GA setting {name} = {v} [{unit}] must be >= 0 "
                                        f"(None: {default})")

    def length_for(self, model: Model) -> float:
        """The orientation's weight L [m] with ``model`` (``orientation_length``, or the model's
        top-plate half-width ``d``); 0 for the objective ``"task"``, which does not use it."""
        if self.objective == "task":
            return 0.0
        if self.orientation_length is None:
            return float(model.params.d)
        return float(self.orientation_length)

    def band(self) -> float:
        """The orientation's tolerance band [rad] (``orientation_band``, or
        :data:`ORIENTATION_BAND`); 0 for the objective ``"task"``, which does not use it."""
        if self.objective == "task":
            return 0.0
        return ORIENTATION_BAND if self.orientation_band is None else float(self.orientation_band)

    @property
    def n_bits(self) -> int:
        """Length of a chromosome: 18 genes of ``bits`` bits (144 by default)."""
        return N_GENES * self.bits

    def horizon_for(self, model: Model, integrator: str) -> int:
        """The horizon H used with ``integrator`` (refuses one the gains cannot affect)."""
        return self._horizon(min_horizon(model, integrator), integrator)

    def _horizon(self, h_min: int, integrator: str) -> int:
        h = h_min if self.horizon is None else int(self.horizon)
        if h < h_min:
            raise InvalidInputError(
                f"GA setting horizon = {h} with the {integrator} integrator: the position {h} "
                f"step(s) ahead does not depend on the gains (the first one that does is "
                f"{h_min} ahead); use horizon >= {h_min} or None"
            )
        return h


@dataclass(frozen=True)
class StepResult:
    """The GA at one step (:func:`optimize_step`): the elite's gains and fitness [m], and the
    elite's fitness after each generation (``generations + 1`` values, non-increasing)."""

    Kp: np.ndarray
    Kv: np.ndarray
    fitness: float
    trace: np.ndarray


# --- the C library ------------------------------------------------------------------------------
# ctypes mirrors of csrc/ga_cfc.h's structures (field lists GA_*_FIELDS). The header is the one
# definition: at load, check_layout compares every field (name, offset, size, count, kind) with
# the table the library exports and refuses any difference.
class _Function(ctypes.Structure):
    _fields_ = [
        ("eval", ctypes.c_void_p),
        ("work", ctypes.c_void_p),
        ("n_in", ctypes.c_void_p),
        ("name_in", ctypes.c_void_p),
        ("n_out", ctypes.c_void_p),
        ("name_out", ctypes.c_void_p),
    ]


class _Config(ctypes.Structure):
    _fields_ = [
        ("bits", ctypes.c_int32),
        ("population", ctypes.c_int32),
        ("generations", ctypes.c_int32),
        ("horizon", ctypes.c_int32),
        ("causal", ctypes.c_int32),
        ("shortcut", ctypes.c_int32),
        ("seed_from_previous", ctypes.c_int32),
        ("objective", ctypes.c_int32),
        ("p_crossover", ctypes.c_double),
        ("p_mutation", ctypes.c_double),
        ("kp_lo", ctypes.c_double),
        ("kp_hi", ctypes.c_double),
        ("kv_lo", ctypes.c_double),
        ("kv_hi", ctypes.c_double),
        ("selective_pressure", ctypes.c_double),
        ("orientation_length", ctypes.c_double),
        ("orientation_band", ctypes.c_double),
    ]


class _State(ctypes.Structure):
    _fields_ = [
        ("rng", ctypes.c_uint64 * 4),
        ("prev_elite", ctypes.c_uint64 * MAX_WORDS),
        ("has_prev", ctypes.c_int32),
        ("pad_", ctypes.c_int32),
    ]


class _Problem(ctypes.Structure):
    _fields_ = [
        ("ref", ctypes.POINTER(ctypes.c_double)),
        ("p_task", ctypes.POINTER(ctypes.c_double)),
        ("fd", ctypes.POINTER(ctypes.c_double)),
        ("n", ctypes.c_int64),
        ("dt", ctypes.c_double),
        ("step", _Function),
        ("free_response", _Function),
        ("theta_task", ctypes.POINTER(ctypes.c_double)),
    ]


STRUCTURES = MappingProxyType({"ga_function": _Function, "ga_config": _Config,
                               "ga_state": _State, "ga_problem": _Problem})
_KINDS = MappingProxyType({ctypes.c_int32: "i", ctypes.c_int64: "q", ctypes.c_uint64: "Q",
                           ctypes.c_double: "d"})

_P = ctypes.POINTER
_D = _P(ctypes.c_double)
_I32 = _P(ctypes.c_int32)
_I64 = _P(ctypes.c_int64)
_U64 = _P(ctypes.c_uint64)
_STR = _P(ctypes.c_char_p)
_SIGNATURES = MappingProxyType({
    "ga_abi_version": ((), ctypes.c_int),
    "ga_layout_count": ((), ctypes.c_int),
    "ga_layout_entry": ((ctypes.c_int, _STR, _STR, _I64, _I64, _I64, _I32), ctypes.c_int),
    "ga_config_error": ((_P(_Config),), ctypes.c_char_p),
    "ga_seed": ((_P(_State), ctypes.c_uint64), None),
    "ga_random_u64": ((_P(_State), ctypes.c_int64, _U64), None),
    "ga_decode": ((_P(_Config), _U64, _D, _D), ctypes.c_int),
    "ga_rank_weights": ((_D, ctypes.c_int, ctypes.c_double, _D, _I32), ctypes.c_int),
    "ga_sus": ((_D, ctypes.c_int, ctypes.c_int, ctypes.c_double, _I32), ctypes.c_int),
    "ga_vary": ((_P(_Config), _P(_State), ctypes.c_int, _U64), ctypes.c_int),
    "ga_eval_gains": ((_P(_Config), _P(_Problem), _D, ctypes.c_int64, ctypes.c_int, _D, _D, _D),
                      ctypes.c_int),
    "ga_optimize": ((_P(_Config), _P(_Problem), _P(_State), _D, ctypes.c_int64, _D, _D, _D, _D),
                    ctypes.c_int),
    "ga_cfc_run": ((_P(_Config), _P(_Problem), _P(_State), ctypes.c_int64, ctypes.c_int64,
                    _D, _D, _D, _D, _D), ctypes.c_int),
})
# The generated functions ga_cfc.c calls by name (the others are passed by address).
GENERATED = ("vgt_ga_fitness", "vgt_ga_task_error", "vgt_ga_fitness_pose", "vgt_ga_pose_error")


def _kind(ctype) -> tuple[str, int]:
    """(kind, element count) of a ctypes field type, in the layout table's letters."""
    if isinstance(ctype, type) and issubclass(ctype, ctypes.Array):
        return _kind(ctype._type_)[0], ctype._length_
    if isinstance(ctype, type) and issubclass(ctype, ctypes.Structure):
        return "s", 1
    if ctype in _KINDS:
        return _KINDS[ctype], 1
    return "p", 1  # c_void_p, POINTER(...), function pointers


def layout_table(lib: ctypes.CDLL) -> list[tuple[str, str, int, int, int, str]]:
    """The library's layout table: (structure, field, offset, size, count, kind) in memory
    order, one row per field and a first row with field "" for the whole structure."""
    rows = []
    s, f = ctypes.c_char_p(), ctypes.c_char_p()
    off, size, count, kind = ctypes.c_int64(), ctypes.c_int64(), ctypes.c_int64(), ctypes.c_int32()
    for i in range(lib.ga_layout_count()):
        lib.ga_layout_entry(i, ctypes.byref(s), ctypes.byref(f), ctypes.byref(off),
                            ctypes.byref(size), ctypes.byref(count), ctypes.byref(kind))
        rows.append((s.value.decode(), f.value.decode(), off.value, size.value, count.value,
                     chr(kind.value)))
    return rows


def check_layout(table: list, structures: Mapping[str, type] = STRUCTURES,
                 where: str = "csrc/ga_cfc.h") -> None:
    """Refuse (:class:`~vgt_sym.errors.BuildError`) any difference between the C structures of
    ``table`` (:func:`layout_table`) and the ctypes ``structures``: a field missing, extra,
    reordered, or of another offset, size, count or kind."""
    c_fields: dict[str, list] = {}
    for row in table:
        c_fields.setdefault(row[0], []).append(row[1:])
    if set(c_fields) != set(structures):
        raise BuildError(f"{where} defines the structures {sorted(c_fields)}, ga.py "
                         f"{sorted(structures)}")
    for name, cls in structures.items():
        py = []
        for fname, ftype in cls._fields_:
            kind, count = _kind(ftype)
            desc = getattr(cls, fname)
            py.append((fname, desc.offset, desc.size, count, kind))
        py.append(("", 0, ctypes.sizeof(cls), 1, "s"))  # the size last: fields say more
        c = [tuple(r) for r in c_fields[name] if r[0]] + [r for r in c_fields[name] if not r[0]]
        for i in range(max(len(c), len(py))):
            want = c[i] if i < len(c) else None
            have = py[i] if i < len(py) else None
            if want != have:
                def fmt(r):
                    return ("nothing" if r is None else f"{r[0] or '(the structure)'} at offset "
                            f"{r[1]}, {r[2]} bytes, {r[3]} x kind {r[4]!r}")
                raise BuildError(
                    f"the GA library's {name} differs from ga.py's {cls.__name__} at field {i}: "
                    f"{where} has {fmt(want)}, ga.py has {fmt(have)} (keep ga.py's _fields_ in "
                    f"the header's order and types)")


class _Library:
    """The GA's part of a :class:`~vgt_sym.data.Data`: the loaded library (its structures'
    layout checked) and the C handles of the generated functions a run passes by address."""

    def __init__(self, lib: ctypes.CDLL):
        self.lib = lib
        self._handles: dict[str, _Function] = {}

    def handle(self, name: str | None) -> _Function:
        """The C handle of generated function ``name`` (all NULL for None), made once."""
        if name is None:
            return _Function()
        h = self._handles.get(name)
        if h is None:
            h = self._handles[name] = _function(self.lib, name)
        return h


def _load(model: Model) -> _Library:
    """Compile (or take from the cache) and load ``model``'s GA library, checked."""
    names = {f["name"] for f in model.manifest["functions"]}
    missing = [n for n in GENERATED if n not in names]
    if missing:
        raise GeneratedCodeError(f"{model.generated_dir} has no {missing} (made by an older "
                                 "codegen): rerun `make codegen`")
    gdir = Path(model.generated_dir)
    c_source = gdir / model.manifest["c_source"]
    path = compiled.compile_library(c_source, extra_sources=(CSRC,),
                                    include_dirs=(gdir, CSRC.parent))
    if path is None:
        raise BuildError("vgt_sym.ga needs a C compiler (set CC or install gcc)")
    # dlopen gives every Data the same loaded copy; the ctypes object (argtypes) is its own.
    lib = ctypes.CDLL(str(path))
    for name, (args, res) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.argtypes = args
        fn.restype = res
    if lib.ga_abi_version() != ABI_VERSION:
        raise BuildError(f"{path}: GA ABI {lib.ga_abi_version()} is not {ABI_VERSION}")
    check_layout(layout_table(lib), where=str(CSRC.with_suffix(".h")))
    return _Library(lib)


def _library(model: Model, data: Data | None) -> _Library:
    """The GA part of ``data`` (default: the model's default data of this thread)."""
    data = data_for(model, data)
    part = data._ga
    if part is None:
        part = data._ga = _load(model)
    return part


def library(model: Model, *, data: Data | None = None) -> ctypes.CDLL:
    """The shared library of ``model``'s generated C code plus ``csrc/ga_cfc.c`` (compiled with
    generated/ and csrc/ on the include path, cached on disk by content hash like the model's
    own library), loaded into ``data`` (default: the model's default data of this thread) on
    first use; its structures' layout is checked against ga.py's.

    It is a separate file from the one behind ``model.function``: both are loaded with
    ``RTLD_LOCAL`` (ctypes' and CasADi's default), so each library's calls bind to its own
    copy of the generated functions. The C code keeps no global state (every buffer belongs
    to one call), so one loaded copy serves every thread.
    """
    return _library(model, data).lib


def _function(lib: ctypes.CDLL, name: str | None) -> _Function:
    """The C handle of generated function ``name`` of ``lib`` (all NULL for None)."""
    if name is None:
        return _Function()
    return _Function(*(ctypes.cast(getattr(lib, name + part), ctypes.c_void_p)
                       for part in ("", "_work", "_n_in", "_name_in", "_n_out", "_name_out")))


def _check(rc: int, what: str, lib: ctypes.CDLL | None = None,
           cfg: _Config | None = None) -> None:
    if rc == -1 and lib is not None and cfg is not None:
        msg = lib.ga_config_error(ctypes.byref(cfg))
        raise InvalidInputError(f"{what}: invalid GA configuration: "
                                f"{msg.decode() if msg else 'unknown setting'}")
    if rc < 0:
        raise ValueError(f"{what}: {_ERRORS.get(rc, f'error {rc}')}")


def _ptr(a: np.ndarray, ctype=ctypes.c_double):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


def _c_config(config: GAConfig, horizon: int, shortcut: bool, length: float = 0.0,
              band: float = 0.0) -> _Config:
    return _Config(
        bits=config.bits, population=config.population, generations=config.generations,
        horizon=horizon, causal=int(config.fitness == "causal"), shortcut=int(shortcut),
        seed_from_previous=int(config.seed_from_previous),
        p_crossover=config.p_crossover, p_mutation=config.p_mutation,
        kp_lo=config.kp_bounds[0], kp_hi=config.kp_bounds[1],
        kv_lo=config.kv_bounds[0], kv_hi=config.kv_bounds[1],
        selective_pressure=config.selective_pressure,
        objective=OBJECTIVES.index(config.objective), orientation_length=length,
        orientation_band=band,
    )


def _setup(model: Model, config: GAConfig, integrator: str, data: Data | None):
    """(library part, C config, step name, closed-form name or None, horizon) for a run."""
    lib = _library(model, data)
    h_min = min_horizon(model, integrator)
    h = config._horizon(h_min, integrator)
    names = {f["name"] for f in model.manifest["functions"]}
    free = f"vgt_ga_free_{integrator}"
    # the closed form is generated for the horizon at which the position first depends on the
    # gains (codegen/ga_functions.py checks it against the steps)
    use = config.shortcut and free in names and h == h_min
    cfg = _c_config(config, h, use, config.length_for(model), config.band())
    return lib, cfg, STEP_PREFIX + integrator, free if use else None, h


class _Problemdata:
    """The trajectory arrays, the generated functions and the C view of them (keeps the arrays
    alive)."""

    def __init__(self, lib: _Library, ref, p_task, fd, dt: float, step: str,
                 free: str | None, model: Model | None = None, data: Data | None = None):
        self.ref = as_array(ref, (None, 9), "ref")
        n = self.ref.shape[0]
        if n < 1:
            raise InvalidInputError("ref is empty")
        self.p_task = as_array(p_task, (n, 2), "p_task")
        fd_rows = as_array(fd, (None, 3), "fd")
        if fd_rows.shape[0] == n - 1 and n > 1:
            # one row per step, as the closed loop takes: the last sample's GA (whose step is
            # never applied) predicts with no disturbance
            fd_rows = np.vstack([fd_rows, np.zeros((1, 3))])
        if fd_rows.shape[0] != n:
            raise InvalidInputError(f"fd has {fd_rows.shape[0]} rows; expected {n} (one per "
                                    f"sample) or {n - 1} (one per step)")
        self.fd = fd_rows
        self.n = n
        self.dt = as_float(dt, "dt", positive=True)
        # the orientation targets (objective task+orientation): theta of the joint reference,
        # i.e. the resolved orientation (the reference is the resolution's q(t))
        self.theta = (None if model is None else
                      np.ascontiguousarray(model.fk(self.ref[:, :3], data=data)[:, 2]))
        theta = _D() if self.theta is None else _ptr(self.theta)
        self.c = _Problem(_ptr(self.ref), _ptr(self.p_task), _ptr(self.fd), n, self.dt,
                          lib.handle(step), lib.handle(free), theta)


def _pose_model(model: Model, config: GAConfig, data: Data | None) -> tuple:
    """(model, data) when the objective needs the orientation targets, else (None, None)."""
    return (model, data) if config.objective == "task+orientation" else (None, None)


def _state(lib: ctypes.CDLL, seed: int) -> _State:
    """A generator state seeded from ``seed`` (a whole number in [0, 2**63 - 1])."""
    st = _State()
    lib.ga_seed(ctypes.byref(st), ctypes.c_uint64(as_seed(seed)))
    return st


# --- the GA's pieces (the real C code of the model's GA library, for tests and inspection) ------
def _positions(config: GAConfig) -> np.ndarray:
    """Word position of each index of a bit string (gene-wise, most significant bit first)."""
    nb = config.bits
    i = np.arange(config.n_bits)
    g, j = np.divmod(i, nb)
    return g * nb + (nb - 1 - j)


def n_words(config: GAConfig) -> int:
    """uint64 words of one chromosome in the C code (3 for 144 bits)."""
    return (config.n_bits + 63) // 64


def pack_bits(bits, config: GAConfig = GAConfig()) -> np.ndarray:
    """The C chromosomes (uint64 words, shape (..., n_words)) of 0/1 bit strings of length
    ``config.n_bits`` (shape (..., n_bits)).

    A string lists gene g as ``bits[g*B : (g+1)*B]`` (``B = config.bits``), most significant
    bit first. In the words gene g is the unsigned integer at positions ``g*B .. g*B + B - 1``
    (position b = bit ``b % 64`` of word ``b // 64``), least significant bit lowest."""
    b = np.asarray(bits)
    if b.shape[-1:] != (config.n_bits,) or not np.isin(b, (0, 1)).all():
        raise ValueError(f"bits must be rows of {config.n_bits} values of 0 or 1, got shape "
                         f"{b.shape}")
    w = n_words(config)
    flat = b.reshape(-1, config.n_bits)
    at = np.zeros((flat.shape[0], 64 * w), dtype=np.uint8)
    at[:, _positions(config)] = flat
    words = np.packbits(at, axis=1, bitorder="little").view("<u8").astype(np.uint64)
    return words.reshape(*b.shape[:-1], w)


def unpack_bits(words, config: GAConfig = GAConfig()) -> np.ndarray:
    """The bit strings (..., n_bits) of C chromosomes (..., n_words): inverse of
    :func:`pack_bits`."""
    wd = np.ascontiguousarray(words, dtype="<u8")
    w = n_words(config)
    flat = wd.reshape(-1, w)
    at = np.unpackbits(flat.view(np.uint8), axis=1, bitorder="little")
    return at[:, _positions(config)].reshape(*wd.shape[:-1], config.n_bits)


def decode(model: Model, bits, config: GAConfig = GAConfig(), *,
           data: Data | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Kp, Kv) of a chromosome (paper 2.3.3): genes 0-8 are ``Kp`` row-major, 9-17 ``Kv``;
    a gene's integer ``v`` maps to ``lo + (hi - lo) v / (2^bits - 1)``, exact at both bounds.
    (The C code of ``model``'s GA library, :func:`library`.)"""
    lib = library(model, data=data)
    words = np.ascontiguousarray(pack_bits(bits, config))
    if words.ndim != 1:
        raise ValueError("decode takes one chromosome")
    kp, kv = np.empty(9), np.empty(9)
    cfg = _c_config(config, 1, False)
    _check(lib.ga_decode(ctypes.byref(cfg), _ptr(words, ctypes.c_uint64), _ptr(kp), _ptr(kv)),
           "decode")
    return kp.reshape(3, 3), kv.reshape(3, 3)


def rank_weights(model: Model, errors, selective_pressure: float = 2.0, *,
                 data: Data | None = None) -> np.ndarray:
    """Selection weights of errors (smaller is better) by linear ranking: sorted from worst to
    best, ``2 - SP + 2 (SP - 1) pos / (n - 1)``; equal errors share their mean weight. (The C
    code of ``model``'s GA library.)"""
    lib = library(model, data=data)
    e = np.ascontiguousarray(errors, dtype=np.float64)
    if e.ndim != 1 or e.size < 1:
        raise ValueError("errors must be a non-empty 1-D array")
    w = np.empty_like(e)
    order = np.empty(e.size, dtype=np.int32)
    _check(lib.ga_rank_weights(_ptr(e), e.size, float(selective_pressure), _ptr(w),
                               _ptr(order, ctypes.c_int32)), "rank_weights")
    return w


def sus(model: Model, weights, n: int, rng_u: float, *,
        data: Data | None = None) -> np.ndarray:
    """Stochastic universal sampling: the indices (in individual order, unshuffled) that ``n``
    equally spaced pointers ``(rng_u + i) * sum(w) / n`` hit on the cumulative weights. (The C
    code of ``model``'s GA library.)"""
    lib = library(model, data=data)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.size < 1:
        raise ValueError("weights must be a non-empty 1-D array")
    out = np.empty(int(n), dtype=np.int32)
    _check(lib.ga_sus(_ptr(w), w.size, int(n), float(rng_u), _ptr(out, ctypes.c_int32)), "sus")
    return out.astype(np.intp)


def vary(model: Model, bits, config: GAConfig = GAConfig(), seed: int = 0, *,
         data: Data | None = None) -> np.ndarray:
    """One generation's variation operators on bit strings (n, n_bits), exactly as the GA runs
    them: uniform crossover of the consecutive pairs (0, 1), (2, 3), ... with probability
    ``p_crossover``, then bit mutation with probability ``p_mutation`` (for tests; the C code
    of ``model``'s GA library)."""
    lib = library(model, data=data)
    words = np.ascontiguousarray(pack_bits(np.atleast_2d(bits), config))
    st = _state(lib, seed)
    cfg = _c_config(config, 1, False)
    _check(lib.ga_vary(ctypes.byref(cfg), ctypes.byref(st), words.shape[0],
                       _ptr(words, ctypes.c_uint64)), "vary")
    return unpack_bits(words, config)


def random_u64(model: Model, seed: int, n: int, *, data: Data | None = None) -> np.ndarray:
    """The first ``n`` draws of the GA's generator seeded with ``seed`` (for tests)."""
    lib = library(model, data=data)
    st = _state(lib, seed)
    out = np.empty(int(n), dtype=np.uint64)
    lib.ga_random_u64(ctypes.byref(st), int(n), _ptr(out, ctypes.c_uint64))
    return out


# --- the GA on the model -------------------------------------------------------------------------
def _state_vec(x, name: str = "x") -> np.ndarray:
    return as_array(x, (6,), f"{name} (a state (q, qdot))")


def predicted_fitness(model: Model, ref, p_task, fd, x, k: int, Kp, Kv, dt: float,
                      integrator: str = "euler",
                      config: GAConfig = GAConfig(), *,
                      data: Data | None = None) -> np.ndarray:
    """The GA's fitness [m] of gain sets ``Kp``, ``Kv`` ((3, 3) or (n, 3, 3)) at state ``x``
    and step ``k``: the predicted task-space error at ``k + H`` (see the module docstring)."""
    part, cfg, step, free, _ = _setup(model, config, integrator, data)
    lib = part.lib
    prob = _Problemdata(part, ref, p_task, fd, dt, step, free,
                        *_pose_model(model, config, data))
    kp = np.ascontiguousarray(np.reshape(Kp, (-1, 3, 3)), dtype=np.float64)
    kv = np.ascontiguousarray(np.reshape(Kv, (-1, 3, 3)), dtype=np.float64)
    if kp.shape != kv.shape:
        raise InvalidInputError(f"Kp {kp.shape} and Kv {kv.shape} differ in shape")
    xk = _state_vec(x)
    if not 0 <= k < prob.n:
        raise InvalidInputError(f"step k = {k} outside 0..{prob.n - 1}")
    out = np.empty(kp.shape[0])
    _check(lib.ga_eval_gains(ctypes.byref(cfg), ctypes.byref(prob.c), _ptr(xk), int(k),
                             kp.shape[0], _ptr(kp), _ptr(kv), _ptr(out)),
           "predicted_fitness", lib, cfg)
    return out


def optimize_step(model: Model, ref, p_task, fd, x, k: int, dt: float,
                  integrator: str = "euler", config: GAConfig = GAConfig(),
                  seed: int = 0, *, data: Data | None = None) -> StepResult:
    """The GA of one control step at state ``x`` and step ``k`` (the debug entry point of
    :func:`start`'s inner loop), with the per-generation trace of the elite's fitness."""
    part, cfg, step, free, _ = _setup(model, config, integrator, data)
    lib = part.lib
    prob = _Problemdata(part, ref, p_task, fd, dt, step, free,
                        *_pose_model(model, config, data))
    xk = _state_vec(x)
    if not 0 <= k < prob.n:
        raise InvalidInputError(f"step k = {k} outside 0..{prob.n - 1}")
    st = _state(lib, seed)
    kp, kv, best = np.empty(9), np.empty(9), np.empty(1)
    trace = np.empty(config.generations + 1)
    _check(lib.ga_optimize(ctypes.byref(cfg), ctypes.byref(prob.c), ctypes.byref(st), _ptr(xk),
                           int(k), _ptr(kp), _ptr(kv), _ptr(best), _ptr(trace)),
           "optimize_step", lib, cfg)
    return StepResult(kp.reshape(3, 3), kv.reshape(3, 3), float(best[0]), trace)


def start(plant: Plant, config: GAConfig, seed: int) -> Callable[[int, int], None]:
    """The GA's part of :func:`vgt_sym.closed_loop.simulate` (used by
    :class:`vgt_sym.controllers.GA`): at each step k the GA chooses the gains whose predicted
    error at ``k + H`` is smallest (fitness ``"oracle"`` or ``"causal"``, see the module
    docstring), then the plant advances with those gains and the real ``fd[k]`` through the
    generated step of the plant's integrator. The loop runs in C, chunk by chunk, carrying the
    generator's state (so a chunked run is bitwise one call); the library is the one of the
    plant's Data (``simulate(..., data=)``). Adds ``fitness`` (N - 1,), the
    predicted error of the chosen gains [m], ``horizon``, ``seed`` and ``objective`` to
    ``plant.extra``."""
    problem = plant.problem
    if problem.p_task is None:
        raise InvalidInputError("the GA controller needs the task path: give Problem(p_task=...) "
                                "the (N, 2) desired tool positions [m]")
    part, cfg, step, free, h = _setup(plant.model, config, plant.integrator, plant.data)
    lib = part.lib
    prob = _Problemdata(part, plant.ref, problem.p_task, problem.fd, plant.dt, step, free,
                        *_pose_model(plant.model, config, plant.data))
    st = _state(lib, seed)
    fit = np.full(plant.n_steps, np.nan)
    plant.extra.update(fitness=fit, horizon=h, seed=seed, objective=config.objective)
    x, F, kp, kv = plant.x, plant.F, plant.Kp, plant.Kv

    def advance(k0: int, k1: int) -> None:
        # A positive return is the step after which the state stopped being finite: the loop
        # stops there and simulate() reports the divergence from the states.
        _check(lib.ga_cfc_run(ctypes.byref(cfg), ctypes.byref(prob.c), ctypes.byref(st), k0, k1,
                              _ptr(x), _ptr(F), _ptr(kp), _ptr(kv), _ptr(fit)), "GA", lib, cfg)

    return advance
