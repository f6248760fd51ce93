"""What a real loop has that the exact-model simulation does not (issue 11, section 4): a payload
the controller does not know, a controller model off by a fraction, an encoder, actuator limits.

:class:`Perturbation` is handed to :func:`vgt_sym.closed_loop.simulate` (``perturbation=``); the
plant then runs the generated parametric step ``vgt_p_cfc_step_<integrator>``
(codegen/parametric_closed_loop.py), whose controller model ``p_ctrl`` and plant model
``p_plant`` are separate parameter vectors (the 30 of ``vgt_params``):

* ``payload`` [kg] >= 0: a point mass at the centre of mass of the top plate (body 8), carried
  by the PLANT and unknown to the controller: ``m8`` of ``p_plant`` grows by it, ``rho_c8`` and
  ``I8`` stay (a point mass at the centre of mass adds no inertia about it). The robot carries
  the load, the controller's model (Eq. 20's M, C) is the nominal one: the usual unmodelled
  payload. (A model error the other way round, a controller heavier than the plant, is
  ``model_error > 0``.)
* ``model_error`` FRAC > -1: the controller's masses ``m2..m8`` and inertias ``I2..I8`` are
  ``(1 + FRAC)`` times the plant's; the geometry, the centres of mass and the friction are
  exact.
* ``encoder_resolution`` M [m] > 0 (or None): the controller sees each stroke rounded to the
  nearest multiple of M, ``q_m = M floor(q / M + 1/2)``, and the rate by the backward
  difference of two readings, ``qd_m = (q_m(t_k) - q_m(t_k - dt)) / dt`` (the first reading's
  predecessor is itself: the robot starts at rest). The plant integrates the true state. For
  the sampled integrators only (euler, semi_implicit; RK4 evaluates the law between samples).
* ``force_limit`` N [N] > 0 (or None): actuator saturation in the plant, each applied force
  ``|F_i| <= N`` (``Result.F`` is the applied force).

With every field nominal (:attr:`Perturbation.exact`) ``simulate`` runs the baked step, so the
run is bitwise the exact-model run. The model of ``simulate`` is the plant's nominal model (a
``model.with_params(...)`` too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError
from .param_rules import BODY_IDS, MAX_MASS, PARAM_NAMES
from .validate import as_float, frozen

_M8 = PARAM_NAMES.index("m8")
_MASS_INERTIA = tuple(PARAM_NAMES.index(f"{k}{bid}") for bid in BODY_IDS for k in ("m", "I"))


@dataclass(frozen=True)
class Perturbation:
    """Payload, controller model error, encoder and actuator limit of a closed-loop run (module
    docstring); validated on construction, SI units."""

    payload: float = 0.0
    model_error: float = 0.0
    encoder_resolution: float | None = None
    force_limit: float | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        payload = as_float(self.payload, "payload", nonnegative=True)
        if payload > MAX_MASS:
            raise InvalidInputError(f"payload = {payload!r} kg: at most {MAX_MASS:g} kg")
        put(self, "payload", payload)
        err = as_float(self.model_error, "model_error")
        if not -1.0 < err <= 10.0:
            raise InvalidInputError(f"model_error = {err!r}: a fraction in (-1, 10] (the "
                                    "controller's masses and inertias are (1 + model_error) "
                                    "times the plant's; -0.1 is 10 % too light)")
        put(self, "model_error", err)
        for name in ("encoder_resolution", "force_limit"):
            v = getattr(self, name)
            if v is not None:
                put(self, name, as_float(v, name, positive=True))

    @property
    def exact(self) -> bool:
        """True if nothing is perturbed: the exact-model run (the baked step)."""
        return (self.payload == 0.0 and self.model_error == 0.0
                and self.encoder_resolution is None and self.force_limit is None)

    def p_plant(self, p: np.ndarray) -> np.ndarray:
        """The plant's parameter vector from the nominal ``p`` (PARAM_NAMES order): the payload
        added to the top plate's mass."""
        out = np.array(p, dtype=float)
        out[_M8] += self.payload
        return frozen(out)

    def p_ctrl(self, p: np.ndarray) -> np.ndarray:
        """The controller's parameter vector from the nominal ``p``: every mass and inertia
        scaled by (1 + model_error)."""
        out = np.array(p, dtype=float)
        out[list(_MASS_INERTIA)] *= 1.0 + self.model_error
        return frozen(out)

    @property
    def f_max(self) -> float:
        """The actuator limit of the generated step (inf: none)."""
        return math.inf if self.force_limit is None else self.force_limit

    @property
    def enc(self) -> float:
        """The encoder resolution of the generated step (0: the true state)."""
        return 0.0 if self.encoder_resolution is None else self.encoder_resolution

    def as_dict(self) -> dict:
        return {"payload": self.payload, "model_error": self.model_error,
                "encoder_resolution": self.encoder_resolution, "force_limit": self.force_limit}


#: Nothing perturbed.
EXACT = Perturbation()


def quantise(q: np.ndarray, resolution: float) -> np.ndarray:
    """The encoder reading of ``q``: the nearest multiple of ``resolution`` (the generated
    step's arithmetic, ``M floor(q / M + 1/2)``, so the two agree bit for bit)."""
    return resolution * np.floor(np.asarray(q) / resolution + 0.5)


__all__ = ("EXACT", "Perturbation", "quantise")
