"""LIPM transition matrices (Eqs. 2-4) against numerical integration of Eq. (1)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from anymal_lqr.errors import ConfigError
from anymal_lqr.planning.lipm import lipm_omega, lipm_transition


def _integrate(x0, p, t, omega):
    """Integrate xdd = omega^2 (x - p) (Eq. 1) numerically from state x0 over t seconds."""
    sol = solve_ivp(
        lambda _t, s: [s[1], omega**2 * (s[0] - p)],
        (0.0, t),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    )
    assert sol.success
    return sol.y[:, -1]


@pytest.mark.parametrize("t", [0.01, 0.1, 0.3, 0.7])
@pytest.mark.parametrize(
    ("x0", "p"), [((0.0, 0.0), 0.05), ((0.1, -0.4), 0.0), ((-0.2, 0.8), 0.15), ((0.3, 0.0), 0.3)]
)
@pytest.mark.parametrize("omega", [lipm_omega(0.42, 9.8), 2.0])
def test_propagate_matches_numerical_integration(t, x0, p, omega):
    """A(t) x0 + B(t) p equals the solution of Eq. (1) integrated by solve_ivp."""
    expected = _integrate(np.array(x0), p, t, omega)
    tr = lipm_transition(t, omega)
    actual = tr.A @ np.array(x0) + tr.B * p
    np.testing.assert_allclose(actual, expected, rtol=1e-10, atol=1e-12)


def test_transition_matrices_are_linear_in_state_and_zmp():
    """Columns of A(t) and B(t) equal the integrated responses to unit state and unit ZMP."""
    omega, t = lipm_omega(0.42, 9.8), 0.25
    tr = lipm_transition(t, omega)
    assert tr.A.shape == (2, 2) and tr.B.shape == (2,)
    np.testing.assert_allclose(tr.A[:, 0], _integrate(np.array([1.0, 0.0]), 0.0, t, omega), rtol=1e-10)
    np.testing.assert_allclose(tr.A[:, 1], _integrate(np.array([0.0, 1.0]), 0.0, t, omega), rtol=1e-10)
    np.testing.assert_allclose(tr.B, _integrate(np.array([0.0, 0.0]), 1.0, t, omega), rtol=1e-10)


def test_zero_time_is_identity():
    """A(0) = I and B(0) = 0."""
    tr = lipm_transition(0.0, 3.0)
    np.testing.assert_array_equal(tr.A, np.eye(2))
    np.testing.assert_array_equal(tr.B, np.zeros(2))


def test_omega_is_sqrt_g_over_z():
    """omega = sqrt(|g| / z_CoM)."""
    assert lipm_omega(0.42, 9.8) == pytest.approx(math.sqrt(9.8 / 0.42), rel=1e-15)
    assert lipm_omega(1.0, 4.0) == pytest.approx(2.0, rel=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"com_height_m": 0.0, "gravity_mps2": 9.8}, "com_height_m"),
        ({"com_height_m": 0.42, "gravity_mps2": -9.8}, "gravity_mps2"),
        ({"com_height_m": float("nan"), "gravity_mps2": 9.8}, "com_height_m"),
    ],
)
def test_omega_rejects_bad_arguments(kwargs, field):
    """Non-positive or non-finite height/gravity raise ConfigError naming the argument."""
    with pytest.raises(ConfigError, match=field):
        lipm_omega(**kwargs)


def test_transition_rejects_bad_arguments():
    """Non-positive omega or a non-finite duration raise ConfigError naming the argument."""
    with pytest.raises(ConfigError, match="omega"):
        lipm_transition(0.1, 0.0)
    with pytest.raises(ConfigError, match="t_s"):
        lipm_transition(float("nan"), 2.0)
