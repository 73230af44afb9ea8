"""Oracles shared by the tests, built only from Pinocchio's own algorithms (never from anymal_lqr's code)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from anymal_lqr.model import Leg, RobotModel


def pinocchio_contact_dynamics(
    robot: RobotModel, q: np.ndarray, v: np.ndarray, tau_joints: np.ndarray, stance: np.ndarray
) -> tuple[np.ndarray, np.ndarray, pin.Data]:
    """(qdd, lambda (3k,), data) of M qdd + h = S tau + J^T lambda, J qdd + Jdot v = 0, by pin.constraintDynamics
    with one 3-D rigid contact per stance foot in LOCAL_WORLD_ALIGNED axes."""
    model = robot.model
    data = model.createData()
    models = pin.StdVec_RigidConstraintModel()
    for leg in Leg:
        if stance[int(leg)]:
            frame = model.frames[robot.foot_frame_ids[int(leg)]]
            models.append(
                pin.RigidConstraintModel(
                    pin.ContactType.CONTACT_3D, model, frame.parentJoint, frame.placement, pin.LOCAL_WORLD_ALIGNED
                )
            )
    datas = pin.StdVec_RigidConstraintData()
    for cm in models:
        datas.append(cm.createData())
    pin.initConstraintDynamics(model, data, models, datas)
    qdd = pin.constraintDynamics(model, data, q, v, np.r_[np.zeros(6), tau_joints], models, datas).copy()
    return qdd, data.lambda_c.copy(), data
