"""Fault models applied on the receiving side, per directed link, in simulated time.

Configuration dataclasses come first (the scenario's ``[faults]`` section is parsed into
:class:`FaultsConfig` generically, field by field), the models after them.
"""

from __future__ import annotations

import hashlib
import heapq
import math
import random
import re
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from typing import Literal

from formation.protocol.messages import ID_PATTERN, FaultEvent

JitterDist = Literal["uniform", "normal", "exponential"]
JITTER_DISTS = ("uniform", "normal", "exponential")
# Message kinds a LinkFault can select (the wire kinds of protocol.messages).
FAULT_KINDS = (
    "leader", "group", "peer", "cmd", "status", "spec", "tick", "truth", "fault", "event",
)  # fmt: skip
PROCESS_FAULTS = ("kill", "freeze")

_ID = re.compile(ID_PATTERN)
_END = re.compile(r"[A-Za-z0-9_*-]+")


def _probability(value: float, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")


def _duration(value: float, name: str) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not (0.0 <= value < math.inf)
    ):
        raise ValueError(f"{name} must be a finite time >= 0 [s], got {value!r}")


def _tuple(obj: object, name: str) -> None:
    """Lists from a parser become tuples (the dataclasses stay hashable and immutable)."""
    value = getattr(obj, name)
    if isinstance(value, list):
        object.__setattr__(obj, name, tuple(value))
    elif isinstance(value, str):
        raise ValueError(f"{name} must be a list of strings, got the string {value!r}")


def check_link_pattern(pattern: str) -> str:
    """Validate a link pattern ``"src->dst"`` (``*`` wildcards), or ``"*"``; ValueError if not."""
    if pattern == "*":
        return pattern
    parts = pattern.split("->") if isinstance(pattern, str) else []
    if len(parts) != 2 or not all(_END.fullmatch(p) for p in parts):
        raise ValueError(
            f"link pattern {pattern!r} is invalid: expected 'src->dst' with robot ids or *"
        )
    return pattern


@dataclass(frozen=True, slots=True)
class GilbertElliott:
    """Two-state burst loss: good/bad states, each with its loss rate, per-message transitions."""

    p_gb: float = 0.0  # probability of good -> bad at each message
    p_bg: float = 1.0  # probability of bad -> good at each message
    loss_good: float = 0.0  # loss probability in the good state
    loss_bad: float = 1.0  # loss probability in the bad state

    def __post_init__(self) -> None:
        for name in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            _probability(getattr(self, name), f"burst.{name}")
        if self.p_bg == 0.0 and self.p_gb > 0.0:
            raise ValueError("burst.p_bg must be > 0: the bad state would never end")

    @property
    def mean_burst(self) -> float:
        """Mean number of consecutive messages in the bad state, 1 / p_bg."""
        return math.inf if self.p_bg == 0.0 else 1.0 / self.p_bg

    @property
    def loss_rate(self) -> float:
        """Long-run loss probability (stationary distribution of the two-state chain)."""
        if self.p_gb + self.p_bg == 0.0:
            return self.loss_good
        pi_bad = self.p_gb / (self.p_gb + self.p_bg)
        return (1.0 - pi_bad) * self.loss_good + pi_bad * self.loss_bad


@dataclass(frozen=True, slots=True)
class LinkFault:
    """Faults on every directed link that matches ``links`` and message kind in ``kinds``.

    A link pattern is ``"src->dst"`` with ``*`` as a wildcard on either side ("*" alone is
    every link).
    """

    links: tuple[str, ...] = ("*",)
    kinds: tuple[str, ...] = ("*",)  # "leader", "group", "peer", "cmd", "status", "spec" or "*"
    latency: float = 0.0  # [s] fixed one-way delay
    jitter: float = 0.0  # [s] scale of the random extra delay (>= 0)
    jitter_dist: JitterDist = "uniform"
    loss: float = 0.0  # Bernoulli loss probability
    burst: GilbertElliott | None = None
    reorder: float = 0.0  # probability a message is held back by an extra jitter draw
    duplicate: float = 0.0  # probability a message is delivered twice
    corrupt: float = 0.0  # probability some bytes of the payload are flipped
    reorder_delay: float = 0.1  # [s] a reordered message is held back by U(0, reorder_delay]

    def __post_init__(self) -> None:
        _tuple(self, "links")
        _tuple(self, "kinds")
        if not self.links:
            raise ValueError("links must name at least one pattern ('*' for every link)")
        for p in self.links:
            check_link_pattern(p)
        for k in self.kinds:
            if k != "*" and k not in FAULT_KINDS:
                raise ValueError(f"kind {k!r} is unknown: expected * or one of {FAULT_KINDS}")
        if not self.kinds:
            raise ValueError("kinds must name at least one kind ('*' for every kind)")
        _duration(self.latency, "latency")
        _duration(self.jitter, "jitter")
        _duration(self.reorder_delay, "reorder_delay")
        if self.jitter_dist not in JITTER_DISTS:
            raise ValueError(f"jitter_dist {self.jitter_dist!r} is not one of {JITTER_DISTS}")
        for name in ("loss", "reorder", "duplicate", "corrupt"):
            _probability(getattr(self, name), name)
        if self.burst is not None and not isinstance(self.burst, GilbertElliott):
            raise ValueError("burst must be a GilbertElliott table (p_gb, p_bg, ...) or absent")


@dataclass(frozen=True, slots=True)
class Partition:
    """A time window in which the listed links deliver nothing.

    ``isolate`` cuts every link to and from the named robots; ``links`` adds explicit patterns.
    """

    start: float  # [s] simulated time
    end: float  # [s] simulated time, > start
    isolate: tuple[str, ...] = ()
    links: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _tuple(self, "isolate")
        _tuple(self, "links")
        for name in ("start", "end"):
            _duration(getattr(self, name), f"partition {name}")
        if not self.end > self.start:
            raise ValueError(f"partition end {self.end} must be after its start {self.start}")
        for r in self.isolate:
            if not isinstance(r, str) or not _ID.fullmatch(r):
                raise ValueError(f"partition isolates {r!r}, which is not a robot id")
        for p in self.links:
            check_link_pattern(p)
        if not self.isolate and not self.links:
            raise ValueError("a partition must isolate a robot or name links")

    def cuts(self, src: str, dst: str, t: float) -> bool:
        """True if the link src -> dst delivers nothing at sim time ``t`` [s]."""
        if not self.start <= t < self.end:
            return False
        if src in self.isolate or dst in self.isolate:
            return True
        return any(link_matches(p, src, dst) for p in self.links)


@dataclass(frozen=True, slots=True)
class ProcessFault:
    """A process fault of one robot: killed (SIGKILL) or frozen (SIGSTOP) at ``at``.

    ``until`` restarts (kill) or resumes (freeze) it; None leaves it down.
    """

    robot: str
    kind: Literal["kill", "freeze"]
    at: float  # [s] simulated time
    until: float | None = None  # [s] simulated time

    def __post_init__(self) -> None:
        if not isinstance(self.robot, str) or not _ID.fullmatch(self.robot):
            raise ValueError(f"process fault robot {self.robot!r} is not a robot id")
        if self.kind not in PROCESS_FAULTS:
            raise ValueError(f"process fault kind {self.kind!r} is not one of {PROCESS_FAULTS}")
        _duration(self.at, "process fault at")
        if self.until is not None:
            _duration(self.until, "process fault until")
            if not self.until > self.at:
                raise ValueError(f"process fault until {self.until} must be after at {self.at}")


@dataclass(frozen=True, slots=True)
class FaultsConfig:
    """Every fault of a run. Empty by default: a perfect network."""

    links: tuple[LinkFault, ...] = ()
    partitions: tuple[Partition, ...] = ()
    processes: tuple[ProcessFault, ...] = ()
    compensation: bool = True  # followers predict the leader forward by its state's age
    stale_after: float = 2.0  # [s] leader state older than this: degrade (keep predicting)
    slow_after: float = 4.0  # [s] ... then slow down
    stop_after: float = 8.0  # [s] ... then stop
    command_timeout: float = 1.0  # [s] the world stops a robot whose command is this old

    def __post_init__(self) -> None:
        for name in ("links", "partitions", "processes"):
            _tuple(self, name)
        for name, cls in (
            ("links", LinkFault),
            ("partitions", Partition),
            ("processes", ProcessFault),
        ):
            for item in getattr(self, name):
                if not isinstance(item, cls):
                    raise ValueError(f"{name} must hold {cls.__name__} tables, got {item!r}")
        if not isinstance(self.compensation, bool):
            raise ValueError(f"compensation must be true or false, got {self.compensation!r}")
        for name in ("stale_after", "slow_after", "stop_after", "command_timeout"):
            value = getattr(self, name)
            _duration(value, name)
            if value == 0.0:
                raise ValueError(f"{name} must be > 0 [s]")
        if not self.stale_after <= self.slow_after <= self.stop_after:
            raise ValueError(
                "expected stale_after <= slow_after <= stop_after, got "
                f"{self.stale_after}, {self.slow_after}, {self.stop_after}"
            )


# --------------------------------------------------------------------------- models


def link_matches(pattern: str, src: str, dst: str) -> bool:
    """True if the link ``src -> dst`` matches ``pattern`` (``"a->b"``, ``*`` wildcards)."""
    if pattern == "*":
        return True
    a, b = pattern.split("->")
    return fnmatchcase(src, a) and fnmatchcase(dst, b)


def stream_seed(seed: int, src: str, dst: str, kind: str) -> int:
    """A stable 128-bit seed of one link's random stream (BLAKE2b, identical in every process)."""
    text = f"{int(seed)}|{src}|{dst}|{kind}".encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=16).digest(), "big")


@dataclass(frozen=True, slots=True)
class Delivery:
    """A message released by the fault model: from ``src``, sent at ``t_sent``, due at ``t_due``."""

    src: str
    kind: str
    t_sent: float  # [s] simulated send time
    payload: bytes
    t_due: float = 0.0  # [s] simulated delivery time, >= t_sent


@dataclass(slots=True)
class _Stream:
    """The random stream and Gilbert-Elliott states of one (src, dst, kind)."""

    rng: random.Random
    rules: tuple[LinkFault, ...]
    bad: list[bool] = field(default_factory=list)  # GE state per rule: True = bad


def _jitter(rng: random.Random, rule: LinkFault) -> float:
    """Extra delay [s] >= 0 drawn from the rule's jitter distribution with scale ``jitter``."""
    j = rule.jitter
    if j == 0.0:
        return 0.0
    if rule.jitter_dist == "uniform":
        return rng.uniform(0.0, j)
    if rule.jitter_dist == "normal":
        return abs(rng.gauss(0.0, j))  # half-normal
    return rng.expovariate(1.0 / j)  # exponential tail, mean j


def corrupt_bytes(rng: random.Random, payload: bytes) -> bytes:
    """Flip 1 to 4 consecutive bytes of ``payload`` (each XORed with a non-zero mask).

    A burst of at most 32 bits: the codec's CRC-32 detects every such corruption.
    """
    if not payload:
        return payload
    n = rng.randint(1, min(4, len(payload)))
    at = rng.randrange(len(payload) - n + 1)
    out = bytearray(payload)
    for i in range(at, at + n):
        out[i] ^= rng.randint(1, 255)
    return bytes(out)


class FaultInjector:
    """The fault model of one receiving process ``dst``, applied in simulated time.

    Each incoming message is offered with its source, kind and simulated send time; its fate
    (dropped, delayed, held back, duplicated, corrupted) is drawn from a random stream of its
    own (run seed, src, dst, kind), in the order of that stream's messages. A sender's messages
    of one kind reach a receiver in order, so arrival races between links (or between kinds)
    never change a fate. Released messages come out of :meth:`due` in a deterministic order.

    Gilbert-Elliott burst loss steps its two-state chain once per message of the stream: the
    mean burst is 1 / p_bg messages. Partitions cut a link by its message's send time.
    """

    def __init__(self, config: FaultsConfig, seed: int, dst: str) -> None:
        self.config = config
        self.seed = int(seed)
        self.dst = dst
        self._streams: dict[tuple[str, str], _Stream] = {}
        self._seq: dict[str, int] = {}
        self._heap: list[tuple[float, str, int, int, Delivery]] = []
        self._events: list[FaultEvent] = []
        self.counts: dict[str, int] = {
            "offered": 0,
            "delivered": 0,
            "dropped": 0,
            "duplicated": 0,
            "corrupted": 0,
            "reordered": 0,
        }

    def _stream(self, src: str, kind: str) -> _Stream:
        key = (src, kind)
        s = self._streams.get(key)
        if s is None:
            rules = tuple(
                r
                for r in self.config.links
                if ("*" in r.kinds or kind in r.kinds)
                and any(link_matches(p, src, self.dst) for p in r.links)
            )
            rng = random.Random(stream_seed(self.seed, src, self.dst, kind))
            s = _Stream(rng, rules, [False] * len(rules))
            self._streams[key] = s
        return s

    def _event(self, t: float, kind: str, src: str, detail: str) -> None:
        self._events.append(FaultEvent(t, kind, src, self.dst, detail))

    def offer(self, src: str, kind: str, t_sent: float, payload: bytes) -> None:
        """A message from ``src`` of wire kind ``kind``, sent at ``t_sent`` [s], arrived."""
        seq = self._seq.get(src, 0)
        self._seq[src] = seq + 1
        self.counts["offered"] += 1
        tag = f"{kind} #{seq}"
        for p in self.config.partitions:
            if p.cuts(src, self.dst, t_sent):
                self.counts["dropped"] += 1
                self._event(t_sent, "partition", src, tag)
                return
        s = self._stream(src, kind)
        rng = s.rng
        delay = 0.0
        copies: list[float] = []  # delays of duplicates
        for i, rule in enumerate(s.rules):
            ge = rule.burst
            if ge is not None:
                bad = s.bad[i]
                lost = rng.random() < (ge.loss_bad if bad else ge.loss_good)
                if rng.random() < (ge.p_bg if bad else ge.p_gb):
                    s.bad[i] = not bad
                    self._event(t_sent, "burst", src, "bad->good" if bad else "good->bad")
                if lost:
                    self.counts["dropped"] += 1
                    self._event(t_sent, "drop", src, f"{tag} burst")
                    return
            if rule.loss > 0.0 and rng.random() < rule.loss:
                self.counts["dropped"] += 1
                self._event(t_sent, "drop", src, f"{tag} loss")
                return
            before = delay
            delay += rule.latency + _jitter(rng, rule)
            if rule.reorder > 0.0 and rng.random() < rule.reorder:
                hold = rng.uniform(0.0, rule.reorder_delay)
                delay += hold
                self.counts["reordered"] += 1
                self._event(t_sent, "reorder", src, f"{tag} held {hold:.4f} s")
            if rule.duplicate > 0.0 and rng.random() < rule.duplicate:
                copies.append(before + rule.latency + _jitter(rng, rule))
                self.counts["duplicated"] += 1
                self._event(t_sent, "duplicate", src, tag)
            if rule.corrupt > 0.0 and rng.random() < rule.corrupt:
                payload = corrupt_bytes(rng, payload)
                self.counts["corrupted"] += 1
                self._event(t_sent, "corrupt", src, tag)
        for n, d in enumerate([delay, *copies]):
            t_due = t_sent + d
            heapq.heappush(
                self._heap, (t_due, src, seq, n, Delivery(src, kind, t_sent, payload, t_due))
            )

    def due(self, t_now: float) -> list[Delivery]:
        """Every held message due at or before ``t_now`` [s]: by due time, then src, then order."""
        out: list[Delivery] = []
        heap = self._heap
        while heap and heap[0][0] <= t_now:
            out.append(heapq.heappop(heap)[4])
        self.counts["delivered"] += len(out)
        return out

    def next_due(self) -> float | None:
        """The earliest due time [s] of a held message, or None."""
        return self._heap[0][0] if self._heap else None

    def pending(self) -> int:
        """How many messages are held."""
        return len(self._heap)

    def drain_events(self) -> list[FaultEvent]:
        """Every fault injected since the last call, in the order they were drawn."""
        out, self._events = self._events, []
        return out


# --------------------------------------------------------------------------- CLI helpers


def _float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{what}: {text!r} is not finite")
    return value


def parse_partition(text: str) -> Partition:
    """A partition from ``"TARGETS@START-END"``, e.g. ``"leader@60-70"``, ``"f1,f2@10-20"``.

    A target is a robot id (isolated: every link to and from it is cut) or a link pattern
    ``"src->dst"`` with ``*`` wildcards (``"leader->*@60-70"`` cuts the leader's sending side).
    """
    form = "expected TARGETS@START-END, e.g. leader@60-70 or f1,f2@10-20 or leader->*@5-9"
    if not isinstance(text, str) or text.count("@") != 1:
        raise ValueError(f"partition {text!r}: {form}")
    targets, window = text.split("@")
    times = window.split("-")
    if len(times) != 2:
        raise ValueError(f"partition {text!r}: {form}")
    start = _float(times[0], f"partition {text!r} start")
    end = _float(times[1], f"partition {text!r} end")
    isolate: list[str] = []
    links: list[str] = []
    for t in targets.split(","):
        t = t.strip()
        if not t:
            raise ValueError(f"partition {text!r}: empty target; {form}")
        (links if "->" in t else isolate).append(t)
    try:
        return Partition(start=start, end=end, isolate=tuple(isolate), links=tuple(links))
    except ValueError as exc:
        raise ValueError(f"partition {text!r}: {exc}") from None


def parse_burst(text: str) -> tuple[float, float]:
    """``"P_GB,P_BG"`` (the ``--burst`` flag) -> (p_gb, p_bg)."""
    parts = text.split(",") if isinstance(text, str) else []
    if len(parts) != 2:
        raise ValueError(f"--burst {text!r}: expected P_GB,P_BG, e.g. 0.006,0.05")
    return _float(parts[0], "--burst P_GB"), _float(parts[1], "--burst P_BG")


def link_fault_from_flags(
    latency: float = 0.0,
    jitter: float = 0.0,
    loss: float = 0.0,
    burst: tuple[float, float] | None = None,
    jitter_dist: JitterDist = "uniform",
) -> LinkFault:
    """The LinkFault on every link of ``--latency S --jitter S --loss P --burst P_GB,P_BG``.

    A burst is a Gilbert-Elliott chain that loses every message in the bad state and none in
    the good one. ValueError names the flag of an invalid value.
    """
    for flag, value in (("--latency", latency), ("--jitter", jitter)):
        try:
            _duration(value, flag)
        except ValueError:
            raise ValueError(f"{flag} must be a finite time >= 0 [s], got {value!r}") from None
    try:
        _probability(loss, "--loss")
    except ValueError:
        raise ValueError(f"--loss must be a probability in [0, 1], got {loss!r}") from None
    ge = None
    if burst is not None:
        if len(burst) != 2:
            raise ValueError(f"--burst must be two probabilities P_GB,P_BG, got {burst!r}")
        try:
            ge = GilbertElliott(p_gb=burst[0], p_bg=burst[1])
        except ValueError as exc:
            raise ValueError(f"--burst: {exc}") from None
    return LinkFault(latency=latency, jitter=jitter, jitter_dist=jitter_dist, loss=loss, burst=ge)
