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
- ``Command.info`` holds numbers to log (``/agent/<id>/info`` in the MCAP); review plots them.
- A law that raises, or returns a NaN or an infinite command, ends the run with exit 1 and a
  one-line reason naming the robot, the law and the tick.

Units are SI; angles in radians; the world frame is right-handed (x east, y north, yaw
counter-clockwise). Imports only :mod:`formation.agents.core` and the standard library.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from formation.agents.core import Gains, LeaderState, Limits, Pose, Slot

__all__ = [
    "Command",
    "FollowerLaw",
    "LawFactory",
    "LeaderLaw",
    "Observation",
    "PeerState",
    "Setup",
]


@dataclass(frozen=True, slots=True)
class PeerState:
    """What a robot last heard of a peer, predicted to the observation's time ``t``."""

    pose: Pose  # predicted along the peer's last (v, omega) to obs.t
    v: float  # [m/s] the peer's last command
    omega: float  # [rad/s]
    age: float  # [s] obs.t minus the time of the peer's last state heard


@dataclass(frozen=True, slots=True)
class Observation:
    """What a robot knows at control tick ``k`` (sim time ``t``).

    ``leader`` is the leader's last state heard, predicted to ``t`` along its arc when the
    scenario's delay compensation is on (``[faults] compensation``), else as received;
    ``leader_age`` is ``t`` minus its time. Both are None while nothing was heard, and for the
    leader itself. ``peers`` holds the neighbours this robot listens to (the leader excluded).
    ``e_F`` is the formation error of eq 3 as the leader last published it while fresh, else
    None. ``slots`` is the formation spec in force (every follower's desired slot).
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


@dataclass(frozen=True, slots=True)
class Command:
    """A law's command for one control period: forward speed and yaw rate, and what to log.

    ``mode`` names the law's branch for the log and review (the paper's "OTR"/"SDR"; any short
    word of a user's law; empty: the law's registered name). ``info`` values must be numbers.
    """

    v: float  # [m/s]
    omega: float  # [rad/s], counter-clockwise positive
    info: Mapping[str, float] = field(default_factory=dict)
    mode: str = ""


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
