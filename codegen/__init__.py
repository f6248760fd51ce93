"""Build-time side of vgt_sym: SymPy derivation of the VGT model and CasADi code generation.

Nothing here is imported by the runtime package ``vgt_sym``; the two meet only through the files
this package writes into ``generated/`` (C source, serialized CasADi functions, ``manifest.json``).
Run it as ``python -m codegen [--geometry FILE] [--out DIR]`` or ``make codegen``.
"""
