"""Typed state shared by the control laws, the world and the processes, the one angle helper,
and the one plural of a count in what the processes print (:func:`plural`).

Units are SI throughout: metres, seconds, radians. The world frame is right-handed:
x east, y north, yaw counter-clockwise from x. Every angle difference in the project goes
through :func:`wrap_angle`; there is no other copy.

This module imports only the standard library and math, so that every other module (pure
laws, world, processes) can depend on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

TWO_PI = 2.0 * math.pi

# The follower law forms (agents.laws.LAW_FORMS): eqs 18 and 21 as printed, or the pursuit of
# their one-period targets (docs/control-extensions.md).
LawForm = Literal["pursuit", "printed"]


def wrap_angle(a: float) -> float:
    """Wrap an angle into [-pi, pi).

    a : float  [rad]
    NaN and inf propagate as NaN (never silently mapped to a valid angle).
    """
    return (a + math.pi) % TWO_PI - math.pi


def plural(n: int, noun: str, nouns: str | None = None) -> str:
    """``n`` and ``noun`` in the number ``n`` asks for: ``plural(1, "seed")`` is "1 seed",
    ``plural(2, "seed")`` "2 seeds", ``plural(0, "switch")`` "0 switches"; ``nouns`` is the
    plural where adding "s" (or "es" after s, x, ch, sh) is wrong."""
    if n == 1:
        return f"{n} {noun}"
    if nouns is None:
        nouns = noun + ("es" if noun.endswith(("s", "x", "ch", "sh")) else "s")
    return f"{n} {nouns}"


@dataclass(frozen=True, slots=True)
class Pose:
    """A planar pose in the world frame."""

    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad], counter-clockwise from x, wrapped to [-pi, pi)


@dataclass(frozen=True, slots=True)
class Twist:
    """A unicycle command or velocity: forward speed and yaw rate."""

    v: float  # [m/s]
    omega: float  # [rad/s], counter-clockwise positive


@dataclass(frozen=True, slots=True)
class LeaderState:
    """What a leader tells its followers each control period (Sec. 2, eq 1).

    ``pose`` is the leader's pose at sim time ``t``; ``v`` and ``omega`` are the command it
    applies over the period that starts at ``t`` (piecewise constant, so a follower can
    predict the leader exactly along this arc until the next curvature switch).
    """

    pose: Pose
    v: float  # [m/s]
    omega: float  # [rad/s]
    curvature: float  # [1/m], k_p = omega / v (0 on a straight segment)
    t: float  # [s] simulated time of ``pose``


@dataclass(frozen=True, slots=True)
class Slot:
    """A follower's desired place in the formation (Sec. 2): offset and spacing to the leader."""

    d_q: float  # [m] desired offset; > 0: right of the leader's reference trajectory (eq 14)
    l_q: float  # [m] desired spacing distance to the leader, > 0


@dataclass(frozen=True, slots=True)
class Limits:
    """A differential-drive robot's limits (Table 1 defaults)."""

    wheel_base: float = 0.4  # [m] distance between the two driving wheels
    v_wheel_max: float = 1.0  # [m/s] maximum speed of either wheel
    a_wheel_max: float = 2.0  # [m/s^2] maximum wheel acceleration
    radius: float = 0.25  # [m] footprint radius

    @property
    def v_max(self) -> float:
        """Maximum forward speed [m/s] (both wheels at v_wheel_max)."""
        return self.v_wheel_max

    @property
    def omega_max(self) -> float:
        """Maximum yaw rate [rad/s] (wheels at +/- v_wheel_max)."""
        return 2.0 * self.v_wheel_max / self.wheel_base


@dataclass(frozen=True, slots=True)
class Gains:
    """Gains and bounds of the follower laws and of the dynamic framework (Fig. 2).

    Defaults are the paper's Sec. 4 values (Table 1 and the text around Figs 4-8).
    """

    k_1: float = 0.02  # OTR angular gain when constant (eq 18)
    k_2: float = 0.6  # OTR radial gain when constant (eq 18)
    variable_gains: bool = True  # k_1 = 0.2 e^{-0.8 e(d)}, k_2 = 0.6 e^{0.7 e(d)} (Sec. 4)
    k_l: float = 2.0  # comparison coefficient of e(l) (Fig. 2, Table 1)
    k_d: float = 3.0  # comparison coefficient of e(d) (Fig. 2, Table 1)
    e_1: float = 0.0  # [m] bound of the comparison k_l e(l) - k_d e(d) (Fig. 2)
    e_2: float = 0.5  # [m] permitted band of the formation error e(F) (Fig. 2)
    r_1: float = 2.0  # spacing recursion weight of the current l_d (eq 19)
    r_2: float = 1.0  # spacing recursion weight of the desired l_q (eq 19)
    k_1_max: float = 1.0  # upper end of the paper's range k_1 in [0, 1] (Sec. 4)
    k_2_max: float = 2.0  # upper end of the paper's range k_2 in [0, 2] (Sec. 4)
    align_tol: float = 0.05  # [rad] initial heading regulation done below this error (Sec. 3.3)
    r_n_max: float = 20.0  # [m] R_n bound of the OTR polar slip on near-straight arcs (eq 18)
    look_ahead: float = 2.0  # [m] aim point beyond the period's target G (Fig. 3, X10)
    laws: LawForm = "pursuit"  # "printed": (v, omega) of eqs 18 and 21; "pursuit": of their targets
    law: str = ""  # every follower's law, over its own (docs/laws.md); "": each robot's own law
