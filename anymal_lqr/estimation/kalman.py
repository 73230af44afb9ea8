"""The linear Kalman filter: x_{k+1} = F x_k + u_k + w_k (w ~ N(0, Q)), y_k = H x_k + e_k (e ~ N(0, R)).

Predict: x <- F x + u, P <- F P F^T + Q. Update: S = H P H^T + R, K = P H^T S^-1, x <- x + K (y - H x),
P <- (I - K H) P (I - K H)^T + K R K^T (the Joseph form, which keeps P symmetric positive definite in
floating point). For a linear Gaussian model the filtered mean and covariance equal the marginal of the
batch least-squares (MAP) solution over the whole trajectory (``tests/test_estimation.py`` checks this).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.errors import AnymalLqrError

FloatArray = NDArray[np.float64]


class EstimationError(AnymalLqrError):
    """A filter step could not be taken (a covariance that is not positive definite)."""


class LinearKalmanFilter:
    """Mean ``x`` and covariance ``P`` of the state, advanced by ``predict`` and ``update``."""

    def __init__(self, mean: FloatArray, covariance: FloatArray) -> None:
        self.x = np.array(mean, dtype=np.float64)
        self.p = np.array(covariance, dtype=np.float64)
        n = self.x.shape[0]
        if self.x.shape != (n,) or self.p.shape != (n, n):
            raise EstimationError(f"mean of shape {self.x.shape} and covariance of shape {self.p.shape} do not match")
        self._eye = np.eye(n)

    def predict(self, f: FloatArray, u: FloatArray, q: FloatArray) -> None:
        self.x = f @ self.x + u
        self.p = f @ self.p @ f.T + q

    def update(self, h: FloatArray, y: FloatArray, r: FloatArray) -> None:
        if h.shape[0] == 0:
            return
        s = h @ self.p @ h.T + r
        try:
            gain = np.linalg.solve(s, h @ self.p).T  # P H^T S^-1 (S and P symmetric)
        except np.linalg.LinAlgError as exc:
            raise EstimationError(f"innovation covariance is singular: {exc}") from None
        self.x = self.x + gain @ (y - h @ self.x)
        a = self._eye - gain @ h
        self.p = a @ self.p @ a.T + gain @ r @ gain.T
