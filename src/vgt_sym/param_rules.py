"""The geometry file's rules at run time, for :meth:`vgt_sym.Model.with_params`.

codegen/geometry.py checks a geometry file before deriving; the runtime never imports codegen,
so the same rules are written here for a parameter vector (``tests/test_parametric.py`` checks
that the two refuse the same values). Each rule names the parameter and what it needs:

* ``b``, ``d``, stroke limits: > 0 and <= 10 m; ``s<i>_min < s<i>_max``;
* viscous friction ``c``: >= 0 and <= 1e5 N s/m;
* masses ``m<k>``: > 0 and <= 1000 kg;
* ``rho_c<k>``: >= 0 and at most the link's length L (that actuator's ``s_max`` for bodies 2-7,
  ``2 d`` for the plate, body 8); ``I<k>``: >= 0 and at most ``m L^2``;
* the stroke box assembles somewhere: both triangles close at some point of a 9^3 grid.
"""

from __future__ import annotations

import itertools
from types import MappingProxyType

from .errors import InvalidInputError
from .manifest import BODY_IDS, BODY_KEYS

# The order of vgt_params' output and of the parametric family's input p (codegen/build.py).
PARAM_NAMES = ("b", "d", "s1_min", "s2_min", "s3_min", "s1_max", "s2_max", "s3_max", "c",
               *(f"{k}{bid}" for bid in BODY_IDS for k in BODY_KEYS))
BODY_NAMES = MappingProxyType({"2": "cylinder of s1", "3": "rod of s1", "4": "cylinder of s2",
                               "5": "rod of s2", "6": "cylinder of s3", "7": "rod of s3",
                               "8": "top plate"})
BODY_LINK = MappingProxyType({"2": 1, "3": 1, "4": 2, "5": 2, "6": 3, "7": 3, "8": None})
MAX_LENGTH = 10.0  # m
MAX_MASS = 1000.0  # kg
MAX_FRICTION = 1e5  # N s/m
GRID = 9  # points per stroke of the assembly check (geometry.py's assembly_fraction)


def _closes(a: float, b: float, c: float) -> bool:
    """Strict triangle inequality: sides a, b, c form a non-degenerate triangle."""
    return a + b > c and b + c > a and c + a > b


def assembles_somewhere(b: float, d: float, s_min, s_max, n: int = GRID) -> bool:
    """True if both triangles close at some point of an n^3 grid over the stroke box."""
    grids = [[lo + (hi - lo) * k / (n - 1) for k in range(n)] for lo, hi in zip(s_min, s_max)]
    return any(_closes(2 * b, s2, s3) and _closes(s3, 2 * d, s1)
               for s1, s2, s3 in itertools.product(*grids))


def check(values: dict[str, float], changed: frozenset[str] = frozenset()) -> None:
    """Raise :class:`InvalidInputError` for the first rule ``values`` (every name of
    :data:`PARAM_NAMES`, finite floats) breaks; ``changed``: the names the user passed (named
    in the message, so that a rule broken by a change says which one)."""
    v = values

    def fail(name: str, rule: str) -> None:
        given = "" if name in changed or not changed else " (unchanged; adjust it too)"
        raise InvalidInputError(f"with_params: {name} = {v[name]}{given} {rule}")

    for name in ("b", "d"):
        if not v[name] > 0:
            fail(name, "must be > 0 (a length in metres)")
        if not v[name] <= MAX_LENGTH:
            fail(name, f"is implausible: lengths must be at most {MAX_LENGTH:g} m (SI units)")
    for i in (1, 2, 3):
        lo, hi = f"s{i}_min", f"s{i}_max"
        if not v[lo] > 0:
            fail(lo, "must be > 0 (a stroke is a length in metres)")
        if not v[hi] <= MAX_LENGTH:
            fail(hi, f"is implausible: lengths must be at most {MAX_LENGTH:g} m (SI units)")
        if not v[lo] < v[hi]:
            fail(lo if lo in changed else hi, f"breaks the stroke limits of s{i}: {lo} = "
                 f"{v[lo]} must be smaller than {hi} = {v[hi]}")
    if not v["c"] >= 0:
        fail("c", "must be >= 0 (viscous friction, N s/m)")
    if not v["c"] <= MAX_FRICTION:
        fail("c", f"is implausible: viscous friction must be at most {MAX_FRICTION:g} N s/m")
    for bid in BODY_IDS:
        m, inertia, rho = f"m{bid}", f"I{bid}", f"rho_c{bid}"
        if not v[m] > 0:
            fail(m, f"must be > 0 (the mass of the {BODY_NAMES[bid]}, kg)")
        if not v[m] <= MAX_MASS:
            fail(m, f"is implausible: a body's mass must be at most {MAX_MASS:g} kg")
        for name in (inertia, rho):
            if not v[name] >= 0:
                fail(name, "must be >= 0")
        link = BODY_LINK[bid]
        if link is None:
            bound, bound_name = 2 * v["d"], f"2 d = {2 * v['d']}"
        else:
            bound, bound_name = v[f"s{link}_max"], f"s{link}_max = {v[f's{link}_max']}"
        if not v[rho] <= bound:
            fail(rho, f"is implausible: the centre of mass of the {BODY_NAMES[bid]} cannot be "
                 f"farther from its pivot than the link is long (rho_c <= {bound_name} m)")
        if not v[inertia] <= v[m] * bound**2:
            fail(inertia, f"is implausible: the {BODY_NAMES[bid]} would need a radius of "
                 f"gyration longer than its link (I <= m L^2 = {v[m] * bound**2:.6g} kg m^2 "
                 f"with L = {bound_name} m)")
    s_min = [v[f"s{i}_min"] for i in (1, 2, 3)]
    s_max = [v[f"s{i}_max"] for i in (1, 2, 3)]
    if not assembles_somewhere(v["b"], v["d"], s_min, s_max):
        raise InvalidInputError(
            f"with_params: the mechanism cannot be assembled anywhere in the stroke box: "
            f"triangle (A0, B0, B11) needs |s3 - s2| < 2b < s2 + s3 and triangle (A0, B11, A11) "
            f"needs |s3 - s1| < 2d < s1 + s3 (b = {v['b']}, d = {v['d']}, strokes {s_min} .. "
            f"{s_max}); change b, d or the stroke limits")


__all__ = ("PARAM_NAMES", "assembles_somewhere", "check")
