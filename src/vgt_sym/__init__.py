"""vgt_sym: the compiled symbolic model of the 3-DoF VGT planar parallel manipulator.

``vgt_sym.load()`` returns the read-only :class:`~vgt_sym.model.Model` built from
``generated/`` (made by ``make codegen``); ``model.data()`` a :class:`~vgt_sym.data.Data`, the
working memory of one thread (every entry point takes it as ``data=``; without it, the model's
default data of the calling thread is used); ``model.with_params(b=..., ...)`` a
:class:`~vgt_sym.parametric.ParametricModel` over the generated parametric family (other
parameters, no regeneration). SymPy is not needed at run time.
"""

from .data import Data
from .errors import (
    BuildError,
    GeneratedCodeError,
    InfeasibleTaskError,
    InvalidInputError,
    NotAssembledError,
    OutOfStrokesError,
    SimulationDivergedError,
    SolverError,
    VgtError,
)
from .loader import load
from .model import Masked, Model, Params
from .parametric import ParametricModel

__all__ = (
    "BuildError",
    "Data",
    "GeneratedCodeError",
    "InfeasibleTaskError",
    "InvalidInputError",
    "Masked",
    "Model",
    "NotAssembledError",
    "OutOfStrokesError",
    "ParametricModel",
    "Params",
    "SimulationDivergedError",
    "SolverError",
    "VgtError",
    "load",
)
__version__ = "0.1.0"
