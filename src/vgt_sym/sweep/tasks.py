"""One task of a sweep: one point of the spec -> one row of results.

:func:`evaluate` runs the study of a point on the loaded model (or on
``model.with_params(...)`` for the point's design parameters) exactly as the single command
does (``vgt-sym run`` -> :func:`vgt_sym.cases.run_case`; ``vgt-sym resolve`` ->
:func:`vgt_sym.redundancy.resolve_trajectory` of the case sampled at dt; ``vgt-sym workspace``
-> :func:`vgt_sym.workspace.summary`), so a row equals that command's ``--json`` bit for bit.
Whatever the study raises (a design that does not assemble, a refused value, a diverged loop)
becomes a row with ``status = "failed"`` and the error: a failed point never stops a sweep.

:func:`worker_task` is what a Dask worker runs: it loads the client's generated model once per
worker process (kept on the worker object, not in a module global) and checks that it is the
same model (manifest hash) before evaluating.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path
from types import MappingProxyType

from ..errors import GeneratedCodeError, SweepWorkerError
from ..param_rules import PARAM_NAMES

#: The metric columns of each study, in order, with their column types (the rest of what a
#: study returns that is a plain scalar goes into the row's ``extra`` JSON text).
METRICS = MappingProxyType({
    "run": (("max_error_mm", "float"), ("rms_error_mm", "float"), ("max_force_N", "float"),
            ("max_theta_error_deg", "float"), ("sim_wall_s", "float"), ("wall_s", "float")),
    "resolve": (("max_cost", "float"), ("mean_cost", "float"), ("min_margin_mm", "float"),
                ("n_active", "int"), ("n_jumps", "int"), ("theta_min_deg", "float"),
                ("theta_max_deg", "float"), ("ipopt_status", "str"),
                ("ipopt_iterations", "int"), ("wall_s", "float")),
    "workspace": (("theta_min_deg", "float"), ("theta_max_deg", "float"), ("area_mm2", "float"),
                  ("perimeter_mm", "float"), ("wall_s", "float")),
})
#: Metrics that are wall-clock times: the only ones that differ between a row and its rerun.
TIMINGS = frozenset({"wall_s", "sim_wall_s"})
STATUS_OK = "ok"
STATUS_FAILED = "failed"


def manifest_sha256(model) -> str:
    """sha256 of the model's manifest.json: which generated model a row was computed with."""
    return hashlib.sha256((Path(model.generated_dir) / "manifest.json").read_bytes()).hexdigest()


def one_line(exc: BaseException) -> str:
    """An error as one line (a KeyError's message without its quotes)."""
    text = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
    return " ".join(str(text).split()) or type(exc).__name__


def _run(model, settings: dict) -> dict:
    from ..cases import run_case

    r = run_case(model, **settings)
    out = dict(r.metrics)
    out["left_strokes"] = bool(r.sim.left_strokes)
    if r.sim.stroke_exit is not None:
        out["stroke_exit"] = str(r.sim.stroke_exit)
    return out


def _resolve(model, settings: dict) -> dict:
    from .. import redundancy
    from ..trajectories import CASES

    settings = dict(settings)
    case = settings.pop("case")
    dt = settings.pop("dt", 1e-3)
    r = redundancy.resolve_trajectory(model, CASES[case](dt), **settings)
    out = r.summary()
    out["theta_min_deg"], out["theta_max_deg"] = out.pop("theta_range_deg")
    return out


def _workspace(model, settings: dict) -> dict:
    from .. import workspace

    t0 = time.perf_counter()
    out = workspace.summary(model)
    out["wall_s"] = time.perf_counter() - t0
    return out


#: The function of each study: (model, settings) -> its results.
STUDY_FUNCTIONS = MappingProxyType({"run": _run, "resolve": _resolve, "workspace": _workspace})


def _scalar(v) -> bool:
    return v is None or isinstance(v, bool | int | float | str)


def evaluate(model, study: str, point: dict) -> dict:
    """The row of ``point`` (axis name -> value): ``status``, ``error_kind``, ``error``, the
    study's :data:`METRICS` (None where failed or absent) and ``extra`` (JSON text of the other
    scalars the study returned)."""
    design = {k: v for k, v in point.items() if k in PARAM_NAMES}
    settings = {k: v for k, v in point.items() if k not in design}
    row = {"status": STATUS_OK, "error_kind": None, "error": None}
    try:
        target = model.with_params(**design) if design else model
        result = STUDY_FUNCTIONS[study](target, settings)
    except Exception as exc:  # noqa: BLE001 - every failure of a point is its row
        row.update(status=STATUS_FAILED, error_kind=type(exc).__name__, error=one_line(exc))
        result = {}
    names = [n for n, _ in METRICS[study]]
    for n in names:
        v = result.get(n)
        row[n] = v if _scalar(v) and not (isinstance(v, float) and math.isnan(v)) else None
    extra = {k: v for k, v in result.items() if k not in names and _scalar(v)
             and not (isinstance(v, float) and not math.isfinite(v))}
    row["extra"] = json.dumps(extra, sort_keys=True) if extra else None
    return row


def worker_task(study: str, point: dict, generated: str, manifest: str) -> dict:
    """:func:`evaluate` on a Dask worker: the generated model at ``generated`` loaded once per
    worker process and checked to be the client's (``manifest``: its manifest's sha256).
    A worker that cannot load it raises :class:`SweepWorkerError` (the sweep stops: that is
    the cluster's fault, not the point's)."""
    return evaluate(_worker_model(generated, manifest), study, point)


def _worker_model(generated: str, manifest: str):
    from .. import load

    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):  # not inside a Dask worker (a direct call)
        worker = None
    cache = getattr(worker, "_vgt_sym_models", None) if worker is not None else None
    if cache is None:
        cache = {}
        if worker is not None:
            worker._vgt_sym_models = cache  # per worker process; dies with it
    if (generated, manifest) not in cache:
        try:
            model = load(generated)
        except (GeneratedCodeError, OSError) as exc:
            raise SweepWorkerError(f"a worker cannot load the generated model {generated}: "
                                   f"{one_line(exc)} (every worker needs vgt_sym and the same "
                                   "generated directory)") from None
        if manifest_sha256(model) != manifest:
            raise SweepWorkerError(f"a worker's generated model {generated} is not the client's "
                                   "(its manifest differs): give every worker the same "
                                   "generated directory")
        cache[(generated, manifest)] = model
    return cache[(generated, manifest)]


__all__ = ("METRICS", "STATUS_FAILED", "STATUS_OK", "TIMINGS", "evaluate", "manifest_sha256",
           "worker_task")
