"""Sweeps: the Cartesian product of a spec's axes, one task per point, on Dask (issue 10 sec. 2).

``vgt-sym sweep SPEC.toml --out DIR`` (:mod:`vgt_sym.cli.sweep`) and the studies run a sweep
through four modules, one responsibility each:

* :mod:`.spec`: the spec (TOML, parsed by ``tomllib``, validated field by field), the axis
  table (derived from the studies' own signatures), the points, the spec's hash;
* :mod:`.tasks`: one point -> one row (the study on the point's design; every failure of the
  study is a row with its error, never an exception);
* :mod:`.store`: the results directory (one parquet file per batch of finished rows, written
  atomically; resume; refusals);
* :mod:`.engine`: the tasks on a Dask cluster (a ``LocalCluster`` or an existing scheduler),
  the results stored as they complete;
* :mod:`.figure`: the summary figure of a finished sweep.

Needs the ``sweep`` extra (``pip install 'vgt_sym[sweep]'``: dask, distributed, pandas,
pyarrow); :mod:`.spec` and :mod:`.tasks` need none of them.
"""

__all__: tuple[str, ...] = ()  # (pdoc documents each module once, from the module list)
