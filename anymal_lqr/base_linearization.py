"""The base dynamics f of Eq. (15) in the 12-dim state of Eq. (16), and its linearisation (17)-(21).

State X = [p_world (3), rpy (3), v_world (3), omega_body (3)]: base position, ZYX Euler angles
(roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll)), base linear velocity in the world frame and
angular velocity in the body frame. The joints are held at their current position and velocity.

The linearisation is the paper's reference method: central finite differences of f over the 12
states with step 1e-5 (24 evaluations of Eq. (15)); B_2 = J_b M_c^-1 P S is evaluated in closed form
(Eq. (21)), with the rotation that maps Pinocchio's body-frame linear acceleration to the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from anymal_lqr.model import NV, base_rotation_from_q
from anymal_lqr.projected_dynamics import ContactTerms, ProjectedDynamics

FloatArray = NDArray[np.float64]
STATE_DIM = 12


def wrap_angle(angle: FloatArray | float) -> FloatArray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def base_state_from_pinocchio(q: FloatArray, v: FloatArray) -> FloatArray:
    """X of Eq. (16) from Pinocchio's (q, v)."""
    rotation = base_rotation_from_q(q)
    x = np.empty(STATE_DIM)
    x[0:3] = q[0:3]
    x[3:6] = pin.rpy.matrixToRpy(rotation)
    x[6:9] = rotation @ v[0:3]
    x[9:12] = v[3:6]
    return x


def pinocchio_base_from_state(x: FloatArray, q: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Pinocchio (q, v) with the base replaced by X and the joints of (q, v) kept."""
    rotation = pin.rpy.rpyToMatrix(x[3:6])
    quat = pin.Quaternion(rotation)
    q_new = q.copy()
    v_new = v.copy()
    q_new[0:3] = x[0:3]
    q_new[3:7] = (quat.x, quat.y, quat.z, quat.w)
    v_new[0:3] = rotation.T @ x[6:9]
    v_new[3:6] = x[9:12]
    return q_new, v_new


@dataclass(frozen=True)
class BaseLinearization:
    """Eq. (17)-(18): Xdot = A X + B tau around the current state.

    Attributes:
        a_matrix: A (12x12) = [[0, I], [A21, A22]].
        b_matrix: B (12x18) = [[0], [B2]]; its first 6 columns are zero because of S (Eq. (13)).
        terms: the dynamics terms at the linearisation point.
    """

    a_matrix: FloatArray
    b_matrix: FloatArray
    terms: ContactTerms


class BaseDynamics:
    """Evaluates f (Eq. (15)) and linearises it (Eqs. (19)-(21))."""

    def __init__(self, dynamics: ProjectedDynamics, fd_step: float = 1e-5) -> None:
        self.dynamics = dynamics
        self.fd_step = fd_step

    def base_acceleration(self, terms: ContactTerms, v: FloatArray, rotation: FloatArray, tau: FloatArray) -> FloatArray:
        """f of Eq. (15): [world linear acceleration of the base origin, body angular acceleration]."""
        qdd = ProjectedDynamics.forward_dynamics(terms, tau)
        out = np.empty(6)
        out[0:3] = rotation @ (qdd[0:3] + np.cross(v[3:6], v[0:3]))
        out[3:6] = qdd[3:6]
        return out

    def evaluate(self, x: FloatArray, q: FloatArray, v: FloatArray, stance: NDArray[np.bool_], tau: FloatArray) -> FloatArray:
        """f(X, tau) with the joints of (q, v) held."""
        q_x, v_x = pinocchio_base_from_state(x, q, v)
        terms = self.dynamics.compute(q_x, v_x, stance)
        return self.base_acceleration(terms, v_x, pin.rpy.rpyToMatrix(x[3:6]), tau)

    def linearize(
        self, q: FloatArray, v: FloatArray, stance: NDArray[np.bool_], tau0: FloatArray, terms: ContactTerms | None = None
    ) -> BaseLinearization:
        """A and B of Eq. (18) at (q, v, tau0) by central differences (step ``fd_step``) of f."""
        x0 = base_state_from_pinocchio(q, v)
        if terms is None:
            terms = self.dynamics.compute(q, v, stance)
        a21_a22 = np.empty((6, STATE_DIM))
        h = self.fd_step
        for j in range(STATE_DIM):
            xp = x0.copy()
            xm = x0.copy()
            xp[j] += h
            xm[j] -= h
            a21_a22[:, j] = (self.evaluate(xp, q, v, stance, tau0) - self.evaluate(xm, q, v, stance, tau0)) / (2 * h)
        a = np.zeros((STATE_DIM, STATE_DIM))
        a[0:6, 6:12] = np.eye(6)
        a[6:12, :] = a21_a22
        rotation = base_rotation_from_q(q)
        b = np.zeros((STATE_DIM, NV))
        b[6:12] = self.input_rows(terms, rotation)
        return BaseLinearization(a, b, terms)

    @staticmethod
    def input_rows(terms: ContactTerms, rotation: FloatArray) -> FloatArray:
        """B_2 = J_b M_c^-1 P S of Eq. (21) (6x18), linear rows rotated to the world frame."""
        gain = ProjectedDynamics.input_matrix(terms)
        b2 = np.empty((6, NV))
        b2[0:3] = rotation @ gain[0:3]
        b2[3:6] = gain[3:6]
        return b2
