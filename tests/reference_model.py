"""Independent NumPy reference model of the VGT planar parallel manipulator.

This module is the *independent reference* used by the tests: it is written from
``docs/conventions.md`` (the project's conventions) and the paper's sections 2.1-2.2 only,
without importing or reading the symbolic derivation (``codegen/``) or the runtime
(``src/``), so that the two formulations can be compared against each other.

How it works:

- Kinematics in closed form from the two triangles of the mechanism: (A0, B0, B11)
  with sides 2b, s2, s3 gives B11; (A0, B11, A11) with sides s3, 2d, s1 gives A11.
  The passive angles follow from ``atan2`` of the point differences. The assembly
  mode is docs/conventions.md's: B11 above the base line (``0 < beta < pi``) and A11 on the left
  of the diagonal A0 -> B11 seen from A0 (``0 < alpha - beta < pi``).
- Dynamics by the principle of virtual work, *numerically*: the body Jacobians
  ``Jv_i = d r_ci / dq`` and ``Jw_i = d phi_i / dq`` are 8th-order central finite
  differences of :func:`body_states`; the velocity-product accelerations of the
  centres of mass (``qddot = 0``) are the 8th-order central second directional
  derivative ``d^2/dh^2 [r_ci, phi_i](q + h qdot)`` at ``h = 0``. Then
  ``M = sum m Jv^T Jv + I Jw^T Jw`` and
  ``C = sum m Jv^T a_i + I Jw^T alpha_i + c qdot``.
  Measured accuracy (against 50-digit mpmath differentiation of the same closed form,
  over the stroke box including its most curved corner): M and the kinetic energy
  ~1e-12 relative, the velocity-product part of C ~2e-10 relative (round-off of the
  second difference); a call takes well under a millisecond.

Parameters are the nested dictionary returned by :func:`load_params` (the TOML layout):
``p["geometry"]["b"]``, ``p["geometry"]["d"]``, ``p["geometry"]["s1_min"]`` ...,
``p["friction"]["c"]``, ``p["bodies"]["2"]`` ... ``p["bodies"]["8"]`` each with keys
``"m"``, ``"I"``, ``"rho_c"``. SI units throughout.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BODY_IDS",
    "bias",
    "body_states",
    "fk",
    "ik",
    "kinetic_energy",
    "load_params",
    "mass_matrix",
    "passive",
]

FloatArray = NDArray[np.float64]
Params = dict[str, Any]

#: Moving bodies, in the row order of :func:`body_states` (body 1 is the ground).
BODY_IDS: tuple[str, ...] = ("2", "3", "4", "5", "6", "7", "8")

# 8th-order central-difference stencils on offsets k = -4..4 (coefficients for step 1).
_OFFSETS = np.arange(-4, 5, dtype=np.float64)
_D1 = np.array(
    [1 / 280, -4 / 105, 1 / 5, -4 / 5, 0.0, 4 / 5, -1 / 5, 4 / 105, -1 / 280],
    dtype=np.float64,
)
_D2 = np.array(
    [-1 / 560, 8 / 315, -1 / 5, 8 / 5, -205 / 72, 8 / 5, -1 / 5, 8 / 315, -1 / 560],
    dtype=np.float64,
)
#: Finite-difference steps in joint space (m); the widest stencil point is 4 steps away.
#: First derivatives (Jacobians, velocities): truncation, round-off both ~1e-13 rel.
_STEP_D1 = 5.0e-4
#: Second directional derivative: larger step, since round-off grows like eps / h^2.
_STEP_D2 = 1.0e-3


def load_params(path: str | Path) -> Params:
    """Read the geometry / mass-property TOML file into a nested dict of floats.

    Returns ``{"geometry": {...}, "friction": {"c": ...}, "bodies": {"2": {...}, ...}}``
    with the keys listed in the module docstring. Raises ``KeyError`` if one is missing.
    """
    with open(path, "rb") as fh:
        raw = tomllib.load(fh)
    strokes = [f"s{i}_{lim}" for i in (1, 2, 3) for lim in ("min", "max")]
    geo_keys = ("b", "d", *strokes)
    geometry = {k: float(raw["geometry"][k]) for k in geo_keys}
    friction = {"c": float(raw["friction"]["c"])}
    bodies = {
        bid: {k: float(raw["bodies"][bid][k]) for k in ("m", "I", "rho_c")}
        for bid in BODY_IDS
    }
    return {"geometry": geometry, "friction": friction, "bodies": bodies}


def _as_q(q: ArrayLike) -> FloatArray:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape[-1] != 3:
        raise ValueError(f"expected last dimension 3, got shape {arr.shape}")
    return arr


def _points(
    q: FloatArray, p: Params
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Pivot points ``(A0, B0, B11, A11)``, each of shape ``q.shape[:-1] + (2,)``.

    Raises ``ValueError`` if a triangle cannot be closed (no assembly).
    """
    b = p["geometry"]["b"]
    d = p["geometry"]["d"]
    s1, s2, s3 = q[..., 0], q[..., 1], q[..., 2]
    a0 = np.broadcast_to(np.array([-b, 0.0]), (*q.shape[:-1], 2))
    b0 = np.broadcast_to(np.array([b, 0.0]), (*q.shape[:-1], 2))

    # Triangle (A0, B0, B11): |A0 B0| = 2b, |B0 B11| = s2, |A0 B11| = s3; B11 above
    # the base line.
    xb = (s3**2 - s2**2 + 4.0 * b**2) / (4.0 * b)  # along A0 -> B0, measured from A0
    hb2 = s3**2 - xb**2
    # Triangle (A0, B11, A11): |A0 B11| = s3, |B11 A11| = 2d, |A0 A11| = s1; A11 on
    # the left of A0 -> B11.
    xa = (s1**2 - 4.0 * d**2 + s3**2) / (2.0 * s3)  # along A0 -> B11, measured from A0
    ha2 = s1**2 - xa**2
    if np.any(hb2 <= 0.0) or np.any(ha2 <= 0.0):
        raise ValueError("actuator lengths do not close the triangles (no assembly)")
    hb = np.sqrt(hb2)
    ha = np.sqrt(ha2)

    b11 = np.stack([-b + xb, hb], axis=-1)
    u = (b11 - a0) / s3[..., None]  # unit vector A0 -> B11
    n = np.stack([-u[..., 1], u[..., 0]], axis=-1)  # u rotated by +90 deg (left side)
    a11 = a0 + xa[..., None] * u + ha[..., None] * n
    return a0, b0, b11, a11


def _angle(v: FloatArray) -> FloatArray:
    return np.arctan2(v[..., 1], v[..., 0])


def passive(
    q: ArrayLike, p: Params
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Passive angles ``(alpha, beta, gamma, theta)`` (rad), docs/conventions.md's assembly mode.

    ``alpha``: direction of A0 -> A11 (s1), ``beta``: A0 -> B11 (s3),
    ``gamma``: B0 -> B11 (s2), ``theta``: A11 -> B11 (top plate).
    ``q = (s1, s2, s3)`` of shape ``(3,)`` or ``(N, 3)``; each output has shape
    ``q.shape[:-1]``.
    """
    qa = _as_q(q)
    a0, b0, b11, a11 = _points(qa, p)
    alpha = _angle(a11 - a0)
    beta = _angle(b11 - a0)
    gamma = _angle(b11 - b0)
    theta = _angle(b11 - a11)
    return alpha, beta, gamma, theta


def fk(q: ArrayLike, p: Params) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Forward kinematics: tool point O2 (midpoint of A11 B11) and plate angle theta.

    Returns ``(x, y, theta)``, each of shape ``q.shape[:-1]``.
    """
    qa = _as_q(q)
    _, _, b11, a11 = _points(qa, p)
    o2 = 0.5 * (a11 + b11)
    return o2[..., 0], o2[..., 1], _angle(b11 - a11)


def ik(pose: ArrayLike, p: Params) -> FloatArray:
    """Inverse kinematics: ``pose = (x, y, theta)`` -> ``q = (s1, s2, s3)``.

    ``pose`` has shape ``(3,)`` or ``(N, 3)``; the result has the same shape.
    """
    ps = _as_q(pose)
    b = p["geometry"]["b"]
    d = p["geometry"]["d"]
    x, y, th = ps[..., 0], ps[..., 1], ps[..., 2]
    ex, ey = np.cos(th), np.sin(th)
    a11x, a11y = x - d * ex, y - d * ey
    b11x, b11y = x + d * ex, y + d * ey
    s1 = np.hypot(a11x + b, a11y)
    s2 = np.hypot(b11x - b, b11y)
    s3 = np.hypot(b11x + b, b11y)
    return np.stack([s1, s2, s3], axis=-1)


def body_states(q: ArrayLike, p: Params) -> FloatArray:
    """Centre-of-mass position and angle ``(x_c, y_c, phi)`` of bodies 2..8.

    Per docs/conventions.md's table, rows in the order of :data:`BODY_IDS`: 2 cylinder of s1 (at
    A0, CoM towards A11), 3 rod of s1 (A11, towards A0), 4 cylinder of s2 (B0, towards
    B11), 5 rod of s2 (B11, towards B0), 6 cylinder of s3 (A0, towards B11), 7 rod of s3
    (B11, towards A0), 8 top plate (A11, towards B11). Actuator bodies turn with their
    actuator's direction angle; the plate with theta. Shape ``q.shape[:-1] + (7, 3)``,
    i.e. ``(7, 3)`` for one state and ``(N, 7, 3)`` for N states.
    """
    qa = _as_q(q)
    a0, b0, b11, a11 = _points(qa, p)
    bodies = p["bodies"]
    # Per body: (attachment point, direction angle, sign of the CoM offset).
    alpha = _angle(a11 - a0)
    beta = _angle(b11 - a0)
    gamma = _angle(b11 - b0)
    theta = _angle(b11 - a11)
    layout = (
        (a0, alpha, +1.0),  # 2
        (a11, alpha, -1.0),  # 3
        (b0, gamma, +1.0),  # 4
        (b11, gamma, -1.0),  # 5
        (a0, beta, +1.0),  # 6
        (b11, beta, -1.0),  # 7
        (a11, theta, +1.0),  # 8
    )
    rows = []
    for bid, (pivot, phi, sign) in zip(BODY_IDS, layout, strict=True):
        rho = sign * bodies[bid]["rho_c"]
        xc = pivot[..., 0] + rho * np.cos(phi)
        yc = pivot[..., 1] + rho * np.sin(phi)
        rows.append(np.stack([xc, yc, phi], axis=-1))
    return np.stack(rows, axis=-2)


def _single(q: ArrayLike) -> FloatArray:
    arr = _as_q(q)
    if arr.shape != (3,):
        raise ValueError(f"expected a single state of shape (3,), got {arr.shape}")
    return arr


def _jacobians(q: FloatArray, p: Params) -> FloatArray:
    """``J[i, k, j] = d state_k(body i) / d q_j``, shape ``(7, 3, 3)``, 8th-order FD."""
    h = _STEP_D1
    # Stencil points: for each joint j, q + k h e_j, k = -4..4 (one batched evaluation).
    pts = q[None, None, :] + h * _OFFSETS[None, :, None] * np.eye(3)[:, None, :]
    states = body_states(pts.reshape(-1, 3), p).reshape(3, _OFFSETS.size, 7, 3)
    # derivative along each joint: sum_k D1[k] * f(q + k h e_j) / h -> (3, 7, 3)
    deriv = np.einsum("k,jkbs->jbs", _D1, states) / h
    return np.transpose(deriv, (1, 2, 0))


def _directional(q: FloatArray, qd: FloatArray, p: Params, order: int) -> FloatArray:
    """``d^order/dh^order body_states(q + h qd)`` at ``h = 0`` (order 1 or 2), (7, 3).

    Order 1 gives the CoM and angular velocities, order 2 the accelerations when
    ``qddot = 0``. The stencil is taken along the unit direction ``qd / |qd|`` with a
    fixed step (metres in joint space) and rescaled by ``|qd|**order``, so the step
    does not depend on the speed.
    """
    speed = float(np.linalg.norm(qd))
    if speed == 0.0:
        return np.zeros((7, 3))
    u = qd / speed
    coeffs, h = (_D1, _STEP_D1) if order == 1 else (_D2, _STEP_D2)
    pts = q[None, :] + h * _OFFSETS[:, None] * u[None, :]
    states = body_states(pts, p)  # (9, 7, 3)
    return np.einsum("k,kbs->bs", coeffs, states) * (speed / h) ** order


def _mass_vector(p: Params) -> tuple[FloatArray, FloatArray]:
    m = np.array([p["bodies"][bid]["m"] for bid in BODY_IDS], dtype=np.float64)
    inertia = np.array([p["bodies"][bid]["I"] for bid in BODY_IDS], dtype=np.float64)
    return m, inertia


def mass_matrix(q: ArrayLike, p: Params) -> FloatArray:
    """Joint-space inertia ``M(q) = sum_i m_i Jv_i^T Jv_i + I_i Jw_i^T Jw_i``, (3, 3).

    ``q`` of shape ``(3,)``, or ``(N, 3)`` for a batch (then ``(N, 3, 3)``, by a Python
    loop). Symmetrised (the finite-difference sum is symmetric up to round-off).
    """
    qa = _as_q(q)
    if qa.ndim == 2:
        return np.stack([mass_matrix(row, p) for row in qa])
    qa = _single(qa)
    jac = _jacobians(qa, p)
    m, inertia = _mass_vector(p)
    jv = jac[:, 0:2, :]  # (7, 2, 3)
    jw = jac[:, 2, :]  # (7, 3)
    mm = np.einsum("i,ikj,ikl->jl", m, jv, jv)
    mm = mm + np.einsum("i,ij,il->jl", inertia, jw, jw)
    return 0.5 * (mm + mm.T)


def bias(q: ArrayLike, qd: ArrayLike, p: Params) -> FloatArray:
    """Bias ``C(q, qdot) = sum_i m_i Jv_i^T a_i + I_i Jw_i^T alpha_i + c qdot``, (3,).

    ``a_i`` and ``alpha_i`` are the CoM linear and angular accelerations of body i when
    ``qddot = 0``; ``c`` is the viscous friction ``p["friction"]["c"]``. The plant is
    ``M qddot + C = F + F_d``. Batched ``(N, 3)`` inputs give ``(N, 3)`` (Python loop).
    """
    qa = _as_q(q)
    qda = _as_q(qd)
    if qa.ndim == 2 or qda.ndim == 2:
        qa2, qda2 = np.broadcast_arrays(np.atleast_2d(qa), np.atleast_2d(qda))
        return np.stack([bias(a, v, p) for a, v in zip(qa2, qda2, strict=True)])
    qa = _single(qa)
    qda = _single(qda)
    jac = _jacobians(qa, p)
    acc = _directional(qa, qda, p, order=2)
    m, inertia = _mass_vector(p)
    c = p["friction"]["c"]
    jv = jac[:, 0:2, :]
    jw = jac[:, 2, :]
    gen = np.einsum("i,ikj,ik->j", m, jv, acc[:, 0:2]) + np.einsum(
        "i,ij,i->j", inertia, jw, acc[:, 2]
    )
    return gen + c * qda


def kinetic_energy(q: ArrayLike, qd: ArrayLike, p: Params) -> FloatArray:
    """Kinetic energy ``sum_i 0.5 m_i |v_ci|^2 + 0.5 I_i w_i^2`` of bodies 2..8 (J).

    The CoM and angular velocities are finite-difference directional derivatives of
    :func:`body_states` along ``qd``. Returns a 0-d array for one state, ``(N,)`` for N.
    """
    qa = _as_q(q)
    qda = _as_q(qd)
    if qa.ndim == 2 or qda.ndim == 2:
        qa2, qda2 = np.broadcast_arrays(np.atleast_2d(qa), np.atleast_2d(qda))
        return np.array(
            [kinetic_energy(a, v, p) for a, v in zip(qa2, qda2, strict=True)]
        )
    vel = _directional(_single(qa), _single(qda), p, order=1)
    m, inertia = _mass_vector(p)
    energy = 0.5 * np.sum(m * np.sum(vel[:, 0:2] ** 2, axis=1)) + 0.5 * np.sum(
        inertia * vel[:, 2] ** 2
    )
    return np.asarray(energy, dtype=np.float64)
