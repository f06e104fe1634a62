"""The leader's reference: speed law, smoothing, arc fitting and closed-loop path following.

Chen et al., Sec. 3.1: the leader's path is a sequence of circular arcs (piecewise-constant
curvature k_p), its desired speed falls with |k_p| (eq 4) and changes smoothly (eq 5), and a
desired path is fitted by arcs whose curvature is bounded by k_max (eqs 6-8). The leader's speed
is also capped so that the outermost follower can keep its slot within its own wheel limits,
with a margin left to close errors ("the speed of the group may be immolated", Sec. 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from formation.agents.core import Limits, Pose, Slot, Twist, wrap_angle
from formation.agents.geometry import integrate_unicycle, path_coords, path_heading, path_point
from formation.agents.laws import saturate


def desired_speed(k_p: float, v_p_max: float) -> float:
    """Eq 4: v^_p = 2 v_pmax / (1 + e^{|k_p|})  [m/s]; k_p [1/m], v_p_max [m/s]."""
    return 2.0 * v_p_max / (1.0 + math.exp(abs(k_p)))


def smoothing_profile(alpha: float) -> float:
    """The transition factor alpha^2 (4 - 3 alpha) of eq 5, alpha in [0, 1] (1 at alpha = 1).

    As printed it overshoots by 5.3 % at alpha = 8/9; the speed cap is applied after it.
    """
    a = min(max(alpha, 0.0), 1.0)
    return a * a * (4.0 - 3.0 * a)


def smoothed_speed(v_o: float, v_hat: float, m_i: int, m: int) -> float:
    """Eq 5: v_p = v_o + (v^_p - v_o) alpha_i^2 (4 - 3 alpha_i), alpha_i = m_i/m  [m/s]."""
    if m <= 0 or m_i >= m:
        return v_hat
    return v_o + (v_hat - v_o) * smoothing_profile(m_i / m)


def speed_cap(k_p: float, outer_offset: float, limits: Limits, margin: float) -> float:
    """Leader speed [m/s] at which the outermost follower keeps its slot within wheel limits.

    A follower at offset |outer_offset| [m] outside an arc of curvature k_p [1/m] drives
    v_p (1 + |k_p| |d|) with curvature |k_p|/(1 + |k_p| |d|); its outer wheel then runs at
    v_p (1 + |k_p| |d| + |k_p| b/2). The cap keeps that below margin * v_wheel_max, leaving
    (1 - margin) of the speed range to close formation errors.
    """
    k = abs(k_p)
    return margin * limits.v_wheel_max / (1.0 + k * abs(outer_offset) + 0.5 * k * limits.wheel_base)


def member_speed_bound(k_p: float, d_q: float, limits: Limits, margin: float) -> float:
    """Leader speed [m/s] at which a member at offset d_q [m] keeps its slot on curvature k_p.

    On the parallel curve at offset d_q (> 0 right) of an arc of curvature k_p [1/m] the member
    drives v_p |1 + k_p d_q| with curvature k_p/(1 + k_p d_q); its outer wheel runs at
    v_p (|1 + k_p d_q| + |k_p| b/2). Bounded by margin * its own v_wheel_max [m/s]. The
    leader itself is the member at d_q = 0. With one set of limits and the outer offset this
    is :func:`speed_cap`; per member it is the group's speed "its slowest member can hold on
    its own radius" (heterogeneous limits, Sec. 2: "the speed of group may be immolated").
    """
    k = abs(k_p)
    return margin * limits.v_wheel_max / (abs(1.0 + k_p * d_q) + 0.5 * k * limits.wheel_base)


@dataclass(frozen=True, slots=True)
class MemberView:
    """What the leader holds of one follower in a period: its slot and limits (scenario) and
    what it last reported (its status and state)."""

    slot: Slot
    limits: Limits
    age: float  # [s] age of its newest report (inf: none yet)
    degraded: str = "ok"  # its reported degradation level: "ok" | "stale" | "slow" | "stop"
    mode: str = "WAIT"  # its reported mode
    lag: float = 0.0  # [m] its reported spacing minus l_q (> 0: behind its slot)
    v: float = 0.0  # [m/s] its reported speed


@dataclass(frozen=True, slots=True)
class GroupParams:
    """When and how much the leader slows for its formation (Sec. 2)."""

    margin: float = 0.8  # share of each member's wheel speed range its slot may use
    stale_after: float = 2.0  # [s] a report older than this: slow down (FaultsConfig's)
    stop_after: float = 8.0  # [s] a report older than this: stop (FaultsConfig's)
    stale_share: float = 0.5  # share of the speed while a follower is stale
    lag_band: float = 0.5  # [m] spacing error above which a follower at its limit lags
    at_limit: float = 0.9  # share of its speed bound at which a follower is "at its limit"
    catch_up: float = 0.2  # share by which the group goes slower than a lagging follower
    e_2: float = 0.5  # [m] permitted band of e(F) (Gains.e_2)
    error_floor: float = 0.3  # least share of the speed while e(F) grows out of its band


@dataclass(frozen=True, slots=True)
class GroupSpeed:
    """The leader's speed bounds for its formation in one period, and why."""

    v_cap: float  # [m/s] hard bound: every member can hold its slot within its wheels
    v_slow: float  # [m/s] soft bound from the followers' reports (reached through eq 5)
    reason: str  # "free" | "limits" | "lagging" | "error" | "stale" | "stopped"
    factor: float  # v bound / eq 4's speed, in [0, 1]


REASONS = ("free", "limits", "lagging", "error", "stale", "stopped")


def group_speed(
    k_p: float,
    v_hat: float,
    leader_limits: Limits,
    members: Mapping[str, MemberView],
    e_F: float | None,
    e_F_prev: float | None,
    params: GroupParams = GroupParams(),  # noqa: B008 - frozen, immutable default
) -> GroupSpeed:
    """The group's speed on an arc of curvature k_p [1/m] (Sec. 2: the leader considers "the
    movement characters of the whole formation"); v_hat [m/s] is eq 4's speed.

    - limits: :func:`member_speed_bound` of every member (the leader at d_q = 0, margin 1);
    - stopped: a follower not heard for ``stop_after``, or reporting "slow"/"stop" or STOP:
      0; stale: not heard for ``stale_after`` or reporting "stale": ``stale_share`` of it;
    - lagging: a follower behind its slot by more than ``lag_band`` and at ``at_limit`` of its
      speed bound: the group goes (1 - catch_up) times the leader speed that follower's speed
      stands for on its radius, v_i / |1 + k_p d_q|;
    - error: e(F) [m] out of its band and growing: the speed scaled by e_2/e(F), not below
      ``error_floor``.
    The slowest bound gives the reason; factor = bound / v_hat.
    """
    cap = member_speed_bound(k_p, 0.0, leader_limits, 1.0)
    for m in members.values():
        cap = min(cap, member_speed_bound(k_p, m.slot.d_q, m.limits, params.margin))
    reason = "limits" if cap < v_hat - 1e-9 else "free"
    v = min(v_hat, cap)
    slow, why = v, reason
    for m in members.values():
        if m.age > params.stop_after or m.degraded in ("slow", "stop") or m.mode == "STOP":
            bound, r = 0.0, "stopped"
        elif m.age > params.stale_after or m.degraded == "stale":
            bound, r = params.stale_share * v, "stale"
        else:
            ratio = abs(1.0 + k_p * m.slot.d_q)
            own = member_speed_bound(k_p, m.slot.d_q, m.limits, 1.0) * ratio  # its own speed
            if m.lag > params.lag_band and m.v >= params.at_limit * own:
                bound, r = (1.0 - params.catch_up) * m.v / max(ratio, 1e-6), "lagging"
            else:
                continue
        if bound < slow - 1e-9:
            slow, why = bound, r
    if e_F is not None and e_F_prev is not None and e_F > params.e_2 and e_F > e_F_prev + 1e-6:
        bound = v * max(params.error_floor, params.e_2 / e_F)
        if bound < slow - 1e-9:
            slow, why = bound, "error"
    factor = 0.0 if v_hat <= 0.0 else min(1.0, slow / v_hat)
    return GroupSpeed(cap, slow, why, factor)


@dataclass(frozen=True, slots=True)
class ArcSegment:
    """A circular arc of the leader's path: length [m] and signed curvature [1/m] (k > 0 left)."""

    length: float  # [m]
    k: float  # [1/m]


@dataclass(frozen=True, slots=True)
class LeaderPlan:
    """The leader's reference path: a start pose and a sequence of arcs by arc length."""

    start: Pose
    segments: tuple[ArcSegment, ...]

    @classmethod
    def from_schedule(cls, start: Pose, segments: Sequence[ArcSegment]) -> LeaderPlan:
        """A plan from a piecewise-constant curvature schedule (sequence of arcs)."""
        segs = tuple(segments)
        if not segs or any(s.length <= 0.0 for s in segs):
            raise ValueError("a plan needs at least one segment, each of length > 0")
        return cls(start, segs)

    @classmethod
    def from_waypoints(
        cls,
        start: Pose,
        waypoints: Sequence[tuple[float, float]],
        k_max: float,
        samples_per_arc: int = 2,
        look_ahead: int = 1,
    ) -> LeaderPlan:
        """A plan from waypoints, fitted by arcs of |k| <= k_max (eqs 6-8, :func:`fit_arcs`).

        Two samples per arc: with more, the greedy tangent-continuous fit drifts from sampled
        curves; one group of look-ahead in eq 8's cost keeps the fit from swinging +-k_max
        after a hairpin (both measured on the built-in ``waypoints``: the arc-fitting block of
        docs/control-extensions.md, regenerated by ``python3 dev.py figures``).
        """
        pts = [(start.x, start.y), *waypoints]
        return cls.from_schedule(
            start,
            fit_arcs(
                pts,
                k_max,
                start_heading=start.yaw,
                samples_per_arc=samples_per_arc,
                look_ahead=look_ahead,
            ),
        )

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return sum(s.length for s in self.segments)

    def locate(self, s: float) -> tuple[int, float, Pose]:
        """(segment index, arc length at its start [m], pose at its start) containing s [m]."""
        pose = self.start
        s0 = 0.0
        for i, seg in enumerate(self.segments):
            if s < s0 + seg.length or i == len(self.segments) - 1:
                return i, s0, pose
            pose = _advance(pose, seg.k, seg.length)
            s0 += seg.length
        raise AssertionError("unreachable")

    def curvature_at(self, s: float) -> float:
        """Planned curvature [1/m] at arc length s [m]."""
        return self.segments[self.locate(s)[0]].k

    def pose_at(self, s: float) -> Pose:
        """Planned pose at arc length s [m] (clamped to [0, length])."""
        s = min(max(s, 0.0), self.length)
        i, s0, pose = self.locate(s)
        return _advance(pose, self.segments[i].k, s - s0)


def _advance(pose: Pose, k: float, length: float) -> Pose:
    x, y, yaw = integrate_unicycle(pose, 1.0, k, length)
    return Pose(x, y, yaw)


# --- Eqs 6-8: arc fitting -----------------------------------------------------------------


def sample_count(l_k: float, curvatures: Sequence[float], k_floor: float = 1e-3) -> int:
    """Eq 6: N >= 5 l_k / (pi mean(1/k_i)); |k_i| is floored at k_floor [1/m] (straight parts)."""
    radii = [1.0 / max(abs(k), k_floor) for k in curvatures] or [1.0 / k_floor]
    return max(2, math.ceil(5.0 * l_k / (math.pi * (sum(radii) / len(radii)))))


def _polyline_curvatures(pts: Sequence[tuple[float, float]]) -> list[float]:
    ks = []
    for a, b, c in zip(pts, pts[1:], pts[2:], strict=False):
        ab = math.dist(a, b)
        bc = math.dist(b, c)
        ca = math.dist(c, a)
        cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        den = ab * bc * ca
        ks.append(2.0 * cross / den if den > 0.0 else 0.0)
    return ks


def _resample(pts: Sequence[tuple[float, float]], n: int) -> list[tuple[float, float]]:
    cum = [0.0]
    for a, b in zip(pts, pts[1:], strict=False):
        cum.append(cum[-1] + math.dist(a, b))
    total = cum[-1]
    out = []
    j = 0
    for i in range(n):
        s = total * i / (n - 1)
        while j < len(pts) - 2 and cum[j + 1] < s:
            j += 1
        seg = cum[j + 1] - cum[j]
        u = 0.0 if seg <= 0.0 else (s - cum[j]) / seg
        a, b = pts[j], pts[j + 1]
        out.append((a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])))
    return out


def arc_cost(pose: Pose, k: float, samples: Sequence[tuple[float, float]]) -> float:
    """Eq 8 for one arc: sum of squared polar-radius deviations of the samples from the arc.

    The deviation of a sample from the arc of curvature k through ``pose`` is its offset
    |rho - 1/|k|| (eq 14), continuous through k = 0 (then the distance to the line).
    """
    return sum(path_coords(pose, k, x, y)[1] ** 2 for x, y in samples)


def _golden_min(f, lo: float, hi: float, iters: int = 60) -> float:
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return 0.5 * (a + b)


def fit_arcs(
    waypoints: Sequence[tuple[float, float]],
    k_max: float,
    *,
    start_heading: float | None = None,
    samples_per_arc: int = 5,
    look_ahead: int = 0,
) -> tuple[ArcSegment, ...]:
    """Fit a path given by waypoints [m] with tangent-continuous arcs of |k| <= k_max (eqs 6-8).

    The path is resampled into N points (eq 6, at least the number of waypoints), cut into h
    groups of ``samples_per_arc`` samples, and each group is fitted by the arc from the end of
    the previous one (same heading) whose curvature in [-k_max, k_max] minimises J of eq 8
    (eq 7, a bounded 1-D least-squares problem). The first sample is the start of the curve;
    the last group's arc is the one tangent to the previous arc that passes through the last
    sample (eqs 7-8 "first and last sampling points on the fitting curves"), when its
    curvature is within k_max; otherwise the bounded least-squares arc. Each arc ends at the
    foot of its last sample.
    """
    if len(waypoints) < 2:
        raise ValueError("need at least two waypoints")
    pts = [tuple(map(float, p)) for p in waypoints]
    l_k = sum(math.dist(a, b) for a, b in zip(pts, pts[1:], strict=False))
    n = max(sample_count(l_k, _polyline_curvatures(pts)), len(pts), samples_per_arc + 1)
    samples = _resample(pts, n)
    heading = (
        start_heading
        if start_heading is not None
        else math.atan2(samples[1][1] - samples[0][1], samples[1][0] - samples[0][0])
    )
    pose = Pose(samples[0][0], samples[0][1], heading)
    segs: list[ArcSegment] = []
    i = 1
    while i < len(samples):
        group = samples[i : i + samples_per_arc]
        last_group = i + samples_per_arc >= len(samples)
        if last_group:
            group = samples[i:]
            end = group[-1]
            bx, by = _body(pose, end)
            k_exact = 2.0 * by / (bx * bx + by * by)
            k = k_exact if abs(k_exact) <= k_max else _bounded_fit(pose, group, k_max)
        else:
            # with look_ahead, eq 8's cost also over the next groups' samples: an arc fitted to
            # its own samples only overcorrects the heading it leaves (the next swing +-k_max)
            k = _bounded_fit(pose, samples[i : i + (1 + look_ahead) * samples_per_arc], k_max)
        length = path_coords(pose, k, group[-1][0], group[-1][1])[0]
        if length > 1e-9:
            segs.append(ArcSegment(length, k))
            x, y = path_point(pose, k, length, 0.0)
            pose = Pose(x, y, path_heading(pose, k, length))
        i += len(group)
    return tuple(segs)


def _body(pose: Pose, p: tuple[float, float]) -> tuple[float, float]:
    dx, dy = p[0] - pose.x, p[1] - pose.y
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return dx * c + dy * s, -dx * s + dy * c


def _bounded_fit(pose: Pose, group: Sequence[tuple[float, float]], k_max: float) -> float:
    return _golden_min(lambda k: arc_cost(pose, k, group), -k_max, k_max)


# --- Closed-loop path following -----------------------------------------------------------


def _project(seg_pose: Pose, k: float, pose: Pose, near: float) -> tuple[float, float]:
    """(arc length, lateral error) of pose on an arc, the arc length unwrapped nearest ``near``.

    On an arc longer than half a circle the polar angle wraps; the nearest turn is taken.
    """
    sigma, e_y = path_coords(seg_pose, k, pose.x, pose.y)
    if k != 0.0:
        lap = 2.0 * math.pi / abs(k)
        sigma += lap * round((near - sigma) / lap)
    return sigma, e_y


@dataclass(frozen=True, slots=True)
class LeaderMemory:
    """What the leader carries from one period to the next (eq 5 transition, progress)."""

    s: float  # [m] arc length reached on the plan
    v: float  # [m/s] speed commanded in the last period
    v_o: float  # [m/s] speed at the start of the current transition (eq 5)
    v_hat: float  # [m/s] target of the current transition
    m_i: int  # steps into the current transition (eq 5)

    @classmethod
    def initial(cls, v: float = 0.0) -> LeaderMemory:
        """At the start of the plan, at speed v [m/s] (from rest by default)."""
        return cls(s=0.0, v=v, v_o=v, v_hat=v, m_i=0)


@dataclass(frozen=True, slots=True)
class LeaderParams:
    """Parameters of the leader's speed law and path following."""

    v_p_max: float | None = None  # [m/s] eq 4 numerator; None: the robot's v_max
    margin: float = 0.8  # share of the wheel speed range the formation may use (speed cap)
    m_smooth: int = 5  # m of eq 5: periods of a speed transition
    k_y: float = 0.3  # [1/m^2] curvature correction per metre of lateral error
    k_psi: float = 1.0  # [1/m] curvature correction per radian of heading error
    a_stop: float = 0.2  # [m/s^2] deceleration of the stop at the end of the plan


@dataclass(frozen=True, slots=True)
class LeaderOutput:
    """One period of the leader: its command, memory, curvature and progress."""

    twist: Twist  # the command applied over the period (published as (v, omega))
    memory: LeaderMemory
    curvature: float  # [1/m] omega/v of the command (the planned k_p near the path)
    s: float  # [m] arc length reached on the plan
    done: bool  # the end of the plan is reached
    group: GroupSpeed | None = None  # the formation's bounds of this period, if asked for


def leader_step(
    plan: LeaderPlan,
    pose: Pose,
    memory: LeaderMemory,
    limits: Limits,
    dt: float,
    outer_offset: float,
    params: LeaderParams = LeaderParams(),  # noqa: B008 - frozen, immutable default
    group: Callable[[float, float], GroupSpeed] | None = None,
) -> LeaderOutput:
    """The leader's command for the next period dt [s] (Sec. 3.1, eqs 4-5).

    Closed loop: the measured pose is projected on the plan (arc length s, lateral error e_y
    [m, > 0 right] and heading error e_psi [rad]); the commanded curvature is the planned k_p
    plus k_y e_y - k_psi e_psi; the speed is eq 4 at the planned curvature, capped by
    :func:`speed_cap` for the outermost offset [m], smoothed by eq 5 and limited so that the
    leader stops at the end of the plan with deceleration ``params.a_stop``, halving the
    remaining distance each period at the end. omega = k v, then both wheels are kept within limits
    (:func:`agents.laws.saturate` keeps the curvature).
    """
    s_prev = memory.s
    i, s0, seg_pose = plan.locate(s_prev)
    sigma, e_y = _project(seg_pose, plan.segments[i].k, pose, s_prev - s0)
    # Walk forward over segment boundaries (the projection may have passed one or more).
    while sigma > plan.segments[i].length and i < len(plan.segments) - 1:
        seg = plan.segments[i]
        x, y = path_point(seg_pose, seg.k, seg.length, 0.0)
        seg_pose = Pose(x, y, path_heading(seg_pose, seg.k, seg.length))
        s0 += seg.length
        i += 1
        sigma, e_y = _project(seg_pose, plan.segments[i].k, pose, 0.0)
    s = max(s_prev, s0 + sigma)
    k_plan = plan.segments[i].k
    remaining = plan.length - s
    if remaining <= 1e-3:
        mem = LeaderMemory(s=s, v=0.0, v_o=0.0, v_hat=0.0, m_i=0)
        return LeaderOutput(Twist(0.0, 0.0), mem, k_plan, s, True)
    e_psi = wrap_angle(pose.yaw - path_heading(seg_pose, k_plan, sigma))
    v_p_max = limits.v_max if params.v_p_max is None else params.v_p_max
    if group is None:
        cap = speed_cap(k_plan, outer_offset, limits, params.margin)
        v_target = min(desired_speed(k_plan, v_p_max), cap)
        gs = None
    else:  # the formation's bounds (group_speed): hard by the limits, soft by the reports
        v_hat = desired_speed(k_plan, v_p_max)
        gs = group(k_plan, v_hat)
        cap = gs.v_cap
        v_target = min(v_hat, cap, gs.v_slow)
    if abs(v_target - memory.v_hat) > 1e-9:
        v_o, m_i = memory.v, 1  # a new transition (eq 5) from the current speed
    else:
        v_o, m_i = memory.v_o, memory.m_i + 1
    v = smoothed_speed(v_o, v_target, m_i, params.m_smooth)
    # The printed profile overshoots by 5.3 %; never above the target of a rising transition.
    # and the cap is a hard bound from the first period on the new arc.
    v = min(v, max(v_target, v_o), cap)
    # Stop at the end with deceleration a_stop, then halve the remaining distance each period:
    # a follower that sees the leader one period late (predict_leader) predicts it at the
    # speed of the previous period, so the speed must not drop to 0 in one period.
    v = max(0.0, min(v, 0.5 * remaining / dt, math.sqrt(2.0 * params.a_stop * remaining)))
    k_cmd = k_plan + params.k_y * e_y - params.k_psi * e_psi
    twist = saturate(Twist(v, k_cmd * v), limits)
    mem = LeaderMemory(s=s, v=twist.v, v_o=v_o, v_hat=v_target, m_i=m_i)
    return LeaderOutput(twist, mem, k_cmd, s, False, gs)
