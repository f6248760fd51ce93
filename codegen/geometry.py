"""Read and validate the geometry/mass-properties TOML file (``codegen/geometry.toml``).

Every rule that a bad file can break is checked here, before any derivation starts, so that
``make codegen`` refuses the file with a message naming the key and the rule:

- The file is at most ``MAX_FILE_BYTES`` (64 KiB; the paper's file is 1.5 KiB), checked
  before it is read, so a huge file is neither read nor copied into the generated directory.
- Only the known tables and keys (``TABLES``, ``GEOMETRY_KEYS``, ``FRICTION_KEYS``,
  ``BODY_KEYS``): a typo such as ``mass`` for ``m``, a table such as ``[unknown_table]`` or a
  model this code does not have (``coulomb`` friction) would otherwise be ignored silently and
  the default used; they are refused naming the key, with the allowed keys as a hint.
- Every value a finite number (SI units), and physically plausible. The bounds are generous (a
  VGT module of the paper's kind is ~0.3 m and ~3 kg; these allow more than 30 times that), and
  only catch values that cannot describe this mechanism (a unit slip, a misplaced digit):
    * lengths ``b``, ``d``, stroke limits: > 0 and <= ``MAX_LENGTH`` = 10 m; ``s_min < s_max``;
    * viscous friction ``c``: >= 0 and <= ``MAX_FRICTION`` = 1e5 N s/m (the paper: 50);
    * body masses ``m``: > 0 and <= ``MAX_MASS`` = 1000 kg;
    * centre-of-mass distances ``rho_c``: >= 0 and no farther from the body's pivot than the
      body's link can be long, ``L`` = that actuator's ``s_max`` for a cylinder or rod (bodies
      2-7), ``2 d`` (the plate's width) for the top plate (body 8);
    * inertias ``I`` about the centre of mass: >= 0 and at most ``m L^2`` (a radius of
      gyration no larger than the link: a body that fits in a length ``L`` has ``I <= m L^2``).
- The stroke box assembles somewhere (both triangles close at some grid point).

The file's hash (:func:`canonical_sha256`) is of its parsed content, not its bytes, so an edit
of comments or spacing does not make generated code stale (MANIFEST_SCHEMA's definition).
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

BODY_IDS = ("2", "3", "4", "5", "6", "7", "8")
BODY_NAMES = {
    "2": "cylinder of s1",
    "3": "rod of s1",
    "4": "cylinder of s2",
    "5": "rod of s2",
    "6": "cylinder of s3",
    "7": "rod of s3",
    "8": "top plate",
}
# The link each body lies along: the actuator (its s_max bounds rho_c and the radius of gyration)
# or, for the plate, None (its width 2 d is the bound).
BODY_LINK = {"2": 1, "3": 1, "4": 2, "5": 2, "6": 3, "7": 3, "8": None}

GEOMETRY_KEYS = ("b", "d", "s1_min", "s1_max", "s2_min", "s2_max", "s3_min", "s3_max")
FRICTION_KEYS = ("c",)
BODY_KEYS = ("m", "I", "rho_c")
TABLES = ("geometry", "friction", "bodies")
# What each allowed key means, for the hint of an unknown-key message.
KEY_DOCS = {
    "geometry": "[geometry] b, d, s1_min .. s3_max",
    "friction": "[friction] c",
    "bodies": "[bodies.2] .. [bodies.8]",
    "b": "b (half base width, m)",
    "d": "d (half plate width, m)",
    "c": "c (viscous friction, N s/m; the model has no other friction)",
    "m": "m (mass, kg)",
    "I": "I (inertia about the centre of mass, kg m^2)",
    "rho_c": "rho_c (centre-of-mass distance from the pivot, m)",
}

MAX_FILE_BYTES = 64 * 1024
MAX_LENGTH = 10.0  # m
MAX_MASS = 1000.0  # kg
MAX_FRICTION = 1e5  # N s/m


def canonical_sha256(text: str) -> str:
    """sha256 of a geometry file's parsed content (MANIFEST_SCHEMA.md, format 2): comments,
    spacing and key order do not count, any change of a value does. The loader has its own copy
    of these lines; a test checks that the two agree."""
    data = tomllib.loads(text)
    canon = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canon.encode()).hexdigest()


class GeometryError(ValueError):
    """A geometry file breaks a rule; the message names the file, the key and the rule."""


@dataclass(frozen=True)
class Geometry:
    """The validated numbers of one geometry file (SI units), with the file's content hash."""

    b: float
    d: float
    s_min: tuple[float, float, float]
    s_max: tuple[float, float, float]
    c: float
    bodies: dict[str, dict[str, float]]
    source: str
    sha256: str  # canonical_sha256 of the file's text
    content: bytes = field(default=b"", repr=False, compare=False)  # the bytes validated

    def as_dict(self) -> dict:
        """Plain-JSON form, as stored in the manifest."""
        return {
            "b": self.b,
            "d": self.d,
            "s_min": list(self.s_min),
            "s_max": list(self.s_max),
            "c": self.c,
            "bodies": {k: dict(v) for k, v in self.bodies.items()},
        }


def _number(table: dict, key: str, where: str, path: Path) -> float:
    if key not in table:
        raise GeometryError(f"{path}: missing key '{where}.{key}'; add it (a number, SI units)")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GeometryError(f"{path}: '{where}.{key}' = {value!r} must be a number (SI units)")
    value = float(value)
    if not math.isfinite(value):
        raise GeometryError(f"{path}: '{where}.{key}' = {value} must be finite")
    return value


def _positive(value: float, name: str, path: Path, allow_zero: bool = False) -> None:
    if value < 0 or (value == 0 and not allow_zero):
        rule = "must be >= 0" if allow_zero else "must be > 0"
        raise GeometryError(f"{path}: '{name}' = {value} {rule}")


def _at_most(value: float, bound: float, name: str, path: Path, why: str) -> None:
    if not value <= bound:
        raise GeometryError(f"{path}: '{name}' = {value} is implausible: {why}")


def _no_unknown_keys(table: dict, allowed: tuple[str, ...], where: str, path: Path) -> None:
    """Refuse a key this model does not read (a typo would otherwise leave the default)."""
    for key in table:
        if key not in allowed:
            name = f"{where}.{key}" if where else key
            close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.5)
            hint = f"did you mean '{close[0]}'? " if close else ""
            kind = "table" if isinstance(table[key], dict) else "key"
            shown = f"[{name}]" if kind == "table" else f"'{name}'"
            raise GeometryError(
                f"{path}: unknown {kind} {shown}; {hint}allowed in "
                f"{f'[{where}]' if where else 'the file'}: "
                f"{'; '.join(KEY_DOCS.get(k, k) for k in allowed)}"
            )


def _closes(a: float, b: float, c: float) -> bool:
    """Strict triangle inequality: sides a, b, c form a non-degenerate triangle."""
    return a + b > c and b + c > a and c + a > b


def assembly_fraction(b: float, d: float, s_min, s_max, n: int = 9) -> float:
    """Fraction of an n^3 grid over the stroke box at which both triangles close."""
    grids = [[lo + (hi - lo) * k / (n - 1) for k in range(n)] for lo, hi in zip(s_min, s_max)]
    ok = sum(
        _closes(2 * b, s2, s3) and _closes(s3, 2 * d, s1)
        for s1, s2, s3 in itertools.product(*grids)
    )
    return ok / n**3


def load_geometry(path: str | Path) -> Geometry:
    """Read ``path`` and check every rule; raise :class:`GeometryError` naming key and rule."""
    path = Path(path)
    if not path.is_file():
        raise GeometryError(f"{path}: no such geometry file (pass GEOMETRY=path/to/file.toml)")
    # Size first, then read at most one byte more than allowed (the file may grow meanwhile).
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise GeometryError(
            f"{path}: {size} bytes is too large for a geometry file (at most {MAX_FILE_BYTES} "
            f"bytes); pass the TOML file of the geometry"
        )
    with path.open("rb") as fh:
        raw = fh.read(MAX_FILE_BYTES + 1)
    if len(raw) > MAX_FILE_BYTES:
        raise GeometryError(f"{path}: larger than {MAX_FILE_BYTES} bytes; not a geometry file")
    try:
        text = raw.decode("utf-8")
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise GeometryError(f"{path}: not valid TOML: {exc}") from exc

    _no_unknown_keys(data, TABLES, "", path)
    for table in TABLES:
        if not isinstance(data.get(table), dict):
            raise GeometryError(f"{path}: missing table [{table}]; see codegen/geometry.toml")
    geo, fric, bodies_raw = data["geometry"], data["friction"], data["bodies"]
    _no_unknown_keys(geo, GEOMETRY_KEYS, "geometry", path)
    _no_unknown_keys(fric, FRICTION_KEYS, "friction", path)

    length_rule = f"lengths must be at most {MAX_LENGTH:g} m (SI units: metres)"
    b = _number(geo, "b", "geometry", path)
    d = _number(geo, "d", "geometry", path)
    for name, value in (("b", b), ("d", d)):
        _positive(value, f"geometry.{name}", path)
        _at_most(value, MAX_LENGTH, f"geometry.{name}", path, length_rule)
    s_min, s_max = [], []
    for i in (1, 2, 3):
        lo = _number(geo, f"s{i}_min", "geometry", path)
        hi = _number(geo, f"s{i}_max", "geometry", path)
        _positive(lo, f"geometry.s{i}_min", path)
        _at_most(hi, MAX_LENGTH, f"geometry.s{i}_max", path, length_rule)
        if lo >= hi:
            raise GeometryError(
                f"{path}: stroke limits of s{i}: 'geometry.s{i}_min' = {lo} must be smaller "
                f"than 'geometry.s{i}_max' = {hi}"
            )
        s_min.append(lo)
        s_max.append(hi)

    c = _number(fric, "c", "friction", path)
    _positive(c, "friction.c", path, allow_zero=True)
    _at_most(c, MAX_FRICTION, "friction.c", path,
             f"viscous friction must be at most {MAX_FRICTION:g} N s/m (the paper's is 50)")

    unknown = sorted(set(bodies_raw) - set(BODY_IDS))
    if unknown:
        raise GeometryError(
            f"{path}: unknown bodies {unknown} in [bodies]; the VGT has bodies {list(BODY_IDS)}"
        )
    bodies: dict[str, dict[str, float]] = {}
    for bid in BODY_IDS:
        where = f"bodies.{bid}"
        if not isinstance(bodies_raw.get(bid), dict):
            raise GeometryError(
                f"{path}: missing table [{where}] ({BODY_NAMES[bid]}) with keys m, I, rho_c"
            )
        _no_unknown_keys(bodies_raw[bid], BODY_KEYS, where, path)
        body = {k: _number(bodies_raw[bid], k, where, path) for k in BODY_KEYS}
        _positive(body["m"], f"{where}.m", path)
        _positive(body["I"], f"{where}.I", path, allow_zero=True)
        _positive(body["rho_c"], f"{where}.rho_c", path, allow_zero=True)
        _at_most(body["m"], MAX_MASS, f"{where}.m", path,
                 f"a body's mass must be at most {MAX_MASS:g} kg (SI units: kilograms)")
        link = BODY_LINK[bid]
        if link is None:
            bound, bound_name = 2 * d, f"2 * geometry.d = {2 * d}"
        else:
            bound, bound_name = s_max[link - 1], f"geometry.s{link}_max = {s_max[link - 1]}"
        _at_most(body["rho_c"], bound, f"{where}.rho_c", path,
                 f"the centre of mass of the {BODY_NAMES[bid]} cannot be farther from its pivot "
                 f"than the link is long (rho_c <= {bound_name} m)")
        _at_most(body["I"], body["m"] * bound**2, f"{where}.I", path,
                 f"the {BODY_NAMES[bid]} would need a radius of gyration longer than its link "
                 f"(I <= m L^2 = {body['m'] * bound**2:.6g} kg m^2 with L = {bound_name} m)")
        bodies[bid] = body

    frac = assembly_fraction(b, d, s_min, s_max)
    if frac == 0.0:
        raise GeometryError(
            f"{path}: the mechanism cannot be assembled anywhere in the stroke box: triangle "
            f"(A0, B0, B11) needs |s3 - s2| < 2b < s2 + s3 and triangle (A0, B11, A11) needs "
            f"|s3 - s1| < 2d < s1 + s3 (b = {b}, d = {d}, strokes {s_min} .. {s_max}); "
            f"change 'geometry.b', 'geometry.d' or the stroke limits"
        )

    return Geometry(
        b=b,
        d=d,
        s_min=tuple(s_min),
        s_max=tuple(s_max),
        c=c,
        bodies=bodies,
        source=str(path),
        sha256=canonical_sha256(text),
        content=raw,
    )
