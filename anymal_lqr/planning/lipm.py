"""Linear inverted pendulum model (LIPM): closed-form transition matrices, paper Sec. II.A.

Sign convention: the paper writes g = -9.8 m/s^2; here ``gravity_mps2`` is the positive magnitude
|g| and Eq. (1) reads ``xdd = omega^2 (x - p)`` with ``omega = sqrt(|g| / z_CoM)``. The state of one
horizontal axis is ``[position, velocity]`` and the ZMP ``p`` is held constant over the interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anymal_lqr.errors import ConfigError

FloatArray = NDArray[np.float64]


def _finite_float(name: str, value: object) -> float:
    try:
        result = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{name}={value!r} is not a number") from None
    if not math.isfinite(result):
        raise ConfigError(f"{name}={value!r} is not finite")
    return result


def lipm_omega(com_height_m: float, gravity_mps2: float) -> float:
    """Natural frequency of the LIPM, ``omega = sqrt(g / z_CoM)`` (below Eq. (4)).

    Args:
        com_height_m: Constant CoM height above the ZMP plane z_CoM [m], > 0.
        gravity_mps2: Magnitude of gravity |g| [m/s^2], > 0.

    Returns:
        omega [1/s].

    Raises:
        ConfigError: If either argument is non-finite or not positive.
    """
    z = _finite_float("com_height_m", com_height_m)
    g = _finite_float("gravity_mps2", gravity_mps2)
    if z <= 0.0:
        raise ConfigError(f"com_height_m={z} must be > 0")
    if g <= 0.0:
        raise ConfigError(f"gravity_mps2={g} must be > 0 (use the magnitude |g|)")
    return math.sqrt(g / z)


@dataclass(frozen=True)
class LipmTransition:
    """Closed-form LIPM transition over ``t`` seconds, Eqs. (3)-(4).

    ``x(t) = A(t) x(0) + B(t) p`` with::

        A(t) = [[cosh(w t),     sinh(w t) / w],
                [w sinh(w t),   cosh(w t)    ]]          (3)
        B(t) = [1 - cosh(w t),  -w sinh(w t)]            (4)

    Attributes:
        A: State transition matrix, shape (2, 2), read-only.
        B: ZMP input vector, shape (2,), read-only.
    """

    A: FloatArray
    B: FloatArray


def lipm_transition(t_s: float, omega: float) -> LipmTransition:
    """Transition matrices A(t), B(t) of the LIPM, Eqs. (3)-(4).

    Args:
        t_s: Duration of the interval t [s] (finite; negative values propagate backwards).
        omega: LIPM natural frequency [1/s], > 0 (see ``lipm_omega``).

    Returns:
        The ``LipmTransition`` with A (2, 2) and B (2,).

    Raises:
        ConfigError: If ``t_s`` is not finite or ``omega`` is not finite and positive.
    """
    t = _finite_float("t_s", t_s)
    w = _finite_float("omega", omega)
    if w <= 0.0:
        raise ConfigError(f"omega={w} must be > 0")
    ch = math.cosh(w * t)
    sh = math.sinh(w * t)
    a = np.array([[ch, sh / w], [w * sh, ch]], dtype=np.float64)
    b = np.array([1.0 - ch, -w * sh], dtype=np.float64)
    a.setflags(write=False)
    b.setflags(write=False)
    return LipmTransition(A=a, B=b)
