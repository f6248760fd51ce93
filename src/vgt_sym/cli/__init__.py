"""The vgt-sym command line: one module per subcommand, :func:`main` the entry point.

``vgt-sym check-derivation``  the paper's printed formulas against the derivation
``vgt-sym info``              the model at a reference pose (what was generated, what it costs)
``vgt-sym workspace``         reachable and orientation workspace (Fig. 2)
``vgt-sym resolve CASE``      redundancy resolution of a case trajectory (Eq. 19, IPOPT)
``vgt-sym run CASE``          computed force control of a case (Eqs. 20-24)
``vgt-sym sweep SPEC``        a study over the product of a spec's axes, on Dask
``vgt-sym report``            every study, written as a Markdown report with figures
``vgt-sym studies``           the full studies beyond the paper (make studies)

The library modules of vgt_sym print nothing and parse no arguments; this package does both:
it validates the arguments, connects progress callbacks to stderr, writes outputs into --out
directories without overwriting, and turns errors into exit codes (see :mod:`.main`).
"""

from .main import build_parser, main

__all__ = ("build_parser", "main")
