"""Infinite-horizon continuous LQR for the linearised base dynamics (Sec. III.B, Eqs. (22)-(23)).

J = int X^T Q X + tau^T R tau dt  gives  K = R^-1 B^T S_are, with S_are the stabilising solution of
the continuous algebraic Riccati equation; the base controller is tau = K (X_d - X) + tau_d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from anymal_lqr.errors import AnymalLqrError

FloatArray = NDArray[np.float64]


class LqrError(AnymalLqrError):
    """The Riccati equation has no stabilising solution at this linearisation."""


@dataclass(frozen=True)
class LqrSolution:
    """Attributes: gain K (m x n), riccati S (n x n), closed_loop_eigenvalues of A - B K."""

    gain: FloatArray
    riccati: FloatArray
    closed_loop_eigenvalues: NDArray[np.complex128]


def solve_lqr(a: FloatArray, b: FloatArray, q: FloatArray, r: FloatArray) -> LqrSolution:
    """Solve the continuous-time LQR with SciPy's CARE solver.

    Raises:
        LqrError: when the solver fails or the result is not finite or not stabilising.
    """
    try:
        s = scipy.linalg.solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LqrError(f"continuous ARE failed: {exc}") from exc
    gain = np.linalg.solve(r, b.T @ s)
    if not np.all(np.isfinite(gain)):
        raise LqrError("LQR gain is not finite")
    eig = np.linalg.eigvals(a - b @ gain)
    if np.max(eig.real) >= 0.0:
        raise LqrError(f"LQR closed loop is not Hurwitz (max real eigenvalue {np.max(eig.real):.3g})")
    return LqrSolution(gain, s, eig)
