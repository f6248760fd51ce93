"""The studies beyond the paper's single runs, one module each (the report's section "Beyond
the paper" and ``make studies``).

Every study module has the same three functions, so the report and the CLI treat them alike:

* ``compute(model, *, full=False, progress=None) -> dict``: runs the study and returns its
  results as plain JSON values (numbers, strings, lists, dicts). ``full=False`` is the report's
  quick form (seconds); ``full=True`` the complete study (``make studies``).
* ``section(results) -> str``: the study's Markdown subsection (``### ...``), every number
  formatted from ``results``.
* ``figures(results, out_dir) -> list[pathlib.Path]``: its figures (matplotlib), written into
  ``out_dir``.
"""

# (no names of its own; pdoc documents each study module once, from the module list)
__all__: tuple[str, ...] = ()
