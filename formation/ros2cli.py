"""The ROS 2 flags of ``formation agent``, ``formation run`` and ``formation world`` (docs/ros2.md).

- ``formation agent SCENARIO --robot ID --run-id RUN --ros2 rmw_zenoh|bridge [--ros-domain N]
  [--ros-namespace NS] [--cmd-vel twist|twist-stamped] [--pose odom|pose] [--pose-topic NAME]
  [--epoch UNIX_S] [--odom-timeout S]``: hardware mode (agents.hardware);
- ``formation run SCENARIO --ros2 rmw_zenoh|bridge [--ros-domain N] [--external ID ...]
  [--cmd-vel ...] --realtime F``: the world serves its robots over ROS 2 (world.ros2server).
"""

from __future__ import annotations

import argparse
import os

from formation.overrides import CliError

ENV_DOMAIN = "ROS_DOMAIN_ID"


def _domain_default() -> str | None:
    raw = os.environ.get(ENV_DOMAIN)
    return None if raw in (None, "") else raw  # validated as the flag's value is


def _common(g) -> None:
    from formation.protocol import ros2

    g.add_argument(
        "--ros2",
        choices=ros2.CONVENTIONS,
        default=None,
        help="speak ROS 2 over zenoh: rmw_zenoh's keys, attachments and liveliness tokens, "
        "or zenoh-bridge-ros2dds' plain keys (default: no ROS 2)",
    )
    g.add_argument(
        "--ros-domain",
        default=None,
        metavar="N",
        help=f"ROS domain id in [0, 232] (default ${ENV_DOMAIN}, else 0)",
    )
    g.add_argument(
        "--cmd-vel",
        choices=("twist", "twist-stamped"),
        default="twist",
        help="cmd_vel's type: geometry_msgs/Twist, or TwistStamped (TurtleBot3 on Jazzy with "
        "enable_stamped_cmd_vel); a wrong type reaches nobody (default twist)",
    )


def add_agent_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS 2 hardware mode (docs/ros2.md)")
    _common(g)
    g.add_argument(
        "--ros-namespace", default=None, metavar="NS", help="the robot's namespace (default /ID)"
    )
    g.add_argument(
        "--pose",
        choices=("odom", "pose"),
        default="odom",
        help="odom: nav_msgs/Odometry placed by the scenario's start pose; pose: "
        "geometry_msgs/PoseStamped already in the shared frame (default odom)",
    )
    g.add_argument(
        "--pose-topic", default=None, metavar="NAME", help="pose topic (default odom or pose)"
    )
    g.add_argument(
        "--epoch",
        type=float,
        default=None,
        metavar="UNIX_S",
        help="wall time of t = 0, the same for every robot of the run (default: now)",
    )
    g.add_argument(
        "--odom-timeout",
        type=float,
        default=None,
        metavar="S",
        help="a pose this old stops the robot [s] (default 3 control periods)",
    )


def add_run_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS 2 robot server (docs/ros2.md)")
    _common(g)
    g.add_argument(
        "--external",
        action="append",
        default=[],
        metavar="ID",
        help="robot ID is driven through /ID/cmd_vel by a controller outside the run "
        "(repeatable; needs --ros2 and --realtime; default: none)",
    )


def domain(ns: argparse.Namespace) -> int:
    from formation.protocol import ros2

    raw = ns.ros_domain if ns.ros_domain is not None else _domain_default()
    if raw is None:
        return 0
    flag = "--ros-domain" if ns.ros_domain is not None else f"${ENV_DOMAIN}"
    try:
        return ros2.domain_id(int(raw))
    except (ValueError, ros2.Ros2Error):
        raise CliError(f"{flag}: expected an integer in [0, 232], got {raw!r}") from None


def check_run(ns: argparse.Namespace, sc) -> None:
    """Refuse ROS 2 flags of ``run``/``world`` that cannot work, naming the flag."""
    ids = [r.id for r in sc.robots]
    if ns.external and not ns.ros2:
        raise CliError("--external: needs --ros2 rmw_zenoh|bridge")
    for rid in ns.external:
        if rid not in ids:
            raise CliError(f"--external: {rid!r} is not in scenario {sc.name} ({', '.join(ids)})")
    if ns.external and not ns.realtime:
        raise CliError("--external: needs --realtime (a controller outside runs on the wall clock)")
    if ns.ros2:
        domain(ns)


def world_argv(ns: argparse.Namespace) -> list[str]:
    """The ROS 2 flags of ``run`` for the world process it starts."""
    if not getattr(ns, "ros2", None):
        return []
    out = ["--ros2", ns.ros2, "--ros-domain", str(domain(ns)), "--cmd-vel", ns.cmd_vel]
    for rid in ns.external:
        out += ["--external", rid]
    return out


def external(ns: argparse.Namespace) -> set[str]:
    return set(getattr(ns, "external", None) or ())


def server_config(ns: argparse.Namespace, sc):
    """The world's Ros2ServerConfig from its flags, or None without --ros2."""
    if not getattr(ns, "ros2", None):
        return None
    from formation.world.ros2server import Ros2ServerConfig

    check_run(ns, sc)
    return Ros2ServerConfig(
        convention=ns.ros2, domain=domain(ns), external=tuple(ns.external), cmd_vel=ns.cmd_vel
    )


def cmd_agent_hardware(ns: argparse.Namespace, sc, open_session) -> int:
    """``formation agent ... --ros2 ...``: the hardware-mode loop (agents.hardware)."""
    from formation.agents.hardware import HardwareConfig, main
    from formation.protocol import ros2

    if ns.odom_timeout is not None and not ns.odom_timeout > 0:
        raise CliError(f"--odom-timeout: expected a positive time [s], got {ns.odom_timeout}")
    try:
        ros2.namespace(ns.ros_namespace if ns.ros_namespace is not None else ns.robot)
    except ros2.Ros2Error as e:
        raise CliError(f"--ros-namespace: {e}") from None
    if ns.pose_topic is not None:
        try:
            ros2.topic_name("/", ns.pose_topic.lstrip("/"))
        except ros2.Ros2Error as e:
            raise CliError(f"--pose-topic: {e}") from None
    try:
        cfg = HardwareConfig(
            scenario=sc,
            robot=ns.robot,
            run_id=ns.run_id,
            convention=ns.ros2,
            domain=domain(ns),
            namespace=ns.ros_namespace,
            cmd_vel=ns.cmd_vel,
            pose=ns.pose,
            pose_topic=ns.pose_topic,
            epoch=ns.epoch,
            odom_timeout=ns.odom_timeout,
        )
    except ValueError as e:
        raise CliError(str(e)) from None
    with open_session(ns, sc) as session:
        return main(cfg, session)
