"""Batched evaluation on every core (issue 10, section 4): the thread count and the C driver.

A batched call of a :class:`~vgt_sym.model.Model` method (``model.mc(Q, QD)``, ``model.fk(Q)``,
... every method that takes ``(N, 3)`` rows) splits its rows over several threads when the
batch is large enough:

* **How many threads**: the ``threads=`` keyword of the call, else the ``threads`` of the
  :class:`~vgt_sym.data.Data` that evaluates it (``model.data(threads=N)``), which defaults to
  ``$VGT_SYM_THREADS`` if set, else every core the process may run on
  (``os.sched_getaffinity``). A thread count is a whole number in [1, 1024]; anything else is
  refused (:class:`~vgt_sym.errors.InvalidInputError` naming the argument or the variable).
* ``threads=1`` is the serial path (the generated ``<name>_map`` in chunks,
  :class:`~vgt_sym.evaluate.BatchEvaluator`), unchanged. So is a batch too small to gain:
  starting a thread costs 15-30 microseconds (more on a loaded machine), so each thread must
  get at least :func:`min_rows` rows, about ``WORK_PER_THREAD`` = 200 000 generated operations
  (the manifest's ``ops_cse`` per state), and at least 256 rows: 295 rows for ``vgt_mc`` (678
  operations, ~0.4 us a state), 5883 for ``vgt_fk``, 15385 for ``vgt_closure``. So is the
  serialized backend (no compiled library: CasADi's virtual machine, kept serial), and a model
  whose driver library cannot be built (:func:`build_driver`, at load; one
  ``RuntimeWarning``). A batch of ``N`` rows uses ``min(threads, N // min_rows)`` threads.
* **Mechanism**: one ctypes call (which releases the GIL) of ``csrc/vgt_batch.c``, which cuts
  the rows into a few contiguous chunks per thread that the calling thread and the POSIX
  threads it starts for this call take in turn, each thread with its own work arrays (the call
  waits for the chunks, not for the threads: one the scheduler starts late finds its share
  done by the others, so a loaded machine costs little). It calls the scalar
  generated function (``vgt_mc``, or ``vgt_p_mc`` with the parameter vector bound, for a
  :class:`~vgt_sym.parametric.ParametricModel`) *by address in the model's own compiled
  library*, the machine code the serial path runs, so results are bitwise those of
  ``threads=1`` (tested for every batched method, masks included). The same call flags the
  rows with a non-finite input or output, on the same threads, for the invalid-row rules.

Nothing here is shared between :class:`~vgt_sym.data.Data`: the driver's handle lives in the
``Data`` (one per thread, as everything a call writes to), and the threads of a call are started
for that call and have nothing left to do when it returns (no pool outlives it; a thread the
scheduler started late finds no chunk and exits).
"""

from __future__ import annotations

import ctypes
import os
import warnings
from pathlib import Path
from types import MappingProxyType

import numpy as np

from . import compiled
from .errors import BuildError, GeneratedCodeError, InvalidInputError
from .evaluate import _out_shape
from .validate import as_int

ENV = "VGT_SYM_THREADS"
MAX_THREADS = 1024  # csrc/vgt_batch.c's VB_MAX_THREADS
#: Generated operations (manifest ``ops_cse`` x rows) a thread must get for a batch to be split:
#: about 120-250 us of work against the 15-30 us a thread costs to start (more on a loaded
#: machine, where it waits for a core; measured in bench/bench_cores.py: vgt_mc ~0.6 ns per
#: operation, vgt_closure ~0.9, vgt_fk ~1.3).
WORK_PER_THREAD = 200_000
MIN_ROWS_FLOOR = 256  # rows per thread at the least, however costly a state is
CSRC = Path(__file__).resolve().parent / "csrc" / "vgt_batch.c"
ABI_VERSION = 1
_ERRORS = MappingProxyType({-1: "invalid arguments", -2: "out of memory"})

_D = ctypes.POINTER(ctypes.c_double)
_PP = ctypes.POINTER(ctypes.c_void_p)
_I64 = ctypes.POINTER(ctypes.c_int64)
_SIGNATURE = ((ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int, ctypes.c_int,
               _PP, _I64, ctypes.c_int, _PP, _I64, ctypes.c_void_p), ctypes.c_int)


def available_cores() -> int:
    """The number of cores this process may run on (its CPU affinity; ``os.cpu_count()``
    where the platform has no affinity)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_threads() -> int:
    """``$VGT_SYM_THREADS`` if set (a whole number in [1, 1024], else refused), else
    :func:`available_cores`."""
    raw = os.environ.get(ENV)
    if raw is None or raw.strip() == "":
        return available_cores()
    text = raw.strip()
    if not (text.isascii() and text.isdigit()) or not 1 <= int(text) <= MAX_THREADS:
        raise InvalidInputError(f"{ENV}={raw!r}: must be a whole number of threads in "
                                f"[1, {MAX_THREADS}] (1: serial); unset it for every core "
                                f"({available_cores()} here)")
    return int(text)


def check_threads(threads, name: str = "threads") -> int:
    """A thread count: ``None`` is :func:`default_threads`; else a whole number (not a bool or
    a float) in [1, 1024]."""
    if threads is None:
        return default_threads()
    return as_int(threads, name, minimum=1, maximum=MAX_THREADS)


def build_driver(generated_dir: Path) -> tuple[Path | None, str | None]:
    """The driver library for the model of ``generated_dir`` (compiled once into the cache by
    :func:`vgt_sym.load`, with the model's own library; nothing is compiled at run time), or
    ``(None, why)`` where it cannot be built (the batches then stay serial)."""
    try:
        # build, not compile_library: an unusable cache was already said by the loader's one
        # warning, and the fallback directory it found serves here too
        result = compiled.build(CSRC, include_dirs=(Path(generated_dir),), flags=("-pthread",))
    except (BuildError, OSError) as exc:
        return None, str(exc)
    if result.library is None:
        return None, "; ".join(result.problems) or "no C compiler found"
    return result.library, None


class Driver:
    """A :class:`~vgt_sym.data.Data`'s handle of the driver: the loaded driver library (built by
    :func:`build_driver` at load), the model's compiled library (by the path CasADi loaded it
    from) and one :class:`ThreadedEvaluator` per function."""

    def __init__(self, model) -> None:
        path = model._driver
        lib = ctypes.CDLL(str(path))
        if lib.vgt_batch_abi_version() != ABI_VERSION:
            raise BuildError(f"{path}: batch driver ABI {lib.vgt_batch_abi_version()} is not "
                             f"{ABI_VERSION}")
        if lib.vgt_batch_max_threads() != MAX_THREADS:
            raise BuildError(f"{path}: the driver allows {lib.vgt_batch_max_threads()} threads, "
                             f"vgt_sym.parallel {MAX_THREADS}")
        fn = lib.vgt_batch_eval
        fn.argtypes, fn.restype = _SIGNATURE
        self._eval = fn
        # The very library behind model.function (dlopen of the same file gives the same copy).
        self._model_lib = ctypes.CDLL(str(model._library))
        self._evaluators: dict[str, ThreadedEvaluator] = {}
        self._model = model

    def evaluator(self, name: str) -> ThreadedEvaluator:
        """The threaded evaluator of the model method's function ``name`` (made once)."""
        ev = self._evaluators.get(name)
        if ev is None:
            symbol, f, fixed = self._model._threaded_spec(name)
            try:
                addr = [ctypes.cast(getattr(self._model_lib, symbol + part), ctypes.c_void_p)
                        for part in ("", "_work")]
            except AttributeError:
                raise GeneratedCodeError(f"{self._model._library} has no function {symbol!r}; "
                                         "rerun `make codegen`") from None
            ev = self._evaluators[name] = ThreadedEvaluator(self._eval, addr, f, fixed)
        return ev


class ThreadedEvaluator:
    """One generated function over ``(N, n_i)`` rows on several threads (module docstring):
    outputs as :class:`~vgt_sym.evaluate.BatchEvaluator` returns them, and the (N,) bool rows
    whose inputs or outputs are not all finite."""

    def __init__(self, driver_eval, addresses, f, fixed: tuple[np.ndarray, ...] = ()):
        """``f``: the scalar function (for its shapes and name); ``addresses``: its C entry
        point and work-size function; ``fixed``: the values of its last inputs, the same for
        every row (the parametric family's p)."""
        self._call = driver_eval
        self._fn, self._work = addresses
        self._name = f.name()
        n_var = f.n_in() - len(fixed)
        self._n_var = n_var
        self._fixed = [np.ascontiguousarray(np.asarray(v, dtype=float).reshape(-1))
                       for v in fixed]  # kept: the C code reads this memory
        self._in_rows = [f.sparsity_in(i).size1() for i in range(n_var)]
        self._out_shapes = [_out_shape(f.sparsity_out(i)) for i in range(f.n_out())]
        n_in, n_out = f.n_in(), f.n_out()
        self._in_ptrs = (ctypes.c_void_p * n_in)()
        self._in_strides = (ctypes.c_int64 * n_in)(*self._in_rows, *([0] * len(fixed)))
        for j, a in enumerate(self._fixed):
            self._in_ptrs[n_var + j] = a.ctypes.data
        self._out_ptrs = (ctypes.c_void_p * n_out)()
        self._out_strides = (ctypes.c_int64 * n_out)(*(int(np.prod(s)) for s in
                                                       self._out_shapes))

    def __call__(self, rows: list[np.ndarray], threads: int, flags: bool = True
                 ) -> tuple[list[np.ndarray], np.ndarray | None]:
        """The outputs over ``rows`` on ``threads`` threads, and the (N,) non-finite rows
        (None unless ``flags``: the check costs a few ns a state, much for cheap functions)."""
        args = [np.ascontiguousarray(a, dtype=float) for a in rows]
        n = args[0].shape[0]
        for i, a in enumerate(args):
            if a.shape != (n, self._in_rows[i]):
                raise InvalidInputError(f"{self._name}: input {i} has shape {a.shape}, "
                                        f"expected {(n, self._in_rows[i])}")
            self._in_ptrs[i] = a.ctypes.data
        # Stored transposed per row (column-major r x c == row-major c x r), as BatchEvaluator.
        outs = [np.empty((n, *s[::-1])) for s in self._out_shapes]
        for i, o in enumerate(outs):
            self._out_ptrs[i] = o.ctypes.data
        bad = np.empty(n, dtype=np.bool_) if flags else None
        rc = self._call(self._fn, self._work, n, threads, len(self._in_ptrs), self._in_ptrs,
                        self._in_strides, len(self._out_ptrs), self._out_ptrs,
                        self._out_strides, None if bad is None else bad.ctypes.data)
        if rc != 0:
            what = ("the generated function reported a failure" if rc == 1
                    else _ERRORS.get(rc, f"error {rc}"))
            raise GeneratedCodeError(f"{self._name} over {n} states on {threads} threads: "
                                     f"{what}")
        return [o if o.ndim == 2 else o.transpose(0, 2, 1) for o in outs], bad


def min_rows(ops: int) -> int:
    """Rows per thread at the least for a function of ``ops`` generated operations per state
    (module docstring)."""
    return max(MIN_ROWS_FLOOR, -(-WORK_PER_THREAD // max(int(ops), 1)))


def lanes(n: int, threads: int, rows_per_thread: int) -> int:
    """How many threads a batch of ``n`` rows uses with ``threads`` allowed."""
    return max(1, min(threads, n // rows_per_thread))


class Threads:
    """A :class:`~vgt_sym.data.Data`'s part of this module: each function's least rows per
    thread (from the manifest) and the :class:`Driver`, built the first time a batch is large
    enough (False where it cannot be: the serialized backend, a driver that cannot be built)."""

    def __init__(self, model) -> None:
        self._model = model
        self._ops = {e["name"]: int(e.get("ops_cse", 0)) for e in model.manifest["functions"]}
        self._min_rows: dict[str, int] = {}
        self.driver: Driver | bool | None = None

    def min_rows(self, name: str) -> int:
        """The least rows per thread of the model method's function ``name`` (made once)."""
        k = self._min_rows.get(name)
        if k is None:
            symbol = self._model._threaded_spec(name)[0]
            k = self._min_rows[name] = min_rows(self._ops.get(symbol, 0))
        return k

    def get_driver(self) -> Driver | None:
        """The driver, made on first use; None where threads cannot be used (the serialized
        backend; no driver library; one that cannot be loaded, said once by a
        RuntimeWarning)."""
        if self.driver is None:
            if self._model._library is None or self._model._driver is None:
                # the serialized backend (CasADi's virtual machine), or no driver (the loader
                # said why): serial
                self.driver = False
            else:
                try:
                    self.driver = Driver(self._model)
                except (BuildError, OSError) as exc:
                    warnings.warn(f"vgt_sym: batched evaluation stays on one thread: {exc}",
                                  RuntimeWarning, stacklevel=5)
                    self.driver = False
        return self.driver or None


def evaluate(data, name: str, rows: list[np.ndarray], threads: int | None, flags: bool = True
             ) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The outputs of ``name`` over the (N, n_i) ``rows`` in ``data``, and the (N,) rows whose
    inputs or outputs are not finite when it ran threaded and ``flags`` (else None; on the
    serial path the caller checks). ``threads``: a checked count, or None for
    ``data.threads``."""
    allowed = data.threads if threads is None else threads
    if allowed > 1:
        part = data._parallel
        if part is None:
            part = data._parallel = Threads(data._model)
        k = lanes(rows[0].shape[0], allowed, part.min_rows(name))
        if k > 1:
            driver = part.get_driver()
            if driver is not None:
                return driver.evaluator(name)(rows, k, flags)
    return data.batch(name)(*rows), None


__all__ = ("ENV", "MAX_THREADS", "MIN_ROWS_FLOOR", "WORK_PER_THREAD", "Driver",
           "ThreadedEvaluator", "Threads", "available_cores", "build_driver", "check_threads",
           "default_threads", "evaluate", "lanes", "min_rows")
