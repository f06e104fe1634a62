"""Hardware mode: the same agent drives a ROS 2 robot on the wall clock, without the world.

``formation agent SCENARIO --robot ID --ros2 rmw_zenoh|bridge`` runs this loop instead of the
lockstep one. Each control period T of the scenario, on the wall clock:

1. the robot's pose comes from the robot: ``nav_msgs/Odometry`` on ``<ns>/odom``, placed in the
   scenario's shared frame by the robot's start pose (:func:`odom_to_shared`), or a
   ``geometry_msgs/PoseStamped`` already in the shared frame (localization, motion capture);
2. the agent's own decision (agents.agent.outputs: the law step, degradation, safety layer)
   runs on it, with what its peers sent over the project's keys, as in a simulated run;
3. the command goes to ``<ns>/cmd_vel`` as ``geometry_msgs/Twist`` or ``TwistStamped``, and the
   agent's output (state, command, status) to its peers over the project's keys.

Simulated time is the wall clock since a shared ``epoch`` (UNIX seconds, the same for every
robot of a run: robots keep their clocks in step with NTP/chrony). A pose older than
``odom_timeout`` stops the robot (zero Twist), checked every ``POLL`` seconds, not only at ticks;
so does the agent's exit, however it exits.
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass

from formation.agents.agent import Agent, AgentConfig, LawFailure, outputs, report_law_failure
from formation.agents.core import Pose, wrap_angle
from formation.agents.ros2node import Ros2Node
from formation.protocol import bundle, keys, messages, ros2
from formation.protocol.session import direct, lossless

log = logging.getLogger("formation.hardware")

POLL = 0.05  # [s wall] between two checks of the pose's age between ticks
CMD_VEL = {"twist": ros2.TWIST, "twist-stamped": ros2.TWIST_STAMPED}
POSE_SOURCES = ("odom", "pose")


@dataclass(frozen=True, slots=True)
class HardwareConfig:
    """What a hardware-mode agent needs besides its zenoh session."""

    scenario: object  # world.scenario.Scenario
    robot: str
    run_id: str
    convention: str = ros2.RMW_ZENOH  # "rmw_zenoh" or "bridge"
    domain: int = 0  # ROS_DOMAIN_ID
    namespace: str | None = None  # the robot's ROS namespace; None: "/<robot>"
    cmd_vel: str = "twist"  # "twist" or "twist-stamped"
    pose: str = "odom"  # "odom" (robot odometry) or "pose" (PoseStamped in the shared frame)
    pose_topic: str | None = None  # relative to the namespace; None: "odom" or "pose"
    epoch: float | None = None  # [UNIX s] t = 0 of the run; None: when this agent starts
    odom_timeout: float | None = None  # [s wall] a pose this old stops the robot; None: 3 T
    idle_timeout: float = 120.0  # [s wall] exit 3 if no pose has come for this long

    def __post_init__(self) -> None:
        if self.convention not in ros2.CONVENTIONS:
            raise ValueError(f"--ros2: expected one of {', '.join(ros2.CONVENTIONS)}")
        if self.cmd_vel not in CMD_VEL:
            raise ValueError(f"--cmd-vel: expected one of {', '.join(CMD_VEL)}")
        if self.pose not in POSE_SOURCES:
            raise ValueError(f"--pose: expected one of {', '.join(POSE_SOURCES)}")

    @property
    def ns(self) -> str:
        return ros2.namespace(self.namespace if self.namespace is not None else self.robot)

    @property
    def timeout(self) -> float:
        return (
            self.odom_timeout
            if self.odom_timeout is not None
            else 3.0 * self.scenario.control_period
        )


# -- frames ------------------------------------------------------------------------------------
def compose(a: Pose, b: Pose) -> Pose:
    """a ⊕ b: pose b, given in the frame of pose a, in a's parent frame."""
    c, s = math.cos(a.yaw), math.sin(a.yaw)
    return Pose(a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, wrap_angle(a.yaw + b.yaw))


def inverse(a: Pose) -> Pose:
    """⊖a: the parent frame's origin in the frame of pose a."""
    c, s = math.cos(a.yaw), math.sin(a.yaw)
    return Pose(-c * a.x - s * a.y, s * a.x - c * a.y, wrap_angle(-a.yaw))


def odom_to_shared(start: Pose, odom0: Pose, odom: Pose) -> Pose:
    """The robot's pose in the shared frame from its odometry.

    The robot stands at the scenario's ``start`` pose when its first odometry ``odom0`` comes,
    so shared = start ⊕ (⊖odom0 ⊕ odom): whatever odom's origin is (a robot that was not reset
    since boot), only the motion since the agent started counts.
    """
    return compose(start, compose(inverse(odom0), odom))


def pose_of(msg) -> Pose:
    """The planar pose of an Odometry or a PoseStamped."""
    p = msg.position
    return Pose(float(p[0]), float(p[1]), ros2.yaw_from_quaternion(msg.orientation))


def command_msg(kind: str, v: float, omega: float, stamp_ns: int):
    """The cmd_vel message of type ``kind`` ("twist" or "twist-stamped")."""
    tw = ros2.Twist.planar(v, omega)
    if kind == "twist-stamped":
        return ros2.TwistStamped(stamp_ns, "", tw)
    return tw


def command_of(payload: bytes) -> tuple[float, float]:
    """(v, omega) of the Command frame in an agent's output (protocol.bundle)."""
    for frame in bundle.unpack(payload):
        if bundle.kind_of(frame) == "cmd":
            cmd = messages.Command.decode(frame)
            return cmd.v, cmd.omega
    raise messages.DecodeError("an output without a command frame")


class PoseState:
    """The newest pose from the robot, with the wall time it came (zenoh's thread writes)."""

    def __init__(self, start: Pose, source: str) -> None:
        self.lock = threading.Lock()
        self.start = start
        self.source = source
        self.odom0: Pose | None = None
        self.pose: Pose | None = None
        self.wall = -math.inf  # [s monotonic] when it came
        self.received = 0

    def on_msg(self, msg, attachment) -> None:
        raw = pose_of(msg)
        if not (math.isfinite(raw.x) and math.isfinite(raw.y) and math.isfinite(raw.yaw)):
            return
        now = time.monotonic()
        with self.lock:
            if self.source == "odom":
                if self.odom0 is None:
                    self.odom0 = raw
                self.pose = odom_to_shared(self.start, self.odom0, raw)
            else:
                self.pose = raw
            self.wall = now
            self.received += 1

    def latest(self) -> tuple[Pose | None, float]:
        """The newest pose and its age [s wall] (inf before the first)."""
        with self.lock:
            return self.pose, time.monotonic() - self.wall


def main(cfg: HardwareConfig, session) -> int:
    """Drive the robot until the scenario's duration since the epoch, or SIGINT/SIGTERM.

    0 when the duration is reached, the world of the run ends it (a run whose robots are
    served over ROS 2, ``formation run --external``) or on a signal; 3 if no pose came for
    ``idle_timeout``;
    5 if its law failed (agents.guard), else 1 if the decision failed. The robot gets a zero
    Twist on every way out.
    """
    sc = cfg.scenario
    me, run, T = cfg.robot, cfg.run_id, sc.control_period
    try:
        agent = Agent(AgentConfig(scenario=sc, robot=me, run_id=run))
    except LawFailure as failure:
        log.error("%s: the law could not be built", me, exc_info=failure.__cause__)
        return report_law_failure(failure)
    ended = threading.Event()

    def stop(signum, frame) -> None:
        ended.set()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)

    lock = threading.Lock()  # the agent's state: the peers' callbacks and the tick loop

    def on_output(sample, src: str) -> None:
        try:
            frames = bundle.unpack(sample.payload.to_bytes())
        except messages.ProtocolError:
            with lock:
                agent.counters.invalid += 1
            return
        with lock:
            agent.absorb(frames, src)

    pubs = {
        "out": session.declare_publisher(keys.output(run, me), **lossless()),
        "fault": session.declare_publisher(keys.fault_event(run), **lossless()),
    }
    subs = [
        session.declare_subscriber(
            keys.output(run, src), direct(lambda s, src=src: on_output(s, src))
        )
        for src in agent.listen
    ]

    def on_event(sample) -> None:
        # a world that serves this robot over ROS 2 (formation run --external) ends the run
        try:
            ev = messages.decode(sample.payload.to_bytes())
        except messages.ProtocolError:
            return
        if isinstance(ev, messages.WorldEvent) and ev.kind == "end":
            log.info("%s: the world ended the run", me)
            ended.set()

    subs.append(session.declare_subscriber(keys.world_event(run), direct(on_event)))
    state = PoseState(agent.spec.start, cfg.pose)
    node = Ros2Node(session, cfg.convention, cfg.domain, cfg.ns, f"formation_{me}")
    cmd_pub = node.publisher("cmd_vel", CMD_VEL[cfg.cmd_vel])
    pose_cls = ros2.Odometry if cfg.pose == "odom" else ros2.PoseStamped
    pose_sub = node.subscriber(cfg.pose_topic or cfg.pose, pose_cls, state.on_msg)
    token = session.liveliness().declare_token(keys.alive(run, "agent", me))
    epoch = cfg.epoch if cfg.epoch is not None else time.time()
    log.info(
        "agent %s (%s) in hardware mode: %s, cmd_vel on %s (%s), pose from %s",
        me,
        agent.spec.role,
        cfg.convention,
        cmd_pub.key,
        cfg.cmd_vel,
        node.topic(cfg.pose_topic or cfg.pose),
    )
    moving = False  # the last command sent was not zero

    def halt(why: str) -> None:
        nonlocal moving
        cmd_pub.put(command_msg(cfg.cmd_vel, 0.0, 0.0, time.time_ns()))
        if moving:
            log.warning("%s: stopped: %s", me, why)
        moving = False

    rc = 0
    k = -1
    started = time.monotonic()
    failure: LawFailure | None = None
    try:
        while not ended.is_set():
            now = time.time()
            t_now = now - epoch
            if t_now > sc.duration + 1e-9:
                log.info("%s: the run's duration %.1f s is over", me, sc.duration)
                break
            k_now = math.floor(t_now / T + 1e-9) if t_now >= 0 else -1
            pose, age = state.latest()
            if k_now <= k:  # between ticks: only the pose's age is checked
                if moving and age > cfg.timeout:
                    halt(f"no pose for {age:.2f} s")
                next_tick = epoch + (k + 1) * T
                ended.wait(max(0.0, min(POLL, next_tick - time.time())))
                continue
            if k >= 0 and k_now > k + 1:
                log.warning("%s: %d ticks late; skipping to tick %d", me, k_now - k - 1, k_now)
            k = k_now
            if pose is None or age > cfg.timeout:
                halt("no pose" if pose is None else f"pose {age:.2f} s old")
                waited = time.monotonic() - started if pose is None else age
                if waited > cfg.idle_timeout:
                    log.error("%s: no pose for %.0f s; leaving", me, cfg.idle_timeout)
                    rc = 3
                    break
                continue
            t = k * T
            tick = messages.Tick(
                k=k, t=t, poses={me: messages.PoseRecord(pose.x, pose.y, pose.yaw, 0.0, 0.0)}
            )
            with lock:
                # every held peer message is due (real time: no lockstep wait, no tick-k
                # bound); the newest by its send time wins in Agent.deliver
                agent.take_due(t, sys.maxsize)
                out = outputs(agent, pubs, tick, pose)
            v, omega = command_of(out[0][1])
            cmd_pub.put(command_msg(cfg.cmd_vel, v, omega, time.time_ns()))
            moving = v != 0.0 or omega != 0.0
            for pub, payload in out:
                pub.put(payload)
    except LawFailure as e:  # the robot halts; the reason is the log's last line
        log.exception("%s: failure in the hardware loop", me)
        failure = e
    except Exception:
        log.exception("%s: failure in the hardware loop", me)
        rc = 1
    finally:
        halt("the agent exits")
        token.undeclare()
        for s in subs:
            s.undeclare()
        log.info(
            "agent %s: %d poses received, %d invalid; last tick %d",
            me,
            state.received,
            pose_sub.invalid,
            k,
        )
        node.close()
    return rc if failure is None else report_law_failure(failure)
