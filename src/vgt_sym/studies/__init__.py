"""The studies beyond the paper's single runs, one module each (the report's section "Beyond
the paper" and ``make studies``).

Every study module has the same three functions, so the report and the CLI treat them alike:

* ``compute(model, *, full=False, progress=None) -> dict``: runs the study and returns its
  results as plain JSON values (numbers, strings, lists, dicts). ``full=False`` is the report's
  quick form (seconds); ``full=True`` the complete study (``make studies``). ``progress`` is
  called as ``progress(done, total)``, ``progress(label, done, total)`` or
  ``progress(message)``.
* ``section(results) -> str``: the study's Markdown subsection (``### ...``), every number
  formatted from ``results``.
* ``figures(results, out_dir) -> list[pathlib.Path]``: its figures (matplotlib), written into
  ``out_dir``.

``vgt-sym studies --out DIR [--full]`` runs them and saves each one's record
(:func:`run_study`) as ``DIR/<study>.json``; ``vgt-sym report --studies DIR`` reads those
(checked against the model, :func:`load_results`) instead of computing the quick forms.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path

from ..errors import InvalidInputError

#: The study modules, in the report's order.
STUDIES = ("forces", "controllers", "ga_orientation", "model_error", "monte_carlo", "design")
RESULTS_FORMAT = 1
MAX_RESULTS_BYTES = 64 * 1024 * 1024


def model_digest(model) -> str:
    """sha256 of the model's manifest (canonical JSON): results are valid for this model
    only."""
    text = json.dumps(model.manifest, sort_keys=True, separators=(",", ":"), default=_plain)
    return hashlib.sha256(text.encode()).hexdigest()


def _plain(value):
    """JSON for the model's read-only containers (mapping proxies, frozen arrays)."""
    if isinstance(value, Mapping):
        return dict(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON: {type(value).__name__}")


def study(name: str):
    """The module of study ``name`` (one of :data:`STUDIES`)."""
    if name not in STUDIES:
        raise InvalidInputError(f"no study {name!r}: the studies are {', '.join(STUDIES)}")
    return importlib.import_module(f"{__name__}.{name}")


def run_study(name: str, model, *, full: bool = False,
              progress: Callable[[int, int], object] | None = None, **options) -> dict:
    """Run study ``name`` and return its results with what makes them checkable: ``study``,
    ``full``, ``model_sha256``, ``wall_s``, and the study's own ``results``. ``options``: the
    study's own keywords (e.g. the Monte-Carlo sweep's ``results_dir``, ``workers``)."""
    from .. import __version__

    t0 = time.perf_counter()
    results = study(name).compute(model, full=full, progress=_adapt(progress), **options)
    return {"format": RESULTS_FORMAT, "study": name, "full": bool(full),
            "vgt_sym": __version__, "model_sha256": model_digest(model),
            "wall_s": time.perf_counter() - t0, "results": results}


def _adapt(progress):
    """The studies report ``progress(done, total)``, ``progress(label, done, total)`` or
    ``progress(message)`` (a step starting): all reach ``progress(done, total)`` (a message
    counts as no progress)."""
    if progress is None:
        return None

    def adapted(*args):
        counts = args[-2:]
        if len(args) in (2, 3) and all(isinstance(a, int) for a in counts):
            progress(*counts)

    return adapted


def save_results(record: dict, path: Path) -> Path:
    """Write a :func:`run_study` record as JSON (NaN and inf as null: JSON has neither)."""
    path = Path(path)
    # keys in the study's order: its tables are printed in the order of its dicts
    path.write_text(json.dumps(_finite(record), indent=1) + "\n")
    return path


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def load_results(path: Path, model, name: str) -> dict:
    """The record of study ``name`` saved at ``path`` (by ``vgt-sym studies``), checked: its
    format, its study, and that it was computed on this very model (manifest digest). Refuses
    anything else naming what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"{path}: no such results file (vgt-sym studies --out DIR "
                                "writes one per study)")
    if path.stat().st_size > MAX_RESULTS_BYTES:
        raise InvalidInputError(f"{path}: larger than {MAX_RESULTS_BYTES} bytes")
    try:
        record = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"{path}: not JSON ({exc})") from None
    if not isinstance(record, dict):
        raise InvalidInputError(f"{path}: not a study results record (a JSON object)")
    for key, want in (("format", RESULTS_FORMAT), ("study", name),
                      ("model_sha256", model_digest(model))):
        if record.get(key) != want:
            what = ("the results of another model (rerun make studies after make codegen)"
                    if key == "model_sha256" else f"expected {want!r}")
            raise InvalidInputError(f"{path}: {key} is {record.get(key)!r}: {what}")
    if not isinstance(record.get("results"), dict):
        raise InvalidInputError(f"{path}: results must be a JSON object")
    return record


__all__ = ("STUDIES", "load_results", "model_digest", "run_study", "save_results", "study")
