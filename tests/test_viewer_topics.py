"""What viewers need in a bag (issue 18): /tf, /tf_static, /robot_description. Oracles: MuJoCo's own foot
positions for the transforms, rosbags' serialiser for our TFMessage bytes, example-robot-data's URDF loaded by
Pinocchio for the description; the bag is read with mcap-ros2-support, a reader this project did not write."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import domain_coordinator
import numpy as np
import pinocchio as pin
import pytest

import msgs_schema
from anymal_lqr.model import LEGS, RobotModel, urdf_path
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig
from anymal_lqr.viewer.transforms import (
    TfMessageEncoder,
    TransformTree,
    primitive_urdf,
    tf_message_cdr_reference,
)

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL="egl")
RUN_S = 5.0


def test_tf_encoder_writes_the_bytes_rosbags_writes() -> None:
    robot = RobotModel()
    tree = TransformTree()
    state = robot.standing_state()
    state.joint_position = state.joint_position + np.linspace(-0.3, 0.3, 12)
    state.base_position_world = np.array([1.25, -0.5, 0.44])
    for transforms, stamp in ((tree.transforms(state), 1_234_567_890_123), (tree.static_transforms(), 0)):
        encoder = TfMessageEncoder([(t.parent, t.child) for t in transforms])
        assert encoder.encode(transforms, stamp) == tf_message_cdr_reference(transforms, stamp)


def test_robot_description_has_example_robot_data_joints_and_link_lengths_and_no_meshes() -> None:
    text = primitive_urdf()
    assert "<mesh" not in text and "package://" not in text
    ours = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    theirs = pin.buildModelFromUrdf(urdf_path(), pin.JointModelFreeFlyer())
    assert list(ours.names) == list(theirs.names)
    for a, b in zip(ours.jointPlacements, theirs.jointPlacements, strict=True):
        np.testing.assert_allclose(a.homogeneous, b.homogeneous, atol=1e-12)
    np.testing.assert_allclose(ours.lowerPositionLimit, theirs.lowerPositionLimit)
    # Every link that has a collision shape has it as its visual too (what a viewer draws).
    root = ET.fromstring(text)
    for link in root.iter("link"):
        assert len(link.findall("visual")) == len(link.findall("collision")), link.get("name")


def _foot_sphere_offset(link: str) -> np.ndarray:
    """The foot sphere's centre in its link, read from example-robot-data's URDF (not from our code)."""
    root = ET.parse(urdf_path()).getroot()
    for element in root.iter("link"):
        if element.get("name") == link:
            for collision in element.findall("collision"):
                if collision.find("geometry/sphere") is not None:
                    return np.array([float(x) for x in collision.find("origin").get("xyz").split()])
    raise AssertionError(f"no sphere on {link}")


def _quaternion_matrix(q) -> np.ndarray:
    return pin.Quaternion(q.w, q.x, q.y, q.z).toRotationMatrix()


@pytest.mark.slow
def test_feet_composed_from_the_bags_tf_match_mujoco_at_every_state(tmp_path: Path) -> None:
    """A 5 s lockstep trot recorded with /tf and /tf_static: composing odom -> base -> ... -> *_FOOT from the bag
    (mcap-ros2-support) and adding the URDF's foot-sphere offset gives MuJoCo's foot-sphere centres of the same
    states (the in-process loop, bit-identical to lockstep, same seed and command) to 1e-6 m."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / "trot"
    topics = ",".join((msgs_schema.TF, msgs_schema.TF_STATIC, msgs_schema.ROBOT_DESCRIPTION, msgs_schema.ODOM,
                       msgs_schema.JOINT_STATES))
    with domain_coordinator.domain_id() as domain:
        proc = subprocess.run(
            [sys.executable, "-m", "nodes.launch", "--domain-id", str(domain), "--mode", "lockstep", "--duration",
             str(RUN_S), "--cmd", "0.5,0,0", "--record", str(bag), "--record-topics", topics, "--quiet",
             "--timeout-s", "240"], capture_output=True, text=True, timeout=300, cwd=ROOT, env=ENV)
    assert proc.returncode == 0, proc.stderr[-3000:]

    static: dict[str, tuple[str, pin.SE3]] = {}
    dynamic: dict[int, dict[str, tuple[str, pin.SE3]]] = {}
    description = None
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        wanted = [msgs_schema.TF, msgs_schema.TF_STATIC, msgs_schema.ROBOT_DESCRIPTION]
        for _schema, channel, _message, msg in reader.iter_decoded_messages(topics=wanted):
            if channel.topic == msgs_schema.ROBOT_DESCRIPTION:
                description = msg.data
                continue
            for t in msg.transforms:
                tr = t.transform
                pose = pin.SE3(_quaternion_matrix(tr.rotation), np.array([tr.translation.x, tr.translation.y,
                                                                          tr.translation.z]))
                if channel.topic == msgs_schema.TF_STATIC:
                    static[t.child_frame_id] = (t.header.frame_id, pose)
                else:
                    key = t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec
                    dynamic.setdefault(key, {})[t.child_frame_id] = (t.header.frame_id, pose)
    assert description is not None and "LF_HAA" in description

    def world_pose(frame: str, edges: dict[str, tuple[str, pin.SE3]]) -> pin.SE3:
        pose = pin.SE3.Identity()
        while frame != "odom":
            parent, relative = edges[frame] if frame in edges else static[frame]
            pose = relative * pose
            frame = parent
        return pose

    loop = LocomotionLoop(SimulationConfig(duration_s=RUN_S, command=VelocityCommand(0.5, 0.0, 0.0), seed=0))
    offsets = {leg: _foot_sphere_offset(f"{leg.name}_FOOT") for leg in LEGS}
    period_ns = int(round(loop.dt * 1e9))
    worst = 0.0
    compared = 0
    for k in range(int(round(RUN_S / loop.dt)) + 1):
        key = k * period_ns
        if key in dynamic:
            mujoco_feet = loop.emulator.foot_contacts().position_world
            for leg in LEGS:
                foot = world_pose(f"{leg.name}_FOOT", dynamic[key]).act(offsets[leg])
                worst = max(worst, float(np.max(np.abs(foot - mujoco_feet[int(leg)]))))
            compared += 1
        if k < int(round(RUN_S / loop.dt)):
            loop.step()
    assert compared >= int(round(RUN_S / loop.dt)), compared  # every state of the run has its /tf
    assert worst <= 1e-6, worst
    assert float(np.ptp([world_pose("base", dynamic[k]).translation[0] for k in dynamic])) > 1.0  # it walked
