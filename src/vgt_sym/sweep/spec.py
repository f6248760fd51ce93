"""The sweep spec: a TOML file naming a study and its axes, validated field by field.

```toml
[sweep]
study = "run"                     # run | resolve | workspace
description = "optional text"
[axes]
case = ["case1", "case2"]         # a list of values
controller = "fixed"              # one value (an axis of one point)
seed = { range = [0, 200] }       # whole numbers a, a+1, ..., b-1 (also [a, b, step])
b = { linspace = [0.13, 0.15, 5] }  # n numbers from a to b, ends included
```

The tasks are the Cartesian product of the axes in the file's order (the last axis varies
fastest); task ``i`` is the i-th point of that product, so the same spec always gives the same
task numbers (resume relies on it).

**The axis table** (:func:`axis_table`) is derived, not listed: for ``run`` every keyword of
:func:`vgt_sym.cases.run_case` (case, controller, integrator, seed, dt, kp, kv, lqr, and any
keyword added to it later), for ``resolve`` ``case``, ``dt`` and every keyword of
:func:`vgt_sym.redundancy.resolve` (method, grid_step, ...), and for every study the design
parameters of :meth:`vgt_sym.Model.with_params` (:data:`~vgt_sym.param_rules.PARAM_NAMES`: b,
d, the strokes, each body's m, I, rho_c, the friction c). A design point runs its study on
``model.with_params(...)``. Values of the axes named in :data:`VALUE_RULES` are checked here
(a typo in a controller name is refused before any task runs); a keyword without a rule takes
any TOML scalar, list of numbers or table, and the study's own validation decides per task (a
refused value is a failed row with its error).
"""

from __future__ import annotations

import hashlib
import inspect
import itertools
import json
import math
import numbers
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from ..errors import InvalidInputError
from ..param_rules import PARAM_NAMES
from ..validate import as_float, as_seed

STUDIES = ("run", "resolve", "workspace")
SPEC_FORMAT = 1  #: version of the canonical form (its hash identifies a sweep's results)
MAX_SPEC_BYTES = 1 << 20  #: a spec file larger than 1 MiB is refused before parsing
MAX_AXES = 64
MAX_VALUES = 10_000  #: values of one axis
MAX_TASKS = 200_000  #: points of the product
MAX_STRING = 200  #: characters of one string value
MAX_LIST = 9  #: numbers of one list value (a 3 x 3 gain matrix row by row)
MAX_TABLE = 16  #: keys of one table value (e.g. the LQR weights)
# Keywords of the study functions that are not axes: the model, the arrays a case makes,
# reuse, callbacks and working memory.
NOT_AXES = frozenset({"model", "t", "p", "v", "a", "resolved", "progress", "data"})
SWEEP_KEYS = ("study", "description")
#: Column types of the axes (one per axis, from its values).
COLUMN_TYPES = ("bool", "int", "float", "str", "json")


def _choice(choices: Callable[[], tuple]) -> Callable[[object, str], object]:
    def check(value, where: str):
        allowed = tuple(choices())
        if not isinstance(value, str) or value not in allowed:
            raise InvalidInputError(f"{where} = {value!r} is not allowed: one of "
                                    f"{', '.join(map(repr, allowed))}")
        return value
    return check


def _cases() -> tuple:
    from ..trajectories import CASES

    return tuple(sorted(CASES))


def _controllers() -> tuple:
    from ..cases import CONTROLLERS

    return CONTROLLERS


def _methods() -> tuple:
    from ..redundancy import METHODS

    return tuple(METHODS)


def _seed(value, where: str):
    return as_seed(value, where)


def _positive(value, where: str):
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidInputError(f"{where} = {value!r} must be a number")
    as_float(value, where, positive=True)
    return value


def _gain(value, where: str):
    numbers_ = value if isinstance(value, list) else [value]
    if len(numbers_) not in (1, 9):
        raise InvalidInputError(f"{where} must be one number (a diagonal gain) or a list of "
                                f"nine (the 3 x 3 matrix row by row), not {len(numbers_)}")
    for x in numbers_:
        if isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(x):
            raise InvalidInputError(f"{where} holds {x!r}: gains are finite numbers")
    if len(numbers_) == 1 and numbers_[0] < 0:
        raise InvalidInputError(f"{where} = {numbers_[0]!r}: a diagonal gain must be >= 0")
    return value


def _string(value, where: str):
    if not isinstance(value, str):
        raise InvalidInputError(f"{where} = {value!r} must be a string")
    return value


def _design(value, where: str):
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidInputError(f"{where} = {value!r} must be a number (a design parameter, SI "
                                "units); whether the design assembles is checked per task")
    as_float(value, where)
    return value


#: Value rules of the axes that have one (the rest: see the module docstring). The integrator
#: is checked against the loaded model's generated integrators when the sweep starts.
VALUE_RULES = MappingProxyType({
    "case": _choice(_cases), "controller": _choice(_controllers), "method": _choice(_methods),
    "seed": _seed, "dt": _positive, "grid_step": _positive, "kp": _gain, "kv": _gain,
    "integrator": _string,
})


@dataclass(frozen=True)
class Axis:
    """One axis a study takes: ``kind`` "setting" (a keyword of the study's function) or
    "design" (a parameter of ``with_params``); ``check(value, where)`` validates one value."""

    name: str
    kind: str
    check: Callable[[object, str], object] | None


def _keywords(fn) -> list[str]:
    return [n for n, p in inspect.signature(fn).parameters.items()
            if n not in NOT_AXES and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def study_settings(study: str) -> tuple[str, ...]:
    """The setting axes of ``study``, derived from the signature of the function it calls."""
    if study == "run":
        from ..cases import run_case

        return tuple(_keywords(run_case))
    if study == "resolve":
        from ..redundancy import resolve

        return ("case", "dt", *(n for n in _keywords(resolve) if n not in ("case", "dt")))
    if study == "workspace":
        return ()
    raise InvalidInputError(f"unknown study {study!r}: one of {', '.join(STUDIES)}")


def required_settings(study: str) -> tuple[str, ...]:
    """The settings ``study`` cannot do without (keywords without a default): ``case``."""
    if study == "run":
        from ..cases import run_case

        return tuple(n for n, p in inspect.signature(run_case).parameters.items()
                     if n not in NOT_AXES and p.default is p.empty)
    return ("case",) if study == "resolve" else ()


def axis_table(study: str) -> MappingProxyType[str, Axis]:
    """Every axis ``study`` takes: its settings (:func:`study_settings`), then the design
    parameters (:data:`~vgt_sym.param_rules.PARAM_NAMES`)."""
    table = {n: Axis(n, "setting", VALUE_RULES.get(n)) for n in study_settings(study)}
    for n in PARAM_NAMES:
        table.setdefault(n, Axis(n, "design", _design))
    return MappingProxyType(table)


@dataclass(frozen=True)
class Spec:
    """A validated sweep spec: the study, its axes (name -> values, in order), the hash."""

    study: str
    axes: tuple[tuple[str, tuple], ...]
    description: str = ""
    source: str = ""  # the spec file's text (kept beside the results)
    origin: str = ""  # where it came from (a path), for messages

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.axes)

    @property
    def n_tasks(self) -> int:
        return math.prod(len(v) for _, v in self.axes)

    def design_axes(self) -> tuple[str, ...]:
        table = axis_table(self.study)
        return tuple(n for n in self.names if table[n].kind == "design")

    def canonical(self) -> str:
        """The spec as canonical JSON: what its hash is of (the description and the file's
        formatting and comments do not change it; the order of axes and values does)."""
        return json.dumps({"format": SPEC_FORMAT, "study": self.study,
                           "axes": [[n, list(v)] for n, v in self.axes]},
                          sort_keys=True, separators=(",", ":"), allow_nan=False)

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.canonical().encode()).hexdigest()

    def point(self, task: int) -> dict:
        """The settings of task ``task`` (its index in the product), name -> value."""
        if not 0 <= task < self.n_tasks:
            raise IndexError(f"task {task} outside 0..{self.n_tasks - 1}")
        out = {}
        for name, values in reversed(self.axes):
            task, k = divmod(task, len(values))
            out[name] = values[k]
        return dict(reversed(list(out.items())))

    def points(self) -> Iterator[dict]:
        """Every point, in task order."""
        for combo in itertools.product(*(v for _, v in self.axes)):
            yield dict(zip(self.names, combo))

    def column_type(self, name: str) -> str:
        """The column type of axis ``name`` (:data:`COLUMN_TYPES`): lists and tables are
        stored as their JSON text; whole numbers mixed with real ones are real."""
        values = dict(self.axes)[name]
        kinds = {_kind(v) for v in values}
        if kinds == {"int", "float"}:
            return "float"
        (kind,) = kinds
        return kind


def _kind(value) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    return "json"


def _plain_value(value, where: str):
    """A TOML value allowed as an axis value: a scalar, a short list of numbers, or a small
    table of scalars. Dates, nested lists and long strings are refused."""
    if isinstance(value, bool | int):
        if not isinstance(value, bool) and abs(value) > 2**63 - 1:
            raise InvalidInputError(f"{where} = {value}: whole numbers must fit 64 bits")
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InvalidInputError(f"{where} = {value}: numbers must be finite")
        return value
    if isinstance(value, str):
        if len(value) > MAX_STRING:
            raise InvalidInputError(f"{where}: a string of {len(value)} characters (at most "
                                    f"{MAX_STRING})")
        return value
    if isinstance(value, list):
        if len(value) > MAX_LIST:
            raise InvalidInputError(f"{where}: a list value of {len(value)} items (at most "
                                    f"{MAX_LIST} numbers)")
        for x in value:
            if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
                raise InvalidInputError(f"{where}: a list value holds {x!r}; list values are "
                                        "finite numbers (e.g. a gain matrix row by row)")
        return list(value)
    if isinstance(value, dict):
        if len(value) > MAX_TABLE:
            raise InvalidInputError(f"{where}: a table value of {len(value)} keys (at most "
                                    f"{MAX_TABLE})")
        out = {}
        for k, v in value.items():
            if isinstance(v, list | dict):
                raise InvalidInputError(f"{where}.{k}: a table value holds only strings, "
                                        "numbers and booleans")
            out[k] = _plain_value(v, f"{where}.{k}")
        return out
    raise InvalidInputError(f"{where} = {value!r}: a {type(value).__name__} is not an allowed "
                            "value (strings, numbers, booleans, lists of numbers, tables)")


def _axis_values(name: str, raw, axis: Axis) -> tuple:
    where = f"axes.{name}"
    if isinstance(raw, dict) and set(raw) & {"range", "linspace"}:
        if len(raw) != 1:
            raise InvalidInputError(f"{where}: a generated axis is {{ range = [a, b] }} or "
                                    f"{{ linspace = [a, b, n] }} alone, not keys "
                                    f"{sorted(raw)}")
        values = _generated(where, *next(iter(raw.items())))
    elif isinstance(raw, list):
        if not raw:
            raise InvalidInputError(f"{where} is an empty list: give at least one value")
        values = raw
    else:
        values = [raw]  # one value: an axis of one point
    if len(values) > MAX_VALUES:
        raise InvalidInputError(f"{where} has {len(values)} values (at most {MAX_VALUES})")
    out = []
    for k, v in enumerate(values):
        at = f"{where}[{k}]" if len(values) > 1 else where
        v = _plain_value(v, at)
        if axis.check is not None:
            axis.check(v, at)
        out.append(v)
    kinds = {_kind(v) for v in out}
    if len(kinds) > 1 and kinds != {"int", "float"}:
        raise InvalidInputError(f"{where} mixes value types ({', '.join(sorted(kinds))}): one "
                                "axis holds one kind of value")
    canon = [json.dumps(v, sort_keys=True) for v in out]
    if len(set(canon)) != len(canon):
        dup = next(c for c in canon if canon.count(c) > 1)
        raise InvalidInputError(f"{where} lists the value {dup} twice (each point once)")
    return tuple(out)


def _generated(where: str, how: str, args) -> list:
    if how == "range":
        if (not isinstance(args, list) or len(args) not in (2, 3)
                or any(isinstance(a, bool) or not isinstance(a, int) for a in args)):
            raise InvalidInputError(f"{where}: range = [a, b] or [a, b, step] takes whole "
                                    f"numbers (a, a + step, ... below b), not {args!r}")
        if len(args) == 3 and args[2] == 0:
            raise InvalidInputError(f"{where}: range step must not be 0")
        r = range(*args)
        if len(r) > MAX_VALUES:
            raise InvalidInputError(f"{where}: range gives {len(r)} values (at most "
                                    f"{MAX_VALUES})")
        if not r:
            raise InvalidInputError(f"{where}: range = {args} is empty")
        return list(r)
    if (not isinstance(args, list) or len(args) != 3
            or any(isinstance(a, bool) or not isinstance(a, int | float) for a in args[:2])
            or isinstance(args[2], bool) or not isinstance(args[2], int)):
        raise InvalidInputError(f"{where}: linspace = [a, b, n] takes two numbers and a whole "
                                f"number of points, not {args!r}")
    a, b, n = float(args[0]), float(args[1]), args[2]
    if not (math.isfinite(a) and math.isfinite(b)) or not 1 <= n <= MAX_VALUES:
        raise InvalidInputError(f"{where}: linspace = {args}: finite ends and 1 <= n <= "
                                f"{MAX_VALUES} points")
    if n == 1:
        return [a]
    # a + k (b - a) / (n - 1), ends exact: numpy.linspace's values, without NumPy
    return [a if k == 0 else b if k == n - 1 else a + k * (b - a) / (n - 1) for k in range(n)]


def parse(data: dict, source: str = "<spec>") -> Spec:
    """Validate a parsed spec (the dict ``tomllib`` gives) into a :class:`Spec`; every fault is
    an :class:`InvalidInputError` naming ``source``, the field and what is allowed."""
    try:
        return _parse(data)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{source}: {exc}") from None


def _parse(data: dict) -> Spec:
    if not isinstance(data, dict):
        raise InvalidInputError("a spec is a TOML document with the tables [sweep] and [axes]")
    unknown = sorted(set(data) - {"sweep", "axes"})
    if unknown:
        raise InvalidInputError(f"unknown table or key {unknown[0]!r}: a spec has [sweep] "
                                "(study, description) and [axes]")
    head = data.get("sweep")
    if not isinstance(head, dict):
        raise InvalidInputError("missing table [sweep] with study = \"run\" | \"resolve\" | "
                                "\"workspace\"")
    bad = sorted(set(head) - set(SWEEP_KEYS))
    if bad:
        raise InvalidInputError(f"sweep.{bad[0]} is not a field of [sweep] (allowed: "
                                f"{', '.join(SWEEP_KEYS)})")
    study = head.get("study")
    if study not in STUDIES:
        raise InvalidInputError(f"sweep.study = {study!r} is not a study: one of "
                                f"{', '.join(map(repr, STUDIES))}")
    description = head.get("description", "")
    if not isinstance(description, str) or len(description) > 2000:
        raise InvalidInputError("sweep.description must be a string of at most 2000 "
                                "characters")
    raw_axes = data.get("axes", {})
    if not isinstance(raw_axes, dict):
        raise InvalidInputError("axes must be a table: [axes] with one key per axis")
    if len(raw_axes) > MAX_AXES:
        raise InvalidInputError(f"{len(raw_axes)} axes (at most {MAX_AXES})")
    table = axis_table(study)
    axes = []
    for name, raw in raw_axes.items():
        if name not in table:
            settings = [n for n, a in table.items() if a.kind == "setting"]
            raise InvalidInputError(
                f"axes.{name} is not an axis of study {study!r}: its settings are "
                f"{', '.join(settings) or '(none)'}; its design parameters are "
                f"{', '.join(PARAM_NAMES)}")
        axes.append((name, _axis_values(name, raw, table[name])))
    missing = [n for n in required_settings(study) if n not in dict(axes)]
    if missing:
        raise InvalidInputError(f"study {study!r} needs the axis {missing[0]!r} (e.g. "
                                f"{missing[0]} = [\"case1\", \"case2\"] in [axes])")
    spec = Spec(study, tuple(axes), description)
    if spec.n_tasks > MAX_TASKS:
        raise InvalidInputError(f"the axes give {spec.n_tasks} tasks (at most {MAX_TASKS}: "
                                "split the sweep)")
    return spec


def load(path: str | Path) -> Spec:
    """Read and validate the spec file ``path`` (UTF-8 TOML, at most 1 MiB; nothing in it is
    evaluated)."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"{path}: no such spec file" if not path.exists() else
                                f"{path} is not a file: give a sweep spec (TOML)")
    size = path.stat().st_size
    if size > MAX_SPEC_BYTES:
        raise InvalidInputError(f"{path}: {size} bytes, more than a spec may have "
                                f"({MAX_SPEC_BYTES} bytes)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidInputError(f"{path}: not UTF-8 ({exc.reason} at byte {exc.start})") \
            from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"{path}: not valid TOML: {exc}") from None
    spec = parse(data, str(path))
    return Spec(spec.study, spec.axes, spec.description, text, str(path))


__all__ = ("MAX_TASKS", "STUDIES", "VALUE_RULES", "Axis", "Spec", "axis_table", "load", "parse",
           "study_settings")
