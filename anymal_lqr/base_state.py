"""The 12-dim base state X of Eq. (16), shared by the planner (Eq. (10)'s references) and the LQR (Eqs. (15)-(23)).

X = [p_world (3), rpy (3), v_world (3), omega_body (3)]: base position, ZYX Euler angles (roll, pitch,
yaw with R = Rz(yaw) Ry(pitch) Rx(roll)), base linear velocity in the world frame and angular velocity
in the body frame.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from anymal_lqr.model import base_rotation_from_q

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
