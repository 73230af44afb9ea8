"""Recording and inspection (issue 6): bags from ``anymal-lqr-launch --record`` checked against readers this
project did not write (``mcap`` + ``mcap-ros2-support``, Python's ``sqlite3``) and against the publishers'
own counts, then the ``anymal-lqr bag`` inspector on the same bag.

One 2 s lockstep trot is recorded once per module and shared by the tests. Every wait is bounded.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import domain_coordinator
import numpy as np
import pytest

import msgs_schema
from anymal_lqr.params import DEFAULT_PARAMS_PATH, load_parameter_file, locomotion_parameters
from anymal_lqr.planning.planner import VelocityCommand
from anymal_lqr.sim.loop import LocomotionLoop, SimulationConfig
from nodes.wire import conversions as cv
from nodes.wire import plan_messages as pm

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
ENV = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL="egl")
PUBLISHED = re.compile(r"^\[\w+\] anymal-lqr-node: (\w+): published messages per topic: (\{.*\})$")
"""A node's shutdown line as the launcher forwards it: ``[process] anymal-lqr-node: node: ...`` (the process is the
node's own or its container)."""
RUN_S = 2.0


@dataclass(frozen=True)
class RecordedRun:
    bag: Path
    report: dict[str, Any]
    published: dict[str, int]
    """Per topic, summed over the node processes' own shutdown counts (the publisher-side oracle)."""
    stderr: str


def published_counts(stderr: str) -> tuple[dict[str, int], set[str]]:
    """(counts per topic summed over nodes, names of the nodes that reported) from the nodes' shutdown lines."""
    total: Counter[str] = Counter()
    nodes = set()
    for line in stderr.splitlines():
        if m := PUBLISHED.match(line):
            nodes.add(m.group(1))
            total.update(json.loads(m.group(2)))
    return dict(total), nodes


def mcap_counts_and_types(bag: Path) -> tuple[Counter[str], dict[str, str]]:
    """Messages per topic and schema name per topic, by decoding every message with mcap-ros2-support."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: Counter[str] = Counter()
    types: dict[str, str] = {}
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for channel in reader.get_summary().channels.values():
            counts[channel.topic] += 0
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            types[channel.topic] = schema.name
            assert decoded is not None
    return counts, types


def first_decoded(bag: Path, topic: str) -> Any:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = bag.glob("*.mcap")
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _s, _c, _m, decoded in reader.iter_decoded_messages(topics=[topic]):
            return decoded
    raise AssertionError(f"no message on {topic}")


def _stamps(bag: Path, topic: str) -> set[int]:
    """The distinct header stamps [ns] of ``topic`` in the bag (mcap-ros2-support); of /tf, its first transform's."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = bag.glob("*.mcap")
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        headers = (d.transforms[0].header if topic == msgs_schema.TF else d.header
                   for _s, _c, _m, d in reader.iter_decoded_messages(topics=[topic]))
        return {h.stamp.sec * 1_000_000_000 + h.stamp.nanosec for h in headers}


def cli(*args: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PY, "-m", "anymal_lqr.cli", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=ENV,
        timeout=timeout_s,
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    """A 2 s lockstep trot at 0.5 m/s recorded to MCAP with every schema topic."""
    out = tmp_path_factory.mktemp("recorded")
    bag = out / "trot"
    with domain_coordinator.domain_id() as domain:
        proc = subprocess.run(
            [
                PY,
                "-m",
                "nodes.launch",
                "--domain-id",
                str(domain),
                "--mode",
                "lockstep",
                "--duration",
                str(RUN_S),
                "--cmd",
                "0.5,0,0",
                "--record",
                str(bag),
                "--report",
                str(out / "report.json"),
                "--quiet",
                "--timeout-s",
                "150",
            ],
            capture_output=True,
            text=True,
            timeout=180,
            cwd=ROOT,
            env=ENV,
        )
    assert proc.returncode == 0, proc.stderr[-4000:]
    counts, nodes = published_counts(proc.stderr)
    assert nodes == set(msgs_schema.NODE_NAMES), proc.stderr[-3000:]
    # The report file, not stdout: Fast DDS may log transport warnings to stdout.
    return RecordedRun(bag, json.loads((out / "report.json").read_text()), counts, proc.stderr)


# ---------------------------------------------------------------------------------------------- recording
@pytest.mark.slow
def test_lockstep_bag_holds_every_published_message(recorded: RecordedRun) -> None:
    """Lockstep: per topic, the messages mcap-ros2-support decodes from the bag equal the count the publishing
    nodes report at shutdown, and the launcher's report says 0 lost; every schema topic has a channel."""
    counts, _ = mcap_counts_and_types(recorded.bag)
    schema = msgs_schema.load()
    assert set(counts) == set(schema.topics)
    for topic in schema.topics:
        if not schema[topic].derived:
            assert counts[topic] == recorded.published.get(topic, 0), topic
    # The derived viewer topics: one /tf per distinct state stamp, one /tf_static and /robot_description.
    odom_stamps = _stamps(recorded.bag, msgs_schema.ODOM)
    assert counts[msgs_schema.TF] == len(odom_stamps) > 0
    assert counts[msgs_schema.TF_STATIC] == counts[msgs_schema.ROBOT_DESCRIPTION] == 1
    period_s = locomotion_parameters(load_parameter_file(DEFAULT_PARAMS_PATH)).emulator.control_period_s
    assert (
        counts[msgs_schema.ODOM] >= RUN_S / period_s
    )  # the whole run, not an empty bag matching empty counts
    assert counts[msgs_schema.CONTACT_FORCES] == counts[msgs_schema.JOINT_COMMAND] > 0
    recording = recorded.report["recording"]
    assert recording["lost_total"] == 0
    for topic, entry in recording["topics"].items():
        assert entry["recorded"] == counts[topic], topic
        if not schema[topic].derived:
            assert entry["published"] == recorded.published.get(topic, 0), topic


@pytest.mark.slow
def test_rosbags_and_mcap_reader_agree_on_counts_types_and_content(recorded: RecordedRun) -> None:
    """rosbags (which wrote the bag) and mcap-ros2-support read the same counts and types, and decode the
    same first /odom, /joint_states and /controller/lqr_gain."""
    from rosbags.rosbag2 import Reader

    from anymal_lqr.bags.storage import read_messages

    mcap_counts, mcap_types = mcap_counts_and_types(recorded.bag)
    with Reader(recorded.bag) as reader:
        rb_counts = {c.topic: c.msgcount for c in reader.connections}
        rb_types = {c.topic: c.msgtype for c in reader.connections}
    assert rb_counts == dict(mcap_counts)
    assert {t: rb_types[t] for t in mcap_types} == mcap_types
    assert rb_types == {t.name: t.type for t in msgs_schema.load().topics.values()}

    firsts: dict[str, Any] = {}
    for m in read_messages(recorded.bag, [msgs_schema.ODOM, msgs_schema.JOINT_STATES, msgs_schema.LQR_GAIN]):
        firsts.setdefault(m.topic, m.msg)
    odom = first_decoded(recorded.bag, msgs_schema.ODOM)
    ours = firsts[msgs_schema.ODOM]
    assert (odom.header.stamp.sec, odom.header.stamp.nanosec) == (
        ours.header.stamp.sec,
        ours.header.stamp.nanosec,
    )
    assert odom.child_frame_id == ours.child_frame_id == msgs_schema.load().base_frame
    for axis in "xyz":
        assert getattr(odom.pose.pose.position, axis) == getattr(ours.pose.pose.position, axis)
    joints = first_decoded(recorded.bag, msgs_schema.JOINT_STATES)
    assert (
        list(joints.name)
        == list(firsts[msgs_schema.JOINT_STATES].name)
        == list(msgs_schema.load().joint_order)
    )
    assert np.array_equal(np.asarray(joints.position), firsts[msgs_schema.JOINT_STATES].position)
    gain = first_decoded(recorded.bag, msgs_schema.LQR_GAIN)
    assert np.array_equal(np.asarray(gain.data), firsts[msgs_schema.LQR_GAIN].data)
    assert [d.size for d in gain.layout.dim] == [18, 12]


def test_sqlite3_bag_is_readable_by_sqlite_itself(tmp_path: Path) -> None:
    """--record-storage sqlite3: the .db3 holds exactly the written CDR blobs (read with Python's sqlite3),
    and rosbags deserialises them back to the messages written."""
    from anymal_lqr.bags.storage import BagTopic, BagWriter, read_messages, summarize, typestore

    store = typestore()
    clock_t, time_t = store.types["rosgraph_msgs/msg/Clock"], store.types["builtin_interfaces/msg/Time"]
    blobs = [
        store.serialize_cdr(clock_t(clock=time_t(sec=k, nanosec=2_500_000 * k)), "rosgraph_msgs/msg/Clock")
        for k in range(7)
    ]
    bag = tmp_path / "clock"
    with BagWriter(bag, [BagTopic(msgs_schema.CLOCK, "rosgraph_msgs/msg/Clock")], "sqlite3") as writer:
        for k, blob in enumerate(blobs):
            writer.write(msgs_schema.CLOCK, k * 10**9, blob)
    (db,) = bag.glob("*.db3")
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "SELECT t.name, m.timestamp, m.data FROM messages m JOIN topics t ON m.topic_id = t.id "
            "ORDER BY m.timestamp"
        ).fetchall()
    assert [(r[0], r[1], bytes(r[2])) for r in rows] == [
        (msgs_schema.CLOCK, k * 10**9, bytes(b)) for k, b in enumerate(blobs)
    ]
    decoded = [m.msg.clock.nanosec for m in read_messages(bag)]
    assert decoded == [2_500_000 * k for k in range(7)]
    assert summarize(bag).storage == "sqlite3"


# ---------------------------------------------------------------------------------------------- truncation
def _info_exit(bag: Path) -> subprocess.CompletedProcess[str]:
    return cli("bag", "info", str(bag), timeout_s=60)


@pytest.mark.slow
def test_cut_bag_is_reported_truncated(recorded: RecordedRun, tmp_path: Path) -> None:
    """A copy of the bag cut in half, with and without its metadata.yaml: `bag info` exits 3 and says truncated,
    while the intact bag exits 0."""
    assert _info_exit(recorded.bag).returncode == 0
    for keep_metadata in (True, False):
        copy = tmp_path / f"cut_{keep_metadata}"
        shutil.copytree(recorded.bag, copy)
        (mcap,) = copy.glob("*.mcap")
        with mcap.open("r+b") as fh:
            fh.truncate(mcap.stat().st_size // 2)
        if not keep_metadata:
            (copy / "metadata.yaml").unlink()
        proc = _info_exit(copy)
        assert proc.returncode == 3, proc.stderr
        assert "truncated" in proc.stderr, proc.stderr


def test_killed_recorder_leaves_a_bag_reported_truncated(tmp_path: Path) -> None:
    """SIGKILL of a process writing a bag (BagWriter, 1 MiB chunks) mid-recording: `bag info` exits 3 naming
    the missing metadata, `bag plot` refuses it the same way."""
    bag = tmp_path / "killed"
    script = textwrap.dedent(f"""
        from anymal_lqr.bags.storage import BagTopic, BagWriter, typestore
        store = typestore()
        clock_t, time_t = store.types["rosgraph_msgs/msg/Clock"], store.types["builtin_interfaces/msg/Time"]
        writer = BagWriter({str(bag)!r}, [BagTopic("/clock", "rosgraph_msgs/msg/Clock")])
        k = 0
        while True:
            writer.write("/clock", k, store.serialize_cdr(clock_t(clock=time_t(sec=k, nanosec=0)),
                                                         "rosgraph_msgs/msg/Clock"))
            k += 1
            if k == 200000:
                print("written", flush=True)
    """)
    proc = subprocess.Popen([PY, "-c", script], stdout=subprocess.PIPE, text=True, cwd=ROOT, env=ENV)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    (mcap,) = bag.glob("*.mcap")
    assert mcap.stat().st_size > 2**20  # chunks were flushed: there is data to be read silently
    for command in ("info", "plot"):
        result = cli("bag", command, str(bag), "--quiet" if command == "plot" else "--json", timeout_s=60)
        assert result.returncode == 3, result.stderr
        assert "truncated" in result.stderr and "metadata.yaml" in result.stderr


# ---------------------------------------------------------------------------------------------- signals
@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_closes_the_bag_with_every_message(sig: int, code: int, tmp_path: Path) -> None:
    """Ctrl-C (SIGINT) or SIGTERM to a recording launcher mid-run: exit 128 + signal, and the bag is complete
    (metadata, MCAP footer) with per-topic counts equal to what the nodes published."""
    bag = tmp_path / "signalled"
    with domain_coordinator.domain_id() as domain:
        proc = subprocess.Popen(
            [PY, "-m", "nodes.launch", "--domain-id", str(domain), "--duration", "600", "--record", str(bag)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=ENV,
            start_new_session=True,
        )
        try:
            # Mid-run: the first 1 MiB chunk of messages has reached the file (about 1 s of simulated time).
            deadline = time.monotonic() + 150
            while time.monotonic() < deadline and proc.poll() is None:
                files = list(bag.glob("*.mcap"))
                if files and files[0].stat().st_size > 2**20:
                    break
                time.sleep(0.2)
            assert proc.poll() is None and list(bag.glob("*.mcap"))[0].stat().st_size > 2**20
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
    assert proc.returncode == code, err[-3000:]
    published, nodes = published_counts(err)
    assert nodes == set(msgs_schema.NODE_NAMES)
    counts, _ = mcap_counts_and_types(bag)
    schema = msgs_schema.load()
    mismatched = {
        t: (published.get(t, 0), counts[t])
        for t in schema.topics
        if not schema[t].derived and counts[t] != published.get(t, 0)
    }
    assert not mismatched, f"(published, recorded): {mismatched}\n{err[-3000:]}"
    odom, joints, tf = (_stamps(bag, t) for t in (msgs_schema.ODOM, msgs_schema.JOINT_STATES, msgs_schema.TF))
    assert counts[msgs_schema.TF] == len(tf)
    assert odom and odom == joints == tf, (  # one /tf per recorded state
        f"odom without joints {sorted(odom - joints)}, joints without odom {sorted(joints - odom)}, "
        f"states without /tf {sorted((odom & joints) - tf)}, /tf without a state {sorted(tf - odom)}\n{err[-3000:]}")
    assert (bag / "metadata.yaml").is_file()


@pytest.mark.slow
def test_realtime_drops_are_counted_as_published_minus_recorded(tmp_path: Path) -> None:
    """Realtime: the report's ``lost`` per topic is the nodes' published count minus the messages
    mcap-ros2-support reads from the bag (>= 0), so drops are counted, not hidden."""
    bag = tmp_path / "realtime"
    report_path = tmp_path / "report.json"
    with domain_coordinator.domain_id() as domain:
        proc = subprocess.run(
            [
                PY,
                "-m",
                "nodes.launch",
                "--domain-id",
                str(domain),
                "--mode",
                "realtime",
                "--duration",
                "2",
                "--cmd",
                "0.3,0,0",
                "--record",
                str(bag),
                "--report",
                str(report_path),
                "--quiet",
                "--timeout-s",
                "120",
            ],
            capture_output=True,
            text=True,
            timeout=150,
            cwd=ROOT,
            env=ENV,
        )
    launcher_lines = "\n".join(line for line in proc.stderr.splitlines()
                               if "anymal-lqr-launch" in line or "Error" in line)
    assert proc.returncode in (0, 1), (proc.returncode, launcher_lines[-4000:])  # 1: fell (realtime, loaded machine)
    published, nodes = published_counts(proc.stderr)
    assert nodes == set(msgs_schema.NODE_NAMES)
    counts, _ = mcap_counts_and_types(bag)
    recording = json.loads(report_path.read_text())["recording"]
    total = 0
    schema = msgs_schema.load()
    for topic in schema.topics:
        entry = recording["topics"][topic]
        assert entry["recorded"] == counts[topic], topic
        if schema[topic].derived:  # written by the recorder itself: nothing to lose
            assert entry["lost"] == 0 and entry["published"] is None, topic
            continue
        assert entry["published"] == published.get(topic, 0), topic
        assert entry["recorded"] == counts[topic], topic
        assert entry["lost"] == published.get(topic, 0) - counts[topic] >= 0, topic
        total += entry["lost"]
    assert recording["lost_total"] == total
    assert counts[msgs_schema.CLOCK] > 0


# ---------------------------------------------------------------------------------------------- inspector
@pytest.mark.slow
def test_bag_info_lists_counts_rates_and_duration(recorded: RecordedRun) -> None:
    """`bag info --json`: counts equal mcap-ros2-support's, 400 Hz state topics (1 / control period, as log
    time is simulated time), /clock at its 20 Hz, and a duration spanning the run."""
    proc = cli("bag", "info", str(recorded.bag), "--json", timeout_s=60)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    counts, _ = mcap_counts_and_types(recorded.bag)
    assert {t["name"]: t["count"] for t in info["topics"]} == dict(counts)
    assert {t["name"]: t["type"] for t in info["topics"]} == {
        t.name: t.type for t in msgs_schema.load().topics.values()
    }
    period_s = locomotion_parameters(load_parameter_file(DEFAULT_PARAMS_PATH)).emulator.control_period_s
    rates = {t["name"]: t["rate_hz"] for t in info["topics"]}
    for topic in (msgs_schema.ODOM, msgs_schema.FOOTHOLDS):
        assert rates[topic] == pytest.approx(1.0 / period_s, rel=0.01), topic
    clock_hz = msgs_schema.load()[msgs_schema.CLOCK].rate_hz  # the emulator's clock_period_s: 20 Hz
    assert rates[msgs_schema.CLOCK] == pytest.approx(clock_hz, rel=0.05)
    assert rates[msgs_schema.CMD_VEL] is None  # no message: no rate
    assert RUN_S <= info["duration_s"] < RUN_S + 2.0
    table = cli("bag", "info", str(recorded.bag), timeout_s=60)
    assert table.returncode == 0 and msgs_schema.CONTACT_FORCES in table.stdout


@pytest.mark.slow
def test_bag_plot_writes_the_five_figures_from_the_recorded_data(
    recorded: RecordedRun, tmp_path: Path
) -> None:
    """`bag plot` writes five PNGs; the data behind them matches the mcap reader: the last K is the last
    /controller/lqr_gain, and planned contact forces exist exactly for the stance legs of the gait phase."""
    from PIL import Image

    from anymal_lqr.bags.data import load_run

    proc = cli("bag", "plot", str(recorded.bag), "--output-dir", str(tmp_path / "plots"), "--quiet")
    assert proc.returncode == 0, proc.stderr
    paths = [Path(p) for p in proc.stdout.split()]
    assert [p.name for p in paths] == [
        "fig4_velocity_tracking.png",
        "fig5_top_view.png",
        "fig7_push_response.png",
        "fig8_gain_heatmap.png",
        "fig9_contact_forces.png",
    ]
    for p in paths:
        with Image.open(p) as image:
            assert image.format == "PNG" and image.width > 300 and image.height > 300
            assert np.asarray(image.convert("L")).std() > 5  # not a blank canvas

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    run = load_run(recorded.bag)
    (mcap,) = recorded.bag.glob("*.mcap")
    stance_by_stamp: dict[int, np.ndarray] = {}
    last_gain = None
    forces: list[tuple[int, np.ndarray]] = []
    with mcap.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _s, channel, _m, msg in reader.iter_decoded_messages(
            topics=[msgs_schema.LQR_GAIN, msgs_schema.GAIT_PHASE, msgs_schema.CONTACT_FORCES]
        ):
            data = np.asarray(msg.data)
            if channel.topic == msgs_schema.LQR_GAIN:
                last_gain = data[1:].reshape(18, 12)
            elif channel.topic == msgs_schema.GAIT_PHASE:
                stance_by_stamp[round(data[0] * 1e9)] = data[1:5] > 0.5
            else:
                forces.append((round(data[0] * 1e9), data[2:].reshape(4, 3)))
    assert last_gain is not None and np.array_equal(run.last_gain, last_gain)
    assert len(forces) == len(run.force_time_s) > 0
    for stamp, f in forces:
        assert np.array_equal(np.isfinite(f).all(axis=1), stance_by_stamp[stamp]), stamp / 1e9
    assert np.all(run.contact_forces_world_n[:, :, 2][np.isfinite(run.contact_forces_world_n[:, :, 2])] > 0)
    assert set(np.round(run.command_time_s * 1e9)) <= set(np.round(run.states.time_s * 1e9))


@pytest.mark.slow
def test_bag_export_writes_one_csv_per_topic_with_every_message(
    recorded: RecordedRun, tmp_path: Path
) -> None:
    """`bag export`: one CSV per non-empty topic, rows = mcap count, and /odom's x and the gain's K[0, 0] in
    the CSV equal the mcap-decoded values."""
    from anymal_lqr.bags.storage import csv_file_name

    out = tmp_path / "csv"
    proc = cli("bag", "export", str(recorded.bag), "--output-dir", str(out))
    assert proc.returncode == 0, proc.stderr
    counts, _ = mcap_counts_and_types(recorded.bag)
    for topic, n in counts.items():
        path = out / csv_file_name(topic)
        assert path.exists() == (n > 0), topic
        if n:
            with path.open() as fh:
                assert sum(1 for _ in csv.DictReader(fh)) == n, topic
    with (out / csv_file_name(msgs_schema.ODOM)).open() as fh:
        row = next(csv.DictReader(fh))
    assert (
        float(row["pose.pose.position.x"])
        == first_decoded(recorded.bag, msgs_schema.ODOM).pose.pose.position.x
    )
    with (out / csv_file_name(msgs_schema.LQR_GAIN)).open() as fh:
        row = next(csv.DictReader(fh))
    assert float(row["data[1]"]) == first_decoded(recorded.bag, msgs_schema.LQR_GAIN).data[1]


@pytest.mark.slow
def test_bag_video_renders_the_recorded_motion(recorded: RecordedRun, tmp_path: Path) -> None:
    """`bag video` of 0.4 s at 10 fps: a GIF of 5 frames (0.4 s * 10 + 1) of the requested size whose frames
    differ (the robot walks), and an MP4 that ffmpeg decodes."""
    import imageio.v3 as iio

    gif = tmp_path / "trot.gif"
    proc = cli(
        "bag",
        "video",
        str(recorded.bag),
        "--output",
        str(gif),
        "--fps",
        "10",
        "--start",
        "1.0",
        "--end",
        "1.4",
        "--width",
        "320",
        "--height",
        "240",
        "--quiet",
    )
    assert proc.returncode == 0, proc.stderr
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == 5 and frames.shape[1:3] == (240, 320)
    assert np.abs(frames[0].astype(float) - frames[-1].astype(float)).mean() > 0.5
    mp4 = tmp_path / "trot.mp4"
    proc = cli(
        "bag",
        "video",
        str(recorded.bag),
        "--output",
        str(mp4),
        "--fps",
        "10",
        "--start",
        "1.0",
        "--end",
        "1.2",
        "--quiet",
    )
    assert proc.returncode == 0, proc.stderr
    video = iio.imread(mp4, index=None, plugin="pyav") if _has_pyav() else _ffmpeg_frames(mp4)
    assert len(video) == 3 and video[0].shape[:2] == (480, 640)


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def _ffmpeg_frames(path: Path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    with imageio.get_reader(path, format="FFMPEG") as reader:
        return [frame for frame in reader]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["info", "/nonexistent/bag"], "does not exist"),
        (["video", "{bag}", "--output", "/tmp/x.avi"], "must end with"),
        (["video", "{bag}", "--width", "100"], "multiple of 16"),
        (["video", "{bag}", "--fps", "nan"], "positive"),
    ],
)
def test_bag_cli_rejects_bad_input_naming_it(args: list[str], needle: str, tmp_path: Path) -> None:
    """Bad paths and options exit 2 with a message that says what to fix (checked before any rendering)."""
    from anymal_lqr.bags.storage import BagTopic, BagWriter

    bag = tmp_path / "empty"
    BagWriter(bag, [BagTopic(msgs_schema.CLOCK, "rosgraph_msgs/msg/Clock")]).close()
    proc = cli("bag", *[a.format(bag=bag) for a in args], timeout_s=60)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr, proc.stderr


# ---------------------------------------------------------------------------------------------- standalone recorder
def test_standalone_recorder_writes_every_message_at_sim_time(tmp_path: Path) -> None:
    """`anymal-lqr-record` (python -m nodes.tools.bag_recorder) in its own process: after its subscriptions match,
    every /clock and /odom the test publishes (reliable, acknowledged) is in the bag, in order, each /odom
    logged at a /clock stamp that was published, or 0 before the first (non-decreasing); SIGINT closes the
    bag and exits 0."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock

    from anymal_lqr.bags.storage import read_messages

    bag = tmp_path / "standalone"
    schema = msgs_schema.load()
    n = 50
    with domain_coordinator.domain_id() as domain:
        proc = subprocess.Popen(
            [
                PY,
                "-m",
                "nodes.tools.bag_recorder",
                str(bag),
                "--topics",
                f"{msgs_schema.CLOCK},{msgs_schema.ODOM}",
                "--domain-id",
                str(domain),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=ENV,
        )
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node("recorder_test", context=context)
        try:
            # History for every sample: the writer can match the recorder before the recorder matches it,
            # and then repairs what the recorder dropped from history; with depth 10 it could not.
            qos = schema[msgs_schema.CLOCK].qos()
            qos.depth = 2 * n
            clock_pub = node.create_publisher(Clock, msgs_schema.CLOCK, qos)
            odom_pub = node.create_publisher(Odometry, msgs_schema.ODOM, qos)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not (
                clock_pub.get_subscription_count() and odom_pub.get_subscription_count()
            ):
                time.sleep(0.05)
            assert clock_pub.get_subscription_count() and odom_pub.get_subscription_count(), (
                "recorder never matched"
            )
            for k in range(n):
                stamp_ns = (k + 1) * 2_500_000
                clock = Clock()
                clock.clock.sec, clock.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
                clock_pub.publish(clock)
                odom = Odometry()
                odom.header.stamp = clock.clock
                odom.pose.pose.position.x = float(k)
                odom_pub.publish(odom)
            # Acknowledgements come with the writer's heartbeat (every 3 s in Fast DDS).
            assert clock_pub.wait_for_all_acked(Duration(seconds=10.0))
            assert odom_pub.wait_for_all_acked(Duration(seconds=10.0))
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=30)
        finally:
            node.destroy_node()
            context.try_shutdown()
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    assert proc.returncode == 0, err
    assert json.loads(out.splitlines()[-1])["recorded"] == {msgs_schema.CLOCK: n, msgs_schema.ODOM: n}
    counts, _ = mcap_counts_and_types(bag)
    assert counts == Counter({msgs_schema.CLOCK: n, msgs_schema.ODOM: n})
    odoms = [m for m in read_messages(bag, [msgs_schema.ODOM])]
    assert [m.msg.pose.pose.position.x for m in odoms] == [float(k) for k in range(n)]
    log_times = [m.log_time_ns for m in odoms]
    assert log_times == sorted(log_times)
    assert set(log_times) <= {0} | {(k + 1) * 2_500_000 for k in range(n)}  # 0: taken before any /clock


@pytest.mark.slow
def test_bag_commands_read_a_bag_without_the_viewer_topics(tmp_path: Path) -> None:
    """A bag of the wire topics only (as recorded before /tf, /robot_description and /viewer/plan_markers
    existed, or with --record-topics): info lists exactly those, and plot, export and video still work."""
    schema = msgs_schema.load()
    wire = [t for t in schema.topics if not schema[t].derived]
    bag = tmp_path / "old"
    with domain_coordinator.domain_id() as domain:
        proc = subprocess.run(
            [PY, "-m", "nodes.launch", "--domain-id", str(domain), "--duration", "1.5", "--cmd", "0.5,0,0",
             "--record", str(bag), "--record-topics", ",".join(wire), "--quiet", "--timeout-s", "120"],
            capture_output=True, text=True, timeout=180, cwd=ROOT, env=ENV)
    assert proc.returncode == 0, proc.stderr[-3000:]
    counts, _ = mcap_counts_and_types(bag)
    assert set(counts) == set(wire)
    info = cli("bag", "info", str(bag), "--json")
    assert info.returncode == 0, info.stderr
    assert {t["name"] for t in json.loads(info.stdout)["topics"]} == set(wire)
    for args in (["plot", "--output-dir", str(tmp_path / "plots"), "--quiet"],
                 ["export", "--output-dir", str(tmp_path / "csv")],
                 ["video", "--output", str(tmp_path / "old.gif"), "--fps", "5", "--start", "0.5", "--end", "0.9"]):
        done = cli("bag", args[0], str(bag), *args[1:])
        assert done.returncode == 0, (args[0], done.stderr[-2000:])


@pytest.mark.slow
def test_plan_markers_draw_the_recorded_plan_of_their_stamp(recorded: RecordedRun) -> None:
    """Every /viewer/plan_markers of the lockstep bag, read with mcap-ros2-support, against the recorded topics of
    its stamp: one per 50 ms of simulated time (each grid state whose plan was recorded); the ZMP strip is
    /footstep_mpc/zmp_plan's poses, the foothold
    spheres the swing legs' /footstep_mpc/footholds, and each force arrow 2 mm per N of that cycle's
    /controller/contact_forces (0.002 is SceneConfig's force_scale_m_per_n)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from anymal_lqr.viewer.plan_scene import SceneConfig

    def key(stamp) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    (mcap,) = recorded.bag.glob("*.mcap")
    markers, zmp, footholds, forces, stance = {}, {}, {}, {}, {}
    swing_stamps: set[int] = set()
    with mcap.open("rb") as fh:
        for _s, channel, _m, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=[msgs_schema.PLAN_MARKERS, msgs_schema.ZMP_PLAN, msgs_schema.FOOTHOLDS,
                        msgs_schema.CONTACT_FORCES, msgs_schema.GAIT_PHASE, msgs_schema.REFERENCE]):
            if channel.topic == msgs_schema.REFERENCE:
                swing_stamps.add(key(msg.header.stamp))
            elif channel.topic == msgs_schema.PLAN_MARKERS:
                markers[key(msg.markers[0].header.stamp)] = msg.markers
            elif channel.topic == msgs_schema.ZMP_PLAN:
                zmp[key(msg.header.stamp)] = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
            elif channel.topic == msgs_schema.FOOTHOLDS:
                footholds[key(msg.header.stamp)] = np.array([[p.position.x, p.position.y, p.position.z]
                                                             for p in msg.poses])
            elif channel.topic == msgs_schema.CONTACT_FORCES:
                forces[round(msg.data[0] * 1e9)] = np.asarray(msg.data[2:]).reshape(4, 3)
            else:
                stance[round(msg.data[0] * 1e9)] = np.asarray(msg.data[1:5]) > 0.5
    period_ns = 50_000_000
    # every grid state whose four plan topics were recorded (the last state's may not all be: the graph stops)
    assert sorted(markers) == [k for k in sorted(zmp) if k % period_ns == 0
                               and k in footholds and k in stance and k in swing_stamps]
    scale = SceneConfig().force_scale_m_per_n
    arrows = 0
    for stamp, array in markers.items():
        assert array[0].action == 3  # DELETEALL
        by_ns: dict[str, list] = {}
        for m in array[1:]:
            by_ns.setdefault(m.ns, []).append(m)
        strip = next(m for m in by_ns["zmp_plan"] if m.type == 7)
        np.testing.assert_array_equal(np.array([[p.x, p.y, p.z] for p in strip.points]), zmp[stamp])
        swing = {m.id for m in by_ns.get("footholds", [])}
        assert swing == {i for i in range(4) if not stance[stamp][i]}
        for m in by_ns.get("footholds", []):
            np.testing.assert_array_equal([m.points[0].x, m.points[0].y, m.points[0].z], footholds[stamp][m.id])
        if stamp not in forces:  # the run ended before the controller's forces of this state: drawn with older ones
            continue
        for m in by_ns.get("contact_forces", []):
            tail, head = (np.array([p.x, p.y, p.z]) for p in m.points)
            np.testing.assert_allclose((head - tail) / scale, forces[stamp][m.id], rtol=0, atol=1e-9)
            arrows += 1
    assert arrows >= len(markers)  # forces drawn, at least one stance foot per cycle


def test_plan_markers_wait_for_their_own_forces_when_the_recorder_lags(monkeypatch) -> None:
    """A recorder that lags takes each topic's queue in a burst: the next 50 ms's plan can be complete before the
    contact forces of the waiting one arrive. Each plan's markers still use the forces of its own stamp (the
    newest at or before it), oldest plan first; at the end of a recording a plan whose forces never came is drawn
    with the newest before it."""
    from nodes.tools.bag_recorder import _ViewerTopics
    from nodes.wire import viewer_messages

    cycle = LocomotionLoop(SimulationConfig(duration_s=1.0, command=VelocityCommand(0.5, 0.0, 0.0)))
    for _ in range(100):
        record = cycle.step()
    ref = record.reference
    drawn: list[tuple[float, bytes | None]] = []
    real_snapshot = viewer_messages.plan_snapshot

    def spy(bucket, forces, liftoff, period_s):
        snapshot = real_snapshot(bucket, forces, liftoff, period_s)
        drawn.append((snapshot.stamp_s, forces))
        return snapshot

    monkeypatch.setattr(viewer_messages, "plan_snapshot", spy)
    written: list[str] = []

    class Writer:
        def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
            written.append(topic)

    topics = _ViewerTopics(Writer(), [msgs_schema.PLAN_MARKERS])

    def plan(stamp_s: float) -> None:
        stamp = cv.time_to_msg(stamp_s)
        for topic, data in ((msgs_schema.GAIT_PHASE, pm.gait_phase_to_cdr(ref.phase, stamp_s)),
                            (msgs_schema.FOOTHOLDS, pm.footholds_to_cdr(ref.footholds_world, stamp)),
                            (msgs_schema.ZMP_PLAN, pm.zmp_plan_to_cdr(ref.current_zmp_world, ref.zmp_plan_world, 0.0,
                                                                      stamp)),
                            (msgs_schema.REFERENCE, pm.reference_to_cdr(ref.base_state_desired,
                                                                        ref.base_acceleration_desired,
                                                                        ref.swing_references, stamp, 0.0025))):
            topics.on_plan_message(topic, data, 0)

    def forces(stamp_s: float) -> bytes:
        data = pm.contact_forces_to_cdr(np.full((4, 3), stamp_s), np.ones(4, dtype=bool), 0.8, stamp_s)
        topics.on_plan_message(msgs_schema.CONTACT_FORCES, data, 0)
        return data

    plan(0.05)
    plan(0.10)  # the next grid state's plan is complete before the first one's forces
    assert drawn == []
    f05 = forces(0.05)
    assert drawn == [(0.05, f05)]
    f10 = forces(0.10)
    assert drawn == [(0.05, f05), (0.10, f10)]
    plan(0.15)  # its forces never come: the recording ends
    topics.flush()
    assert drawn[-1] == (0.15, f10)
    assert written == [msgs_schema.PLAN_MARKERS] * 3


def test_lockstep_drain_waits_for_the_reported_counts_through_a_starved_spell() -> None:
    """``BagRecorder.drain`` given the counts the stopped nodes reported keeps taking until the bag holds them,
    also when nothing arrives for longer than the quiet spell (a recorder starved of CPU: CI lost ten cycles so);
    without them, the quiet rule ends the drain in that spell, with messages still on their way."""
    from types import SimpleNamespace

    from nodes.tools.bag_recorder import DRAIN_QUIET_S, BagRecorder

    def fake_recorder(gap_s: float) -> SimpleNamespace:
        start = time.monotonic()
        counts = {"/odom": 0}

        def pump() -> int:
            if time.monotonic() - start < gap_s or counts["/odom"] >= 10:
                return 0
            counts["/odom"] += 1
            return 1

        return SimpleNamespace(pump=pump, writer=SimpleNamespace(counts=counts))

    spin = time.sleep
    starved = fake_recorder(gap_s=2 * DRAIN_QUIET_S)
    BagRecorder.drain(starved, spin)
    assert starved.writer.counts["/odom"] == 0  # the quiet rule gave up inside the gap
    starved = fake_recorder(gap_s=2 * DRAIN_QUIET_S)
    BagRecorder.drain(starved, spin, expected={"/odom": 10})
    assert starved.writer.counts["/odom"] == 10
