"""Errors of vgt_sym: each says what is wrong and how to fix it."""

from __future__ import annotations


class VgtError(Exception):
    """Base class of every error vgt_sym raises on purpose."""


class GeneratedCodeError(VgtError):
    """generated/ is missing, damaged, or was made from another geometry (run `make codegen`)."""


class InvalidInputError(VgtError, ValueError):
    """An input array has the wrong shape or holds NaN/inf."""


class NotAssembledError(VgtError, ValueError):
    """Strokes with which a triangle of the mechanism cannot close, or a pose in the other
    assembly mode."""


class OutOfStrokesError(VgtError, ValueError):
    """A pose whose inverse kinematics needs a stroke outside [s_min, s_max]."""


class InfeasibleTaskError(VgtError, ValueError):
    """A task point that no configuration inside the strokes reaches."""


class SolverError(VgtError, RuntimeError):
    """A numerical solver (IPOPT) did not succeed; the message says what it returned."""


class SimulationDivergedError(VgtError, RuntimeError):
    """A closed-loop simulation blew up (an unstable step size or gains)."""


class BuildError(VgtError, RuntimeError):
    """Compiling generated C code failed, or there is no C compiler where one is required."""


class OutputExistsError(VgtError, FileExistsError):
    """An output file or directory exists and was not made by vgt_sym (pass --force / overwrite)."""


class FormulaFileError(VgtError, ValueError):
    """A formula file for the derivation check is malformed: the message names the formula and
    the offending token or key."""


class UnsafeExpressionError(FormulaFileError):
    """A formula string holds something other than numbers, known symbols, arithmetic and
    whitelisted functions (it is never evaluated)."""


class UsageError(InvalidInputError):
    """A command-line argument of vgt-sym is malformed, missing or unknown (see --help)."""


class SweepWorkerError(VgtError):
    """A worker of a sweep cannot run its tasks (it cannot load the generated model, or loads
    another one): the cluster's fault, not a point's, so the sweep stops."""
