"""The safety layer between any law and the wheels: a robot never closes in on a peer nearer
than ``SAFETY_RADIUS``, also against a command a peer holds until ``command_timeout``.

Pure: a function of the robot's pose, its law's command, the peers' predicted poses and their
last commands. Imports only :mod:`formation.agents.core` and :mod:`formation.agents.geometry`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from formation.agents.core import Pose, Twist, wrap_angle
from formation.agents.geometry import integrate_unicycle

SAFETY_RADIUS = 1.2  # [m] centre distance under which a robot may not close in on a peer
SAFETY_SLOW = 2.0  # [m] centre distance under which closing speed is scaled down


def hold_time(T: float, command_timeout: float) -> float:
    """The longest time [s] the world may apply one command: the control period T [s] and, when
    the next command does not come (a dropped or late tick, a killed robot), each further period
    until the command is older than ``command_timeout`` [s] (world.server's watchdog)."""
    return T * (math.floor(command_timeout / T + 1e-9) + 1)


def safety_filter(
    ego: Pose,
    twist: Twist,
    others: Mapping[str, Pose],
    radius: float = SAFETY_RADIUS,
    T: float | None = None,
    motion: Mapping[str, tuple[float, float]] | None = None,
    own: tuple[float, float] | None = None,
    hold: float | None = None,
) -> tuple[Twist, bool]:
    """Short-range collision avoidance: never close in on a peer nearer than ``radius`` [m].

    Only the forward speed is limited (the heading law keeps its intent); a peer behind the
    robot never stops it. Every robot runs it, the leader too, each on its own pose and its
    peers' poses predicted to now. Three stages:

    1. within SAFETY_SLOW of a peer ahead, the speed is scaled down linearly to 0 at ``radius``;
    2. with the control period ``T`` [s] (the command is held for T), reciprocal: of the room
       d0 - floor to each peer (d0 their distance now, floor = min(radius, d0)) the robot takes
       a share and its arc held for T approaches the peer by no more than that share, the
       largest such speed in closed form (:func:`_approach`). The peer takes the rest likewise,
       so whatever the two decide for the period their distance stays at floor or more. The
       shares are agreed without a word: both compute them from the same numbers, each robot's
       last motion (``own`` for this one, ``motion`` for the peer) as the approach it would
       make in T (:func:`_shares`; half each without ``own``), so a robot that follows a peer
       driving away gets nearly all the room. Standing keeps within any share: the stage
       always has an answer;
    3. a peer that misses a tick drives its last command on (the world applies it for up to
       ``hold`` [s], :func:`hold_time`; T without it) and cannot take its share anew: the speed
       is further cut (in steps of 1/SAFETY_STEPS) until the arc held for ``hold`` keeps floor
       or more, sampled SAFETY_SAMPLES times, to the peer going on along its last ``motion``
       (v [m/s], omega [rad/s]). A robot's own command held across its own missed tick is not
       covered (against a peer that stands then, only stage 1 and the last share hold).

    Without stages 2-3 a robot at 1.3 m moving at 1 m/s for T = 1 s ends inside the radius;
    without the reciprocity of stage 2 two robots that both change course within the period
    (neither can foresee the other's new command) close in on each other.

    Returns the filtered command and whether the layer acted.
    """
    v = twist.v
    acted = False
    for p in others.values():
        dx, dy = p.x - ego.x, p.y - ego.y
        dist = math.hypot(dx, dy)
        if dist >= SAFETY_SLOW or dist == 0.0:
            continue
        # closing rate per unit forward speed: cosine of the bearing of the peer
        closing = math.cos(wrap_angle(math.atan2(dy, dx) - ego.yaw))
        if v * closing <= 0.0:
            continue
        if dist <= radius:
            v_allowed = 0.0
        else:
            v_allowed = abs(v) * (dist - radius) / (SAFETY_SLOW - radius)
        if abs(v) > v_allowed:
            v = math.copysign(v_allowed, v)
            acted = True
    if T is not None and v != 0.0 and others:
        v_side = _side_speed(ego, v, twist.omega, others, radius, T, motion or {}, own)
        held_for = T if hold is None else max(T, hold)
        v_held = _held_speed(ego, v_side, twist.omega, others, radius, held_for, motion or {})
        if v_held != v:
            v, acted = v_held, True
    if not acted:
        return twist, False
    return Twist(v, twist.omega), True


SAFETY_STEPS = 16  # fractions of the speed tried by the held-command stage
SAFETY_SAMPLES = 16  # samples of the distance over the hold time


def _approach(yaw: float, s: float, omega: float, phi: float, T: float) -> float:
    """How far [m] the arc of unit speed s (+1 forward, -1 backward) and turn rate omega
    [rad/s] from heading ``yaw`` [rad] gets towards the direction ``phi`` [rad] within [0, T]:
    max(0, max over t of (a(t) - a(0)) . (cos phi, sin phi)).

    The projection is s (sin(psi + omega t) - sin psi) / omega, psi = wrap(yaw - phi) (s t cos
    psi on a straight); its extremes lie at t = T or where the heading is perpendicular to phi
    (psi + omega t = pi/2 + m pi).
    """
    psi = wrap_angle(yaw - phi)
    if abs(omega) < 1e-9:
        return max(0.0, s * T * math.cos(psi))
    ts = [T]
    lo, hi = sorted((psi, psi + omega * T))
    m = math.ceil((lo - math.pi / 2) / math.pi)
    while math.pi / 2 + m * math.pi <= hi:
        ts.append((math.pi / 2 + m * math.pi - psi) / omega)
        m += 1
    return max(0.0, *(s * (math.sin(psi + omega * t) - math.sin(psi)) / omega for t in ts))


SAFETY_SHARE_FLOOR = 0.05  # [m/s] approach rate every robot's share is computed with at least


def _shares(
    ego: Pose, own: tuple[float, float], peer: Pose, theirs: tuple[float, float], T: float
) -> float:
    """Ego's share in [0, 1] of the room to a peer: the approach towards the peer its last
    motion ``own`` (v [m/s], omega [rad/s]) would make in T [s], over the sum of that and the
    peer's along its last motion ``theirs`` towards ego, each with SAFETY_SHARE_FLOOR T at
    least. The peer computes 1 - this from the same numbers (its own last motion is what ego
    holds of it)."""
    phi = math.atan2(peer.y - ego.y, peer.x - ego.x)
    floor = SAFETY_SHARE_FLOOR * T
    mine = floor + abs(own[0]) * _approach(ego.yaw, math.copysign(1.0, own[0]), own[1], phi, T)
    back = phi + math.pi
    yours = floor + abs(theirs[0]) * _approach(
        peer.yaw, math.copysign(1.0, theirs[0]), theirs[1], back, T
    )
    return mine / (mine + yours)


def _side_speed(
    ego: Pose,
    v: float,
    omega: float,
    others: Mapping[str, Pose],
    radius: float,
    T: float,
    motion: Mapping[str, tuple[float, float]],
    own: tuple[float, float] | None,
) -> float:
    """Stage 2 of :func:`safety_filter`: the largest speed of v's sign, at most |v| [m/s],
    whose arc held for T [s] approaches every peer by at most its share of the room
    (d0 - floor, d0 the distance now, floor = min(radius, d0)). The approach is linear in the
    speed at a fixed omega."""
    s = math.copysign(1.0, v)
    speed = abs(v)
    for pid, p in others.items():
        d0 = math.hypot(p.x - ego.x, p.y - ego.y)
        if d0 == 0.0:
            continue
        room = d0 - min(radius, d0)
        share = 0.5 if own is None else _shares(ego, own, p, motion.get(pid, (0.0, 0.0)), T)
        if share * room >= speed * T:  # out of reach within the period
            continue
        g = _approach(ego.yaw, s, omega, math.atan2(p.y - ego.y, p.x - ego.x), T)
        if g * speed > share * room:
            speed = share * room / g
    return s * speed


def _held_speed(
    ego: Pose,
    v: float,
    omega: float,
    others: Mapping[str, Pose],
    radius: float,
    T: float,
    motion: Mapping[str, tuple[float, float]],
) -> float:
    """A speed of (v, v (n-1)/n, ..., 0), found by bisection, whose arc, held for T [s] (the
    hold time), keeps each moving peer, going on along its last motion, at min(radius, its
    distance now) or more (stage 3 of :func:`safety_filter`); 0 if only standing does
    (standing is taken to keep: a peer whose command is renewed stops for a standing robot by
    its own layer)."""
    if v == 0.0:
        return v
    near = []
    for pid, p in others.items():
        pv, pw = motion.get(pid, (0.0, 0.0))
        if pv == 0.0:  # a standing peer: stage 2 keeps it
            continue
        d0 = math.hypot(p.x - ego.x, p.y - ego.y)
        if d0 < radius + (abs(v) + abs(pv)) * T:  # reachable within the hold time
            near.append((p, pv, pw, min(radius, d0)))
    if not near:
        return v
    times = [T * j / SAFETY_SAMPLES for j in range(1, SAFETY_SAMPLES + 1)]
    tracks = [
        ([integrate_unicycle(p, pv, pw, tau)[:2] for tau in times], floor)
        for p, pv, pw, floor in near
    ]

    def keeps(i: int) -> bool:
        mine = [integrate_unicycle(ego, v * i / SAFETY_STEPS, omega, tau)[:2] for tau in times]
        return all(
            math.dist(a, b) >= floor - 1e-9
            for track, floor in tracks
            for a, b in zip(mine, track, strict=True)
        )

    if keeps(SAFETY_STEPS):
        return v
    lo, hi = 0, SAFETY_STEPS  # bisection: keeps(lo) assumed (standing), not keeps(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if keeps(mid):
            lo = mid
        else:
            hi = mid
    return v * lo / SAFETY_STEPS
