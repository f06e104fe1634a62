"""An independent rmw_zenoh peer for tests/test_ros2.py: ROBOTIS' zenoh-ros2-sdk, as a process.

It plays a ROS 2 robot against a hardware-mode agent: it publishes ``nav_msgs/Odometry`` on
``/<robot>/odom`` for ``--odom-for`` seconds (first at a pose P0 that is not the origin, then at
P0 ⊕ MOTION), subscribes to ``/<robot>/cmd_vel`` (``geometry_msgs/Twist``), keeps listening for
``--listen-for`` seconds more, and writes what it saw, the SDK's view of the graph included
(``get_topic_names_and_types``, ``get_topic_info``: what ``ros2 topic list/info`` show), as JSON.

None of this project's code is imported here: the SDK computes its own keys, type hashes (from
the ``.msg`` files of ``--msgs``), attachments and tokens.
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time

import numpy

P0 = (1.0, 0.5, 0.3)  # [m, m, rad] the odometry's reading when the agent starts
MOTION = (0.4, 0.2, 0.1)  # [m, m, rad] the motion since then, in the frame of P0


def quat(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--robot", required=True)
    ap.add_argument("--msgs", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--odom-for", type=float, default=3.0)
    ap.add_argument("--listen-for", type=float, default=2.0)
    ap.add_argument("--rate", type=float, default=20.0)
    a = ap.parse_args()

    import zenoh_ros2_sdk as sdk

    try:
        return run(a, sdk)
    finally:
        sdk.ZenohSession.get_instance(router_port=a.port).close()


def run(a, sdk) -> int:
    sdk.get_registry(a.msgs)  # the SDK's registry reads the .msg files from here, no download
    lock = threading.Lock()
    got: list[dict] = []
    t0 = time.monotonic()

    def on_cmd(msg) -> None:
        with lock:
            got.append({"t": time.monotonic() - t0, "v": msg.linear.x, "omega": msg.angular.z})

    ns = f"/{a.robot}"
    sub = sdk.ROS2Subscriber(
        topic=f"{ns}/cmd_vel",
        msg_type="geometry_msgs/msg/Twist",
        callback=on_cmd,
        node_name="peer_base",
        router_port=a.port,
    )
    pub = sdk.ROS2Publisher(
        topic=f"{ns}/odom",
        msg_type="nav_msgs/msg/Odometry",
        node_name="peer_odom",
        router_port=a.port,
    )
    c, s = math.cos(P0[2]), math.sin(P0[2])
    p1 = (
        P0[0] + c * MOTION[0] - s * MOTION[1],
        P0[1] + s * MOTION[0] + c * MOTION[1],
        P0[2] + MOTION[2],
    )

    def cls(name: str):
        return sdk.get_message_class(name, a.msgs)

    Time, Header = cls("builtin_interfaces/msg/Time"), cls("std_msgs/msg/Header")
    Point, Quat = cls("geometry_msgs/msg/Point"), cls("geometry_msgs/msg/Quaternion")
    Pose, PoseCov = cls("geometry_msgs/msg/Pose"), cls("geometry_msgs/msg/PoseWithCovariance")
    Vec, Twist = cls("geometry_msgs/msg/Vector3"), cls("geometry_msgs/msg/Twist")
    TwistCov = cls("geometry_msgs/msg/TwistWithCovariance")
    zeros = numpy.zeros(36)
    n = 0
    period = 1.0 / a.rate
    while time.monotonic() - t0 < a.odom_for:
        x, y, yaw = P0 if n < 5 else p1
        now = time.time_ns()
        pub.publish(
            header=Header(
                stamp=Time(sec=now // 10**9, nanosec=now % 10**9), frame_id=f"{a.robot}/odom"
            ),
            child_frame_id=f"{a.robot}/base_footprint",
            pose=PoseCov(
                pose=Pose(position=Point(x=x, y=y, z=0.0), orientation=Quat(**quat(yaw))),
                covariance=zeros,
            ),
            twist=TwistCov(
                twist=Twist(linear=Vec(x=0.0, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=0.0)),
                covariance=zeros,
            ),
        )
        n += 1
        time.sleep(period)  # the robot's odometry rate, not a synchronization
    odom_stopped = time.monotonic() - t0
    graph = {
        "topics": [list(t) for t in sdk.get_topic_names_and_types(router_port=a.port)],
    }
    for topic in (f"{ns}/cmd_vel", f"{ns}/odom"):
        info = sdk.get_topic_info(topic, router_port=a.port, verbose=True)
        graph[topic] = (
            None
            if info is None
            else {
                "types": info.topic_types,
                "publishers": [
                    [e.node_name, e.node_namespace, e.type_hash] for e in info.publishers
                ],
                "subscribers": [
                    [e.node_name, e.node_namespace, e.type_hash] for e in info.subscribers
                ],
            }
        )
    end = time.monotonic() + a.listen_for
    while time.monotonic() < end:
        time.sleep(0.05)
    with lock:
        cmds = list(got)
    out = {
        "odom_sent": n,
        "odom_stopped": odom_stopped,
        "cmd_vel": cmds,
        "graph": graph,
        "p0": P0,
        "motion": MOTION,
    }
    with open(a.out, "w") as f:
        json.dump(out, f)
    for x in (sub, pub):
        close = getattr(x, "close", None)
        if close is not None:
            close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
