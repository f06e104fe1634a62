"""Fault models applied on the receiving side, per directed link, in simulated time.

Configuration dataclasses come first (the scenario's ``[faults]`` section is parsed into
:class:`FaultsConfig` generically, field by field), the models after them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

JitterDist = Literal["uniform", "normal", "exponential"]


@dataclass(frozen=True, slots=True)
class GilbertElliott:
    """Two-state burst loss: good/bad states, each with its loss rate, per-message transitions."""

    p_gb: float = 0.0  # probability of good -> bad at each message
    p_bg: float = 1.0  # probability of bad -> good at each message
    loss_good: float = 0.0  # loss probability in the good state
    loss_bad: float = 1.0  # loss probability in the bad state


@dataclass(frozen=True, slots=True)
class LinkFault:
    """Faults on every directed link that matches ``links`` and message kind in ``kinds``.

    A link pattern is ``"src->dst"`` with ``*`` as a wildcard on either side ("*" alone is
    every link).
    """

    links: tuple[str, ...] = ("*",)
    kinds: tuple[str, ...] = ("*",)  # "leader", "peer", "cmd", "status", "spec" or "*"
    latency: float = 0.0  # [s] fixed one-way delay
    jitter: float = 0.0  # [s] scale of the random extra delay (>= 0)
    jitter_dist: JitterDist = "uniform"
    loss: float = 0.0  # Bernoulli loss probability
    burst: GilbertElliott | None = None
    reorder: float = 0.0  # probability a message is held back by an extra jitter draw
    duplicate: float = 0.0  # probability a message is delivered twice
    corrupt: float = 0.0  # probability some bytes of the payload are flipped


@dataclass(frozen=True, slots=True)
class Partition:
    """A time window in which the listed links deliver nothing.

    ``isolate`` cuts every link to and from the named robots; ``links`` adds explicit patterns.
    """

    start: float  # [s] simulated time
    end: float  # [s] simulated time, > start
    isolate: tuple[str, ...] = ()
    links: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class ProcessFault:
    """A process fault of one robot: killed (SIGKILL) or frozen (SIGSTOP) at ``at``.

    ``until`` restarts (kill) or resumes (freeze) it; None leaves it down.
    """

    robot: str
    kind: Literal["kill", "freeze"]
    at: float  # [s] simulated time
    until: float | None = None  # [s] simulated time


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

