"""The follower laws: heading alignment, OTR, SDR and the dynamic framework that switches them.

Chen et al., Sec. 3.3 (eqs 14-21) and Fig. 2. Each period a follower

1. turns its initial heading to the desired formation orientation (Sec. 3.3, mode "ALIGN");
2. chooses OTR (offset regulation) or SDR (spacing distance regulation) by Fig. 2: SDR while
   e(F) < e_2; otherwise OTR when k_l e(l) - k_d e(d) < e_1 and SDR when it is >= e_1;
3. computes the law's command in the leader's path frame (agents.geometry), which is the
   formation frame of eq 1 where O is finite and its continuous limit on straight segments;
4. saturates it to the wheel limits keeping its curvature.

The printed laws are kept verbatim (``otr_printed``, ``sdr_printed``, ``theta_d_printed``) for
comparison; the laws used in closed loop are their continuous extensions, each documented in
docs/control-extensions.md (X3-X11) and tested to agree with the printed law where that is
defined. Everything here is pure: times and periods are arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from formation.agents.core import Gains, LeaderState, Limits, Pose, Slot, Twist, wrap_angle
from formation.agents.geometry import (
    body_coords,
    formation_frame,
    integrate_unicycle,
    path_coords,
    path_heading,
    path_point,
    polar,
    sinc,
)

MODES = ("ALIGN", "OTR", "SDR")
# A follower ahead of its target, within YIELD_PATH of the leader's path (in the way of the
# leader behind it: the default d_s 1.2 m and a margin) and farther than YIELD_BAND off its own
# lateral line, yields to that line instead of waiting (pursue, issue 28)
YIELD_PATH = 1.5  # [m]
YIELD_BAND = 0.3  # [m]


def sign(x: float) -> float:
    """sign(x) of the paper: -1, 0 or 1."""
    return (x > 0.0) - (x < 0.0)


# --- Printed laws (verbatim, for comparison) ----------------------------------------------


def otr_printed(d: float, d_q: float, omega_p: float, r_n: float, k_1: float, k_2: float) -> Twist:
    """Eq 18 as printed: OTR (omega_f, v_f).

    omega_f = k_1 (d - d_q) + omega_p
    v_f = -k_1 k_2 sign(omega_p) (d - d_q)^2 + k_1 (d - d_q) R_n + omega_p R_n
          - k_2 sign(omega_p) (d - d_q) omega_p
    d, d_q [m]; omega_p [rad/s]; r_n = R_n [m]; k_1 [1/(m s)]; k_2 [-].
    """
    e = d - d_q
    s = sign(omega_p)
    omega_f = k_1 * e + omega_p
    v_f = -k_1 * k_2 * s * e * e + k_1 * e * r_n + omega_p * r_n - k_2 * s * e * omega_p
    return Twist(v_f, omega_f)


def spacing_recursion(l_d: float, l_q: float, r_1: float, r_2: float) -> float:
    """Eq 19: l_d <- (r_1 l_d + r_2 l_q) / (r_1 + r_2)  [m]."""
    return (r_1 * l_d + r_2 * l_q) / (r_1 + r_2)


def theta_d_printed(
    theta_p: float, rho_p: float, rho_d: float, l_d: float, omega_p: float
) -> float:
    """Eq 20 as printed: theta_d = theta_p + mu arccos((rho_p^2 + rho_d^2 - l_d^2)/(2 rho_p rho_d)).

    Raises ValueError when the arccos argument is outside [-1, 1] (the printed law is undefined).
    """
    mu = 1.0 if omega_p <= 0.0 else -1.0
    return theta_p + mu * math.acos((rho_p**2 + rho_d**2 - l_d**2) / (2.0 * rho_p * rho_d))


def sdr_printed(
    theta_d_hat: float, lambda_f: float, theta_f: float, rho_f: float, omega_p: float, T: float
) -> Twist:
    """Eq 21 as printed: SDR (omega_f, v_f), with eta = 0 if omega_p <= 0 else -1.

    omega_f = (theta^_d - lambda_f - pi/2 + eta pi) / T
    v_f = rho_f (theta^_d - lambda_f - pi/2 + eta pi) tan(theta^_d - theta_f) / T
    (no angle wrapping, as printed).
    """
    eta = 0.0 if omega_p <= 0.0 else -1.0
    turn = theta_d_hat - lambda_f - math.pi / 2.0 + eta * math.pi
    return Twist(rho_f * turn * math.tan(theta_d_hat - theta_f) / T, turn / T)


# --- Pieces of the extended laws -----------------------------------------------------------


def saturate(twist: Twist, limits: Limits) -> Twist:
    """Scale (v, omega) together so both wheels stay within v_wheel_max (keeps v/omega).

    Wheel speeds are v -+ omega b/2; the command's curvature, hence its path, is unchanged.
    """
    need = abs(twist.v) + 0.5 * abs(twist.omega) * limits.wheel_base
    if need <= limits.v_wheel_max or need == 0.0:
        return twist
    f = limits.v_wheel_max / need
    return Twist(twist.v * f, twist.omega * f)


def otr_gains(e_d: float, gains: Gains) -> tuple[float, float]:
    """(k_1, k_2) of eq 18: constant, or the paper's variable gains (Sec. 4), clipped to range.

    Variable: k_1 = 0.2 e^{-0.8 e(d)}, k_2 = 0.6 e^{0.7 e(d)}; ranges k_1 in [0, k_1_max],
    k_2 in [0, k_2_max] (the paper: [0, 1] and [0, 2]).
    """
    if gains.variable_gains:
        e = min(abs(e_d), 50.0)
        k_1, k_2 = 0.2 * math.exp(-0.8 * e), 0.6 * math.exp(0.7 * e)
    else:
        k_1, k_2 = gains.k_1, gains.k_2
    return min(max(k_1, 0.0), gains.k_1_max), min(max(k_2, 0.0), gains.k_2_max)


def framework_mode(e_F: float, e_d: float, e_l: float, gains: Gains) -> str:
    """Fig. 2: SDR while e(F) < e_2; else OTR if k_l e(l) - k_d e(d) < e_1 (c_2), else SDR (c_1)."""
    if e_F < gains.e_2:
        return "SDR"
    return "SDR" if gains.k_l * e_l - gains.k_d * e_d >= gains.e_1 else "OTR"


def _taper(alpha: float) -> float:
    # Full speed while the target is within 45 deg of the heading, none beyond 90 deg (turn first).
    a = abs(alpha)
    if a <= math.pi / 4.0:
        return 1.0
    return max(0.0, (math.pi / 2.0 - a) / (math.pi / 4.0))


def arc_to_point(ego: Pose, gx: float, gy: float, dt: float) -> Twist:
    """The one-period arc from the pose, tangent to its heading, that ends at G (Fig. 3).

    Chord c, bearing alpha of G from the heading: turn 2 alpha, length |c| alpha / sin(alpha);
    v = length/dt, omega = 2 alpha/dt. A target more than 45 deg off the heading lowers v
    by a factor tau (to none beyond 90 deg) and the turn to (1 + tau) alpha, so that the
    follower first turns to face G; continuous in alpha (X5).
    """
    bx, by = body_coords(ego, gx, gy)
    dist = math.hypot(bx, by)
    if dist < 1e-12:
        return Twist(0.0, 0.0)
    alpha = math.atan2(by, bx)
    taper = _taper(alpha)
    v = 0.0 if taper == 0.0 else taper * dist / sinc(alpha) / dt
    # Full arc: turn 2 alpha; when v is tapered to 0 the follower only turns to face G (alpha).
    return Twist(v, (1.0 + taper) * alpha / dt)


def slot_sigma(k: float, d_q: float, l_d: float) -> float:
    """Eq 20 in the path frame: arc length [m] (< 0: behind) of the slot at offset d_q, chord l_d.

    On the parallel curve at offset d_q, the point at chord l_d behind the leader satisfies
    l_d^2 = d_q^2 + (1 + k d_q) (2 sin(k sigma/2)/k)^2, so
    sigma = -(2/|k|) asin(|k| c/2) with c = sqrt((l_d^2 - d_q^2)/(1 + k d_q)) (-> -c as k -> 0).
    Equal to (theta_d - theta_p)/k of eq 20; the arccos argument of eq 20 leaves [-1, 1] exactly
    when c = 0 (l_d < |d_q|: beside the leader) or |k| c/2 > 1 (half a circle behind): both
    are clipped (docs/control-extensions.md, X4).
    """
    one_kd = max(1.0 + k * d_q, 1e-6)
    c = math.sqrt(max(l_d * l_d - d_q * d_q, 0.0) / one_kd)
    x = min(0.5 * abs(k) * c, 1.0)
    if x < 1e-6:
        return -c * (1.0 + x * x / 6.0)
    return -2.0 * math.asin(x) / abs(k)


# --- The printed form: the (v, omega) of eqs 18 and 21, held for one period -----------------


def _tanc(x: float) -> float:
    """tan(x)/x, continuous at 0."""
    if abs(x) < 1e-4:
        return 1.0 + x * x / 3.0
    return math.tan(x) / x


def otr_eq18(
    ego: Pose, leader: LeaderState, slot: Slot, gains: Gains
) -> tuple[Twist, float, float]:
    """OTR by eq 18 (with eqs 15-16), in the path frame; unsaturated. Returns (twist, k_1, k_2).

    omega_f = k_1 (d - d_q) + omega_p                                        (eq 18, row 1)
    v_f = sign(omega_p) [-k_1 k_2 sign(omega_p) e^2 + k_1 e R_n + omega_p R_n
          - k_2 sign(omega_p) e omega_p],  e = d - d_q, R_n = rho_f              (eq 18, row 2)
    i.e. the follower drives, at the polar rate omega_f, the arc of signed radius
    (1 + k d)/k - k_2 e about the centre O_f shifted by h_dot = -k_2 sign(omega_p) e (eqs 15-16).
    Changes the printed row cannot run without (docs/control-extensions.md, P1-P2):
    - P1 the factor sign(omega_p): as printed v_f = R_n omega_f < 0 on every clockwise turn
      (the follower would back along its arc); for omega_p > 0 it is the printed value;
    - P2 the k -> 0 limit: omega_p R_n sign(omega_p) = v_p (1 + k d) (exact for k != 0, and its
      limit on a straight), and the polar slip k_1 e R_n sign(omega_p) = k_1 e (1 + k d)/k,
      unbounded as k -> 0, uses k / max(k^2, 1/R_max^2) for 1/k (R_max = ``gains.r_n_max``):
      the printed value while rho_p <= R_max, 0 on a straight; the sign(omega_p)^2 factors of
      the other terms are their limit 1.
    sign(omega_p) is taken from the leader's curvature k (equal for v_p > 0; defined at rest).
    """
    k = leader.curvature
    _, d = path_coords(leader.pose, k, ego.x, ego.y)
    e = d - slot.d_q
    k_1, k_2 = otr_gains(e, gains)
    omega_f = k_1 * e + leader.omega
    one_kd = 1.0 + k * d
    inv_k = k / max(k * k, 1.0 / gains.r_n_max**2)  # P2: 1/k while rho_p <= R_max
    v_f = (
        leader.v * one_kd  # omega_p R_n sign(omega_p)
        + k_1 * e * abs(one_kd) * inv_k  # k_1 e R_n sign(omega_p): the polar slip
        - k_1 * k_2 * e * e  # -k_1 k_2 sign(omega_p)^2 e^2
        - k_2 * e * leader.omega  # -k_2 sign(omega_p)^2 e omega_p
    )
    return Twist(v_f, omega_f), k_1, k_2


def eq17_shorten(ego: Pose, leader: LeaderState, twist: Twist, dt: float) -> Twist:
    """Constraint 17, (theta_p - theta^_f) sign(omega_p) >= 0: G not ahead of the leader (P3).

    G is where the period's arc ends; theta^_f its polar angle, in the path frame its arc
    length sigma_G <= 0. If the command's arc would end ahead, it is shortened (v and omega
    scaled together: the same arc, so the same curvature) to end on the leader's polar ray;
    a follower already ahead waits.
    """

    def sigma_end(f: float) -> float:
        x, y, _ = integrate_unicycle(ego, twist.v * f, twist.omega * f, dt)
        return path_coords(leader.pose, leader.curvature, x, y)[0]

    if sigma_end(1.0) <= 0.0:
        return twist
    if sigma_end(0.0) > 0.0:
        return Twist(0.0, 0.0)
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if sigma_end(mid) <= 0.0:
            lo = mid
        else:
            hi = mid
    return Twist(twist.v * lo, twist.omega * lo)


def sdr_eq21(ego: Pose, leader: LeaderState, l_d: float, slot: Slot, dt: float) -> Twist:
    """SDR by eq 21 (with eqs 19-20), in the path frame; unsaturated.

    omega_f = (theta^_d - lambda_f - pi/2 + eta pi) / T                    (eq 21, row 1)
    v_f = rho_f (theta^_d - lambda_f - pi/2 + eta pi) tan(theta^_d - theta_f) / T  (row 2)
    theta^_d = theta_d + omega_p T, theta_d of eq 20 at the spacing l_d [m] of eq 19 and the
    desired radius rho_d of the slot's offset d_q. In the path frame theta_X = theta_p + k sigma_X,
    theta^_d - pi/2 + eta pi is the reference direction lambda_p + k sigma^_d, and
    sigma^_d = slot_sigma(k, d_q, l_d) + v_p T (X4). Changes (docs/control-extensions.md, P4-P6):
    - P4 the turn is wrapped to [-pi, pi) (as printed a turn of 2 pi - x instead of -x);
    - P5 rho_f tan(theta^_d - theta_f) = (|1 + k d_f|/|k|) tan(k dsigma), finite as k -> 0: its
      limit from the side omega_p <= 0, which the paper's eta and mu give k = 0, is -dsigma;
      the printed law flips the sign of the heading-error part of v_f between k -> 0+ and 0-;
    - P6 tan's argument, wrapped, is clipped to +-(pi/2 - 1e-3) (undefined at +-pi/2).
    """
    k = leader.curvature
    sigma_f, d_f = path_coords(leader.pose, k, ego.x, ego.y)
    sigma_hat = slot_sigma(k, slot.d_q, l_d) + leader.v * dt
    turn = wrap_angle(leader.pose.yaw + k * sigma_hat - ego.yaw)  # P4
    lim = 0.5 * math.pi - 1e-3
    dsig = sigma_hat - sigma_f
    dth = k * dsig  # theta^_d - theta_f
    if abs(dth) > lim:  # P6 (only where k != 0)
        dth = wrap_angle(dth)
        dth = max(-lim, min(lim, dth))
        dsig = dth / k
    # P5: rho_f tan(k dsigma) = |1 + k d_f| dsigma tanc(k dsigma) sign(k), sign(0) := -1
    rho_tan = abs(1.0 + k * d_f) * dsig * _tanc(dth) * (1.0 if k > 0.0 else -1.0)
    return Twist(rho_tan * turn / dt, turn / dt)


# --- Eqs 9-13 in the loop: the formation state carried across a curvature switch -----------


@dataclass(frozen=True, slots=True)
class CarriedState:
    """A follower's formation state s = (rho_p, rho_d, rho_f, theta_p, theta_d, theta_f) in the
    new frame O, carried from the old frame O~ by eqs 11-13 (Sec. 3.2), and its offset."""

    rho_p: float  # [m]
    rho_d: float  # [m]
    rho_f: float  # [m]
    theta_p: float  # [rad]
    theta_d: float  # [rad]
    theta_f: float  # [rad]
    d: float  # [m] offset by eq 14 from the carried rho_f, rho_p


def carry_state(
    ego: Pose, leader: Pose, k_old: float, k_new: float, slot: Slot, l_d: float
) -> CarriedState | None:
    """Eqs 9-13: the state in the old frame (leader pose, k_old) -> the new frame (k_new).

    The old frame's polar coordinates of the follower and of its desired position (eq 20 at
    spacing l_d [m], offset d_q) are mapped by eq 11 (leader), eq 13 (follower; X2's atan2 form
    of its angle) and eq 12 (desired position, printed). None where the eqs are undefined: a
    straight (k = 0, O at infinity) on either side, or no switch.
    """
    from formation.agents.geometry import (
        update_desired_polar_printed,
        update_follower_polar,
        update_leader_polar,
    )

    if abs(k_old) < 1e-6 or abs(k_new) < 1e-6 or abs(k_new - k_old) < 1e-12:
        return None
    old = formation_frame(leader, k_old)
    rho_f0, theta_f0 = polar(old, ego.x, ego.y)
    dx, dy = path_point(leader, k_old, slot_sigma(k_old, slot.d_q, l_d), slot.d_q)
    rho_d0, theta_d0 = polar(old, dx, dy)
    rho_p, theta_p = update_leader_polar(old.theta_p, k_old, k_new)  # eq 11
    rho_f, theta_f = update_follower_polar(rho_f0, theta_f0, old.theta_p, k_old, k_new)  # eq 13
    rho_d, theta_d = update_desired_polar_printed(  # eq 12
        rho_d0, theta_d0, old.theta_p, k_old, k_new, l_d
    )
    d = (rho_f - rho_p) * (1.0 if k_new > 0.0 else -1.0)  # eq 14
    return CarriedState(rho_p, rho_d, rho_f, theta_p, theta_d, theta_f, d)


@dataclass(frozen=True, slots=True)
class FollowerMemory:
    """What a follower carries from one period to the next."""

    aligned: bool = False  # the initial heading regulation (Sec. 3.3) is done
    l_d: float | None = None  # [m] the progressive desired spacing of eq 19 (None: not in SDR)
    mode: str = "ALIGN"  # the mode of the last period

    @classmethod
    def initial(cls) -> FollowerMemory:
        """Before the first period."""
        return cls()


@dataclass(frozen=True, slots=True)
class FollowerOutput:
    """One period of a follower."""

    twist: Twist  # saturated command for the period
    memory: FollowerMemory
    mode: str  # "ALIGN" | "OTR" | "SDR"
    d: float  # [m] offset (eq 14)
    l: float  # noqa: E741 - the paper's symbol; [m] spacing to the leader
    e_d: float  # [m] |d - d_q| (eq 2)
    e_l: float  # [m] |l - l_q| (eq 2)
    target: tuple[float, float] | None = None  # [m] world position aimed at (G of Fig. 3)
    carried: CarriedState | None = None  # eqs 9-13 across this period's curvature switch


def otr_target(
    ego: Pose, leader: LeaderState, slot: Slot, gains: Gains, dt: float
) -> tuple[float, float]:
    """OTR's regulated target G (Fig. 3; eqs 15-18 read as a one-period target), world [m].

    See :func:`otr_target_path` for G in path coordinates.
    """
    sigma_g, d_g = otr_target_path(ego, leader, slot, gains, dt)
    return path_point(leader.pose, leader.curvature, sigma_g, d_g)


def otr_target_path(
    ego: Pose, leader: LeaderState, slot: Slot, gains: Gains, dt: float
) -> tuple[float, float]:
    """OTR's regulated target G in path coordinates (sigma_G, d_G) [m] (eqs 15-18, X3).

    In the formation frame, G has polar radius rho_f + h_dot T with h_dot = -k_2 sign(omega_p)
    (d - d_q) (eq 15) and polar angle theta_f + omega_f T with omega_f = omega_p + k_1 (d - d_q)
    (eqs 16, 18) — in the path frame: d_G = d - min(k_2 T, 1) (d - d_q) and
    sigma_G = sigma_f + v_p T + k_1 (d - d_q) T k / max(k^2, 1/R_max^2) (the polar slip
    k_1 e T / k of eq 18, bounded on near-straight arcs), then eq 17: sigma_G <= 0 (G never
    ahead of the leader's polar angle).
    """
    k = leader.curvature
    sigma_f, d = path_coords(leader.pose, k, ego.x, ego.y)
    e = d - slot.d_q
    k_1, k_2 = otr_gains(e, gains)
    d_g = d - min(k_2 * dt, 1.0) * e
    slip = k_1 * e * dt * k / max(k * k, 1.0 / gains.r_n_max**2)
    sigma_g = min(sigma_f + leader.v * dt + slip, 0.0)  # eq 17
    return sigma_g, d_g


def pursue(
    ego: Pose,
    leader: LeaderState,
    sigma_t: float,
    d_t: float,
    look_ahead: float,
    dt: float,
) -> Twist:
    """Drive towards the period's target (sigma_t, d_t) in the leader's path frame (X5, X10).

    The arc is tangent to the follower's heading and aimed at the aim point A of the target's
    lateral line, ``look_ahead`` [m] of reference arc length beyond the target: A =
    (sigma_t + look_ahead, d_t); curvature kappa = 2 sin(alpha)/|FA| (alpha: bearing of A).
    Its length is the one whose end reaches the target's polar ray sigma_t (solved by a few
    fixed-point steps on the path coordinates of the arc's end); 0 when the follower is already
    level with or ahead of the target (it waits for the target to come), unless it stands in
    the leader's way (within YIELD_PATH of its path) and off the target's lateral line by more
    than YIELD_BAND: then it yields, the one-period arc to the point of that line level with it
    (:func:`arc_to_point`), so that the leader coming behind is not held up (issue 28: else each
    waits for the other). A follower on the
    target's own parallel curve, aligned with it, drives exactly that curve to the target (the
    printed laws, eqs 18 and 21, where they are defined). With look_ahead = 0 this is the
    one-period arc through the target (:func:`arc_to_point`), whose heading alternates +-2 alpha
    from period to period (a discrete eigenvalue -1); a look-ahead of a few metres damps it.
    Targets more than 45 deg off the heading taper the speed to 0 at 90 deg and blend the turn
    to facing A, continuously (X5).
    """
    k = leader.curvature
    ax, ay = path_point(leader.pose, k, sigma_t + max(look_ahead, 0.0), d_t)
    bx, by = body_coords(ego, ax, ay)
    dist = math.hypot(bx, by)
    if dist < 1e-9:
        return Twist(0.0, 0.0)
    alpha = math.atan2(by, bx)
    kappa = 2.0 * math.sin(alpha) / dist
    sigma_f, d_f = path_coords(leader.pose, k, ego.x, ego.y)
    s = _arc_length_to(ego, kappa, leader, sigma_t, sigma_f)
    if s == 0.0 and abs(d_f) < YIELD_PATH and abs(d_f - d_t) > YIELD_BAND:  # issue 28: yield
        return arc_to_point(ego, *path_point(leader.pose, k, sigma_f, d_t), dt)
    taper = _taper(alpha)
    v = taper * s / dt
    return Twist(v, taper * kappa * s / dt + (1.0 - taper) * alpha / dt)


def _arc_length_to(
    ego: Pose, kappa: float, leader: LeaderState, sigma_t: float, sigma_f: float
) -> float:
    # Arc length [m] along the arc (ego, kappa) whose end lies on the polar ray sigma_t.
    k = leader.curvature
    s = 0.0
    sig = sigma_f
    behind = sigma_t > sigma_f  # then the arc's length is > 0
    for _ in range(6):
        gap = sigma_t - sig
        if abs(gap) < 1e-6:
            break
        x, y = path_point(ego, kappa, s, 0.0)
        yaw = ego.yaw + kappa * s
        _, d_end = path_coords(leader.pose, k, x, y)
        rel = wrap_angle(yaw - path_heading(leader.pose, k, sig))
        # d(sigma)/ds on the arc: cos(rel) / (1 + k d) (parallel curve at offset d).
        rate = math.cos(rel) / max(1.0 + k * d_end, 0.1)
        if rate < 0.2:
            rate = 0.2
        # an overshoot on a tight arc may not step back past half the arc (issue 28: the step
        # from the clamped rate threw s to 0, and a follower behind its target stood for good)
        s = max(s + gap / rate, 0.5 * s if behind else 0.0)
        if s == 0.0:
            break
        x, y = path_point(ego, kappa, s, 0.0)
        sig = path_coords(leader.pose, k, x, y)[0]
    return s


def sdr_target_path(leader: LeaderState, l_d: float, slot: Slot, dt: float) -> tuple[float, float]:
    """SDR's target z^_d in path coordinates (sigma^, d_q) [m] (eqs 12, 20, X4, X6).

    theta^_d = theta_d + omega_p T (eq 20 at spacing l_d, advanced by the leader's motion over
    the period): arc length sigma^ = slot_sigma(k, d_q, l_d) + v_p T; the radius rho_d of the
    desired position z_d (eq 12) is the slot's offset d_q.
    """
    return slot_sigma(leader.curvature, slot.d_q, l_d) + leader.v * dt, slot.d_q


def sdr_command(
    ego: Pose,
    leader: LeaderState,
    l_d: float,
    slot: Slot,
    dt: float,
    look_ahead: float = 2.0,
) -> Twist:
    """SDR (eqs 20-21) in the path frame, unsaturated (X6).

    The follower drives to the desired position z^_d = (rho_d, theta^_d) (eqs 12, 20) by
    :func:`pursue`. For a follower on the slot's parallel curve (d = d_q) and aligned with it
    this is eq 21: omega_f T turns the heading to the reference direction at theta^_d (the
    printed first row, theta^_d - pi/2 + eta pi being that direction) and v_f T is the arc
    that reaches the polar ray of theta^_d. Off that curve the printed law keeps the offset it
    has (it has no offset term); aiming at z_d itself regulates it too, so that the offset
    error does not keep handing the framework back to OTR.
    """
    sigma_hat, d_hat = sdr_target_path(leader, l_d, slot, dt)
    return pursue(ego, leader, sigma_hat, d_hat, look_ahead, dt)


def follower_step(
    ego: Pose,
    leader: LeaderState,
    slot: Slot,
    gains: Gains,
    limits: Limits,
    memory: FollowerMemory,
    dt: float,
    e_F: float | None = None,
    k_before: float | None = None,
) -> FollowerOutput:
    """One period of the follower's law (Sec. 3.3, Fig. 2), saturated.

    ego: the follower's pose; leader: the leader's state at the same time (predicted if older,
    see agents.geometry.predict_leader); slot: its desired (d_q, l_q); dt = T [s]; e_F [m]: the
    formation error known from peers for the Fig. 2 switch (None: the follower's own
    contribution 0.5 sqrt(e(d)^2 + e(l)^2)). k_before [1/m]: the curvature of the leader
    state held before this one; when it differs (a switch; both arcs curved) the offset d of
    the period is the formation state carried across the switch by eqs 9-13 (Sec. 3.2,
    :func:`carry_state`), which the output returns for the check against the poses.
    """
    k = leader.curvature
    sigma_f, d = path_coords(leader.pose, k, ego.x, ego.y)
    carried = None
    if k_before is not None:
        l_c = slot.l_q if memory.l_d is None else memory.l_d
        carried = carry_state(ego, leader.pose, k_before, k, slot, l_c)
        if carried is not None:
            d = carried.d  # eqs 9-14: the state carried into the new frame
    spacing = math.hypot(ego.x - leader.pose.x, ego.y - leader.pose.y)
    e_d = abs(d - slot.d_q)
    e_l = abs(spacing - slot.l_q)
    e_f = 0.5 * math.hypot(e_d, e_l) if e_F is None else e_F

    def out(twist: Twist, mem: FollowerMemory, target=None) -> FollowerOutput:
        return FollowerOutput(
            saturate(twist, limits), mem, mem.mode, d, spacing, e_d, e_l, target, carried
        )

    if not memory.aligned:
        # Sec. 3.3: turn to the desired formation orientation (the reference direction at the
        # follower's own polar angle) before any regulation.
        err = wrap_angle(path_heading(leader.pose, k, sigma_f) - ego.yaw)
        if abs(err) > gains.align_tol:
            return out(Twist(0.0, err / dt), replace(memory, mode="ALIGN"))
        memory = replace(memory, aligned=True)

    mode = framework_mode(e_f, e_d, e_l, gains)
    if gains.laws == "printed":
        if mode == "OTR":
            twist, _, _ = otr_eq18(ego, leader, slot, gains)
            twist = eq17_shorten(ego, leader, saturate(twist, limits), dt)  # P7, then eq 17
            end = integrate_unicycle(ego, twist.v, twist.omega, dt)
            return out(twist, FollowerMemory(True, None, "OTR"), (end[0], end[1]))
        l_d = spacing_recursion(
            spacing if memory.l_d is None else memory.l_d, slot.l_q, gains.r_1, gains.r_2
        )
        twist = sdr_eq21(ego, leader, l_d, slot, dt)
        target = path_point(leader.pose, k, *sdr_target_path(leader, l_d, slot, dt))
        return out(twist, FollowerMemory(True, l_d, "SDR"), target)
    if mode == "OTR":
        sigma_g, d_g = otr_target_path(ego, leader, slot, gains, dt)
        twist = pursue(ego, leader, sigma_g, d_g, gains.look_ahead, dt)
        target = path_point(leader.pose, k, sigma_g, d_g)
        return out(twist, FollowerMemory(True, None, "OTR"), target)
    # SDR: eq 19 progresses l_d from the spacing at which SDR took over towards l_q.
    l_d = spacing_recursion(
        spacing if memory.l_d is None else memory.l_d, slot.l_q, gains.r_1, gains.r_2
    )
    twist = sdr_command(ego, leader, l_d, slot, dt, gains.look_ahead)
    target = path_point(leader.pose, k, *sdr_target_path(leader, l_d, slot, dt))
    return out(twist, FollowerMemory(True, l_d, "SDR"), target)
