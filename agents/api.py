"""The law interface: what a robot knows at a tick (:class:`Observation`) and what a law returns
(:class:`Command`). Every law, the paper's forms, the baselines and a user's own, goes through it.

A user's law imports these names as ``from formation.laws import FollowerLaw, Command, ...``
(``formation/laws.py`` re-exports this module) and is named in a scenario as
``law = "package.module:Name"`` (see :mod:`formation.agents.registry`).

The contract (stable; docs/laws.md is the user's guide):

- A law is built once per robot and run: ``Name(setup: Setup)`` returns an object with
  ``step(obs: Observation) -> Command``. It may keep state of its own between ticks; it gets no
  clock, no I/O and no network: everything it may use is in ``setup`` and ``obs``.
- ``step`` is called once per control period T, in simulated time. The returned command is
  held for one period, then passes, unchanged when nothing is near, through the system's own
  stages: the degradation on a stale leader, the safety filter, and the wheel limits.
- A follower's ``step`` is first called once the robot holds a leader state and its slot; until
  then the system answers each tick itself (mode ``WAIT``, zero command).
- ``Command.info`` holds numbers to log (in the robot's status, ``/agent/<id>/status`` in the
  MCAP: at most :data:`INFO_MAX` keys, each a word of at most :data:`INFO_KEY_MAX` characters,
  each value a finite number); ``formation review`` plots them. The keys ``d``, ``l``, ``e_d``,
  ``e_l`` are the status's own fields (the formation coordinates of eq 2 as the law reckons
  them); without them the system computes them from the leader state.
- A law that raises, returns a NaN or an infinite command, or a malformed ``info`` or ``mode``,
  ends the run with exit 1 and a one-line reason naming the robot, the law and the tick; the
  traceback is in the robot's log.

Units are SI; angles in radians; the world frame is right-handed (x east, y north, yaw
counter-clockwise). Imports only :mod:`formation.agents.core` and the standard library.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from formation.agents.core import Gains, LeaderState, Limits, Pose, Slot

__all__ = [
    "INFO_KEY_MAX",
    "INFO_MAX",
    "MODE_MAX",
    "Command",
    "FollowerLaw",
    "GroupBounds",
    "LawFactory",
    "LeaderLaw",
    "Observation",
    "PeerState",
    "Report",
    "Setup",
]

INFO_MAX = 16  # most keys in Command.info
INFO_KEY_MAX = 32  # longest key of Command.info (a word of [A-Za-z0-9_-])
MODE_MAX = 16  # longest Command.mode (a word of [A-Za-z0-9_-])


@dataclass(frozen=True, slots=True)
class PeerState:
    """What a robot last heard of a peer, predicted to the observation's time ``t``."""

    pose: Pose  # predicted along the peer's last (v, omega) to obs.t
    v: float  # [m/s] the peer's last command
    omega: float  # [rad/s]
    age: float  # [s] obs.t minus the time of the peer's last state heard


@dataclass(frozen=True, slots=True)
class Report:
    """What the leader last heard of a follower's status (its own report, not its state)."""

    age: float  # [s] obs.t minus the time of the follower's last status heard
    mode: str  # its Command.mode as its status said it ("OTR", "SDR", "STOP", "WAIT", ...)
    degraded: str  # its degradation level: "ok" | "stale" | "slow" | "stop"
    l: float | None  # noqa: E741 - [m] its spacing to the leader; None: it holds no leader state


@dataclass(frozen=True, slots=True)
class Observation:
    """What a robot knows at control tick ``k`` (sim time ``t``).

    ``leader`` is the leader's last state heard, predicted to ``t`` along its arc when the
    scenario's delay compensation is on (``[faults] compensation``), else as received;
    ``leader_age`` is ``t`` minus its time. Both are None while nothing was heard, and for the
    leader itself. ``peers`` holds every neighbour this robot listens to and has heard (the
    leader excluded), however old (see ``PeerState.age``; ``Setup.stop_after`` is the age at
    which the system's own stages stop trusting one), predicted to ``t`` like the leader.
    ``e_F`` is, for a follower, the formation error of eq 3 as the leader last published it
    while fresh, else None; for the leader, eq 3 over its followers' states predicted to ``t``
    (None unless every one is fresh). ``slots`` is the formation spec in force (every
    follower's desired slot). ``reports`` (the leader only; empty for a follower) holds each
    follower's last status heard.
    """

    robot: str
    k: int  # control tick
    t: float  # [s] simulated time
    T: float  # [s] control period
    pose: Pose  # this robot's measured pose at t
    limits: Limits
    slot: Slot | None  # this follower's desired slot; None for the leader
    slots: Mapping[str, Slot]
    leader: LeaderState | None
    leader_age: float | None  # [s]
    peers: Mapping[str, PeerState]
    e_F: float | None = None  # [m]
    reports: Mapping[str, Report] = field(default_factory=dict)  # leader: by follower id


@dataclass(frozen=True, slots=True)
class GroupBounds:
    """A leader law's speed bounds for its formation in one period, and why (Sec. 2: the
    group state the leader publishes; agents.trajectory.GroupSpeed)."""

    v_cap: float  # [m/s] hard bound: every member can hold its slot within its wheels
    v_slow: float  # [m/s] soft bound from the followers' reports
    reason: str  # "free" | "limits" | "lagging" | "error" | "stale" | "stopped"
    factor: float  # the bound / the plan's speed, in [0, 1]


@dataclass(frozen=True, slots=True)
class Command:
    """A law's command for one control period: forward speed and yaw rate, and what to log.

    ``mode`` names the law's branch for the log and review (the paper's "OTR"/"SDR"; any word
    of a user's law, at most :data:`MODE_MAX` of [A-Za-z0-9_-]; empty: the law's name as the
    registry knows it, cut to a word). ``info`` values must be finite numbers.

    Two fields only a leader's law fills: ``curvature``, the path curvature published with its
    state (the followers' laws read it, eqs 9-14; None: omega / v, 0 at rest), and ``group``,
    its speed bounds for the formation (None: "free", v_cap = v_slow = v).
    """

    v: float  # [m/s]
    omega: float  # [rad/s], counter-clockwise positive
    info: Mapping[str, float] = field(default_factory=dict)
    mode: str = ""
    curvature: float | None = None  # [1/m] leader only
    group: GroupBounds | None = None  # leader only


@dataclass(frozen=True, slots=True)
class Setup:
    """What a law is built with, once per robot, before the first tick."""

    robot: str
    role: str  # "leader" | "follower"
    leader: str  # the leader's id
    T: float  # [s] control period
    limits: Limits
    gains: Gains  # the scenario's [control] table (the paper's gains; a user's law may ignore it)
    seed: int  # the run's seed, for a law that draws random numbers (use it: runs must repeat)
    params: Mapping[str, float | str | bool] = field(default_factory=dict)  # [robots.law_params]
    # the ages [s] of [faults] at which the system degrades on a stale leader state (keep
    # predicting, slow down, stop): a law may judge its peers' states by them
    stale_after: float = 2.0
    slow_after: float = 4.0
    stop_after: float = 8.0
    limits_of: Mapping[str, Limits] = field(default_factory=dict)  # every robot's, by id
    # the leader's planned path (agents.trajectory.LeaderPlan of [path]) and eq 4's numerator
    # ([path] v_max) [m/s]; None for a follower
    plan: object | None = None
    v_path: float | None = None


@runtime_checkable
class FollowerLaw(Protocol):
    """A follower's law: one command per control period from what the follower knows."""

    def step(self, obs: Observation) -> Command: ...


@runtime_checkable
class LeaderLaw(Protocol):
    """A leader's law: the same signature; ``obs.leader`` is None and ``obs.peers`` holds the
    followers the leader hears."""

    def step(self, obs: Observation) -> Command: ...


class LawFactory(Protocol):
    """What a registry name resolves to: a class (or function) taking the :class:`Setup`."""

    def __call__(self, setup: Setup) -> FollowerLaw | LeaderLaw: ...
