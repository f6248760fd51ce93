"""Read and validate the geometry/mass-properties TOML file (``codegen/geometry.toml``).

Every rule that a bad file can break is checked here, before any derivation starts, so that
``make codegen`` refuses the file with a message naming the key and the rule.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import tomllib
from dataclasses import dataclass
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
    sha256: str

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
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise GeometryError(f"{path}: not valid TOML: {exc}") from exc

    for table in ("geometry", "friction", "bodies"):
        if not isinstance(data.get(table), dict):
            raise GeometryError(f"{path}: missing table [{table}]; see codegen/geometry.toml")
    geo, fric, bodies_raw = data["geometry"], data["friction"], data["bodies"]

    b = _number(geo, "b", "geometry", path)
    d = _number(geo, "d", "geometry", path)
    _positive(b, "geometry.b", path)
    _positive(d, "geometry.d", path)
    s_min, s_max = [], []
    for i in (1, 2, 3):
        lo = _number(geo, f"s{i}_min", "geometry", path)
        hi = _number(geo, f"s{i}_max", "geometry", path)
        _positive(lo, f"geometry.s{i}_min", path)
        if lo >= hi:
            raise GeometryError(
                f"{path}: stroke limits of s{i}: 'geometry.s{i}_min' = {lo} must be smaller "
                f"than 'geometry.s{i}_max' = {hi}"
            )
        s_min.append(lo)
        s_max.append(hi)

    c = _number(fric, "c", "friction", path)
    _positive(c, "friction.c", path, allow_zero=True)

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
        body = {k: _number(bodies_raw[bid], k, where, path) for k in ("m", "I", "rho_c")}
        _positive(body["m"], f"{where}.m", path)
        _positive(body["I"], f"{where}.I", path, allow_zero=True)
        _positive(body["rho_c"], f"{where}.rho_c", path, allow_zero=True)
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
        sha256=hashlib.sha256(raw).hexdigest(),
    )
