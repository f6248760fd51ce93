"""python -m vgt_sym.cli: the same as the vgt-sym command."""

from .main import main

raise SystemExit(main())
