"""The safety layer between any law and the wheels: safe and live (issue 28, item 1).

Safe: the centre distance of two robots that hear each other never falls below the safety
distance d_s (``Scenario.safety_distance``, 1.2 m by default), also when one of them keeps its
last command until ``command_timeout`` (:func:`hold_time`), with the wheel limits. Live: a robot
whose law is blocked by a peer turns away, backs out or goes round it, by the right-hand rule
that both robots of a pair apply to the same numbers. Minimally invasive: the law's (v, omega)
passes unchanged whenever it keeps the constraints (nothing near: always).

Pure: a function of the robot's pose, its law's command, its limits, the peers' predicted poses,
their last commands and ages. Imports only :mod:`formation.agents.core` and
:mod:`formation.agents.geometry`. The reasoning and the measured figures against the
Robotarium's barrier certificates and ORCA: docs/control-extensions.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from formation.agents.core import Limits, Pose, Twist, wrap_angle
from formation.agents.geometry import integrate_unicycle

SAFETY_RADIUS = 1.2  # [m] default safety distance d_s between two robots' centres
SAFETY_SHARE_FLOOR = 0.05  # [m/s] approach rate every robot's share is computed with at least
SAFETY_SAMPLES = 16  # samples of the distance to a held command over the hold time
BLOCKED = 0.8  # the law is blocked when the filter leaves less than this share of its speed
APPROACHING = 0.2  # a blocking peer coming at ego at this share of the law's speed: keep right
STANDING = 0.1  # [m/s] a blocking peer abreast this fast or faster: keep right
# a peer that drives away from ego at this share of the law's speed or more is followed, not
# gone round: the room to it grows every period, so waiting cannot lock up; going round it
# instead swung a follower whose slot lies nearer its leader than the held-command gap allows
# (narrow-passage: 1.4 m from the leader) out of the passage into its wall
RECEDING = 0.5
ABREAST = math.pi / 4  # [rad] a peer beside ego, heading its way within this: abreast
STRAIGHT_AT = 0.1  # [rad] a law heading this straight at a blocking peer: keep right
DETOUR_MARGIN = 0.6  # [m] a detour keeps to a circle this far outside d_s round the peer
# fractions of omega_max tried besides the law's own omega (both signs)
OMEGA_GRID = (0.0, 0.04, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0)
SPEED_STEPS = 8  # fractions of a speed tried against a held command
TURN_WEIGHT = 1.0  # [m] a change of omega costs as much as this times it of speed


def hold_time(T: float, command_timeout: float) -> float:
    """The longest time [s] the world may apply one command: the control period T [s] and, when
    the next command does not come (a dropped or late tick, a killed robot), each further period
    until the command is older than ``command_timeout`` [s] (world.server's watchdog)."""
    return T * (math.floor(command_timeout / T + 1e-9) + 1)


@dataclass(frozen=True, slots=True)
class _Near:
    """A peer the command could come near within the hold time."""

    phi: float  # [rad] bearing of the peer from ego now
    d0: float  # [m] its distance now
    room: float  # [m] ego's share of the room d0 - floor
    floor: float  # [m] min(d_s, d0)
    recede: float  # [m/s] the peer's last speed away from ego along the bearing
    speed: float  # [m/s] the peer's last speed
    yaw: float  # [rad] the peer's heading
    track: tuple[tuple[float, float], ...] | None  # its held command, sampled; None: standing


def safety_filter(
    ego: Pose,
    twist: Twist,
    others: Mapping[str, Pose],
    radius: float = SAFETY_RADIUS,
    T: float | None = None,
    motion: Mapping[str, tuple[float, float]] | None = None,
    own: tuple[float, float] | None = None,
    hold: float | None = None,
    *,
    limits: Limits | None = None,
    ages: Mapping[str, float] | None = None,
    deaf: frozenset[str] = frozenset(),
    speeds: Mapping[str, float] | None = None,
) -> tuple[Twist, bool]:
    """The command nearest to the law's ``twist`` that keeps every peer at ``radius`` (d_s).

    ego: this robot's pose; others: the peers' poses predicted to now; motion: their last
    commands (v [m/s], omega [rad/s]) as they published them; own: this robot's last command
    (as its peers hold it); T [s] the control period (1 s without it); hold [s]: how long the
    world may apply one command (:func:`hold_time`; T without it); limits: the wheels (Table 1
    without them); ages [s]: of each peer's state (0 without them); deaf: peers that do not hear
    this robot (they do not yield: it keeps clear of their top speed alone); speeds [m/s]: each
    peer's top speed (this robot's without them). The constraints on a command (v, omega):

    1. wheels: |v| + |omega| b/2 <= v_wheel_max;
    2. reciprocal, against a peer that decides anew: the pair splits the room d0 - min(d_s, d0)
       (d0 their distance now) by shares both compute from the same numbers (:func:`_shares`),
       and the arc of (v, omega) held for the whole hold time approaches the peer (along their
       bearing now) by no more than this robot's share, or than the room less the most the
       peer can approach at its top speed, whichever is larger. The peer keeps to its own, so
       the two stay in two half-planes min(d_s, d0) apart, whatever each decides, and also if
       either of them misses its next tick and the world drives its command on;
    3. held, against a peer that may miss this tick: its last command driven on for what is
       left of its hold time (hold - age, then standing: the watchdog) keeps min(d_s, d0) from
       the arc held for the hold time, sampled SAFETY_SAMPLES times. Standing always keeps 2
       and, when the peer's last command kept 2 at its tick, 3 as well.

    The law's command is returned unchanged when it keeps 1-3. Else the filter takes, over
    omega in {the law's} + OMEGA_GRID x omega_max (both signs) and both directions of travel,
    the speed closest to the law's that keeps 2 (closed form: the approach of an arc at a fixed
    omega is linear in its speed, :func:`_approach`) and 3 (the largest of SPEED_STEPS
    fractions), and of those the command nearest to the law's: (v - v_law)^2 + (TURN_WEIGHT
    (omega - omega_law))^2 (the velocity of a point TURN_WEIGHT ahead: a robot slows behind a
    peer rather than swerve; going round is the rule below).

    Live: when that leaves the robot less than BLOCKED of the law's forward speed, or turns it
    by more than (1 - BLOCKED) of that speed over TURN_WEIGHT (two robots abreast that want to
    swap sides), because of a peer that does not drive away from it at the law's speed (the
    peer that binds the law's arc hardest, :func:`_blocker`), the robot goes round that peer
    (:func:`_detour`): the law's command is replaced by the law's speed along the tangent to a
    circle DETOUR_MARGIN outside d_s round the peer, on the side the law turns to, or on the
    right (the right-hand rule, which both robots of a pair apply alike) when the law heads
    straight at it or the peer comes at ego or drives abreast; that command is filtered the
    same way. Two robots that block each
    other head on both keep right and pass; abreast, the one on the right draws ahead. When no
    command keeps 3 (a peer's held command comes at it), the one that keeps the most distance
    is taken (it turns away or backs out).

    Returns the filtered command and whether the layer acted.
    """
    if not (math.isfinite(twist.v) and math.isfinite(twist.omega)):
        return twist, False  # the agent stops on it and says why
    T = 1.0 if T is None else T
    H = T if hold is None else max(T, hold)
    lim = Limits() if limits is None else limits
    motion = motion or {}
    ages = ages or {}
    top = {} if speeds is None else speeds
    near = _near_peers(ego, others, radius, T, H, motion, own, ages, deaf, lim, top)
    if not near:
        return twist, False
    law = _wheels(twist, lim)  # the arc the world drives (it keeps the curvature likewise)
    if _keeps(ego, law.v, law.omega, near, H, lim):
        return twist, False
    best = _nearest(ego, law, near, H, lim)
    turned = TURN_WEIGHT * abs(best.omega - law.omega) > (1.0 - BLOCKED) * law.v
    if law.v > 1e-6 and (best.v < BLOCKED * law.v or turned):
        blocker = _blocker(ego, law, near, H, law.v)
        if blocker is not None:
            want = _detour(ego, law, blocker, radius, T, lim)
            best = _nearest(ego, want, near, H, lim)
    return best, True


def _wheels(tw: Twist, lim: Limits) -> Twist:
    """Scaled (v and omega together) so that both wheels keep v_wheel_max."""
    need = abs(tw.v) + 0.5 * abs(tw.omega) * lim.wheel_base
    if need <= lim.v_wheel_max or need == 0.0:
        return tw
    f = lim.v_wheel_max / need
    return Twist(tw.v * f, tw.omega * f)


def _near_peers(ego, others, radius, T, H, motion, own, ages, deaf, lim, top) -> list[_Near]:
    out = []
    times = [H * j / SAFETY_SAMPLES for j in range(1, SAFETY_SAMPLES + 1)]
    for pid, p in others.items():
        dx, dy = p.x - ego.x, p.y - ego.y
        d0 = math.hypot(dx, dy)
        if d0 == 0.0:
            continue
        pv, pw = motion.get(pid, (0.0, 0.0))
        floor = min(radius, d0)
        if pid in deaf:
            share = 0.0  # it does not yield: the room is what its top speed leaves
        elif own is None:
            share = 0.5
        else:
            share = _shares(ego, own, p, (pv, pw), T)
        room = d0 - floor
        theirs = max(top.get(pid, lim.v_wheel_max), abs(pv)) * H  # the most it can approach
        mine = max(share * room, room - theirs)
        if mine >= lim.v_wheel_max * H and room > (lim.v_wheel_max + abs(pv)) * H:
            continue  # neither 2 nor 3 can bind within the hold time
        phi = math.atan2(dy, dx)
        left = max(0.0, H - ages.get(pid, 0.0))  # what is left of its hold time
        track = None
        if pv != 0.0 and left > 0.0:
            track = tuple(integrate_unicycle(p, pv, pw, min(tau, left))[:2] for tau in times)
        recede = pv * math.cos(wrap_angle(p.yaw - phi))
        out.append(_Near(phi, d0, mine, floor, recede, abs(pv), p.yaw, track))
    return out


def _bound(ego: Pose, s: float, omega: float, near: list[_Near], H: float, lim: Limits) -> float:
    """The largest speed [m/s] in direction s (+1 forward, -1 back) at turn rate omega that
    keeps the wheels and constraint 2 to every peer (closed form)."""
    speed = lim.v_wheel_max - 0.5 * abs(omega) * lim.wheel_base
    if speed <= 0.0:
        return 0.0
    for n in near:
        if n.room >= speed * H:
            continue  # out of reach at this speed
        g = _approach(ego.yaw, s, omega, n.phi, H)
        if g * speed > n.room:
            speed = n.room / g
    return speed


def _held_margin(ego: Pose, v: float, omega: float, near: list[_Near], H: float) -> float:
    """The smallest distance minus floor [m] between the arc held for H and every peer's held
    command (constraint 3); inf without one."""
    worst = math.inf
    for n in near:
        if n.track is None:
            continue
        for j, (bx, by) in enumerate(n.track, start=1):
            x, y, _ = integrate_unicycle(ego, v, omega, H * j / SAFETY_SAMPLES)
            worst = min(worst, math.hypot(x - bx, y - by) - n.floor)
    return worst


def _keeps(ego: Pose, v: float, omega: float, near: list[_Near], H: float, lim: Limits) -> bool:
    if v != 0.0 and abs(v) > _bound(ego, math.copysign(1.0, v), omega, near, H, lim) + 1e-12:
        return False
    return _held_margin(ego, v, omega, near, H) >= -1e-9


def _nearest(ego: Pose, want: Twist, near: list[_Near], H: float, lim: Limits) -> Twist:
    """The command keeping 1-3 nearest to ``want`` in wheel speeds (see :func:`safety_filter`);
    the one that keeps the most distance to a held command when none keeps 3."""
    w_max = 2.0 * lim.v_wheel_max / lim.wheel_base
    half = TURN_WEIGHT
    omegas = {max(-w_max, min(w_max, want.omega))}
    for f in OMEGA_GRID:
        omegas.update((f * w_max, -f * w_max))
    cands = []
    for w in omegas:
        fwd = _bound(ego, 1.0, w, near, H, lim)
        back = _bound(ego, -1.0, w, near, H, lim)
        v = min(max(want.v, -back), fwd)
        cands.append(((v - want.v) ** 2 + (half * (w - want.omega)) ** 2, v, w, fwd, back))
    cands.sort()
    held = any(n.track is not None for n in near)
    if not held:
        _, v, w, _, _ = cands[0]
        return Twist(v, w)
    best: tuple[float, float, float] | None = None
    for cost, v, w, _, _ in cands:
        if best is not None and cost >= best[0]:
            break  # a slower speed only costs more
        for i in range(SPEED_STEPS, -1, -1):
            vi = v * i / SPEED_STEPS
            if _held_margin(ego, vi, w, near, H) >= -1e-9:
                c = (vi - want.v) ** 2 + (half * (w - want.omega)) ** 2
                if best is None or c < best[0]:
                    best = (c, vi, w)
                break
    if best is not None:
        return Twist(best[1], best[2])
    # no command keeps 3: the one that keeps the most distance (turn away, back out)
    flee = max(
        (_held_margin(ego, v, w, near, H), v, w)
        for _, _, w, fwd, back in cands
        for v in (fwd, -back, 0.0)
    )
    return Twist(flee[1], flee[2])


def _blocker(ego: Pose, law: Twist, near: list[_Near], H: float, v: float) -> _Near | None:
    """The peer that binds the law's arc hardest, if it leaves less than BLOCKED of the law's
    speed v and does not drive away from ego at RECEDING v or more; None otherwise."""
    worst, who = math.inf, None
    for n in near:
        g = _approach(ego.yaw, 1.0, law.omega, n.phi, H)
        allowed = math.inf if g <= 1e-12 else n.room / g
        if allowed < worst:
            worst, who = allowed, n
    if who is None or worst >= BLOCKED * v or who.recede >= RECEDING * v:
        return None
    return who


def _detour(ego: Pose, law: Twist, n: _Near, radius: float, T: float, lim: Limits) -> Twist:
    """The law's speed along the tangent from ego to the circle of radius d_s + DETOUR_MARGIN
    round the blocking peer (along the circle's tangent once inside it), turning to that heading
    within the period. On the side the law turns to (its chord over T against the peer's
    bearing); on the peer's right as ego sees it (the right-hand rule, which both robots of a
    pair apply alike) when the law heads within STRAIGHT_AT of the peer, when the peer comes at
    ego (APPROACHING), or when it drives abreast of ego (ABREAST, STANDING): head on both keep
    right and pass; abreast, the one on the right draws ahead and the one on the left drops
    behind. Full speed within 45 deg of the heading, none beyond 90 deg (turn first)."""
    side = wrap_angle(ego.yaw + 0.5 * law.omega * T - n.phi)  # > 0: the law passes on the left
    bearing = abs(wrap_angle(n.phi - ego.yaw))
    abreast = ABREAST < bearing < math.pi - ABREAST and abs(wrap_angle(n.yaw - ego.yaw)) < ABREAST
    coming = -n.recede >= APPROACHING * law.v
    if coming or abs(side) < STRAIGHT_AT or (abreast and n.speed >= STANDING):
        left = False  # the right-hand rule
    else:
        left = side > 0.0
    off = math.asin(min(1.0, (radius + DETOUR_MARGIN) / n.d0))
    aim = n.phi + off if left else n.phi - off
    alpha = wrap_angle(aim - ego.yaw)
    a = abs(alpha)
    taper = 1.0 if a <= math.pi / 4.0 else max(0.0, (math.pi / 2.0 - a) / (math.pi / 4.0))
    return _wheels(Twist(law.v * taper, alpha / T), lim)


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
