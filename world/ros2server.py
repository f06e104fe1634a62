"""The world as a server of ROS 2 robots (``formation run ... --ros2 rmw_zenoh|bridge``).

Every control tick the world publishes each simulated robot's ``nav_msgs/Odometry`` on
``/<id>/odom`` (frame ``<id>/odom``, whose origin is the robot's pose at the first tick, as a
real robot's odometry starts where it boots; child frame ``<id>/base_footprint``; the twist in
the body frame) and the simulated time on ``/clock`` (``rosgraph_msgs/Clock``), stamped in
simulated time. A robot named ``--external`` is driven by a controller outside the run, a
user's ROS 2 node or a hardware-mode agent (agents.hardware), through ``/<id>/cmd_vel``; the
world takes its newest command at each tick, and its watchdog (``faults.command_timeout``)
stops a robot whose controller went silent.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
from dataclasses import dataclass

from formation.agents.core import Pose, Twist
from formation.agents.hardware import CMD_VEL, compose, inverse
from formation.agents.ros2node import Ros2Node
from formation.protocol import ros2

log = logging.getLogger("formation.world.ros2")


@dataclass(frozen=True, slots=True)
class Ros2ServerConfig:
    """The ROS 2 side of a world: convention, domain, the robots driven from outside."""

    convention: str = ros2.RMW_ZENOH
    domain: int = 0
    external: tuple[str, ...] = ()
    cmd_vel: str = "twist"  # the type external controllers send: "twist" or "twist-stamped"


class Ros2Server:
    """Odometry and clock out, external robots' cmd_vel in."""

    def __init__(self, session, cfg: Ros2ServerConfig, robots) -> None:
        self.cfg = cfg
        ids = itertools.count()
        self.clock_node = Ros2Node(session, cfg.convention, cfg.domain, "/", "formation_world", ids)
        self.clock = self.clock_node.publisher("/clock", ros2.CLOCK)
        self.nodes: dict[str, Ros2Node] = {}
        self.odom = {}
        self.subs = {}
        self.lock = threading.Lock()
        self.pending: dict[str, Twist] = {}
        self.origin: dict[str, Pose] = {}
        for rid in robots:
            node = Ros2Node(session, cfg.convention, cfg.domain, f"/{rid}", "formation_world", ids)
            self.nodes[rid] = node
            self.odom[rid] = node.publisher("odom", ros2.ODOMETRY)
            if rid in cfg.external:
                cls = ros2.Twist if CMD_VEL[cfg.cmd_vel] is ros2.TWIST else ros2.TwistStamped
                self.subs[rid] = node.subscriber(
                    "cmd_vel", cls, lambda msg, att, rid=rid: self._on_cmd(rid, msg)
                )
        log.info(
            "world: ROS 2 (%s, domain %d): odometry of %s; external: %s",
            cfg.convention,
            cfg.domain,
            ", ".join(robots),
            ", ".join(cfg.external) or "-",
        )

    def _on_cmd(self, rid: str, msg) -> None:
        tw = msg.twist if isinstance(msg, ros2.TwistStamped) else msg
        v, omega = tw.linear[0], tw.angular[2]
        if not (math.isfinite(v) and math.isfinite(omega)):
            return  # trust nothing on the wire: a non-finite command is dropped
        with self.lock:
            self.pending[rid] = Twist(v, omega)

    def take_commands(self) -> dict[str, Twist]:
        """The external robots' commands that came since the last call."""
        with self.lock:
            out, self.pending = self.pending, {}
        return out

    def publish(self, t: float, truth, vel) -> None:
        """Clock and every robot's odometry at simulated time t [s]."""
        stamp = round(t * 1e9)
        self.clock.put(ros2.Clock(stamp))
        for rid, pub in self.odom.items():
            p = truth.get(rid)
            if p is None:
                continue
            origin = self.origin.setdefault(rid, p)
            o = compose(inverse(origin), p)
            v = vel[rid]
            pub.put(
                ros2.Odometry(
                    stamp_ns=stamp,
                    frame_id=f"{rid}/odom",
                    child_frame_id=f"{rid}/base_footprint",
                    position=(o.x, o.y, 0.0),
                    orientation=ros2.quaternion_from_yaw(o.yaw),
                    linear=(v.v, 0.0, 0.0),
                    angular=(0.0, 0.0, v.omega),
                )
            )

    def close(self) -> None:
        for node in self.nodes.values():
            node.close()
        self.clock_node.close()
