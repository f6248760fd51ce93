"""The continuous algebraic Riccati equation (CARE) of the LQR and SDRE controllers, in NumPy.

``care(A, B, Q, R)`` returns the stabilising solution P of
``A^T P + P A - P B R^-1 B^T P + Q = 0`` by the matrix sign function of the Hamiltonian
(Roberts 1971; Byers' determinant scaling), which needs no eigenvectors: the closed loops here
are critically damped by default, a double pole per joint, where the Hamiltonian is defective
and the eigenvector method loses half its digits. SciPy's ``solve_continuous_are`` (ordered
Schur form) gives the same P (tests, to 1e-12 relative) but is not a runtime dependency of
vgt_sym and costs several times more per call for these 6 x 6 problems (``make bench``).
"""

from __future__ import annotations

import numpy as np

from .errors import InvalidInputError

# The relative change of the sign iterate that ends the iteration: the iteration converges
# quadratically, so the last iterate is about SIGN_TOL^2 from sign(H) (measured: relative CARE
# residual <= 3e-11 over 100 random states x 36 weight sets of the SDRE; 5-6 iterations).
SIGN_TOL = 1e-6
SIGN_MAX_IT = 60


def care(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:  # noqa: N803
    """Stabilising solution P (n, n), symmetric, of ``A^T P + P A - P B R^-1 B^T P + Q = 0``.

    ``A`` (n, n), ``B`` (n, m), ``Q`` (n, n) symmetric >= 0, ``R`` (m, m) symmetric > 0, with
    (A, B) stabilisable and no eigenvalue of the Hamiltonian on the imaginary axis. Inputs that
    are not finite give a P of NaN (a closed loop reports its divergence); a Hamiltonian whose
    sign iteration does not converge raises :class:`~vgt_sym.errors.InvalidInputError`.
    """
    n = A.shape[0]
    if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(R).all()):
        return np.full((n, n), np.nan)
    Z = np.empty((2 * n, 2 * n))  # noqa: N806 - the Hamiltonian [[A, -G], [-Q, -A^T]]
    Z[:n, :n] = A
    Z[:n, n:] = -(B @ np.linalg.solve(R, B.T))
    Z[n:, :n] = -Q
    Z[n:, n:] = -A.T
    inv, det = np.linalg.inv, np.linalg.det
    change = np.inf
    for it in range(SIGN_MAX_IT):
        try:
            zi = inv(Z)
        except np.linalg.LinAlgError:
            break  # a singular Hamiltonian: an eigenvalue 0, on the imaginary axis
        # scaling |det(c Z)| = 1 (Byers) balances the eigenvalues' moduli about 1, so the
        # iteration converges quadratically from the start; near convergence c -> 1 and the
        # determinant (a second LU) is no longer worth its cost
        c = abs(det(Z)) ** (-1.0 / (2 * n)) if it < 3 else 1.0
        z_next = (0.5 * c) * Z + (0.5 / c) * zi
        change = np.abs(z_next - Z).sum() / np.abs(z_next).sum()
        Z = z_next  # noqa: N806
        if change < SIGN_TOL:
            break
    if not change < SIGN_TOL:
        raise InvalidInputError("care: the sign iteration of the Hamiltonian did not converge "
                                "(an eigenvalue on the imaginary axis: is (A, B) stabilisable "
                                "and Q >= 0?)")
    # sign(H) = W has eigenvalue -1 on the stable invariant subspace, spanned by [I; P]:
    # (W + I) [I; P] = 0, i.e. W12 P = -(W11 + I) and (W22 + I) P = -W21. The second block
    # (square) is solved, which was the most accurate of the three ways measured (normal
    # equations and least squares of both blocks lose digits); if it is singular, or P does not
    # satisfy the first block, least squares over both
    w = Z + np.eye(2 * n)
    try:
        p = np.linalg.solve(w[n:, n:], -w[n:, :n])
        ok = np.abs(w[:n, :n] + w[:n, n:] @ p).max() <= 1e-8 * (1.0 + np.abs(w[:n, n:]).max()
                                                                 * np.abs(p).max())
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        p = np.linalg.lstsq(w[:, n:], -w[:, :n], rcond=None)[0]
    return 0.5 * (p + p.T)


def care_residual(A, B, Q, R, P) -> float:  # noqa: N803
    """Relative residual ``|A^T P + P A - P B R^-1 B^T P + Q| / (|Q| + 2 |A| |P| + |P G P|)``
    (max norms; G = B R^-1 B^T): about machine precision for a solution."""
    A, B, Q, R, P = (np.asarray(a, dtype=float) for a in (A, B, Q, R, P))  # noqa: N806
    if not all(np.isfinite(a).all() for a in (A, B, Q, R, P)):
        raise InvalidInputError("care_residual: the matrices must be finite")
    pgp = P @ B @ np.linalg.solve(R, B.T) @ P
    res = A.T @ P + P @ A - pgp + Q
    scale = np.abs(Q).max() + 2 * np.abs(A).max() * np.abs(P).max() + np.abs(pgp).max()
    return float(np.abs(res).max() / scale) if scale > 0 else float(np.abs(res).max())


__all__ = ("care", "care_residual")
