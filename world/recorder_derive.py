"""The recorder's derived channels, from the wire messages its intake took
(world.recorder_intake): ``/world/poses`` and ``/formation/spec`` (the public contract),
``/formation/frame`` and ``/formation/error`` (D, L, e(F) from the ground truth, eq 3),
``/agents/<id>/status``, ``/world/contacts``, ``/world/events``, ``/faults/events`` (the
injected faults: the world's process faults and the replayed link faults, world.faultlog),
``/scene`` (foxglove.SceneUpdate), ``/log`` (foxglove.Log) and, for a robot with a range
scanner, its frame on ``/tf`` (foxglove.FrameTransforms).
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque

from formation.agents.core import Pose, Slot, Twist
from formation.agents.geometry import curvature_of
from formation.protocol import messages, wire
from formation.world.recorder_intake import (
    BUDGET_PER_TICK,
    BUDGET_SLACK,
    REJECTED,
    REJECTS_PER_S,
    Intake,
    process_schedule,
)

log = logging.getLogger("formation.recorder")

SCENE_PERIOD = 1.0  # [s sim] between two /scene updates of the robots
PATH_PERIOD = 5.0  # [s sim] between two updates of the paths (the costly part of a scene)
TRAIL_STEP = 0.5  # [s sim] between two points of a robot's path
TRAIL = 200  # points kept per robot path in /scene (100 s at TRAIL_STEP)
INPUT_WAIT = 2  # [ticks] e(F) of tick k waits this long for the leader's state of tick k
INPUT_KEEP = 16  # [ticks] the leader's states kept for a tick whose own state never came
# The derived channels' work (/world/poses, /formation/frame, /formation/error, /scene, a spec
# change) in batches: queued while a batch of wire messages is checked and logged, then done at
# the batch's end (Derive.settle), in the order it came, so the log holds the same messages.
# Measured side by side (bench/bench_lockstep.py --recorder tick batch): see the README.
DERIVE_BATCHED = False


class Derive(Intake):
    """Derived channels from the wire messages, written through a LogWriter."""

    def __init__(
        self,
        writer,
        scenario,
        run_id: str | None = None,
        external: tuple[str, ...] = (),
        batched: bool = DERIVE_BATCHED,
    ) -> None:
        from formation.agents.geometry import formation_error
        from formation.world.faultlog import FaultLog
        from formation.world.mcaplog import TF_CHANNEL, frame_transforms, laser_scan

        self.tf_channel, self.frame_transforms, self.laser_scan = (
            TF_CHANNEL,
            frame_transforms,
            laser_scan,
        )
        self.batched = batched  # the derived work queued until settle() (DERIVE_BATCHED)
        self._queue: list[tuple] = []
        self.w = writer
        self.sc = scenario
        self.formation_error = formation_error
        self.slots: dict[str, Slot] = dict(scenario.formation.followers)
        self.next_scene = 0.0
        self.next_path = 0.0
        self.next_trail = 0.0
        self.paths: dict[str, deque] = {r.id: deque(maxlen=TRAIL) for r in scenario.robots}
        self.t = 0.0  # [s] the run's newest simulated time seen
        self.k = -1  # the newest tick seen
        self.has_truth = False
        self.e_F: float | None = None  # [m] the newest e(F), for the progress summary
        self.modes: dict[str, str] = {}  # each follower's newest mode
        # e(F) of tick k waits for the input the leader applies from tick k (its state of k)
        self.pending: dict[int, tuple] = {}  # k -> (t, records, slots)
        self.inputs: dict[int, messages.LeaderStateMsg] = {}  # k -> the leader's state
        self._keys: dict[str, tuple] = {}  # key -> (kind, channel, robot or process id)
        self.run_id = run_id  # None: any run's keys (a log of one run's messages)
        T = scenario.control_period
        self.robots = frozenset(r.id for r in scenario.robots)
        self.scanners = {r.id: r.scanner for r in scenario.robots if r.scanner is not None}
        self.scan_k: dict[str, int] = {}  # robot -> newest tick of its scan logged
        self.ticks = wire.Ticks(T=T, K=wire.last_tick(scenario.duration, T), first=0)
        self.truth_k = -1
        self.spec_t = -1.0
        # every shape in force and from when [s]: e(F) of tick k takes the one in force at its
        # time, whichever of tick k's poses and the leader's spec of tick k came first
        self.shapes: list[tuple[float, dict[str, Slot]]] = [(0.0, dict(self.slots))]
        self.newest: dict[tuple[str, str], int] = {}  # (robot, frame kind) -> newest k logged
        self.hellos: dict[tuple[str, bool], int] = {}
        self._topics: dict[tuple[str, str], str] = {}  # (robot, frame kind) -> channel
        self.budget = wire.Budget(BUDGET_PER_TICK / T + BUDGET_SLACK)
        self.rejected = wire.Rejections()
        self.reject_budget = wire.Budget(REJECTS_PER_S)
        self.reject_records = 0
        self.invalid = 0  # messages that did not decode
        self.accepted = 0  # messages taken whole (a flood of rejected ones keeps no log open)
        self.unlogged = False  # the message in hand was valid but not logged (a repeat hello)
        self.world_ended = False  # the world's end event came (on the world's key)
        # the process faults the world announces (the scenario's schedule, each taken once),
        # the ticks at which each robot's process restarts (its counters start again from 0)
        self.schedule = process_schedule(scenario)
        self.restarts: dict[str, list[int]] = {}
        for (kind, rid, k), n in self.schedule.items():
            if kind == "restart":
                self.restarts.setdefault(rid, []).extend([k] * n)
        self.ends: list[tuple] = []  # end events held until the close: (key, raw, msg, k)
        self.forged_records = 0
        self.counters: dict[str, tuple[int, tuple[int, ...]]] = {}  # robot -> (k, counters)
        # the injected link faults: the receivers' fault models replayed on what they take
        # (world.faultlog), never what a robot reports (those go on FAULT_REPORTS)
        self.faultlog = FaultLog(scenario, external)
        self.write_spec(0.0, scenario.leader, self.slots)

    def write_spec(self, t: float, leader: str, slots: dict[str, Slot]) -> None:
        self.w.write(
            "/formation/spec",
            t,
            {
                "t": t,
                "leader": leader,
                "followers": {f: {"d_q": s.d_q, "l_q": s.l_q} for f, s in slots.items()},
            },
        )

    def close(self) -> None:
        """The world's end event (the one held of the last tick; any other held was forged),
        the replayed faults not yet written, and the rejections' totals, once at the end
        (beyond the records' caps)."""
        # the world's: of the last tick (of the next one when the world stopped before it)
        real = next((e for e in self.ends if e[3] == self.k), None)
        real = real or next((e for e in self.ends if e[3] == self.k + 1), None)
        for e in self.ends:
            if e is real:
                self.w.write(self._key(e[0])[1], e[2].t, messages.json_form(e[1], e[2]))
                self.on_world_event(e[2])
            else:
                self.forged(e[0], e[1], e[2])
        self.ends = []
        for ev in self.faultlog.finish():
            self.write_fault(ev)
        if self.rejected.total:
            self.w.write(
                REJECTED,
                self.t,
                {
                    "t": self.t,
                    "key": "",
                    "reason": "total",
                    "kind": "",
                    "size": 0,
                    "rejected": self.rejected.as_dict(),
                },
            )

    def write_fault(self, msg, channel: str = "/faults/events") -> None:
        """A fault event: an injected one on /faults/events (the world's process faults, the
        replayed link faults), or a robot's report of one on FAULT_REPORTS."""
        self.w.write(
            channel,
            msg.t,
            {"t": msg.t, "kind": msg.kind, "src": msg.src, "dst": msg.dst, "detail": msg.detail},
        )

    def on_tick(self, msg) -> None:
        now = time.monotonic()
        if self.k >= 0 and msg.k > self.k + 1:
            log.warning(
                "recorder: ticks %d-%d (t=%.1f-%.1f s) never came: the link to the run "
                "was closed (this process frozen or cut off longer than the zenoh lease?)",
                self.k + 1,
                msg.k - 1,
                self.t + self.sc.control_period,
                msg.t - self.sc.control_period,
            )
        self.ticks.take(msg.k, now)
        self.end_superseded(msg.k)
        self.k = msg.k
        self.t = msg.t
        for ev in self.faultlog.tick(msg.k):
            self.write_fault(ev)
        if not self.has_truth:  # without sensor noise the world sends no separate truth
            self.on_truth(msg.k, msg.t, msg.poses)

    def _derived(self, work, *args) -> None:
        """Do derived work now, or (batched) at the end of the batch, in the order it came."""
        if self.batched:
            self._queue.append((work, args))
        else:
            work(*args)

    def settle(self) -> None:
        """Do the derived work queued during a batch (batched; nothing otherwise)."""
        queue, self._queue = self._queue, []
        for work, args in queue:
            work(*args)

    def _spec(self, t: float, leader: str, slots: dict[str, Slot]) -> None:
        if slots != self.slots:
            self.slots = slots
            self.shapes.append((t, slots))
            self.write_spec(t, leader, slots)

    def on_truth(self, k: int, t: float, records) -> None:
        self.t = t  # the run's time, for every check of the messages that follow: now
        self._derived(self._truth, k, t, records)

    def _truth(self, k: int, t: float, records) -> None:
        robots = {
            r: {"x": p.x, "y": p.y, "yaw": p.yaw, "v": p.v, "omega": p.omega}
            for r, p in records.items()
        }
        self.w.write("/world/poses", t, {"t": t, "robots": robots})
        if self.scanners:  # the frames the scans are drawn in
            frames = {r: records[r] for r in self.scanners if r in records}
            self.w.write(self.tf_channel, t, self.frame_transforms(t, frames))
        poses = {r: Pose(p.x, p.y, p.yaw) for r, p in records.items()}
        slots = {f: s for f, s in self.slots.items() if f in poses}
        if self.sc.leader in records and slots:
            self.pending[k] = (t, records, slots)
            if k in self.inputs:
                self.write_error(k)
        # a tick whose leader state never came (leader dead, or its state lost on the way)
        for old in [j for j in self.pending if j <= k - INPUT_WAIT]:
            self.write_error(old)
        for old in [j for j in self.inputs if j <= k - INPUT_KEEP]:
            del self.inputs[old]
        if t + 1e-9 >= self.next_trail:
            self.next_trail = t + TRAIL_STEP
            for r, p in poses.items():
                self.paths.setdefault(r, deque(maxlen=TRAIL)).append((p.x, p.y))
        if t + 1e-9 >= self.next_scene:
            self.next_scene = t + SCENE_PERIOD
            # paths and the static scene persist in a viewer until replaced: sent less often
            if t + 1e-9 >= self.next_path:
                self.next_path = t + PATH_PERIOD
                paths = {r: list(pts) for r, pts in self.paths.items()}
                self.w.scene(t, poses, paths, self.sc.obstacles, self.sc.arena, self.sc.leader)
            else:
                self.w.scene(t, poses, leader=self.sc.leader)

    def on_leader(self, msg: messages.LeaderStateMsg) -> None:
        """The leader's state of tick k: its pose and the input u_p (v, omega, curvature) it
        applies from t, the frame of the formation error of tick k (Sec. 2, eq 1)."""
        self._derived(self._leader, msg)

    def _leader(self, msg: messages.LeaderStateMsg) -> None:
        self.inputs[msg.k] = msg
        if msg.k in self.pending:
            self.write_error(msg.k)

    def flush(self) -> None:
        """The derived work still queued; the formation error of every tick still waiting for
        the leader's state."""
        self.settle()
        for k in sorted(self.pending):
            self.write_error(k)

    def write_error(self, k: int) -> None:
        """``/formation/frame`` and ``/formation/error`` of tick k: e(F) (eq 3, Q(L) of the
        current frame) in the frame of the leader's input, with e_F_fixed (the straight
        segment's Q(L)) and e_F_measured (the frame of the leader's measured v, omega)."""
        t, records, slots = self.pending.pop(k)
        in_force = next(sl for t0, sl in reversed(self.shapes) if t0 <= t + 1e-9)
        slots = {f: s for f, s in in_force.items() if f in records}
        msg = self.inputs.get(k)
        before = [j for j in self.inputs if j < k]
        lead = records[self.sc.leader]
        if msg is not None:
            source, v, omega, k_p = "command", msg.v, msg.omega, msg.curvature
        elif before:
            last = self.inputs[max(before)]  # the newest input the leader announced before k
            source, v, omega, k_p = "held", last.v, last.omega, last.curvature
        else:
            source, v, omega = "measured", lead.v, lead.omega
            k_p = curvature_of(Twist(v, omega))
        k_meas = curvature_of(Twist(lead.v, lead.omega))
        poses = {r: Pose(p.x, p.y, p.yaw) for r, p in records.items()}
        leader = self.sc.leader
        fe = self.formation_error(poses, leader, Twist(v, omega), slots, matrices=False, k=k_p)
        fm = self.formation_error(poses, leader, Twist(lead.v, lead.omega), slots, matrices=False)
        self.e_F = float(fe.e_F)
        self.w.write(
            "/formation/frame",
            t,
            {
                "t": t,
                "leader": leader,
                "source": source,
                "v": float(v),
                "omega": float(omega),
                "k": float(k_p),
                "k_measured": float(k_meas),
            },
        )
        self.w.write(
            "/formation/error",
            t,
            {
                "t": t,
                "e_F": float(fe.e_F),
                "e_D": float(fe.e_D),
                "e_L": float(fe.e_L),
                "e_F_fixed": float(fe.e_F_fixed),
                "e_F_measured": float(fm.e_F),
                "k": float(k_p),
                "frame": source,
                "followers": {
                    f: {
                        "d": float(e.d),
                        "l": float(e.l),
                        "e_d": float(e.e_d),
                        "e_l": float(e.e_l),
                    }
                    for f, e in fe.followers.items()
                },
            },
        )

    def progress(self) -> messages.Progress:
        """The running summary: newest simulated time, e(F) and each follower's mode."""
        return messages.Progress(t=self.t, e_F=self.e_F, modes=dict(self.modes))

    def on_world_event(self, msg) -> None:
        t = msg.t
        try:
            detail = json.loads(msg.detail) if msg.detail else {}
        except ValueError:
            detail = {"text": msg.detail}
        if msg.kind == "contact":
            self.w.write(
                "/world/contacts",
                t,
                {
                    "t": t,
                    "a": detail.get("a"),
                    "b": detail.get("b"),
                    "impulse": detail.get("impulse", 0.0),
                    "kind": detail.get("contact", "robot-robot"),
                },
            )
            return
        if msg.kind == "unresponsive":
            # a robot the world found silent may come back as a new process (a crash and a
            # restart nobody scheduled: a container restarted, a robot rebooted): its counters
            # may start again from 0 after this tick (recorder_intake.counters_ok)
            rid, k = detail.get("robot"), detail.get("k")
            if rid in self.robots and isinstance(k, int) and not isinstance(k, bool):
                self.restarts.setdefault(rid, []).append(k)
        self.w.write("/world/events", t, {"t": t, "kind": msg.kind, "detail": detail})
        level = "WARNING" if msg.kind in ("unresponsive", "abort", "recorder_back") else "INFO"
        self.w.log(t, level, f"{msg.kind}: {json.dumps(detail)}", "world")
        if msg.kind in ("end", "abort"):
            # information, not a command: the recorder stops once the world's token is gone too
            self.world_ended = True
