"""ANYmal B: legs, joint order, the Pinocchio model and the canonical robot state.

Leg and joint order are defined here and nowhere else:

* ``Leg`` is LF, RF, LH, RH (the ROS-facing order, also MuJoCo's URDF order).
* ``JOINT_NAMES`` lists the 12 actuated joints leg by leg in that order, HAA, HFE, KFE.
* Pinocchio orders its joints LF, LH, RF, RH; ``RobotModel`` maps between the two by name.

Conventions of ``RobotState`` (the canonical state every component exchanges):

* base position in the world frame [m];
* base orientation as a unit quaternion (x, y, z, w), body to world;
* base linear velocity in the world frame [m/s] and angular velocity in the body frame [rad/s]
  (the paper's generalized velocity, Sec. III, and MuJoCo's free joint);
* joint positions [rad] and velocities [rad/s] in ``JOINT_NAMES`` order.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from anymal_lqr.errors import ModelError, parse_choice

try:  # the compiled stages (anymal_lqr/native, built by pip install); see RobotModel.native
    from anymal_lqr import _native  # type: ignore[attr-defined]  # the nanobind extension has no stub
except ImportError as _exc:  # pragma: no cover - only on an install that did not build it
    _native = None
    _NATIVE_IMPORT_ERROR: ImportError | None = _exc
else:
    _NATIVE_IMPORT_ERROR = None

_NATIVE_JOINT_TYPES = {"JointModelFreeFlyer": 0, "JointModelRX": 1, "JointModelRY": 2, "JointModelRZ": 3}

FloatArray = NDArray[np.float64]


class Leg(enum.IntEnum):
    """The four legs, in the project's one leg order."""

    LF = 0
    RF = 1
    LH = 2
    RH = 3

    @property
    def is_left(self) -> bool:
        return self in (Leg.LF, Leg.LH)

    @property
    def is_front(self) -> bool:
        return self in (Leg.LF, Leg.RF)


LEGS: tuple[Leg, ...] = tuple(Leg)
JOINTS_PER_LEG = 3
JOINT_SUFFIXES: tuple[str, ...] = ("HAA", "HFE", "KFE")
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg.name}_{s}" for leg in LEGS for s in JOINT_SUFFIXES)
FOOT_FRAME_NAMES: tuple[str, ...] = tuple(f"{leg.name}_FOOT" for leg in LEGS)
NUM_JOINTS = len(JOINT_NAMES)
NV = 6 + NUM_JOINTS

TORQUE_LIMIT_NM = 40.0
"""Actuator torque limit of ANYmal's series-elastic actuators (paper Sec. IV)."""

GRAVITY_MPS2 = 9.81
FOOT_SPHERE_RADIUS_M = 0.031
NOMINAL_JOINT_POSITION: FloatArray = np.array([-0.1, 0.7, -1.0, 0.1, 0.7, -1.0, -0.1, -0.7, 1.0, 0.1, -0.7, 1.0])
"""Standing joint angles in ``JOINT_NAMES`` order (example-robot-data's ``standing`` posture)."""


def leg_joint_slice(leg: Leg) -> slice:
    """Indices of ``leg``'s three joints in ``JOINT_NAMES`` order."""
    return slice(JOINTS_PER_LEG * int(leg), JOINTS_PER_LEG * (int(leg) + 1))


_STATE_FIELD_SIZES = (("base_position_world", 3), ("base_quaternion_xyzw", 4), ("base_linear_velocity_world", 3),
                      ("base_angular_velocity_body", 3), ("joint_position", NUM_JOINTS), ("joint_velocity", NUM_JOINTS))


@dataclass
class RobotState:
    """Measured (or simulated) robot state in the canonical conventions of this module."""

    base_position_world: FloatArray
    base_quaternion_xyzw: FloatArray
    base_linear_velocity_world: FloatArray
    base_angular_velocity_body: FloatArray
    joint_position: FloatArray
    joint_velocity: FloatArray

    def __post_init__(self) -> None:
        for name, n in _STATE_FIELD_SIZES:
            value = getattr(self, name)
            if not (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (n,)):
                value = np.asarray(value, dtype=np.float64).reshape(-1)
                if value.shape != (n,):
                    raise ModelError(f"RobotState.{name} has {value.size} entries, expected {n}")
                setattr(self, name, value)
            # A finite sum of squares has no inf or NaN term (one that overflows is looked at term by term).
            if not math.isfinite(float(value @ value)) and not np.all(np.isfinite(value)):
                raise ModelError(f"RobotState.{name}={value} is not finite")
        quaternion = self.base_quaternion_xyzw
        norm = math.sqrt(float(quaternion @ quaternion))  # np.linalg.norm's arithmetic, without its overhead
        if not 0.9 < norm < 1.1:
            raise ModelError(f"RobotState.base_quaternion_xyzw has norm {norm:.3f}, expected 1")
        if abs(norm - 1.0) > 1e-12:  # keep an already unit quaternion bit-for-bit (lockstep equivalence)
            self.base_quaternion_xyzw = self.base_quaternion_xyzw / norm

    @property
    def base_rotation(self) -> FloatArray:
        """Rotation matrix body -> world."""
        x, y, z, w = self.base_quaternion_xyzw
        return pin.Quaternion(w, x, y, z).toRotationMatrix()

    def heading_velocity(self) -> FloatArray:
        """(vx, vy) in the heading (yaw-only) frame and the yaw rate about world z: the command's frame."""
        rotation = self.base_rotation
        yaw = np.arctan2(rotation[1, 0], rotation[0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        vw = self.base_linear_velocity_world
        yaw_rate = (rotation @ self.base_angular_velocity_body)[2]
        return np.array([c * vw[0] + s * vw[1], -s * vw[0] + c * vw[1], yaw_rate])


_last_rotation: tuple[tuple[float, ...], FloatArray] | None = None
"""(quaternion x, y, z, w as floats, its rotation matrix) of the last ``base_rotation_from_q`` call; replaced
as one tuple, so a thread never sees one quaternion with another's matrix."""


def base_rotation_from_q(q: FloatArray) -> FloatArray:
    """Body -> world rotation of Pinocchio's free-flyer configuration q (quaternion x, y, z, w in q[3:7]).

    A control cycle asks for the rotation of one q six times; the last result is kept and copied when
    the quaternion is the same (its values, bit for bit), which costs a tenth of the Pinocchio call."""
    global _last_rotation
    key = (float(q[3]), float(q[4]), float(q[5]), float(q[6]))
    last = _last_rotation
    if last is not None and last[0] == key:
        return last[1].copy()
    rotation = pin.Quaternion(key[3], key[0], key[1], key[2]).toRotationMatrix()
    _last_rotation = (key, rotation)
    return rotation.copy()


class Numerics(str, enum.Enum):
    """Where the fast path's dynamics terms, linearisation, Newton-Kleinman steps, the footstep MPC's QPs and the
    estimator's filter cycle run: C++ (``anymal_lqr._native``, default) or Python (their oracle)."""

    COMPILED = "compiled"
    PYTHON = "python"

    @classmethod
    def parse(cls, value: str | Numerics) -> Numerics:
        return parse_choice(cls, value, "numerics")


def native_module():
    """The compiled module ``anymal_lqr._native``; a ModelError naming the fix when the install did not build it."""
    if _native is None:
        raise ModelError(
            f"the compiled fast path (anymal_lqr._native) is not built: {_NATIVE_IMPORT_ERROR}. Reinstall with "
            "`.venv/bin/pip install -e .` (it compiles with CMake and g++), or set the parameter numerics: python "
            "(under /** in the parameter file)"
        )
    return _native


def urdf_path() -> str:
    """Path of ANYmal B's URDF inside the installed example-robot-data package (never copied here)."""
    import os

    try:
        import example_robot_data
    except ImportError as exc:
        raise ModelError(
            f"the ANYmal B model needs the Python package example-robot-data-loaders (module example_robot_data), "
            f"which cannot be imported ({exc}); install it with: pip install example-robot-data-loaders"
        ) from exc

    path = os.path.join(
        example_robot_data.getModelPath("anymal_b_simple_description/robots/anymal.urdf"),
        "anymal_b_simple_description/robots/anymal.urdf",
    )
    if not os.path.exists(path):
        raise ModelError(f"ANYmal B URDF not found at {path}; install example-robot-data-loaders")
    return path


class RobotModel:
    """The Pinocchio model of ANYmal B with a free-flyer, plus the canonical <-> Pinocchio mapping.

    Pinocchio's free-flyer velocity is (linear, angular) both in the body frame and its joints are
    ordered LF, LH, RF, RH. ``to_pinocchio`` and ``joint_*_from_pinocchio`` are the only places the
    orders and velocity conventions are converted.
    """

    def __init__(self) -> None:
        self.model: pin.Model = pin.buildModelFromUrdf(urdf_path(), pin.JointModelFreeFlyer())
        m = self.model
        if m.nq != 19 or m.nv != NV:
            raise ModelError(f"ANYmal B model has nq={m.nq}, nv={m.nv}; expected 19, {NV}")
        # Index of each canonical joint in Pinocchio's joint-velocity vector (after the 6 base dofs).
        self.pin_joint_index = np.array([m.joints[m.getJointId(n)].idx_v - 6 for n in JOINT_NAMES])
        self.foot_frame_ids = tuple(m.getFrameId(n) for n in FOOT_FRAME_NAMES)
        for name, fid in zip(FOOT_FRAME_NAMES, self.foot_frame_ids, strict=True):
            if fid >= m.nframes:
                raise ModelError(f"frame {name} missing from the ANYmal B model")
        self.total_mass_kg = float(pin.computeTotalMass(m))

    def create_data(self) -> pin.Data:
        return self.model.createData()

    @cached_property
    def native(self):
        """The C++ copy of this model (``anymal_lqr._native.Robot``) that the compiled stages share: its joints,
        joint placements, inertias and FOOT frames, rebuilt in Pinocchio's C++ API."""
        native = native_module()
        m = self.model
        if np.any(m.armature != 0.0):
            raise ModelError("the compiled stages do not model rotor armature; set numerics: python")
        joints = []
        for j in range(1, m.njoints):
            shortname = m.joints[j].shortname()
            if shortname not in _NATIVE_JOINT_TYPES:
                raise ModelError(f"the compiled stages have no joint type {shortname} (joint {m.names[j]}); "
                                 "set numerics: python")
            spec = native.JointSpec()
            spec.type = _NATIVE_JOINT_TYPES[shortname]
            spec.parent = int(m.parents[j])
            spec.placement = np.ascontiguousarray(m.jointPlacements[j].homogeneous)
            spec.mass = float(m.inertias[j].mass)
            spec.lever = np.array(m.inertias[j].lever, dtype=np.float64)
            spec.inertia = np.array(m.inertias[j].inertia, dtype=np.float64)
            joints.append(spec)
        feet = []
        for fid in self.foot_frame_ids:
            foot = native.FootSpec()
            foot.joint = int(m.frames[fid].parentJoint)
            foot.placement = np.ascontiguousarray(m.frames[fid].placement.homogeneous)
            feet.append(foot)
        return native.Robot(joints, feet)

    @cached_property
    def pin_leg_v_index(self) -> tuple[NDArray[np.int64], ...]:
        """For each canonical leg, its three indices in Pinocchio's 18-dim velocity vector."""
        return tuple(6 + self.pin_joint_index[leg_joint_slice(leg)] for leg in LEGS)

    def joints_to_pinocchio(self, joint_values: FloatArray) -> FloatArray:
        """Reorder a 12-vector from ``JOINT_NAMES`` order to Pinocchio's joint order."""
        out = np.empty(NUM_JOINTS)
        out[self.pin_joint_index] = joint_values
        return out

    def joints_from_pinocchio(self, pin_joint_values: FloatArray) -> FloatArray:
        """Reorder a 12-vector from Pinocchio's joint order to ``JOINT_NAMES`` order."""
        return np.asarray(pin_joint_values)[self.pin_joint_index]

    def to_pinocchio(self, state: RobotState) -> tuple[FloatArray, FloatArray]:
        """Pinocchio (q, v) of a canonical state: v's base part is (R^T v_world, omega_body)."""
        q = np.empty(19)
        q[:3] = state.base_position_world
        q[3:7] = state.base_quaternion_xyzw
        q[7:] = self.joints_to_pinocchio(state.joint_position)
        v = np.empty(NV)
        v[:3] = state.base_rotation.T @ state.base_linear_velocity_world
        v[3:6] = state.base_angular_velocity_body
        v[6:] = self.joints_to_pinocchio(state.joint_velocity)
        return q, v

    def from_pinocchio(self, q: FloatArray, v: FloatArray) -> RobotState:
        rotation = base_rotation_from_q(q)
        return RobotState(
            base_position_world=q[:3].copy(),
            base_quaternion_xyzw=q[3:7].copy(),
            base_linear_velocity_world=rotation @ v[:3],
            base_angular_velocity_body=v[3:6].copy(),
            joint_position=self.joints_from_pinocchio(q[7:]),
            joint_velocity=self.joints_from_pinocchio(v[6:]),
        )

    def standing_state(self, base_height_m: float | None = None) -> RobotState:
        """Nominal standing state: level base, ``NOMINAL_JOINT_POSITION``, feet spheres on z=0."""
        state = RobotState(
            np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3),
            NOMINAL_JOINT_POSITION.copy(), np.zeros(NUM_JOINTS),
        )
        if base_height_m is None:
            q, _ = self.to_pinocchio(state)
            data = self.create_data()
            pin.framesForwardKinematics(self.model, data, q)
            lowest = min(data.oMf[f].translation[2] for f in self.foot_frame_ids)
            base_height_m = -lowest + self.foot_frame_height_on_ground_m
        state.base_position_world[2] = base_height_m
        return state

    @cached_property
    def foot_frame_height_on_ground_m(self) -> float:
        """Height of a FOOT frame above the ground when its collision sphere touches z=0.

        The URDF puts the sphere centre ``FOOT_SPHERE_CENTER_OFFSET_M`` above the FOOT frame.
        """
        return FOOT_SPHERE_RADIUS_M - FOOT_SPHERE_CENTER_OFFSET_M


FOOT_SPHERE_CENTER_OFFSET_M = 0.02325
"""The URDF's foot collision sphere sits this far above each FOOT frame (along the shank axis)."""
