"""``Data``: everything one thread needs to evaluate a :class:`~vgt_sym.model.Model`.

As in Pinocchio, the model and its data are separate objects. The ``Model`` is read-only and
holds constants only (parameters, manifest, the loaded CasADi functions); it can be shared by
any number of threads. A ``Data`` holds what a call writes to:

* the single-state buffers and the fast-path entries of the ``Model`` methods
  (:class:`~vgt_sym.evaluate.FunctionBuffer`: inputs and outputs bound to NumPy memory);
* the batch evaluators of the ``Model`` methods (:class:`~vgt_sym.evaluate.BatchEvaluator`);
* the redundancy resolution's functions, batch evaluators and IPOPT solvers
  (:class:`vgt_sym.redundancy.resolver.Resolver`);
* the workspace caches (boundary polygon, orientation range, ...) of :mod:`vgt_sym.workspace`;
* the GA's shared library handle and its generated-function handles (:mod:`vgt_sym.ga`);
* the number of threads of its batched calls (``threads``) and the handle of the threaded
  batch driver (:mod:`vgt_sym.parallel`; the threads live only inside a call).

Each part is made on first use by the module that owns it. A ``Data`` is **not thread-safe**:
use one per thread (``data = model.data()`` or ``Data(model)``) and pass it as ``data=`` to
any public entry point (the ``Model`` methods, :func:`vgt_sym.redundancy.resolve`, the
:mod:`vgt_sym.workspace` functions, :func:`vgt_sym.closed_loop.simulate`, :mod:`vgt_sym.ga`).
Without ``data=`` a call uses the model's default ``Data`` of the calling thread
(:meth:`Model.default_data`), made on first use and kept by the model per thread: that is the
one default, and it is safe because no two threads share it. A ``Data`` belongs to the model it
was made for; passing it with another model is refused (:class:`InvalidInputError`).

Results do not depend on which ``Data`` evaluates them: a call gives bit for bit the same
result with the default data, a new one, or one reused for many calls.
"""

from __future__ import annotations

from .errors import InvalidInputError
from .evaluate import BatchEvaluator, FunctionBuffer
from .parallel import check_threads


class Data:
    """The per-thread working memory of one :class:`~vgt_sym.model.Model` (module docstring).

    ``Data(model)`` (or ``model.data()``) is cheap: every buffer, evaluator, solver and library
    handle is made on first use. Not thread-safe: one ``Data`` per thread.

    ``threads``: how many threads a batched ``Model`` method evaluating in this data may use
    (:mod:`vgt_sym.parallel`): a whole number in [1, 1024], 1 for the serial path; ``None``:
    ``$VGT_SYM_THREADS`` if set, else every core the process may run on. A method's own
    ``threads=`` keyword overrides it for that call.
    """

    # Slots: the fast path of Model._call reads _model and _fast on every call.
    __slots__ = ("_model", "_fast", "_single", "_batch", "_resolver", "_workspace", "_ga",
                 "_threads", "_parallel", "__weakref__")

    def __init__(self, model, threads: int | None = None) -> None:
        """``model``: the :class:`~vgt_sym.model.Model` (from :func:`vgt_sym.load`) this data
        serves; ``threads``: see the class docstring."""
        if not (callable(getattr(model, "function", None)) and hasattr(model, "manifest")
                and hasattr(model, "params")):
            raise InvalidInputError(f"Data(model): model must be a vgt_sym Model (from "
                                    f"vgt_sym.load()), not {type(model).__name__}")
        self._model = model
        self._fast: dict[str, tuple] = {}  # name -> what Model._call's fast path needs
        self._single: dict[str, FunctionBuffer] = {}
        self._batch: dict[str, BatchEvaluator] = {}
        self._resolver = None  # vgt_sym.redundancy.resolver.Resolver, made by resolver()
        self._workspace: dict = {}  # vgt_sym.workspace's results, by (what, settings)
        self._ga = None  # vgt_sym.ga's library handle, made by ga.library()
        self._threads = check_threads(threads)
        self._parallel = None  # vgt_sym.parallel.Threads, made by the first batch to need it

    @property
    def threads(self) -> int:
        """How many threads the batched ``Model`` methods use in this data (1: serial)."""
        return self._threads

    @property
    def model(self):
        """The model this data belongs to."""
        return self._model

    def __repr__(self) -> str:
        parts = [f"{self._threads} thread(s)", f"{len(self._single)} single-state buffers",
                 f"{len(self._batch)} batch evaluators"]
        if self._resolver is not None:
            parts.append("redundancy resolver")
        if self._workspace:
            parts.append(f"{len(self._workspace)} workspace results")
        if self._ga is not None:
            parts.append("GA library")
        return f"<vgt_sym.Data of {self._model!r}: {', '.join(parts)}>"

    # --- the buffers of the Model methods ------------------------------------------------------
    def single(self, name: str) -> FunctionBuffer:
        """This data's single-state buffer of the model's function ``name`` (made once)."""
        buf = self._single.get(name)
        if buf is None:
            buf = self._single[name] = self._model._new_buffer(name)
        return buf

    def batch(self, name: str) -> BatchEvaluator:
        """This data's batch evaluator of ``name``: through its generated C map if the model
        has one (``<name>_map``, ``map_chunk`` states a call), else CasADi's own map."""
        ev = self._batch.get(name)
        if ev is None:
            ev = self._batch[name] = self._model._new_batch(name)
        return ev

    def fast_entry(self, name: str) -> tuple:
        """What the single-state fast path of ``Model._call`` needs for ``name``, made once:
        the input arrays, the buffer, flat views of the outputs (for the finiteness check), a
        reader that copies the outputs into the value returned, and the base lengths 2b, 2d."""
        entry = self._fast.get(name)
        if entry is None:
            buf = self.single(name)
            outs = buf.outputs
            flats = [o.reshape(-1, order="F") for o in outs]
            if len(outs) == 1 and outs[0].shape == (1,):
                o = outs[0]

                def read():
                    return o[0]  # a 1x1 output is a float per state (a NumPy scalar)
            elif len(outs) == 1:
                read = outs[0].copy
            else:
                def read():
                    return tuple([o.copy() for o in outs])
            p = self._model.params
            entry = self._fast[name] = (buf.inputs, buf, flats, read, 2 * p.b, 2 * p.d)
        return entry


def data_for(model, data: Data | None) -> Data:
    """``data`` checked to belong to ``model``; ``None``: the model's default data of the
    calling thread (:meth:`Model.default_data`). Every public entry point resolves its
    ``data=`` argument here, so the rule (and its error) is one."""
    if data is None:
        return model.default_data()
    if type(data) is not Data:
        raise InvalidInputError(f"data must be a vgt_sym.Data (made by model.data()), not "
                                f"{type(data).__name__}")
    if data._model is not model:
        raise InvalidInputError(f"this Data belongs to another model ({data._model!r}), not to "
                                f"{model!r}; make one for this model with model.data()")
    return data


__all__ = ("Data", "data_for")
