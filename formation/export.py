"""``formation export --ros2 RUN.mcap OUT.mcap``: a run's log as a ROS 2 bag for ROS tools.

The output is an MCAP file with the ``ros2`` profile whose channels are ``ros2msg`` schemas and
``cdr`` messages, the layout of rosbag2's MCAP storage, so ``ros2 bag``, PlotJuggler, Foxglove,
rosbags and mcap_ros2 read it as a ROS 2 bag. Per robot ``<id>``:

- ``/<id>/odom`` (``nav_msgs/msg/Odometry``): the ground truth of ``/world/poses`` in the
  shared frame ``map``, child frame ``<id>/base_footprint``, the measured twist in the body frame;
- ``/<id>/cmd_vel`` (``geometry_msgs/msg/Twist``): the agent's commands (``/wire/robot/<id>/cmd``),
  when the log holds them;

and ``/tf`` (``tf2_msgs/msg/TFMessage``): ``map`` -> ``<id>/base_footprint`` for every robot at
every tick. Stamps and log times are the run's simulated time [ns]. The CDR is protocol.ros2's
(byte for byte rosbags'); the message definitions below are ROS 2 Jazzy's field lines.

Exit codes: 0 for a complete log exported; 1 when the log is truncated (what it holds is
exported); 2 for bad input (one line naming the argument; nothing on disk is overwritten).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import tempfile
from collections.abc import Sequence

from formation.protocol import ros2

log = logging.getLogger("formation.export")

MAP = "map"  # the scenario's shared frame
SEPARATOR = "=" * 80

# ROS 2 Jazzy's definitions (field lines; comments do not enter RIHS01, defaults do not either)
DEFINITIONS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/msg/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/msg/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/msg/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "nav_msgs/msg/Odometry": "std_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist",
    "geometry_msgs/msg/Transform": "geometry_msgs/Vector3 translation\n"
    "geometry_msgs/Quaternion rotation",
    "geometry_msgs/msg/TransformStamped": "std_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/Transform transform",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms",
}


def _deps(name: str) -> list[str]:
    """The message types ``name``'s definition refers to, in order of first use."""
    out = []
    for line in DEFINITIONS[name].splitlines():
        typ = line.split()[0].split("[")[0]
        if "/" in typ:
            pkg, msg = typ.split("/")
            out.append(f"{pkg}/msg/{msg}")
    return out


def msgdef(name: str) -> str:
    """The ros2msg schema text of ``name``: its definition, then each type it uses (depth
    first, once), after rosbag2's separator and a ``MSG: pkg/Name`` line."""
    seen: list[str] = []

    def walk(n: str) -> None:
        for d in _deps(n):
            if d not in seen:
                seen.append(d)
                walk(d)

    walk(name)
    parts = [DEFINITIONS[name]]
    for d in seen:
        pkg, _, msg = d.split("/")
        parts.append(f"{SEPARATOR}\nMSG: {pkg}/{msg}\n{DEFINITIONS[d]}")
    return "\n".join(parts) + "\n"


class ExportError(ValueError):
    """Bad input: printed as one line, exit 2."""


def _finite(*xs) -> bool:
    return all(isinstance(x, int | float) and math.isfinite(x) for x in xs)


def export(run_path: str, out_path: str) -> dict:
    """Write the ROS 2 bag of ``run_path`` to ``out_path`` (atomically); counts by topic and
    whether the log was complete."""
    from mcap.writer import Writer

    from formation.world.mcaplog import read_log

    try:
        runlog = read_log(run_path)
    except Exception as e:  # noqa: BLE001 - any reader failure is "not a run log" to the user
        raise ExportError(f"RUN {run_path}: not a readable MCAP run log ({e})") from None
    poses = runlog.channels.get("/world/poses", [])
    if not poses:
        raise ExportError(f"RUN {run_path}: no /world/poses channel (not a formation run log)")
    robots = sorted({rid for _, m in poses for rid in (m.get("robots") or {})})
    cmds = {
        rid: runlog.channels.get(f"/wire/robot/{rid}/cmd", [])
        for rid in robots
        if runlog.channels.get(f"/wire/robot/{rid}/cmd")
    }
    counts: dict[str, int] = {}
    fd, tmp = tempfile.mkstemp(
        prefix=".export-", suffix=".mcap", dir=os.path.dirname(os.path.abspath(out_path))
    )
    try:
        with os.fdopen(fd, "wb") as f:
            w = Writer(f)  # mcap's default chunk compression (zstd), as rosbag2 writes
            w.start(profile="ros2", library="formation-zenoh export")
            channels = {}

            def channel(topic: str, typ: ros2.Ros2Type) -> int:
                if topic not in channels:
                    sid = w.register_schema(
                        name=typ.name, encoding="ros2msg", data=msgdef(typ.name).encode()
                    )
                    channels[topic] = w.register_channel(
                        topic=topic, message_encoding="cdr", schema_id=sid
                    )
                return channels[topic]

            def put(topic: str, typ: ros2.Ros2Type, t: float, msg) -> None:
                ns = round(t * 1e9)
                w.add_message(channel(topic, typ), log_time=ns, publish_time=ns, data=msg.encode())
                counts[topic] = counts.get(topic, 0) + 1

            events = [(t, 0, "pose", m) for t, m in poses]
            for rid, series in cmds.items():
                events += [(t, 1, rid, m) for t, m in series]
            events.sort(key=lambda e: (e[0], e[1]))
            for t, _, kind, m in events:
                if not _finite(t) or t < 0:
                    continue
                stamp = round(t * 1e9)
                if kind != "pose":
                    # the JSON form's "v" is the message version; the speed travels as "speed"
                    v, omega = m.get("speed"), m.get("omega")
                    if _finite(v, omega):
                        put(f"/{kind}/cmd_vel", ros2.TWIST, t, ros2.Twist.planar(v, omega))
                    continue
                tfs = []
                for rid, r in sorted((m.get("robots") or {}).items()):
                    x, y, yaw = r.get("x"), r.get("y"), r.get("yaw")
                    v, omega = r.get("v", 0.0), r.get("omega", 0.0)
                    if not _finite(x, y, yaw, v, omega):
                        continue
                    q = ros2.quaternion_from_yaw(yaw)
                    base = f"{rid}/base_footprint"
                    od = ros2.Odometry(
                        stamp_ns=stamp,
                        frame_id=MAP,
                        child_frame_id=base,
                        position=(x, y, 0.0),
                        orientation=q,
                        linear=(v, 0.0, 0.0),
                        angular=(0.0, 0.0, omega),
                    )
                    put(f"/{rid}/odom", ros2.ODOMETRY, t, od)
                    tfs.append(ros2.TransformStamped(stamp, MAP, base, (x, y, 0.0), q))
                if tfs:
                    put("/tf", ros2.TF_MESSAGE, t, ros2.TFMessage(tuple(tfs)))
            w.finish()
        os.replace(tmp, out_path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return {"counts": counts, "complete": not runlog.truncated, "robots": robots}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="formation export",
        description="A run's log for other tools: --ros2 writes a ROS 2 bag (MCAP, ros2msg/CDR)\n"
        "with each robot's odometry, cmd_vel and /tf.",
        epilog="examples:\n"
        "  formation export --ros2 runs/paper-triangle-1/run.mcap bag.mcap\n"
        "  formation export --ros2 --force run.mcap bag.mcap   # overwrite bag.mcap\n"
        "  ros2 bag info bag.mcap                               # rosbag2 reads it (MCAP storage)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--ros2", action="store_true", help="write a ROS 2 bag (MCAP storage)")
    ap.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    ap.add_argument("run", metavar="RUN.mcap", help="the run's log (formation run's run.mcap)")
    ap.add_argument("out", metavar="OUT.mcap", help="the ROS 2 bag to write")
    args = ap.parse_args(argv)

    def fail(msg: str) -> int:
        print(f"formation export: error: {msg}", file=sys.stderr)
        return 2

    if not args.ros2:
        return fail("--ros2: required (the one export format so far)")
    if not os.path.isfile(args.run):
        return fail(f"RUN.mcap: no such file: {args.run}")
    if os.path.exists(args.out) and os.path.samefile(args.run, args.out):
        return fail("OUT.mcap: is RUN.mcap itself")
    if os.path.exists(args.out) and not args.force:
        return fail(f"OUT.mcap: {args.out} exists (--force to overwrite it)")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        return fail(f"OUT.mcap: no such directory: {out_dir}")
    try:
        result = export(args.run, args.out)
    except ExportError as e:
        return fail(str(e))
    for topic, n in sorted(result["counts"].items()):
        print(f"{topic:<24} {n:>7}")
    print(f"ros2 bag: {args.out}")
    if not result["complete"]:
        print(
            f"formation export: {args.run} is truncated: exported what it holds",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
