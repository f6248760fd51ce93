"""The one input validator of vgt_sym: every public function checks its arrays here.

Inputs from users are untrusted: each check refuses what is not a finite real number (complex,
bool, strings, objects) with an :class:`~vgt_sym.errors.InvalidInputError` that names the
argument, the shape that was expected and what was wrong, in SI units. ``frozen`` is the one
helper that makes a read-only float64 copy (for constants of a ``Model`` or a result).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np

from .errors import InvalidInputError

ON_INVALID = ("raise", "mask")


def _element_fault(x) -> str | None:
    """What, among the elements of a (nested) sequence or object array, is not a real number.

    NumPy would turn ``[0.3, True]`` into ``[0.3, 1.0]`` and ``[0.3, None]`` into ``[0.3, nan]``
    without a word, so the element types are looked at before any conversion.
    """
    try:
        items = np.asarray(x, dtype=object).ravel().tolist()
    except Exception:  # noqa: BLE001 - e.g. a ragged sequence: the float conversion says why
        return None
    for kind in set(map(type, items)):
        if issubclass(kind, bool | np.bool_):
            return "holds booleans (True is not taken as 1.0)"
        if not issubclass(kind, numbers.Real):
            example = next(e for e in items if type(e) is kind)
            if example is None:
                return "holds None"
            if issubclass(kind, numbers.Complex):
                return f"holds complex numbers ({example!r}); pass x.real if that is meant"
            return f"holds a {kind.__name__} ({example!r:.40})"
    return None


def _real_array(x, name: str) -> np.ndarray:
    """``x`` as a float64 array, refusing anything that is not real numbers (bool included)."""
    if x is None:
        raise InvalidInputError(f"{name} is None; pass an array of real numbers (SI units)")
    if isinstance(x, np.ndarray) and x.dtype.kind != "O":
        a = x
    else:
        fault = _element_fault(x)
        if fault is not None:
            raise InvalidInputError(f"{name} {fault}; pass real numbers (SI units)")
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as exc:
            raise InvalidInputError(
                f"{name} must be an array of real numbers (SI units): {exc}"
            ) from exc
    if a.dtype.kind == "b":
        raise InvalidInputError(f"{name} holds booleans; pass real numbers (SI units)")
    if a.dtype.kind == "c":
        raise InvalidInputError(
            f"{name} holds complex numbers; pass real numbers (SI units), e.g. x.real"
        )
    if a.dtype.kind not in "iuf":
        raise InvalidInputError(
            f"{name} must hold real numbers (SI units); got an array of dtype {a.dtype}"
        )
    return np.asarray(a, dtype=np.float64, order="C")  # C-ordered; a scalar stays 0-d


def _bad_rows_message(name: str, a: np.ndarray, bad: np.ndarray) -> str:
    rows = np.flatnonzero(bad)
    return (f"{name} holds NaN or inf in {len(rows)} row(s), first at row {rows[0]}: "
            f"{a[rows[0]].tolist()}")


def _bad_element_message(name: str, a: np.ndarray) -> str:
    bad = ~np.isfinite(a)
    idx = np.unravel_index(int(np.flatnonzero(bad)[0]), a.shape)
    where = f" in {int(bad.sum())} element(s), first at index {tuple(int(i) for i in idx)}" \
        if a.ndim else ""
    return f"{name} holds NaN or inf{where}: {float(a[idx])}; pass finite numbers"


def as_rows(x, n: int, name: str, *, finite: bool = True,
            rows: int | None = None) -> tuple[np.ndarray, bool]:
    """``(N, n)`` C-ordered float64 rows of ``x`` and whether ``x`` was one state ``(n,)``.

    No copy when ``x`` already is such an array. ``finite=False`` lets NaN/inf through (for
    callers that mask invalid rows); ``rows`` requires that many rows.
    """
    a = _real_array(x, name)
    single = a.ndim == 1
    if single:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != n or (rows is not None and a.shape[0] != rows):
        want = f"({n},) or (N, {n})" if rows is None else f"({rows}, {n})"
        raise InvalidInputError(f"{name} has shape {np.shape(x)}; expected {want} in SI units")
    if finite and not np.isfinite(a).all():  # the whole-array test is ~20x cheaper per row
        raise InvalidInputError(_bad_rows_message(name, a, ~np.isfinite(a).all(axis=1)))
    return a, single


def as_array(x, shape: Sequence[int | None], name: str, *, finite: bool = True) -> np.ndarray:
    """A float64 array of ``shape`` (``None`` for any length on that axis), checked finite."""
    a = _real_array(x, name)
    ok = a.ndim == len(shape) and all(w is None or w == s for w, s in zip(shape, a.shape))
    if not ok:
        want = "(" + ", ".join("N" if w is None else str(w) for w in shape) + \
            ("," if len(shape) == 1 else "") + ")"
        raise InvalidInputError(f"{name} has shape {a.shape}; expected {want} in SI units")
    if finite and not np.isfinite(a).all():
        raise InvalidInputError(_bad_element_message(name, a))
    return a


def as_float(x, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    """One finite real number (not a bool), optionally > 0 or >= 0."""
    if isinstance(x, bool | np.bool_) or not isinstance(x, numbers.Real):
        raise InvalidInputError(f"{name} = {x!r} must be a real number")
    v = float(x)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} = {v} must be finite")
    if positive and not v > 0:
        raise InvalidInputError(f"{name} = {v} must be > 0")
    if nonnegative and not v >= 0:
        raise InvalidInputError(f"{name} = {v} must be >= 0")
    return v


def as_int(x, name: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """One integer (not a bool, not a float such as 30.5), inside [minimum, maximum]."""
    if isinstance(x, bool | np.bool_) or not isinstance(x, numbers.Integral):
        raise InvalidInputError(f"{name} = {x!r} must be a whole number")
    v = int(x)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        lo = "-inf" if minimum is None else minimum
        hi = "inf" if maximum is None else maximum
        raise InvalidInputError(f"{name} = {v} must lie in [{lo}, {hi}]")
    return v


#: The largest seed. One rule for every random generator of vgt_sym (NumPy's for the disturbance,
#: the GA's xoshiro256** seeded by splitmix64): a seed is a whole number in [0, 2**63 - 1], which
#: fits an int64 everywhere (C, NumPy, JSON readers) and needs no reduction modulo 2**64.
SEED_MAX = 2**63 - 1


def as_seed(x, name: str = "seed") -> int:
    """A seed of a random generator: a whole number (not a bool) in [0, 2**63 - 1]."""
    try:
        return as_int(x, name, minimum=0, maximum=SEED_MAX)
    except InvalidInputError:  # the same check, said with the range as people write it
        raise InvalidInputError(
            f"{name} must be a whole number in [0, 2**63 - 1], not {x!r}") from None


def as_times(t, name: str = "t", *, min_samples: int = 2) -> np.ndarray:
    """Sample times (N,) [s]: finite, strictly increasing, at least ``min_samples``."""
    a = as_array(t, (None,), name)
    if a.shape[0] < min_samples:
        raise InvalidInputError(f"{name} must have at least {min_samples} samples, "
                                f"got {a.shape[0]}")
    steps = np.diff(a)
    if a.shape[0] > 1 and not (steps > 0).all():
        k = int(np.flatnonzero(~(steps > 0))[0])
        raise InvalidInputError(
            f"{name} must be strictly increasing, but {name}[{k + 1}] = {float(a[k + 1])!r} s "
            f"follows {name}[{k}] = {float(a[k])!r} s"
        )
    return a


def check_on_invalid(on_invalid: str) -> str:
    """``on_invalid`` must be ``"raise"`` or ``"mask"``."""
    if on_invalid not in ON_INVALID:
        raise InvalidInputError(f"on_invalid must be 'raise' or 'mask', not {on_invalid!r}")
    return on_invalid


def check_choice(value, choices: Sequence[str], name: str) -> str:
    """``value`` must be one of ``choices`` (strings)."""
    if not isinstance(value, str) or value not in choices:
        raise InvalidInputError(f"{name} must be one of {list(choices)}, not {value!r}")
    return value


def as_real(x, name: str, *, finite: bool = True) -> np.ndarray:
    """A float64 array of real numbers of any shape (scalars too), checked finite.

    The NaN/inf message names the first bad element by its index.
    """
    a = _real_array(x, name)
    if finite and not np.isfinite(a).all():
        raise InvalidInputError(_bad_element_message(name, a))
    return a


def frozen(a, dtype=np.float64) -> np.ndarray:
    """A read-only copy of ``a``, float64 unless ``dtype`` says otherwise (constants of a Model,
    arrays of a result)."""
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


__all__ = (
    "ON_INVALID",
    "SEED_MAX",
    "as_array",
    "as_float",
    "as_int",
    "as_real",
    "as_rows",
    "as_seed",
    "as_times",
    "check_choice",
    "check_on_invalid",
    "frozen",
)
