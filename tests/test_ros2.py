"""ROS 2 over zenoh without ROS installed (issue 19; docs/ros2.md).

- every message byte for byte against rosbags' CDR serializer, every type hash against rosbags'
  RIHS01, the attachment against zenoh's own serializer;
- an independent rmw_zenoh peer (ROBOTIS' zenoh-ros2-sdk, tests/ros2_peer.py, as a process)
  publishes odometry to a hardware-mode agent and receives its cmd_vel, and sees its topics as
  ``ros2 topic list/info`` would;
- the closed loop: a leader and two followers in hardware mode drive three simulated ROS 2
  robots (the world behind rmw_zenoh keys, ``--external``) into formation in real time;
- ``formation export --ros2`` read back with rosbags and mcap_ros2.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from formation.agents.core import Pose
from formation.agents.hardware import compose, inverse, odom_to_shared
from formation.protocol import ros2

from tests.test_router import wait_for

HERE = Path(__file__).parent
SCENARIO = HERE / "data" / "ros2-short.toml"
MSGS = HERE / "data" / "ros2_msgs"
ROOT = HERE.parent

rosbags_typesys = pytest.importorskip("rosbags.typesys")
TS = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
T = TS.types


# -- rosbags' side of each message -------------------------------------------------------------
def _time(ns: int):
    sec, nanosec = divmod(ns, 1_000_000_000)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(ns: int, frame: str):
    return T["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame)


def _v3(v):
    return T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _q(q):
    return T["geometry_msgs/msg/Quaternion"](
        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
    )


def _pose(p, q):
    P = T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))
    return T["geometry_msgs/msg/Pose"](position=P, orientation=_q(q))


def _twist(tw: ros2.Twist):
    return T["geometry_msgs/msg/Twist"](linear=_v3(tw.linear), angular=_v3(tw.angular))


def rosbags_of(msg):
    """The rosbags message equal to one of protocol.ros2's."""
    if isinstance(msg, ros2.Twist):
        return _twist(msg)
    if isinstance(msg, ros2.TwistStamped):
        return T["geometry_msgs/msg/TwistStamped"](
            header=_header(msg.stamp_ns, msg.frame_id), twist=_twist(msg.twist)
        )
    if isinstance(msg, ros2.PoseStamped):
        return T["geometry_msgs/msg/PoseStamped"](
            header=_header(msg.stamp_ns, msg.frame_id), pose=_pose(msg.position, msg.orientation)
        )
    if isinstance(msg, ros2.Odometry):
        return T["nav_msgs/msg/Odometry"](
            header=_header(msg.stamp_ns, msg.frame_id),
            child_frame_id=msg.child_frame_id,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=_pose(msg.position, msg.orientation),
                covariance=np.array(msg.pose_covariance, dtype=np.float64),
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=_twist(ros2.Twist(msg.linear, msg.angular)),
                covariance=np.array(msg.twist_covariance, dtype=np.float64),
            ),
        )
    if isinstance(msg, ros2.Clock):
        return T["rosgraph_msgs/msg/Clock"](clock=_time(msg.stamp_ns))
    if isinstance(msg, ros2.TFMessage):
        return T["tf2_msgs/msg/TFMessage"](
            transforms=[
                T["geometry_msgs/msg/TransformStamped"](
                    header=_header(tf.stamp_ns, tf.frame_id),
                    child_frame_id=tf.child_frame_id,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=_v3(tf.translation), rotation=_q(tf.rotation)
                    ),
                )
                for tf in msg.transforms
            ]
        )
    raise TypeError(type(msg))


def draws(seed: int):
    """Messages of every kind with random fields (frame ids of every length mod 8)."""
    rng = random.Random(seed)

    def f():
        return rng.uniform(-1e3, 1e3)

    def v3():
        return (f(), f(), f())

    def quat():
        return ros2.quaternion_from_yaw(rng.uniform(-math.pi, math.pi))

    def frame():
        return "".join(rng.choice("abc_/0") for _ in range(rng.randrange(0, 13)))

    def stamp():
        return rng.randrange(-(2**31) * 10**9, 2**31 * 10**9)  # int32 seconds

    tw = ros2.Twist(v3(), v3())
    tfs = tuple(
        ros2.TransformStamped(stamp(), frame(), frame(), v3(), quat())
        for _ in range(rng.randrange(0, 4))
    )
    return [
        tw,
        ros2.Twist.planar(f(), f()),
        ros2.TwistStamped(stamp(), frame(), tw),
        ros2.PoseStamped(stamp(), frame(), v3(), quat()),
        ros2.Odometry(
            stamp(),
            frame(),
            frame(),
            v3(),
            quat(),
            tuple(f() for _ in range(36)),
            v3(),
            v3(),
            tuple(f() for _ in range(36)),
        ),
        ros2.Clock(stamp()),
        ros2.TFMessage(tfs),
    ]


@pytest.mark.parametrize("seed", range(12))
def test_messages_match_rosbags_byte_for_byte(seed):
    for msg in draws(seed):
        name = msg.TYPE.name
        ours = msg.encode()
        theirs = bytes(TS.serialize_cdr(rosbags_of(msg), name))
        assert ours == theirs, name
        assert type(msg).decode(theirs) == msg, name
        # and rosbags reads ours back to the same values
        back = TS.deserialize_cdr(ours, name)
        assert bytes(TS.serialize_cdr(back, name)) == ours, name


def test_known_sizes():
    # rosbags, mcap_ros2 and pycdr2 all give Twist 52 B and Odometry 724 B with these frames
    assert len(ros2.Twist().encode()) == 52
    od = ros2.Odometry(frame_id="odom", child_frame_id="base_link")
    assert len(od.encode()) == 724


def test_type_hashes_match_rosbags():
    for typ in ros2.TYPES:
        assert typ.rihs01 == TS.hash_rihs01(typ.name), typ.name


@pytest.mark.parametrize("cls", [ros2.Twist, ros2.TwistStamped, ros2.Odometry, ros2.TFMessage])
def test_bad_bytes_raise_the_typed_error(cls):
    msg = next(m for m in draws(3) if isinstance(m, cls))
    raw = msg.encode()
    with pytest.raises(ros2.Ros2DecodeError):
        cls.decode(raw[:-9])  # truncated
    with pytest.raises(ros2.Ros2DecodeError):
        cls.decode(b"\x07\x07\x00\x00" + raw[4:])  # not a CDR encapsulation
    with pytest.raises(ros2.Ros2DecodeError):
        cls.decode(raw + b"\x00" * 8)  # trailing bytes
    with pytest.raises(ros2.Ros2DecodeError):
        cls.decode(b"")
    rng = random.Random(7)
    for _ in range(200):  # random corruption: decoded or refused, never another exception
        bad = bytearray(raw)
        bad[rng.randrange(4, len(bad))] = rng.randrange(256)
        try:
            cls.decode(bytes(bad))
        except ros2.Ros2DecodeError:
            pass


def test_stamp_out_of_range_is_refused():
    with pytest.raises(ros2.Ros2Error):
        ros2.Clock(2**31 * 10**9).encode()


def test_string_length_is_bounded():
    raw = bytearray(ros2.TwistStamped(0, "base_link").encode())
    raw[12:16] = (2**31).to_bytes(4, "little")  # the frame id's length
    with pytest.raises(ros2.Ros2DecodeError):
        ros2.TwistStamped.decode(bytes(raw))


def test_attachment_is_zenoh_serializer_layout():
    import zenoh.ext as ze

    gid = bytes(range(16))
    ours = ros2.Attachment(41, 1_765_000_000_123_456_789, gid).encode()
    theirs = ze.z_serialize((ze.Int64(41), ze.Int64(1_765_000_000_123_456_789), gid)).to_bytes()
    assert ours == theirs
    assert len(ours) == ros2.ATTACHMENT_SIZE == 33
    import zenoh

    seq, ts, g = ze.z_deserialize(tuple[ze.Int64, ze.Int64, bytes], zenoh.ZBytes(ours))
    assert (int(seq), int(ts), g) == (41, 1_765_000_000_123_456_789, gid)
    assert ros2.Attachment.decode(ours) == ros2.Attachment(41, 1_765_000_000_123_456_789, gid)
    with pytest.raises(ros2.Ros2DecodeError):
        ros2.Attachment.decode(ours[:-1])
    with pytest.raises(ros2.Ros2DecodeError):
        ros2.Attachment.decode(ours[:16] + b"\x0f" + ours[17:])


def test_keys_and_tokens():
    topic = ros2.topic_name("tb3_0", "cmd_vel")
    assert topic == "/tb3_0/cmd_vel"
    assert ros2.rmw_zenoh_key(0, topic, ros2.TWIST) == (
        "0/tb3_0/cmd_vel/geometry_msgs::msg::dds_::Twist_/" + ros2.TWIST.rihs01
    )
    assert ros2.rmw_zenoh_key(7, "/clock", ros2.CLOCK, "TypeHashNotSupported") == (
        "7/clock/rosgraph_msgs::msg::dds_::Clock_/TypeHashNotSupported"
    )
    assert ros2.bridge_key(topic) == "tb3_0/cmd_vel"
    assert ros2.bridge_key("/cmd_vel", "/bot2") == "bot2/cmd_vel"
    node = ros2.NodeInfo(3, "abcdef", 4, "/tb3_0", "formation_f1")
    assert ros2.node_token(node) == "@ros2_lv/3/abcdef/4/4/NN/%/%tb3_0/formation_f1"
    key = ros2.endpoint_token(node, 5, ros2.PUBLISHER, topic, ros2.TWIST)
    assert key == (
        "@ros2_lv/3/abcdef/4/5/MP/%/%tb3_0/formation_f1/%tb3_0%cmd_vel/"
        f"geometry_msgs::msg::dds_::Twist_/{ros2.TWIST.rihs01}/::,:,:,:,,"
    )
    tok = ros2.parse_token(key)
    assert (tok.domain, tok.kind, tok.ns, tok.node, tok.topic) == (
        3,
        "MP",
        "/tb3_0",
        "formation_f1",
        "/tb3_0/cmd_vel",
    )
    assert ros2.parse_token(ros2.node_token(node)).kind == "NN"
    for bad in ("tb3 0", "0tb3", "a//b", "a__b", "*", "a/$b", "tb3_"):
        with pytest.raises(ros2.Ros2Error):
            ros2.namespace(bad)
    with pytest.raises(ros2.Ros2Error):
        ros2.topic_name("/", "cmd vel")
    with pytest.raises(ros2.Ros2Error):
        ros2.domain_id(233)
    with pytest.raises(ros2.Ros2DecodeError):
        ros2.parse_token("@ros2_lv/x/y")


@pytest.mark.parametrize("seed", range(20))
def test_odometry_into_the_shared_frame(seed):
    rng = random.Random(seed)

    def pose():
        return Pose(rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-math.pi, math.pi))

    start, odom0, motion = pose(), pose(), pose()
    # at the first reading the robot is at its start pose, whatever odom's origin
    p = odom_to_shared(start, odom0, odom0)
    assert math.isclose(p.x, start.x, abs_tol=1e-9) and math.isclose(p.y, start.y, abs_tol=1e-9)
    assert math.isclose(math.cos(p.yaw - start.yaw), 1.0, abs_tol=1e-12)
    # a motion in the robot's own frame is the same motion from its start in the shared frame
    q = odom_to_shared(start, odom0, compose(odom0, motion))
    r = compose(start, motion)
    assert math.isclose(q.x, r.x, abs_tol=1e-9) and math.isclose(q.y, r.y, abs_tol=1e-9)
    assert math.isclose(math.cos(q.yaw - r.yaw), 1.0, abs_tol=1e-12)
    z = compose(inverse(motion), motion)
    assert abs(z.x) < 1e-9 and abs(z.y) < 1e-9 and abs(z.yaw) < 1e-12


def test_yaw_quaternion_round_trip():
    for yaw in np.linspace(-math.pi + 1e-9, math.pi - 1e-9, 41):
        assert math.isclose(ros2.yaw_from_quaternion(ros2.quaternion_from_yaw(yaw)), yaw)


# -- processes ---------------------------------------------------------------------------------
def free_port() -> int:
    from formation.run import free_port as fp

    return fp()


def formation(*args: str, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("ZENOH_CONFIG", None)
    env.pop("ROS_DOMAIN_ID", None)
    fh = open(log, "wb")
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "formation.cli", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            cwd=ROOT,
        )
    finally:
        fh.close()


def stop(p: subprocess.Popen, timeout: float = 10.0) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        raise


def run_completed(rc: int, out: Path) -> dict:
    """The run's summary, checked complete: exit 0, no tick missing from the log."""
    summary = json.loads((out / "summary.json").read_text())
    assert rc == 0 and summary["failure"] is None, summary
    assert summary["ticks_missing"] == 0 and not summary["truncated"], summary
    return summary


class Router:
    """A zenoh router in the test process on a free loopback port, with a raw subscriber."""

    def __init__(self, key: str) -> None:
        from formation.protocol.session import ZenohSettings, open_session, tcp

        self.port = free_port()
        self.session = open_session(ZenohSettings(mode="router", listen=(tcp(self.port),)))
        self.lock = threading.Lock()
        self.samples: list[tuple[float, str, bytes, bytes | None]] = []
        self.sub = self.session.declare_subscriber(key, self._on)

    def _on(self, s) -> None:
        att = s.attachment.to_bytes() if s.attachment is not None else None
        with self.lock:
            self.samples.append((time.monotonic(), str(s.key_expr), s.payload.to_bytes(), att))

    def got(self):
        with self.lock:
            return list(self.samples)

    def tokens(self, pattern: str = "@ros2_lv/**") -> list[str]:
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(pattern) if r.ok]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_independent_peer_drives_and_sees_a_hardware_agent(tmp_path):
    """zenoh-ros2-sdk plays the leader's robot: its odometry moves the agent, which answers on
    cmd_vel with rmw_zenoh's key, attachment and tokens; stale odometry stops the robot."""
    router = Router("0/leader/cmd_vel/**")
    from formation.protocol import bundle, keys, messages

    states = []
    out_sub = router.session.declare_subscriber(
        keys.output("t-peer", "leader"), lambda s: states.append(s.payload.to_bytes())
    )
    agent = formation(
        "agent",
        str(SCENARIO),
        "--robot",
        "leader",
        "--run-id",
        "t-peer",
        "--ros2",
        "rmw_zenoh",
        "--odom-timeout",
        "0.5",
        "-m",
        "client",
        "-e",
        f"tcp/127.0.0.1:{router.port}",
        log=tmp_path / "agent.log",
    )
    try:
        wait_for(lambda: any("/MP/" in k for k in router.tokens()), 30, "the agent's cmd_vel token")
        env = dict(os.environ)
        env.pop("ZENOH_CONFIG", None)
        # the SDK's own session (a peer) listens on loopback only, as rmw_zenoh's default does
        env["ZENOH_CONFIG_OVERRIDE"] = 'listen/endpoints=["tcp/127.0.0.1:0"]'
        peer = subprocess.run(
            [
                sys.executable,
                str(HERE / "ros2_peer.py"),
                "--port",
                str(router.port),
                "--robot",
                "leader",
                "--msgs",
                str(MSGS),
                "--out",
                str(tmp_path / "peer.json"),
                "--odom-for",
                "3",
                "--listen-for",
                "2",
            ],
            capture_output=True,
            timeout=60,
            env=env,
        )
        assert peer.returncode == 0, peer.stderr.decode()[-3000:]
        seen = json.loads((tmp_path / "peer.json").read_text())
        tokens = router.tokens()
    finally:
        rc = stop(agent)
        out_sub.undeclare()
    samples = router.got()
    router.close()
    log = (tmp_path / "agent.log").read_text()
    assert rc == 0, log[-3000:]

    # what `ros2 topic list` / `ros2 topic info -v` show through the peer
    topics = dict((name, types) for name, types in seen["graph"]["topics"])
    assert topics["/leader/cmd_vel"] == ["geometry_msgs/msg/Twist"]
    info = seen["graph"]["/leader/cmd_vel"]
    assert info["publishers"] == [["formation_leader", "/leader", ros2.TWIST.rihs01]]
    odom = seen["graph"]["/leader/odom"]
    assert ["formation_leader", "/leader", ros2.ODOMETRY.rihs01] in odom["subscribers"]
    parsed = [ros2.parse_token(k) for k in tokens]
    mine = [p for p in parsed if p.node == "formation_leader"]
    assert {p.kind for p in mine} == {"NN", "MP", "MS"}

    # the peer received the agent's commands; they moved the robot while odometry came
    cmds = seen["cmd_vel"]
    moving = [c for c in cmds if c["t"] < seen["odom_stopped"] and c["v"] > 0.0]
    assert len(moving) >= 5, cmds
    # stale odometry stops the robot: nothing but zero after odom_timeout + a poll period
    late = [c for c in cmds if c["t"] > seen["odom_stopped"] + 0.5 + 0.2]
    assert late and all(c["v"] == 0.0 and c["omega"] == 0.0 for c in late), late

    # every put: the exact rmw_zenoh key, a 33-byte attachment, increasing sequence numbers
    assert samples
    for _, key, payload, att in samples:
        assert key == ros2.rmw_zenoh_key(0, "/leader/cmd_vel", ros2.TWIST)
        ros2.Twist.decode(payload)
        assert att is not None and len(att) == 33
    atts = [ros2.Attachment.decode(a) for *_, a in samples]
    seqs = [a.sequence_number for a in atts]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert len({a.source_gid for a in atts}) == 1

    # the agent placed the odometry in the shared frame: start (0, 0, 0) ⊕ the motion
    poses = []
    for raw in states:
        for frame in bundle.unpack(raw):
            if bundle.kind_of(frame) == "peer":
                m = messages.PeerState.decode(frame)
                poses.append((m.x, m.y, m.yaw))
    mx, my, myaw = seen["motion"]
    assert any(
        math.isclose(x, mx, abs_tol=1e-6)
        and math.isclose(y, my, abs_tol=1e-6)
        and math.isclose(yaw, myaw, abs_tol=1e-6)
        for x, y, yaw in poses
    ), poses[-5:]


@pytest.mark.multiprocess
@pytest.mark.timeout(60)
def test_agent_exit_stops_the_robot(tmp_path):
    """SIGINT while the robot moves: the last cmd_vel the robot gets is a zero Twist."""
    import itertools

    from formation.agents.ros2node import Ros2Node

    router = Router("0/leader/cmd_vel/**")
    node = Ros2Node(router.session, ros2.RMW_ZENOH, 0, "/", "robot", itertools.count())
    odom = node.publisher("/leader/odom", ros2.ODOMETRY)
    agent = formation(
        "agent",
        str(SCENARIO),
        "--robot",
        "leader",
        "--run-id",
        "t-exit",
        "--ros2",
        "rmw_zenoh",
        "-m",
        "client",
        "-e",
        f"tcp/127.0.0.1:{router.port}",
        log=tmp_path / "agent.log",
    )
    try:

        def moving():
            odom.put(ros2.Odometry(stamp_ns=time.time_ns()))
            got = router.got()
            return got and ros2.Twist.decode(got[-1][2]).linear[0] > 0.0

        wait_for(moving, 30, "a moving command", poll=0.05)
        odom.put(ros2.Odometry(stamp_ns=time.time_ns()))
        rc = stop(agent)
        n = len(router.got())
        wait_for(lambda: len(router.got()) > 0, 1, "samples")
    finally:
        if agent.poll() is None:
            agent.kill()
        node.close()
    got = router.got()
    router.close()
    assert rc == 0, (tmp_path / "agent.log").read_text()[-2000:]
    assert n == len(got)
    last = ros2.Twist.decode(got[-1][2])
    assert last == ros2.Twist.planar(0.0, 0.0)


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.timeout(150)
def test_closed_loop_through_rmw_zenoh_converges(tmp_path):
    """Three hardware-mode agents drive the world's three ROS 2 robots (all --external) in real
    time through rmw_zenoh keys; the recorded run ends in formation."""
    out = tmp_path / "run"
    run = formation(
        "run",
        str(SCENARIO),
        "--ros2",
        "rmw_zenoh",
        "--external",
        "leader",
        "--external",
        "f1",
        "--external",
        "f2",
        "--realtime",
        "1",
        "--quiet",
        "--out",
        str(out),
        log=tmp_path / "run.log",
    )
    agents = []
    t0 = time.monotonic()
    try:

        def router_line():
            m = re.search(
                r"run (\S+): router listening on tcp/127\.0\.0\.1:(\d+)",
                (tmp_path / "run.log").read_text(),
            )
            return m and (m.group(1), m.group(2))

        run_id, port = wait_for(router_line, 30, "the run's router")
        from formation.protocol.session import ZenohSettings, open_session, tcp

        # a ROS 2 tool's view of the world: /clock and each robot's odometry on rmw_zenoh keys
        watcher = open_session(ZenohSettings(mode="client", connect=(tcp(int(port)),)))
        seen: dict[str, list[bytes]] = {}

        def on(s) -> None:
            seen.setdefault(str(s.key_expr), []).append(s.payload.to_bytes())

        subs = [watcher.declare_subscriber(k, on) for k in ("0/clock/**", "0/*/odom/**")]
        epoch = time.time()
        for rid in ("leader", "f1", "f2"):
            agents.append(
                formation(
                    "agent",
                    str(SCENARIO),
                    "--robot",
                    rid,
                    "--run-id",
                    run_id,
                    "--ros2",
                    "rmw_zenoh",
                    "--epoch",
                    str(epoch),
                    "--duration",  # longer than the world's 25 s: the world's end stops them
                    "60",
                    "-m",
                    "client",
                    "-e",
                    f"tcp/127.0.0.1:{port}",
                    log=tmp_path / f"{rid}.log",
                )
            )

        def last_tick():
            clock = list(seen.get(ros2.rmw_zenoh_key(0, "/clock", ros2.CLOCK), ()))
            return clock and ros2.Clock.decode(clock[-1]).stamp_ns == 25 * 10**9

        wait_for(last_tick, 100, "the last tick's clock", poll=0.1)
        for sub in subs:  # leave before the world ends (test_lockstep_run_serves_...)
            sub.undeclare()
        watcher.close()
        rc = run.wait(timeout=60)
        agent_rcs = [a.wait(timeout=20) for a in agents]  # the world's end stops them
    finally:
        for a in agents:
            stop(a)
        if run.poll() is None:
            stop(run)
    wall = time.monotonic() - t0
    assert agent_rcs == [0, 0, 0]
    summary = run_completed(rc, out)
    assert summary["final_e_F"] < 0.5, summary
    assert summary["time_to_converge"] is not None, summary
    assert wall < 90.0
    for rid in ("leader", "f1", "f2"):
        log = (tmp_path / f"{rid}.log").read_text()
        assert "poses received" in log and " 0 poses received" not in log, log[-2000:]
    clock = seen[ros2.rmw_zenoh_key(0, "/clock", ros2.CLOCK)]
    stamps = [ros2.Clock.decode(raw).stamp_ns for raw in clock]
    assert len(stamps) > 50 and stamps == sorted(stamps) and stamps[-1] <= 25 * 10**9
    for rid in ("leader", "f1", "f2"):
        odom = [
            ros2.Odometry.decode(r)
            for r in seen[ros2.rmw_zenoh_key(0, f"/{rid}/odom", ros2.ODOMETRY)]
        ]
        assert odom[0].position == (0.0, 0.0, 0.0)  # odometry starts where the robot is
        assert odom[-1].frame_id == f"{rid}/odom"


# -- formation export --ros2 ---------------------------------------------------------------------
def _schema_types(name: str, text: str) -> dict:
    """rosbags' types parsed from a ros2msg schema (root, then 'MSG: pkg/Name' sections)."""
    from rosbags.typesys import get_types_from_msg

    sections = re.split(r"^=+\n", text, flags=re.MULTILINE)
    types = dict(get_types_from_msg(sections[0], name))
    for sec in sections[1:]:
        head, _, body = sec.partition("\n")
        pkg, msg = head.removeprefix("MSG: ").strip().split("/")
        types.update(get_types_from_msg(body, f"{pkg}/msg/{msg}"))
    return types


def ros2_messages(path):
    """(topic, log time [ns], message) of a ROS 2 MCAP file, decoded by mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            yield channel.topic, message.log_time, msg


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A short lockstep run of the ROS 2 scenario (its log is what export reads)."""
    d = tmp_path_factory.mktemp("export")
    p = formation(
        "run", str(SCENARIO), "--duration", "4", "--quiet", "--out", str(d / "run"), log=d / "log"
    )
    run_completed(p.wait(timeout=120), d / "run")  # export reads the log: it must be complete
    return d / "run" / "run.mcap"


@pytest.mark.multiprocess
def test_export_reads_back_as_a_ros2_bag(short_run, tmp_path):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = tmp_path / "bag.mcap"
    p = formation("export", "--ros2", str(short_run), str(out), log=tmp_path / "log")
    assert p.wait(timeout=60) == 0, (tmp_path / "log").read_text()
    # the expected values come from the run's JSON log read by the standard mcap reader alone
    # (not the project's reader, not export's code): /world/poses and each robot's command
    truth: dict[int, dict] = {}
    cmds: dict[str, dict[int, tuple[float, float]]] = {}
    with open(short_run, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic == "/world/poses":
                truth[message.log_time] = json.loads(message.data)["robots"]
            elif channel.topic.startswith("/wire/robot/") and channel.topic.endswith("/cmd"):
                m = json.loads(message.data)
                rid = channel.topic.split("/")[3]
                cmds.setdefault(rid, {})[message.log_time] = (m["speed"], m["omega"])
    robots = sorted(next(iter(truth.values())))
    assert sorted(cmds) == robots
    # a moving run: the commanded speeds are not one constant (the version field was exported
    # as linear.x = 1.0 in every message before; this run's speeds vary)
    speeds = {v for series in cmds.values() for v, _ in series.values()}
    assert len(speeds) > 3, speeds

    # the profile and the schemas: ros2msg definitions whose RIHS01 (by rosbags) is the type's
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    for s in summary.schemas.values():
        store = get_typestore(Stores.EMPTY)
        store.register(_schema_types(s.name, s.data.decode()))
        assert store.hash_rihs01(s.name) == next(t.rihs01 for t in ros2.TYPES if t.name == s.name)

    # mcap_ros2 (Foxglove's decoder): every tick of every robot, the ground truth to the bit
    seen = {}
    for topic, t, msg in ros2_messages(out):
        seen[topic] = seen.get(topic, 0) + 1
        if topic.endswith("/odom"):
            rid = topic.split("/")[1]
            r = truth[t][rid]
            p_, q = msg.pose.pose.position, msg.pose.pose.orientation
            assert (p_.x, p_.y) == (r["x"], r["y"])
            yaw = ros2.yaw_from_quaternion((q.x, q.y, q.z, q.w))
            assert math.isclose(yaw, r["yaw"], abs_tol=1e-12)
            assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == (r["v"], r["omega"])
            assert msg.header.frame_id == "map" and msg.child_frame_id == f"{rid}/base_footprint"
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t
        elif topic.endswith("/cmd_vel"):
            rid = topic.split("/")[1]
            assert (msg.linear.x, msg.angular.z) == cmds[rid][t]
        else:
            assert topic == "/tf"
            assert [tf.child_frame_id for tf in msg.transforms] == [
                f"{rid}/base_footprint" for rid in robots
            ]
    ticks = len(truth)
    assert seen == {
        **{f"/{rid}/odom": ticks for rid in robots},
        **{f"/{rid}/cmd_vel": len(cmds[rid]) for rid in robots},
        "/tf": ticks,
    }

    # rosbags (the rosbag2 reader of the ROS-less world) opens the same file as a bag
    # and its decoded values, message by message, against the same independent expectation
    with AnyReader([out]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        n = 0
        for c, t, raw in reader.messages():
            msg = reader.deserialize(raw, c.msgtype)
            n += 1
            rid = c.topic.split("/")[1]
            if c.topic.endswith("/cmd_vel"):
                assert (msg.linear.x, msg.angular.z) == cmds[rid][t]
                assert (msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y) == (0, 0, 0, 0)
            elif c.topic.endswith("/odom"):
                r = truth[t][rid]
                pos = msg.pose.pose.position
                assert (pos.x, pos.y, pos.z) == (r["x"], r["y"], 0.0)
                assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == (r["v"], r["omega"])
            else:
                for tf in msg.transforms:
                    r = truth[t][tf.child_frame_id.split("/")[0]]
                    assert (tf.transform.translation.x, tf.transform.translation.y) == (
                        r["x"],
                        r["y"],
                    )
                    assert tf.header.frame_id == "map"
    assert types["/tf"] == "tf2_msgs/msg/TFMessage"
    assert types[f"/{robots[0]}/odom"] == "nav_msgs/msg/Odometry"
    assert types[f"/{robots[0]}/cmd_vel"] == "geometry_msgs/msg/Twist"
    assert n == sum(seen.values())


@pytest.mark.multiprocess
def test_export_bad_input_exits_2_and_overwrites_nothing(short_run, tmp_path):
    out = tmp_path / "bag.mcap"
    out.write_bytes(b"keep me")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    cases = [
        (["--ros2", str(short_run), str(out)], "OUT.mcap"),  # exists, no --force
        ([str(short_run), str(tmp_path / "b.mcap")], "--ros2"),
        (["--ros2", str(tmp_path / "none.mcap"), str(tmp_path / "b.mcap")], "RUN.mcap"),
        (["--ros2", str(junk), str(tmp_path / "b.mcap")], "RUN"),
        (["--ros2", str(short_run), str(tmp_path / "no" / "b.mcap")], "OUT.mcap"),
    ]
    for args, flag in cases:
        p = subprocess.run(
            [sys.executable, "-m", "formation.cli", "export", *args],
            capture_output=True,
            cwd=ROOT,
            timeout=60,
        )
        err = p.stderr.decode().strip().splitlines()
        assert p.returncode == 2, (args, p.stderr)
        assert len(err) == 1 and flag in err[0] and "Traceback" not in err[0], err
    assert out.read_bytes() == b"keep me"
    assert not (tmp_path / "b.mcap").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".export-")] == []


@pytest.mark.multiprocess
def test_export_of_a_truncated_log_exits_1(short_run, tmp_path):
    cut = tmp_path / "cut.mcap"
    raw = short_run.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    out = tmp_path / "bag.mcap"
    p = subprocess.run(
        [sys.executable, "-m", "formation.cli", "export", "--ros2", str(cut), str(out)],
        capture_output=True,
        cwd=ROOT,
        timeout=60,
    )
    assert p.returncode == 1, p.stderr
    assert "truncated" in p.stderr.decode()
    assert sum(1 for _ in ros2_messages(out)) > 0


# -- the other conventions, and bad flags --------------------------------------------------------
@pytest.mark.multiprocess
@pytest.mark.timeout(60)
def test_bridge_convention_with_pose_stamped_and_twist_stamped(tmp_path):
    """zenoh-bridge-ros2dds' keys (no domain, type, attachment or token); a PoseStamped in the
    shared frame is the agent's pose as it is; cmd_vel goes out as TwistStamped."""
    import itertools

    from formation.agents.ros2node import Ros2Node
    from formation.protocol import bundle, keys, messages

    router = Router("tb3_0/cmd_vel")
    states = []
    out_sub = router.session.declare_subscriber(
        keys.output("t-bridge", "leader"), lambda s: states.append(s.payload.to_bytes())
    )
    node = Ros2Node(router.session, ros2.BRIDGE, 0, "/", "mocap", itertools.count())
    pose_pub = node.publisher("/tb3_0/mocap_pose", ros2.POSE_STAMPED)
    here = ros2.PoseStamped(0, "map", (3.0, -2.0, 0.0), ros2.quaternion_from_yaw(0.7))
    agent = formation(
        "agent",
        str(SCENARIO),
        "--robot",
        "leader",
        "--run-id",
        "t-bridge",
        "--ros2",
        "bridge",
        "--ros-namespace",
        "tb3_0",
        "--pose",
        "pose",
        "--pose-topic",
        "mocap_pose",
        "--cmd-vel",
        "twist-stamped",
        "-m",
        "client",
        "-e",
        f"tcp/127.0.0.1:{router.port}",
        log=tmp_path / "agent.log",
    )
    try:

        def moving():
            pose_pub.put(here)
            got = router.got()
            return got and ros2.TwistStamped.decode(got[-1][2]).twist.linear[0] > 0.0

        wait_for(moving, 30, "a moving TwistStamped", poll=0.05)
        tokens = router.tokens()
    finally:
        rc = stop(agent)
        out_sub.undeclare()
        node.close()
    got = router.got()
    router.close()
    assert rc == 0, (tmp_path / "agent.log").read_text()[-2000:]
    assert tokens == []  # the bridge's convention has none
    assert {key for _, key, _, _ in got} == {"tb3_0/cmd_vel"}
    assert all(att is None for *_, att in got)
    assert ros2.TwistStamped.decode(got[-1][2]).twist == ros2.Twist.planar(0.0, 0.0)
    poses = [
        messages.PeerState.decode(f)
        for raw in states
        for f in bundle.unpack(raw)
        if bundle.kind_of(f) == "peer"
    ]
    assert poses and all(
        math.isclose(p.x, 3.0) and math.isclose(p.y, -2.0) and math.isclose(p.yaw, 0.7)
        for p in poses
    )


@pytest.mark.parametrize(
    "args, flag",
    [
        (["run", str(SCENARIO), "--ros2", "rmw_zenoh", "--external", "f1"], "--external"),
        (["run", str(SCENARIO), "--external", "f1", "--realtime", "1"], "--external"),
        (["run", str(SCENARIO), "--ros2", "bridge", "--external", "f9", "--realtime", "1"], "f9"),
        (["run", str(SCENARIO), "--ros2", "rmw_zenoh", "--ros-domain", "300"], "--ros-domain"),
        (["run", str(SCENARIO), "--ros2", "rmw_zenoh", "--ros-domain", "x"], "--ros-domain"),
        (
            ["agent", str(SCENARIO), "--robot", "f1", "--run-id", "r", "--ros2", "rmw_zenoh"]
            + ["--ros-namespace", "tb3 0"],
            "--ros-namespace",
        ),
        (
            ["agent", str(SCENARIO), "--robot", "f1", "--run-id", "r", "--ros2", "bridge"]
            + ["--pose-topic", "a//b"],
            "--pose-topic",
        ),
        (
            ["agent", str(SCENARIO), "--robot", "f1", "--run-id", "r", "--ros2", "bridge"]
            + ["--odom-timeout", "0"],
            "--odom-timeout",
        ),
    ],
)
def test_bad_ros2_flags_exit_2_with_one_line(args, flag, tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "formation.cli", *args, "--out", str(tmp_path / "o")]
        if args[0] == "run"
        else [sys.executable, "-m", "formation.cli", *args],
        capture_output=True,
        cwd=ROOT,
        timeout=60,
        env={k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"},
    )
    err = p.stderr.decode().strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(err) == 1 and flag in err[0] and "Traceback" not in p.stderr.decode(), err
    assert not (tmp_path / "o").exists()


@pytest.mark.multiprocess
@pytest.mark.timeout(90)
def test_lockstep_run_serves_odometry_and_clock_on_bridge_keys(tmp_path):
    """``formation run --ros2 bridge`` without external robots: the run completes as usual and
    every tick's /clock and odometry are on zenoh-bridge-ros2dds' keys."""
    from formation.protocol.session import ZenohSettings, open_session, tcp

    run = formation(
        "run",
        str(SCENARIO),
        "--ros2",
        "bridge",
        "--duration",
        "6",
        "--quiet",
        "--out",
        str(tmp_path / "run"),
        log=tmp_path / "run.log",
    )
    seen: dict[str, list[bytes]] = {}
    try:

        def port():
            m = re.search(
                r"router listening on tcp/127\.0\.0\.1:(\d+)", (tmp_path / "run.log").read_text()
            )
            return m and int(m.group(1))

        watcher = open_session(
            ZenohSettings(mode="client", connect=(tcp(wait_for(port, 30, "the router")),))
        )

        def on(s) -> None:
            seen.setdefault(str(s.key_expr), []).append(s.payload.to_bytes())

        subs = [watcher.declare_subscriber(k, on) for k in ("clock", "*/odom")]

        def last_tick():
            clock = list(seen.get("clock", ()))
            return clock and ros2.Clock.decode(clock[-1]).stamp_ns == 6 * 10**9

        wait_for(last_tick, 60, "the last tick's clock")
        for s in subs:
            s.undeclare()
        watcher.close()
        rc = run.wait(timeout=60)
    finally:
        if run.poll() is None:
            stop(run)
    run_completed(rc, tmp_path / "run")
    stamps = [ros2.Clock.decode(r).stamp_ns for r in seen["clock"]]
    assert stamps and stamps == sorted(stamps) and stamps[-1] == 6 * 10**9
    assert set(seen) == {"clock", "leader/odom", "f1/odom", "f2/odom"}
    last = ros2.Odometry.decode(seen["leader/odom"][-1])
    assert last.position[0] > 1.0 and last.linear[0] > 0.0  # the leader drove forward


@pytest.fixture(scope="module")
def foxglove_js():
    """tests/js, with Foxglove's readers (@mcap/core, @foxglove/rosmsg, rosmsg2-serialization),
    pinned in its package-lock.json and installed by `python3 dev.py test` (npm ci)."""
    import shutil

    js = HERE / "js"
    if shutil.which("node") is None or not (js / "node_modules" / "@foxglove" / "rosmsg").exists():
        pytest.skip(
            "Node.js and tests/js/node_modules (python3 dev.py test installs them) are needed"
        )
    return js


@pytest.mark.multiprocess
def test_export_reads_back_with_foxglove_typescript_readers(short_run, tmp_path, foxglove_js):
    """@mcap/core (CRCs validated), @foxglove/rosmsg and rosmsg2-serialization: what Foxglove
    itself uses to open a ROS 2 bag decodes every message to the log's values."""
    from formation.world.mcaplog import read_log

    out = tmp_path / "bag.mcap"
    p = formation("export", "--ros2", str(short_run), str(out), log=tmp_path / "log")
    assert p.wait(timeout=60) == 0, (tmp_path / "log").read_text()
    js = subprocess.run(
        ["node", "read_ros2_bag.mjs", str(out)], capture_output=True, cwd=foxglove_js, timeout=60
    )
    assert js.returncode == 0, js.stderr.decode()[-2000:]
    rows = [json.loads(line) for line in js.stdout.decode().splitlines()]
    truth = {
        round(t * 1e9): m["robots"] for t, m in read_log(str(short_run)).channels["/world/poses"]
    }
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["topic"]] = counts.get(row["topic"], 0) + 1
        if row["schema"] == "nav_msgs/msg/Odometry":
            rid = row["topic"].split("/")[1]
            r = truth[int(row["log_time"])][rid]
            pos = row["msg"]["pose"]["pose"]["position"]
            assert (pos["x"], pos["y"]) == (r["x"], r["y"])
            assert row["msg"]["child_frame_id"] == f"{rid}/base_footprint"
        elif row["schema"] == "tf2_msgs/msg/TFMessage":
            assert len(row["msg"]["transforms"]) == len(truth[int(row["log_time"])])
        else:
            assert row["schema"] == "geometry_msgs/msg/Twist"
    ticks = len(truth)
    assert counts["/tf"] == ticks and all(
        counts[f"/{rid}/odom"] == ticks for rid in next(iter(truth.values()))
    )
