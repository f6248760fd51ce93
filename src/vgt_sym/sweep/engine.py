"""The tasks of a sweep on Dask (``dask.distributed``), the rows stored as they complete.

:func:`run_sweep` opens the results directory (:class:`~.store.ResultsDir`: resume, refusals),
then submits the tasks that have no row yet to a cluster: without ``scheduler`` a
``LocalCluster`` of ``workers`` processes (default: the machine's cores) with one thread each,
started and stopped here; with it the existing cluster at that address (``dask scheduler`` and
``dask worker`` processes anywhere; every worker needs vgt_sym and the generated directory at
the same path). At most a few tasks per worker thread are in flight, so a sweep of 100,000
points does not flood the scheduler, and each finished task's row is handed to the store at
once (on disk within :data:`~.store.FLUSH_S`).

Nothing is lost or done twice: a killed client leaves only whole parts (resume runs the rest);
a worker that dies mid-task has its task rerun elsewhere by Dask (the client records the one
result it receives); a task that kills workers repeatedly (Dask's ``KilledWorker``) is a failed
row. A worker that cannot load the model (:class:`~vgt_sym.errors.SweepWorkerError`) or a
lost scheduler stops the sweep (exit 2), keeping every row already stored.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import random
import signal
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from types import MappingProxyType

from ..errors import InvalidInputError, SweepWorkerError
from .spec import Spec
from .store import ResultsDir
from .tasks import STATUS_FAILED, manifest_sha256, one_line, worker_task

#: ``progress(done, total, failed)``: ``done`` of ``total`` tasks have a row, ``failed`` of
#: them failed.
Progress = Callable[[int, int, int], object]
IN_FLIGHT_PER_THREAD = 2  #: tasks submitted ahead per worker thread
MIN_IN_FLIGHT = 4
CONNECT_TIMEOUT_S = 20
MAX_WORKERS = 1024
LOCAL_SCHEDULER = MappingProxyType({"dashboard_address": "127.0.0.1:0"})
LOCAL_CONFIG = MappingProxyType({"distributed.worker.profile.enabled": False})


def _no_progress(done: int, total: int, failed: int) -> None:
    return None


def check_against_model(spec: Spec, model) -> None:
    """The checks of a spec that need the model: the integrators are the generated ones."""
    if "integrator" in spec.names:
        from ..closed_loop import integrators

        allowed = integrators(model)
        for v in dict(spec.axes)["integrator"]:
            if v not in allowed:
                raise InvalidInputError(f"{spec.origin or 'the spec'}: axes.integrator = {v!r} "
                                        "is not an integrator of the generated model: one of "
                                        f"{', '.join(map(repr, allowed))}")


@contextlib.contextmanager
def client_for(scheduler: str | None, workers: int | None):
    """A Dask client: of the cluster at ``scheduler``, or of a new ``LocalCluster`` of
    ``workers`` single-thread processes (default ``os.cpu_count()``), closed afterwards."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if workers is not None:
            raise InvalidInputError("--workers sizes the local cluster; an existing cluster "
                                    "(--scheduler) has the workers it has")
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, ValueError) as exc:
            raise SweepWorkerError(f"cannot reach the Dask scheduler at {scheduler}: "
                                   f"{one_line(exc)}") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:
                raise SweepWorkerError(f"the Dask scheduler at {scheduler} has no worker after "
                                       f"{CONNECT_TIMEOUT_S} s ({one_line(exc)}): start "
                                       f"'dask worker {scheduler}'") from None
            yield client
        return
    n = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_WORKERS:
        raise InvalidInputError(f"--workers {n!r}: a whole number in [1, {MAX_WORKERS}]")
    # no dashboard; the scheduler's own HTTP endpoints on a free port of the loopback only
    # Dask's statistical profiler samples each worker's stack every 10 ms (for a dashboard
    # this cluster does not have): off, it costs the CPU-bound tasks a few per cent
    with _workers_ignore_ctrl_c(), dask.config.set(dict(LOCAL_CONFIG)):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, scheduler_kwargs=dict(LOCAL_SCHEDULER),
                               silence_logs=logging.ERROR)
    with cluster, Client(cluster) as client:
        yield client


@contextlib.contextmanager
def _workers_ignore_ctrl_c():
    """Start the local workers with SIGINT ignored (an ignored signal stays ignored in a
    spawned process): Ctrl-C on a terminal reaches the whole process group, and only the
    client should act on it, closing the cluster in order (the workers would die each with a
    traceback)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def run_sweep(spec: Spec, out: str | Path, *, model=None, generated: str | Path | None = None,
              scheduler: str | None = None, workers: int | None = None,
              progress: Progress | None = None, figure: bool = True) -> dict:
    """Run ``spec`` into the results directory ``out`` (resuming what is there) and return a
    summary: ``out``, ``n_tasks``, ``done_before`` (rows found), ``computed`` (rows added),
    ``failed`` (failed rows in total), ``wall_s``, ``figure`` (the summary figure's path or
    None), ``warnings``. ``model``: the loaded model (default ``load(generated)``)."""
    from .. import load

    t0 = time.perf_counter()
    progress = _no_progress if progress is None else progress
    model = load(generated) if model is None else model
    check_against_model(spec, model)
    sha = manifest_sha256(model)
    gen_dir = str(Path(model.generated_dir).resolve())
    with ResultsDir(out, spec, sha) as store:
        before = len(store.done)
        failed = _count_failed(store) if before else 0
        progress(before, spec.n_tasks, failed)
        todo = store.todo()
        if todo:
            with client_for(scheduler, workers) as client:
                failed = _run(client, spec, store, todo, gen_dir, sha, progress, failed)
        store.flush()
        fig = None
        if figure:
            fig = _figure(spec, store)
        return {"out": str(store.path), "study": spec.study, "n_tasks": spec.n_tasks,
                "done_before": before, "computed": spec.n_tasks - before, "failed": failed,
                "wall_s": time.perf_counter() - t0,
                "figure": None if fig is None else str(fig), "warnings": list(store.warnings)}


def _count_failed(store: ResultsDir) -> int:
    frame = store.frame()
    return int((frame["status"] == STATUS_FAILED).sum())


def _run(client, spec: Spec, store: ResultsDir, todo: list[int], gen_dir: str, sha: str,
         progress: Progress, failed: int) -> int:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    threads = max(1, sum(client.nthreads().values()))
    window = max(MIN_IN_FLIGHT, IN_FLIGHT_PER_THREAD * threads)
    nonce = uuid.uuid4().hex[:8]  # keys of this client only (a shared cluster runs others)
    # In a fixed pseudo-random order (seeded by the spec): slow and fast points mix, so the
    # rate, hence the ETA, is representative from the start and no slow block comes last.
    order = list(todo)
    random.Random(int(spec.sha256[:16], 16)).shuffle(order)
    pending = iter(order)
    task_of: dict[str, int] = {}
    inflight: dict[str, object] = {}
    queue = as_completed()

    def submit(n: int) -> None:
        for task in itertools.islice(pending, n):
            fut = client.submit(worker_task, spec.study, spec.point(task), gen_dir, sha,
                                key=f"vgt-sweep-{nonce}-{task}", pure=False)
            task_of[fut.key] = task
            inflight[fut.key] = fut
            queue.add(fut)

    submit(window)
    try:
        for fut in queue:
            task = task_of.pop(fut.key)
            inflight.pop(fut.key)
            if fut.status == "error":
                exc = fut.exception()
                if not isinstance(exc, KilledWorker):
                    if isinstance(exc, SweepWorkerError):
                        raise SweepWorkerError(str(exc)) from None
                    raise SweepWorkerError(f"task {task} could not run on the cluster: "
                                           f"{type(exc).__name__}: {one_line(exc)}") from None
                row = {"status": STATUS_FAILED, "error_kind": "KilledWorker",
                       "error": one_line(exc)}
            else:
                row = fut.result()
            fut.release()
            store.add(task, row)
            failed += row["status"] == STATUS_FAILED
            progress(len(store.done), spec.n_tasks, failed)
            submit(1)
    finally:
        store.flush()  # every row received is on disk, also on Ctrl-C
        if inflight:  # interrupted: the cluster drops this client's remaining tasks
            with contextlib.suppress(Exception):
                client.cancel(list(inflight.values()), force=True)
    return failed


def _figure(spec: Spec, store: ResultsDir) -> Path | None:
    """The summary figure, once every task has a row (needs matplotlib; skipped without)."""
    if len(store.done) < spec.n_tasks:
        return None
    try:
        import matplotlib  # noqa: F401
    except ModuleNotFoundError:
        store.warnings.append("matplotlib is not installed: no summary figure (pip install "
                              "'vgt_sym[plot]')")
        return None
    from .figure import plot_summary

    frame = store.frame()
    return store.write_figure(lambda path: plot_summary(frame, spec, path))


__all__ = ("check_against_model", "client_for", "run_sweep")
