"""The recorder's intake: every wire message checked before it is logged.

A message is logged only if its key's owner may send it (protocol.wire), it decodes and
validates, its sender is the key's robot, and its tick or time is near the run's; anything else
is counted by reason (``/wire/rejected``, ``/wire/invalid``, a few records per simulated second
and the totals once at the end). ``Intake`` is the checking half of
world.recorder_derive.Derive, which holds the state it reads (the run's newest tick and time,
the budgets) and writes the derived channels of what was taken.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import Counter

from formation.agents.core import Slot
from formation.protocol import bundle, keys, messages, wire

log = logging.getLogger("formation.recorder")

WINDOW = 100  # [ticks] how far ahead of the newest tick an event may be stamped
AHEAD = 2  # [ticks] how far ahead of the newest tick a robot's tick-stamped frame may be: a robot
# answers a tick it took (one more: a race between the world's link and the robot's); a frame
# further ahead is rejected, never taken as the robot's newest (issue 30: 29 statuses lost)
FORGED = "forged"  # an event that the scenario's fault schedule or the world's ticks contradict
FORGED_CHANNEL = "/wire/forged"  # such events as they came, apart from the real ones
COUNTER = "counter"  # a status whose counters cannot be: over their bound, or lower than the
# robot's previous status without a restart of its process between the two (one scheduled, or
# one seen: its new process's hello request, or the world's "unresponsive" event for it)
COUNTER_PER_TICK = 1 << 16  # a status counter grows by at most this per tick (a bound)
STATUS_COUNTERS = ("sent", "received", "dropped", "invalid", "rejected", "safety_acts")
ENDS_HELD = 64  # the world's end events held until the log closes, at most
REJECTED = "/wire/rejected"  # the record of rejected messages (protocol.wire)
FAULT_REPORTS = "/faults/reports"  # the faults robots say were injected on their links
REJECTS_PER_S = 20  # records of rejections per simulated second, at most
REJECTS_MAX = 2000  # records of rejections in one log, at most (~0.4 MB)
KEY_SHOWN = 128  # characters of a rejected key kept in its record
HELLOS_LOGGED = 8  # hello requests (and answers) logged per process
# messages per key and simulated second, at most, over the control rate (a robot sends one
# output per tick; the world a tick, a truth and a few events)
BUDGET_PER_TICK = 8
BUDGET_SLACK = 64


def _first_tick(at: float, T: float) -> int:
    """The first tick k >= 0 with ``at <= k T + 1e-9`` (when world.server acts on ``at``)."""
    k = max(0, math.ceil((at - 1e-9) / T))
    while k > 0 and (k - 1) * T + 1e-9 >= at:
        k -= 1
    while k * T + 1e-9 < at:
        k += 1
    return k


def process_schedule(scenario) -> Counter:
    """(kind, robot, tick) of every process fault event the world announces: a kill or a
    freeze at the first tick at or after ``at``, its restart or resume at ``until``
    (world.server's schedule, from the scenario's [[faults.processes]])."""
    T = scenario.control_period
    out: Counter = Counter()
    for f in scenario.faults.processes:
        out[("kill" if f.kind == "kill" else "freeze", f.robot, _first_tick(f.at, T))] += 1
        if f.until is not None:
            again = "restart" if f.kind == "kill" else "resume"
            out[(again, f.robot, _first_tick(f.until, T))] += 1
    return out


class Intake:
    """The checks of the wire messages (a base of Derive: see the module's docstring)."""

    # frames of a robot's output, by kind: the channel each is logged on (as if it had come on
    # a key of its own); what a robot may send at all is protocol.wire's
    FRAME_TOPIC = {
        "cmd": "/wire/robot/{rid}/cmd",
        "peer": "/wire/robot/{rid}/state",
        "leader": "/wire/leader/state",
        "group": "/wire/leader/group",  # GroupStateMsg: the formation's e(F), the slow-down
        "passage": "/wire/leader/passage",  # PassageMsg: the sensed width, the outer offset
        "status": "/wire/robot/{rid}/status",
        "spec": "/wire/formation/spec",
        "fault": "/wire/robot/{rid}/fault",
    }
    # what each key of the world carries (protocol.wire: the key's owner's kinds)
    WORLD_KEYS = {
        key: next(cls for cls in messages.MESSAGE_TYPES if cls.KIND == kind)
        for key, kind in wire.WORLD_KINDS.items()
    }

    def _key(self, key: str) -> tuple:
        """(kind, channel, robot or process id) of a key; kind None for a key not of the run
        or of a robot not in the scenario. Cached for the run's keys only (hostile keys would
        grow the cache)."""
        known = self._keys.get(key)
        if known is not None:
            return known
        try:
            run, kind, rid = keys.parse(key)
        except ValueError:
            return (None, None, None)
        if run != self.run_id and self.run_id is not None:
            return (None, None, None)
        if kind == keys.OUTPUT and rid not in self.robots:
            return (None, None, None)
        if kind == keys.SCAN and rid not in self.scanners:
            return (None, None, None)
        if kind == keys.HELLO and rid not in self.robots and rid != "recorder":
            return (None, None, None)
        if kind == keys.ALIVE:
            return (None, None, None)
        known = self._keys[key] = (kind, "/wire/" + key.split("/", 2)[-1], rid)
        return known

    def on(self, key: str, raw: bytes) -> None:
        """Record one wire message (a robot's output: each of its frames) if its key's owner
        may send it (protocol.wire); reject it otherwise. Every message is decoded and
        validated before it is logged: nothing that is not a valid message lands on a
        channel of its own."""
        before = self.rejected.total + self.invalid
        self.unlogged = False
        self._on(key, raw)
        if self.rejected.total + self.invalid == before and not self.unlogged:
            self.accepted += 1

    def _on(self, key: str, raw: bytes) -> None:
        kind, topic, rid = self._key(key)
        if kind == keys.PROGRESS:  # the launcher's, derived from this log: not recorded
            return
        if kind is None:
            self.reject(key, wire.KEY, raw)
            return
        if kind == keys.HELLO:  # small, and logged only HELLOS_LOGGED times: no budget
            self.on_hello(key, topic, rid, raw)
            return
        # No budget before the checks (issue 31: 75 garbage puts on the clock key used up its
        # budget, and every real tick after them was rejected as RATE): what fails them costs a
        # count, what passes them is bounded by its sequence (one tick, truth, scan, status ...
        # per tick; the scheduled faults) or is charged to its key's budget (self.charged).
        if kind != keys.OUTPUT:
            self.on_world(key, kind, topic, raw, rid)
            return
        try:
            frames = bundle.unpack(raw)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        allowed = wire.frames_of(rid, self.sc.leader)
        for frame in frames:
            self.on_frame(key, rid, allowed, frame)

    def on_hello(self, key: str, topic: str, rid: str, raw: bytes) -> None:
        if len(raw) > wire.HELLO_MAX:
            self.reject(key, wire.SIZE, raw)
            return
        try:
            h = messages.Hello.decode(raw)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        if h.src != rid:
            self.reject(key, wire.SENDER, raw)
            return
        if not h.reply and self.k >= 0:
            # a request after tick 0 comes from a process starting mid-run: the robot's new
            # incarnation (a restart nobody scheduled: a container started again), whose
            # counters start from 0 (counters_ok)
            self.restarts.setdefault(rid, []).append(self.k)
        # the handshake repeats every 50 ms while a process starts: the first few are enough
        n = self.hellos.get((rid, h.reply), 0)
        self.hellos[(rid, h.reply)] = n + 1
        if n < HELLOS_LOGGED:
            self.w.write(topic, self.t, messages.json_form(raw, h))
        else:
            self.unlogged = True

    def on_world(self, key: str, kind: str, topic: str, raw: bytes, rid: str | None) -> None:
        try:
            msg = self.WORLD_KEYS[kind].decode(raw)
        except KeyError:
            self.reject(key, wire.KEY, raw)
            return
        except messages.KindMismatchError:
            self.reject(key, wire.KIND, raw)
            return
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        if kind in (keys.CLOCK, keys.WORLD_TRUTH):
            robots = msg.poses if kind == keys.CLOCK else msg.robots
            if not robots.keys() <= self.robots:
                self.reject(key, wire.KEY, raw)
                return
        if kind == keys.SCAN:
            self.on_scan(key, topic, raw, rid, msg)
        elif kind == keys.CLOCK:
            why = self.ticks.verdict(msg.k, msg.t, time.monotonic())
            if why is not None:
                self.reject(key, why, raw)
                return
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.on_tick(msg)
        elif kind == keys.WORLD_TRUTH:
            if msg.k != self.k or msg.k <= self.truth_k:
                self.reject(key, wire.TICK, raw)
                return
            self.truth_k = msg.k
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.has_truth = True
            self.on_truth(msg.k, msg.t, msg.robots)
        elif kind == keys.FAULT_EVENT:
            # the world's announcements of process faults; a robot's faults come in its output
            if msg.dst != "world" or msg.kind not in wire.PROCESS_FAULTS:
                self.reject(key, wire.SENDER, raw)
                return
            if not self.time_ok(msg.t):
                self.reject(key, wire.TIME, raw)
                return
            if not self.scheduled(msg):  # not a process fault of the scenario's schedule
                self.forged(key, raw, msg)
                return
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.write_fault(msg)
        else:  # WORLD_EVENT: stamped with the world's time, which no later tick goes back from
            if not self.time_ok(msg.t) or msg.t < self.t - self.sc.control_period - 1e-9:
                self.reject(key, wire.TIME, raw)
                return
            if msg.kind == "end":
                self.on_end(key, raw, msg)
                return
            if not self.charged(key, raw):
                return
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.on_world_event(msg)

    def charged(self, key: str, raw: bytes) -> bool:
        """Charge a valid message that no sequence bounds (a world event, a spec, a robot's
        fault report) to its key's budget; False (rejected as RATE) once it is spent."""
        if self.budget.take(key, self.t):
            return True
        self.reject(key, wire.RATE, raw)
        return False

    def scheduled(self, msg: messages.FaultEvent) -> bool:
        """Whether a process fault event is one of the scenario's schedule (world.server: at the
        first tick at or after its time), not taken before; takes it."""
        T = self.sc.control_period
        k = int(round(msg.t / T))
        entry = (msg.kind, msg.src, k)
        if not wire.tick_time_ok(k, msg.t, T) or self.schedule.get(entry, 0) <= 0:
            return False
        self.schedule[entry] -= 1
        return True

    def on_end(self, key: str, raw: bytes, msg: messages.WorldEvent) -> None:
        """The world's end event, of its last tick (``k`` in its detail: the newest tick, or the
        next one when the world stopped before sending it): held until the log closes
        (Derive.close), because only a tick that follows it shows that it was not the world's
        (end_superseded); one of another tick is forged at once."""
        try:
            k = json.loads(msg.detail).get("k") if msg.detail else None
        except (ValueError, AttributeError):
            k = None
        T = self.sc.control_period
        if (
            not isinstance(k, int)
            or not self.k <= k <= self.k + 1  # the last tick sent, or the one it stopped at
            or not wire.tick_time_ok(k, msg.t, T)
            or len(self.ends) >= ENDS_HELD
        ):
            self.forged(key, raw, msg)
            return
        self.ends.append((key, raw, msg, k))
        self.world_ended = True  # information, as before: the world's token decides the stop

    def end_superseded(self, k: int) -> None:
        """Tick ``k`` was taken: every end event held of an earlier tick was not the world's."""
        if self.ends and min(e[3] for e in self.ends) < k:
            for e in [e for e in self.ends if e[3] < k]:
                self.forged(e[0], e[1], e[2])
            self.ends = [e for e in self.ends if e[3] >= k]

    def forged(self, key: str, raw: bytes, msg: messages.Message) -> None:
        """Count an event that the schedule or the world's ticks contradict as rejected (FORGED)
        and log it as it came on FORGED_CHANNEL, never as a real one (capped as rejections)."""
        self.reject(key, FORGED, raw)
        if self.forged_records >= REJECTS_MAX or not self.reject_budget.take(FORGED, self.t):
            return
        self.forged_records += 1
        self.w.write(
            FORGED_CHANNEL,
            self.t,
            {
                "t": self.t,
                "key": key[:KEY_SHOWN],
                "event": msg.kind,  # the event's kind ("kill", "end", ...)
                "message": json.loads(messages.json_form(raw, msg)),  # as it came
            },
        )

    def counters_ok(self, rid: str, msg: messages.AgentStatus) -> bool:
        """A status's counters are the robot's report: each at most COUNTER_PER_TICK per tick
        of the run, and none lower than in the robot's previous status unless its process may
        have restarted between the two: a restart scheduled, a hello request of a new process
        (on_hello), or the world's "unresponsive" event for it (a new incarnation counts from
        0)."""
        now = tuple(getattr(msg, name) for name in STATUS_COUNTERS)
        if max(now) > (msg.k + 1) * COUNTER_PER_TICK:
            return False
        prev = self.counters.get(rid)
        if prev is not None:
            k0, before = prev
            restarted = any(k0 < kr <= msg.k for kr in self.restarts.get(rid, ()))
            if not restarted and any(a < b for a, b in zip(now, before, strict=True)):
                return False
        self.counters[rid] = (msg.k, now)
        return True

    def on_scan(self, key: str, topic: str, raw: bytes, rid: str, msg: messages.Scan) -> None:
        """A robot's scan from the world: its scanner's (protocol.wire.scan_verdict), one per
        tick, of the tick after the newest (the world puts it just before its tick, on the same
        link); logged as it came and as a foxglove.LaserScan on ``/agents/<id>/scan``."""
        why = wire.scan_verdict(msg, rid, self.scanners.get(rid))
        if why is None:
            if msg.k <= self.scan_k.get(rid, -1):
                why = wire.REPEAT
            elif (
                msg.k != self.k + 1
                or msg.k > self.ticks.K
                or not wire.tick_time_ok(msg.k, msg.t, self.sc.control_period)
            ):
                why = wire.TICK
        if why is not None:
            self.reject(key, why, raw)
            return
        self.scan_k[rid] = msg.k
        self.w.write(topic, msg.t, messages.json_form(raw, msg))
        self.w.write(f"/agents/{rid}/scan", msg.t, self.laser_scan(msg.t, msg))

    def time_ok(self, t: float) -> bool:
        """A simulated time near the run's: at most WINDOW ticks ahead of the newest tick."""
        return t <= self.t + WINDOW * self.sc.control_period

    def on_frame(self, key: str, rid: str, allowed: frozenset, frame: bytes) -> None:
        fk = bundle.kind_of(frame)
        if fk is not None and fk not in allowed:
            self.reject(key, wire.KIND, frame)
            return
        try:
            msg = messages.decode(frame)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, frame)
            return
        fk = msg.KIND
        if fk not in allowed:  # the kind hint lied (not possible for a valid frame; cheap)
            self.reject(key, wire.KIND, frame)
            return
        if fk == "spec":
            sender = msg.leader
        elif fk == "fault":
            sender = msg.dst  # a robot logs the faults of the links into it
        else:
            sender = msg.src
        if sender != rid:
            self.reject(key, wire.SENDER, frame)
            return
        topic = self._topics.get((rid, fk))
        if topic is None:  # rid is a robot of the scenario, fk a frame kind: bounded
            topic = self._topics[(rid, fk)] = self.FRAME_TOPIC[fk].format(rid=rid)
        if fk in ("spec", "fault"):
            if not self.time_ok(msg.t):
                self.reject(key, wire.TIME, frame)
                return
            if fk == "spec" and msg.t < self.spec_t:
                self.reject(key, wire.REPEAT, frame)
                return
            if not self.charged(key, frame):
                return
            if fk == "spec":
                self.spec_t = msg.t
            self.w.write(topic, msg.t, messages.json_form(frame, msg))
            if fk == "fault":
                self.write_fault(msg, FAULT_REPORTS)
            else:
                k = int(round(msg.t / self.sc.control_period))  # the tick of its time
                self.faultlog.take(rid, fk, k, msg.t, frame)
                slots = {f: Slot(float(d), float(l)) for f, (d, l) in msg.followers.items()}
                self._derived(self._spec, msg.t, msg.leader, slots)
            return
        # tick-stamped: one per tick and kind, newer than the last, near the run's newest tick
        k = msg.k
        newest = self.newest.get((rid, fk), -1)
        if k <= newest:
            self.reject(key, wire.REPEAT, frame)
            return
        if k > self.k + AHEAD or not wire.tick_time_ok(k, msg.t, self.sc.control_period):
            self.reject(key, wire.TICK, frame)
            return
        if fk == "status" and not self.counters_ok(rid, msg):
            self.reject(key, COUNTER, frame)
            return
        self.newest[(rid, fk)] = k
        logged = messages.json_form(frame, msg)
        self.w.write(topic, msg.t, logged)
        self.faultlog.take(rid, fk, k, msg.t, frame)
        if fk == "status":
            self.w.write(f"/agents/{rid}/status", msg.t, logged)
            if msg.mode != "LEAD":  # a law's own word is "LAW" in the progress line
                self.modes[rid] = msg.mode if msg.mode in messages.MODES else "LAW"
        elif fk == "passage":  # the leader's sensed width (agents.passage), for review
            self.w.write(f"/agents/{rid}/passage", msg.t, logged)
        elif fk == "leader":  # the leader's own key (checked above): its input, e(F)'s frame
            self.on_leader(msg)

    def reject(self, key: str, reason: str, raw: bytes) -> None:
        """Count a rejected message; log a short record of it on REJECTED, at most
        REJECTS_PER_S per simulated second and REJECTS_MAX in all."""
        self.rejected.add(reason)
        if self.reject_records >= REJECTS_MAX or not self.reject_budget.take("", self.t):
            return
        self.reject_records += 1
        self.w.write(REJECTED, self.t, self._reject_record(key, reason, raw))

    def _reject_record(self, key: str, reason: str, raw: bytes) -> dict:
        return {
            "t": self.t,
            "key": key[:KEY_SHOWN],
            "reason": reason,
            "kind": (bundle.kind_of(raw) or "")[:32] if isinstance(raw, bytes) else "",
            "size": len(raw),
            "rejected": self.rejected.as_dict(),
        }

    def write_invalid(self, key: str, error: Exception, raw: bytes) -> None:
        """Count a message that does not decode; log a short record of it (as for rejections,
        at most REJECTS_PER_S per simulated second and REJECTS_MAX in all)."""
        self.invalid += 1
        if self.invalid > REJECTS_MAX or not self.reject_budget.take("invalid", self.t):
            return
        self.w.write(
            "/wire/invalid",
            self.t,
            {"key": key[:KEY_SHOWN], "error": str(error)[:200], "size": len(raw)},
        )
