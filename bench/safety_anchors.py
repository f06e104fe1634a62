"""The anchors the safety layer (agents.safety) is measured against, with its signature, for
bench/bench_safety.py (docs/control-extensions.md, the safety layer):

- ``filter_9566bf9``: the layer as it was at 9566bf9 (forward speed only), verbatim;
- ``cbf_filter``: the Robotarium's barrier certificates for unicycles (Wang, Ames, Egerstedt,
  "Safety Barrier Certificates for Collisions-Free Multirobot Systems", IEEE T-RO 2017): a
  decentralized control-barrier-function QP on a point PROJECTION ahead of the wheel axle, as
  the Robotarium's ``create_unicycle_barrier_certificate`` does: the point's velocity u = (v
  cos theta - l omega sin theta, v sin theta + l omega cos theta); for every peer
  h = |p_i - p_j|^2 - D^2 (D = d_s + 2 l, so that the centres keep d_s), each robot takes half:
  -2 (p_i - p_j).u_i <= CBF_GAIN h^3 / 2; min |u - u_law|^2 with |u| <= v_wheel_max;
- ``orca_filter``: ORCA (van den Berg, Guy, Lin, Manocha, "Reciprocal n-body collision
  avoidance", 2011) on the same point: holonomic agents of combined radius D, time horizon
  ORCA_TAU, each taking half of the velocity change u; the velocity nearest to the law's in
  the half-planes and the speed disc; where they leave nothing, the half-planes are relaxed
  together by the least amount that leaves a velocity (ORCA's 3-D programme, by bisection).

Both QPs have two variables and a handful of constraints: :func:`qp2` solves them exactly by
hand (the optimum has at most two active constraints), so no solver package is needed.
Both are continuous-time designs, here held for the period T as the agents hold commands.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from formation.agents.core import Limits, Pose, Twist, wrap_angle  # noqa: F401
from formation.agents.geometry import integrate_unicycle
from formation.agents.safety import _approach, _shares

OLD_RADIUS = 1.2
OLD_SLOW = 2.0
PROJECTION = 0.25  # [m] l: the point ahead of the axle (a footprint radius)
CBF_GAIN = 1.0  # [1/(s m^4)] gamma of the cubic class-K function (the Robotarium's form)
ORCA_TAU = 2.0  # [s] ORCA's time horizon (the hold time)
DISC = 12  # sides of the polygon for the speed disc |u| <= v_max


def qp2(
    u0: tuple[float, float], rows: list[tuple[float, float, float]]
) -> tuple[float, float] | None:
    """argmin |u - u0|^2 over a.u <= b for (a_x, a_y, b) in rows, exactly; None if empty.

    In two variables the optimum lies where at most two constraints are active: u0 itself,
    its projection on one line, or the crossing of two lines; the nearest feasible one wins."""

    def ok(u):
        return all(ax * u[0] + ay * u[1] <= b + 1e-9 for ax, ay, b in rows)

    if ok(u0):
        return u0
    best, cands = None, []
    for ax, ay, b in rows:
        nn = ax * ax + ay * ay
        if nn == 0.0:
            continue
        s = (ax * u0[0] + ay * u0[1] - b) / nn
        cands.append((u0[0] - s * ax, u0[1] - s * ay))
    for i, (a1, b1, c1) in enumerate(rows):
        for a2, b2, c2 in rows[i + 1 :]:
            det = a1 * b2 - a2 * b1
            if abs(det) < 1e-12:
                continue
            cands.append(((c1 * b2 - c2 * b1) / det, (a1 * c2 - a2 * c1) / det))
    for u in cands:
        if ok(u):
            d = (u[0] - u0[0]) ** 2 + (u[1] - u0[1]) ** 2
            if best is None or d < best[0]:
                best = (d, u)
    return None if best is None else best[1]


def _disc(v_max: float) -> list[tuple[float, float, float]]:
    # the circumscribed polygon would leave the disc; the inscribed one keeps within it
    r = v_max * math.cos(math.pi / DISC)
    return [
        (math.cos(2 * math.pi * k / DISC), math.sin(2 * math.pi * k / DISC), r) for k in range(DISC)
    ]


def _point(p: Pose, l: float) -> tuple[float, float]:
    return p.x + l * math.cos(p.yaw), p.y + l * math.sin(p.yaw)


def _si(p: Pose, v: float, w: float, l: float) -> tuple[float, float]:
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    return v * c - l * w * s, v * s + l * w * c


def _uni(p: Pose, u: tuple[float, float], l: float, lim: Limits) -> Twist:
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    v, w = c * u[0] + s * u[1], (-s * u[0] + c * u[1]) / l
    need = abs(v) + 0.5 * abs(w) * lim.wheel_base
    f = 1.0 if need <= lim.v_wheel_max else lim.v_wheel_max / need
    return Twist(v * f, w * f)


def cbf_filter(
    ego,
    twist,
    others,
    radius=1.2,
    T=None,
    motion=None,
    own=None,
    hold=None,
    *,
    limits=None,
    **_ignored,
):
    """The Robotarium's unicycle barrier certificate (module docstring)."""
    lim = limits or Limits()
    l = PROJECTION
    D = radius + 2 * l
    pi = _point(ego, l)
    rows = _disc(lim.v_wheel_max)
    near = False
    for p in others.values():
        pj = _point(p, l)
        dx, dy = pi[0] - pj[0], pi[1] - pj[1]
        h = dx * dx + dy * dy - D * D
        if h > (2 * lim.v_wheel_max * 4.0) ** 2:
            continue
        near = True
        rows.append((-2 * dx, -2 * dy, 0.5 * CBF_GAIN * h**3))
    if not near:
        return twist, False
    u0 = _si(ego, twist.v, twist.omega, l)
    u = qp2(u0, rows)
    if u is None:
        return Twist(0.0, 0.0), True
    if u == u0:
        return twist, False
    return _uni(ego, u, l, lim), True


def orca_filter(
    ego,
    twist,
    others,
    radius=1.2,
    T=None,
    motion=None,
    own=None,
    hold=None,
    *,
    limits=None,
    **_ignored,
):
    """ORCA on the point ahead (module docstring), RVO2's computeNewVelocity line by line."""
    lim = limits or Limits()
    motion = motion or {}
    l = PROJECTION
    R = radius + 2 * l
    inv_tau, inv_step = 1.0 / ORCA_TAU, 1.0 / (T or 1.0)
    pa = _point(ego, l)
    va = _si(ego, *(own or (0.0, 0.0)), l)
    lines = []  # (direction, point): the permitted side is left of the direction
    for pid, p in others.items():
        pb = _point(p, l)
        vb = _si(p, *motion.get(pid, (0.0, 0.0)), l)
        rx, ry = pb[0] - pa[0], pb[1] - pa[1]
        dist2 = rx * rx + ry * ry
        if math.sqrt(dist2) > R + 2 * lim.v_wheel_max * ORCA_TAU:
            continue
        vx, vy = va[0] - vb[0], va[1] - vb[1]
        if dist2 > R * R:
            wx, wy = vx - inv_tau * rx, vy - inv_tau * ry
            w2 = wx * wx + wy * wy
            dot = wx * rx + wy * ry
            if dot < 0.0 and dot * dot > R * R * w2:  # the cut-off circle
                wl = math.sqrt(w2)
                nx, ny = wx / wl, wy / wl
                d = (ny, -nx)
                u = ((R * inv_tau - wl) * nx, (R * inv_tau - wl) * ny)
            else:  # a leg of the cone
                leg = math.sqrt(dist2 - R * R)
                if rx * wy - ry * wx > 0.0:
                    d = ((rx * leg - ry * R) / dist2, (rx * R + ry * leg) / dist2)
                else:
                    d = (-(rx * leg + ry * R) / dist2, -(-rx * R + ry * leg) / dist2)
                s = vx * d[0] + vy * d[1]
                u = (s * d[0] - vx, s * d[1] - vy)
        else:  # already nearer than R: out within one period
            wx, wy = vx - inv_step * rx, vy - inv_step * ry
            wl = math.hypot(wx, wy) or 1e-9
            nx, ny = wx / wl, wy / wl
            d = (ny, -nx)
            u = ((R * inv_step - wl) * nx, (R * inv_step - wl) * ny)
        lines.append((d, (va[0] + 0.5 * u[0], va[1] + 0.5 * u[1])))
    if not lines:
        return twist, False
    u0 = _si(ego, twist.v, twist.omega, l)

    def rows(relax: float):
        out = list(_disc(lim.v_wheel_max))
        for (dx, dy), (px, py) in lines:  # det(d, p - v) <= relax
            out.append((dy, -dx, dy * px - dx * py + relax))
        return out

    u = qp2(u0, rows(0.0))
    if u is None:  # ORCA's 3-D programme: the least relaxation of all the half-planes
        lo, hi = 0.0, 4.0 * lim.v_wheel_max
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if qp2(u0, rows(mid)) is None:
                lo = mid
            else:
                hi = mid
        u = qp2(u0, rows(hi)) or (0.0, 0.0)
    if u == u0:
        return twist, False
    return _uni(ego, u, l, lim), True


# --- the layer as it was at 9566bf9 (agents/safety.py), verbatim but for the names -----------


def filter_9566bf9(
    ego: Pose,
    twist: Twist,
    others: Mapping[str, Pose],
    radius: float = OLD_RADIUS,
    T: float | None = None,
    motion: Mapping[str, tuple[float, float]] | None = None,
    own: tuple[float, float] | None = None,
    hold: float | None = None,
    **_ignored,
) -> tuple[Twist, bool]:
    """Short-range collision avoidance: never close in on a peer nearer than ``radius`` [m].

    Only the forward speed is limited (the heading law keeps its intent); a peer behind the
    robot never stops it. Every robot runs it, the leader too, each on its own pose and its
    peers' poses predicted to now. Three stages:

    1. within OLD_SLOW of a peer ahead, the speed is scaled down linearly to 0 at ``radius``;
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
       is further cut (in steps of 1/OLD_STEPS) until the arc held for ``hold`` keeps floor
       or more, sampled OLD_SAMPLES times, to the peer going on along its last ``motion``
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
        if dist >= OLD_SLOW or dist == 0.0:
            continue
        # closing rate per unit forward speed: cosine of the bearing of the peer
        closing = math.cos(wrap_angle(math.atan2(dy, dx) - ego.yaw))
        if v * closing <= 0.0:
            continue
        if dist <= radius:
            v_allowed = 0.0
        else:
            v_allowed = abs(v) * (dist - radius) / (OLD_SLOW - radius)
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


OLD_STEPS = 16  # fractions of the speed tried by the held-command stage
OLD_SAMPLES = 16  # samples of the distance over the hold time


OLD_SHARE_FLOOR = 0.05  # [m/s] approach rate every robot's share is computed with at least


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
    times = [T * j / OLD_SAMPLES for j in range(1, OLD_SAMPLES + 1)]
    tracks = [
        ([integrate_unicycle(p, pv, pw, tau)[:2] for tau in times], floor)
        for p, pv, pw, floor in near
    ]

    def keeps(i: int) -> bool:
        mine = [integrate_unicycle(ego, v * i / OLD_STEPS, omega, tau)[:2] for tau in times]
        return all(
            math.dist(a, b) >= floor - 1e-9
            for track, floor in tracks
            for a, b in zip(mine, track, strict=True)
        )

    if keeps(OLD_STEPS):
        return v
    lo, hi = 0, OLD_STEPS  # bisection: keeps(lo) assumed (standing), not keeps(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if keeps(mid):
            lo = mid
        else:
            hi = mid
    return v * lo / OLD_STEPS
