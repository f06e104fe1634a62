"""Formation coordinates, offsets, spacings and the formation error (Chen et al., Secs 2 and 3.2).

The paper describes every robot in an instantaneous polar frame centred at the leader's
curvature centre O (eq 1). On a straight segment O is at infinity, so this module works in
the equivalent *path frame* of the leader's current arc, which stays finite for every
curvature and is the continuous limit of the polar frame (docs/control-extensions.md, X1):

- ``k`` [1/m] is the leader's signed curvature, ``k = omega_p / v_p`` (> 0: counter-clockwise,
  O on the leader's left). ``rho_p = 1/|k|`` and ``theta_p = lambda_p - sign(omega_p) pi/2``
  (eq 1).
- A point X has path coordinates ``(sigma, d)``: ``sigma`` [m] is the arc length along the
  reference circle from the leader P to the foot of X's polar ray, positive ahead of the
  leader; ``d`` [m] is X's offset from the reference trajectory, positive to the right of the
  reference direction (eq 14). Where O is finite, ``rho_X = (1 + k d)/|k|`` and
  ``theta_X = theta_p + k sigma``; hence ``d = (rho_X - rho_p) sign(omega_p)`` (eq 14).
  With (x, y) the coordinates of X - P in the leader's body frame (x forward, y left):

      s = sqrt((k x)^2 + (1 - k y)^2)
      d = (s - 1)/k = (k (x^2 + y^2) - 2 y) / (s + 1)       -> -y      as k -> 0
      sigma = atan2(k x, 1 - k y) / k                         -> x       as k -> 0

The public contract of the formation error (what ``/formation/error`` logs) is
:func:`formation_error`; its docstring says how to recompute it from poses and the spec alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy only where matrices are built: a robot process never imports it
    import numpy as np

from formation.agents.core import LeaderState, Pose, Slot, Twist, wrap_angle

# |k| below this [1/m] is evaluated with the first terms of the series of the k -> 0 limit;
# the series and the closed form agree to ~1e-12 relative there.
_K_SERIES = 1e-9


def sinc(x: float) -> float:
    """sin(x)/x, continuous at 0 (the chord factor of a circular arc)."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


def curvature_of(twist: Twist) -> float:
    """Signed curvature k = omega / v [1/m] of a unicycle command; 0 when v ~ 0 and omega ~ 0.

    A turn in place (v = 0, omega != 0) has no finite radius; it is reported as 0 (the
    formation frame is then the leader's body frame), which only happens while a leader waits.
    """
    if abs(twist.v) < 1e-9:
        return 0.0
    return twist.omega / twist.v


def body_coords(leader: Pose, x: float, y: float) -> tuple[float, float]:
    """World point (x, y) [m] -> leader body frame (forward, left) [m]."""
    dx, dy = x - leader.x, y - leader.y
    c, s = math.cos(leader.yaw), math.sin(leader.yaw)
    return dx * c + dy * s, -dx * s + dy * c


def path_coords(leader: Pose, k: float, x: float, y: float) -> tuple[float, float]:
    """Path coordinates (sigma, d) [m] of world point (x, y) on the leader's arc of curvature k.

    d > 0: right of the reference direction (eq 14). Continuous in k through k = 0.
    """
    bx, by = body_coords(leader, x, y)
    s = math.hypot(k * bx, 1.0 - k * by)
    d = (k * (bx * bx + by * by) - 2.0 * by) / (s + 1.0)
    if abs(k) < _K_SERIES:
        sigma = bx * (1.0 + k * by)
    else:
        sigma = math.atan2(k * bx, 1.0 - k * by) / k
    return sigma, d


def path_point(leader: Pose, k: float, sigma: float, d: float) -> tuple[float, float]:
    """Inverse of :func:`path_coords`: the world point at arc length sigma, right offset d [m]."""
    phi = k * sigma
    # Point of the reference arc at sigma, in the body frame: (sin(phi)/k, (1 - cos(phi))/k).
    half = 0.5 * phi
    bx = sigma * sinc(phi)
    by = sigma * sinc(half) * math.sin(half)
    # Right offset: minus the left normal (-sin(phi), cos(phi)) of the arc at sigma.
    bx += d * math.sin(phi)
    by -= d * math.cos(phi)
    c, s = math.cos(leader.yaw), math.sin(leader.yaw)
    return leader.x + bx * c - by * s, leader.y + bx * s + by * c


def path_heading(leader: Pose, k: float, sigma: float) -> float:
    """Heading [rad] of the reference direction at arc length sigma: lambda_p + k sigma.

    Equal to the tangent of the polar circle at theta_p + k sigma: theta - pi/2 for omega_p <= 0
    and theta + pi/2 for omega_p > 0 (the eta term of eq 21).
    """
    return wrap_angle(leader.yaw + k * sigma)


def offset(leader: Pose, k_p: float, p: tuple[float, float]) -> float:
    """Offset d [m] of point p from the leader's reference trajectory (eq 14).

    d = (rho_f - rho_p) sign(omega_p); d > 0: right of the reference direction. Continuous
    through k_p = 0, where it is the signed lateral distance to the leader's heading line.
    """
    return path_coords(leader, k_p, p[0], p[1])[1]


@dataclass(frozen=True, slots=True)
class FormationFrame:
    """The instantaneous formation coordinate system (eq 1).

    ``origin`` is the curvature centre O (None on a straight segment, where O is at infinity);
    ``rho_p`` = 1/|k| [m] (inf when k = 0), ``theta_p`` = lambda_p - sign(omega_p) pi/2 [rad].
    """

    leader: Pose
    k: float  # [1/m]
    origin: tuple[float, float] | None
    rho_p: float  # [m]
    theta_p: float  # [rad]


def formation_frame(leader: Pose, k_p: float) -> FormationFrame:
    """The formation frame of a leader driving curvature k_p [1/m] (eq 1)."""
    sgn = math.copysign(1.0, k_p) if k_p != 0.0 else 0.0
    theta_p = wrap_angle(leader.yaw - sgn * math.pi / 2.0)
    if k_p == 0.0:
        return FormationFrame(leader, 0.0, None, math.inf, theta_p)
    ox = leader.x - math.sin(leader.yaw) / k_p
    oy = leader.y + math.cos(leader.yaw) / k_p
    return FormationFrame(leader, k_p, (ox, oy), 1.0 / abs(k_p), theta_p)


def polar(frame: FormationFrame, x: float, y: float) -> tuple[float, float]:
    """Polar coordinates (rho [m], theta [rad]) of a world point in the formation frame (eq 1).

    On a straight segment (O at infinity) rho is inf and theta is theta_p; use
    :func:`path_coords` there.
    """
    if frame.origin is None:
        return math.inf, frame.theta_p
    return (
        math.hypot(x - frame.origin[0], y - frame.origin[1]),
        math.atan2(y - frame.origin[1], x - frame.origin[0]),
    )


def formation_matrix(frame: FormationFrame, points: Sequence[tuple[float, float]]) -> np.ndarray:
    """Formation matrix M of eq 1: row 0 = (v_p/omega_p, theta_p), rows i = (rho_i, theta_i).

    Shape (1 + len(points), 2). On a straight segment the radii are inf.
    """
    rows = [(math.inf if frame.k == 0.0 else 1.0 / frame.k, frame.theta_p)]
    rows.extend(polar(frame, px, py) for px, py in points)
    import numpy as np

    return np.array(rows, dtype=float)


def predict_leader(state: LeaderState, t: float) -> LeaderState:
    """The leader state moved exactly along its arc (v, omega constant) to time t [s].

    Exact for the piecewise-constant commands of the paper (Sec. 2); used for delay
    compensation: a follower holding the state of tick k-1 predicts it to tick k.
    """
    tau = t - state.t
    x, y, yaw = integrate_unicycle(state.pose, state.v, state.omega, tau)
    return LeaderState(
        pose=Pose(x, y, yaw), v=state.v, omega=state.omega, curvature=state.curvature, t=t
    )


def integrate_unicycle(
    pose: Pose, v: float, omega: float, tau: float
) -> tuple[float, float, float]:
    """Exact unicycle motion over tau [s] with constant (v [m/s], omega [rad/s])."""
    dpsi = omega * tau
    chord = v * tau * sinc(0.5 * dpsi)
    mid = pose.yaw + 0.5 * dpsi
    return (
        pose.x + chord * math.cos(mid),
        pose.y + chord * math.sin(mid),
        wrap_angle(pose.yaw + dpsi),
    )


# --- Eqs 9-13: state update when the curvature switches -----------------------------------


@dataclass(frozen=True, slots=True)
class SwitchFlags:
    """The two-valued variables of eqs 9-13."""

    kappa: int  # 1 if omega~_p omega_p >= 0 else -1
    mu: int  # 1 if omega_p <= 0 else -1
    sigma: int  # 1 if omega~_p omega_p > 0 and rho_p >= rho~_p else 0


def switch_flags(k_old: float, k_new: float) -> SwitchFlags:
    """kappa, mu, sigma of eqs 10-13 for a switch of curvature k_old -> k_new (both != 0)."""
    kappa = 1 if k_old * k_new >= 0.0 else -1
    mu = 1 if k_new <= 0.0 else -1
    sigma = 1 if (k_old * k_new > 0.0 and abs(k_new) <= abs(k_old)) else 0
    return SwitchFlags(kappa, mu, sigma)


def centre_shift(k_old: float, k_new: float) -> float:
    """|O - O~| [m] of eq 9: |(k~_p - kappa k_p)/(k_p k~_p)|, with k~_p, k_p the magnitudes.

    With signed curvatures the printed form gives 0 for a switch k -> -k (X2); the paper's
    curvatures in eq 9 are read as |k|, which the Cartesian property test confirms.
    """
    f = switch_flags(k_old, k_new)
    a, b = abs(k_old), abs(k_new)
    return abs((a - f.kappa * b) / (a * b))


def update_leader_polar(theta_p_old: float, k_old: float, k_new: float) -> tuple[float, float]:
    """Eq 11: the leader's polar coordinates (rho_p, theta_p) in the new frame."""
    f = switch_flags(k_old, k_new)
    return 1.0 / abs(k_new), wrap_angle(theta_p_old - 0.5 * f.mu * (1 - f.kappa) * math.pi)


def update_follower_polar_printed(
    rho_f_old: float, theta_f_old: float, theta_p_old: float, k_old: float, k_new: float
) -> tuple[float, float]:
    """Eq 13 as printed: the follower's (rho_f, theta_f) in the new frame.

    The polar angle uses asin, so it is right only while the angle at O between the leader's
    and the follower's polar rays is acute (|theta_f - theta_p| < pi/2).
    """
    f = switch_flags(k_old, k_new)
    rho_p_old = 1.0 / abs(k_old)
    rho_p, theta_p = update_leader_polar(theta_p_old, k_old, k_new)
    d_rho = rho_p_old - f.kappa * rho_p
    rho_f = math.sqrt(
        rho_f_old**2
        + d_rho**2
        - 2.0
        * rho_f_old
        * abs(d_rho)
        * math.cos(theta_f_old - theta_p_old - f.mu * f.sigma * math.pi)
    )
    arg = rho_f_old * math.sin(theta_f_old - theta_p_old - 0.5 * (f.kappa + 1) * math.pi) / rho_f
    return rho_f, wrap_angle(theta_p - math.asin(arg))


def update_follower_polar(
    rho_f_old: float, theta_f_old: float, theta_p_old: float, k_old: float, k_new: float
) -> tuple[float, float]:
    """Eq 13 extended to every angle (docs/control-extensions.md, X2).

    rho_f is the printed law of cosines. theta_f uses the same triangle (O~, O, F) with atan2 of
    the sine and cosine rules instead of asin, so that it is right on the whole circle; it equals
    the printed value where |theta_f - theta_p| < pi/2.
    """
    f = switch_flags(k_old, k_new)
    rho_p_old = 1.0 / abs(k_old)
    rho_p, theta_p = update_leader_polar(theta_p_old, k_old, k_new)
    d_rho = rho_p_old - f.kappa * rho_p
    # O lies on the leader's old polar ray at signed distance d_rho from O~ (eq 9).
    rel = theta_f_old - theta_p_old
    # Follower in a frame with O~ at the origin and the leader's old ray along +x.
    fx, fy = rho_f_old * math.cos(rel), rho_f_old * math.sin(rel)
    gx = fx - d_rho
    rho_f = math.hypot(gx, fy)
    # The leader's new ray points along +x when kappa = 1 and along -x after a sign switch.
    ang = math.atan2(fy, gx) if f.kappa == 1 else math.atan2(-fy, -gx)
    return rho_f, wrap_angle(theta_p + ang)


def update_desired_polar_printed(
    rho_d_old: float,
    theta_d_old: float,
    theta_p_old: float,
    k_old: float,
    k_new: float,
    l_d: float,
) -> tuple[float, float]:
    """Eq 12 as printed: the desired position's (rho_d, theta_d) in the new frame.

    theta_d is re-derived from the spacing l_d [m] (eq 20); the arccos argument is clipped to
    [-1, 1] (docs/control-extensions.md, X4).
    """
    f = switch_flags(k_old, k_new)
    rho_p_old = 1.0 / abs(k_old)
    rho_p, theta_p = update_leader_polar(theta_p_old, k_old, k_new)
    d_rho = rho_p_old - f.kappa * rho_p
    rho_d = math.sqrt(
        rho_d_old**2
        + d_rho**2
        - 2.0
        * rho_d_old
        * abs(d_rho)
        * math.cos(theta_p_old - theta_d_old + f.mu * f.sigma * math.pi)
    )
    c = (rho_p**2 + rho_d**2 - l_d**2) / (2.0 * rho_p * rho_d)
    return rho_d, wrap_angle(theta_p + f.mu * math.acos(min(1.0, max(-1.0, c))))


# --- Offsets, spacings, e(F) (eqs 2, 3, 14) -------------------------------------------------


def slot_body_position(slot: Slot) -> tuple[float, float]:
    """A slot's desired place in the leader body frame on a straight segment (forward, left) [m].

    Offset d_q to the right and chord l_q behind the leader: (-sqrt(l_q^2 - d_q^2), -d_q);
    a slot with l_q < |d_q| is placed beside the leader (0, -d_q).
    """
    return -math.sqrt(max(slot.l_q**2 - slot.d_q**2, 0.0)), -slot.d_q


def slot_path_position(slot: Slot, k: float) -> tuple[float, float]:
    """The desired position of a slot on the leader's arc of curvature k [1/m] (eq 20).

    Path coordinates (sigma, d) [m]: d = d_q, on the follower's following trajectory (the
    parallel curve of radius |1/k + d_q|, eq 14), and sigma <= 0 such that the chord from the
    leader is l_q (eq 20's law of cosines with rho_p = 1/|k|, rho_d = |1 + k d_q|/|k|):
    l_q^2 = d_q^2 + (1 + k d_q) (2 sin(k sigma / 2) / k)^2, hence
    sigma = -(2/|k|) asin(|k| c / 2), c = sqrt((l_q^2 - d_q^2) / (1 + k d_q)) (-> -c as k -> 0,
    the straight slot of :func:`slot_body_position`). Where eq 20 has no solution the slot is
    clipped: l_q < |d_q| puts it beside the leader (sigma = 0); |k| c / 2 > 1 half a circle
    behind; 1 + k d_q <= 0 (the slot beyond the curvature centre) is read as 1e-6.
    """
    d_q, l_q = slot.d_q, slot.l_q
    one_kd = max(1.0 + k * d_q, 1e-6)
    c = math.sqrt(max(l_q * l_q - d_q * d_q, 0.0) / one_kd)
    x = min(0.5 * abs(k) * c, 1.0)
    if x < 1e-6:
        return -c * (1.0 + x * x / 6.0), d_q
    return -2.0 * math.asin(x) / abs(k), d_q


_ORIGIN = Pose(0.0, 0.0, 0.0)


def slot_arc_position(slot: Slot, k: float) -> tuple[float, float]:
    """A slot's desired place in the leader body frame (forward, left) [m] on the arc of
    curvature k [1/m] (:func:`slot_path_position`, eq 20); k = 0 gives
    :func:`slot_body_position`."""
    sigma, d = slot_path_position(slot, k)
    return path_point(_ORIGIN, k, sigma, d)


@dataclass(frozen=True, slots=True)
class FollowerError:
    """One follower's offset and spacing to its leader and their errors (eqs 2, 14)."""

    d: float  # [m] offset (eq 14), > 0 right of the reference direction
    l: float  # noqa: E741 - the paper's symbol; [m] spacing distance to the leader
    e_d: float  # [m] |d - d_q| (eq 2)
    e_l: float  # [m] |l - l_q| (eq 2)


@dataclass(frozen=True, slots=True)
class FormationError:
    """Offset and spacing matrices, their desired values and the formation error (eqs 1-3).

    ``QL`` and ``e_F`` take the follower-follower spacings of Q(L) from the slots' desired
    positions in the current frame (eq 20); ``e_L_fixed`` and ``e_F_fixed`` from the slots'
    positions on a straight segment, the paper's literal fixed Q(L) of Sec. 2.
    """

    ids: tuple[str, ...]  # robot order of the matrices: leader first, then sorted followers
    D: np.ndarray | None  # (m, m) [m] offset matrix
    QD: np.ndarray | None  # (m, m) [m] desired offset matrix Q(D)
    L: np.ndarray | None  # (m, m) [m] spacing matrix
    QL: np.ndarray | None  # (m, m) [m] desired spacing matrix Q(L) in the current frame
    e_D: float  # [m] sum_{i>j} |(D - Q(D))_ij|
    e_L: float  # [m] sum_{i>j} |(L - Q(L))_ij|
    e_F: float  # [m] eq 3
    followers: dict[str, FollowerError] = field(default_factory=dict)
    k: float = 0.0  # [1/m] the frame's curvature
    e_L_fixed: float = math.nan  # [m] sum_{i>j} |L - Q(L)|_ij with the straight-segment Q(L)
    e_F_fixed: float = math.nan  # [m] eq 3 with the straight-segment Q(L)


def desired_matrices(
    slots: Mapping[str, Slot], ids: Sequence[str], k: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Q(D) and Q(L) for robots ``ids`` (leader first) from the followers' slots (Sec. 2).

    Q(D)_ij = d_q(j) - d_q(i) with d_q(leader) = 0; Q(L)_0j = Q(L)_j0 = l_q(j); for two
    followers Q(L)_ij = the distance between their desired positions on the arc of curvature
    k [1/m] (:func:`slot_arc_position`, eq 20). With k = 0 (the straight segment) and the
    paper's triangle (d_q = +-d+, l_q = l_d) this is the paper's Q(D), Q(L) with l_d* = 2 d+.
    """
    import numpy as np

    m = len(ids)
    dq = np.zeros(m)
    pos = np.zeros((m, 2))
    lq0 = np.zeros(m)
    for i, rid in enumerate(ids[1:], start=1):
        dq[i] = slots[rid].d_q
        lq0[i] = slots[rid].l_q
        pos[i] = slot_arc_position(slots[rid], k)
    QD = dq[None, :] - dq[:, None]
    QL = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
    QL[0, :] = lq0
    QL[:, 0] = lq0
    return QD, QL


def formation_error(
    poses: Mapping[str, Pose],
    leader_id: str,
    leader_twist: Twist,
    slots: Mapping[str, Slot],
    matrices: bool = True,
    *,
    k: float | None = None,
) -> FormationError:
    """D, L, Q(D), Q(L), e(d), e(l) and e(F) of a formation (eqs 1-3, 14, 20).

    The frame is the leader's pose and its control input u_p(v_p, omega_p) (Sec. 2): pass
    the input the leader applies from this instant as ``leader_twist``, or its curvature as
    ``k`` [1/m] (which then wins; a leader that stands still keeps a frame). ``matrices=False``
    leaves D, Q(D), L, Q(L) as None (the errors only, for per-tick use).

    How to recompute it from logged poses and the spec alone:

    1. Order the robots as ``ids = (leader_id, *sorted(followers))``; the followers are the
       keys of ``slots`` present in ``poses``.
    2. k = omega/v of the leader's input (0 if |v| < 1e-9). For every robot i, its offset
       d_i from the leader's reference trajectory is, with (x, y) = the robot's position
       relative to the leader in the leader's body frame (x forward, y left) and
       s = sqrt((k x)^2 + (1 - k y)^2): d_i = (k (x^2 + y^2) - 2 y)/(s + 1); this is
       (rho_i - rho_p) sign(omega_p) of eq 14 where O is finite and -y on a straight
       segment. d_leader = 0.
    3. D_ij = d_j - d_i (offset of robot j from the following trajectory of robot i, > 0 right);
       L_ij = Euclidean distance between robots i and j.
    4. Q(D)_ij = d_q(j) - d_q(i); Q(L)_0j = l_q(j); between two followers Q(L)_ij is the
       distance of their desired positions in the current frame (eq 20): slot q sits on its
       following trajectory at arc length sigma_q = -(2/|k|) asin(|k| c_q / 2) behind the
       leader, c_q = sqrt((l_q^2 - d_q^2)/(1 + k d_q)) (sigma_q = -c_q when k = 0), i.e. at
       (x, y) = ((1/k + d_q) sin(phi), 1/k - (1/k + d_q) cos(phi)), phi = k sigma_q, in the
       leader's body frame ((sigma_q, -d_q) when k = 0). :func:`desired_matrices`.
    5. e_D = sum_{i>j} |D - Q(D)|_ij, e_L = sum_{i>j} |L - Q(L)|_ij,
       e(F) = 0.5 sqrt(e_D^2 + e_L^2) (eq 3).
    ``e_F_fixed``: the same with Q(L) of the straight segment (slot positions
    (-sqrt(l_q^2 - d_q^2), -d_q)) on every arc, the paper's literal fixed Q(L).
    Per follower: e(d) = |d - d_q|, e(l) = |l - l_q| with l = L_0j (eq 2).
    """
    leader = poses[leader_id]
    if k is None:
        k = curvature_of(leader_twist)
    followers = tuple(sorted(rid for rid in slots if rid in poses and rid != leader_id))
    ids = (leader_id, *followers)
    # Plain Python on the per-tick path (the recorder's): numpy is slower for these sizes.
    pts = [(poses[rid].x, poses[rid].y) for rid in ids]
    d = [0.0] + [path_coords(leader, k, x, y)[1] for x, y in pts[1:]]
    dq = [0.0] + [slots[rid].d_q for rid in followers]
    arc = [(0.0, 0.0)] + [slot_arc_position(slots[rid], k) for rid in followers]
    body = [(0.0, 0.0)] + [slot_body_position(slots[rid]) for rid in followers]
    lq0 = [0.0] + [slots[rid].l_q for rid in followers]
    eps = [di - qi for di, qi in zip(d, dq, strict=True)]  # (D - Q(D))_ij = eps_j - eps_i
    m = len(ids)
    e_D = 0.0
    e_L = 0.0
    e_L_fixed = 0.0
    dist = [[0.0] * m for _ in range(m)]
    qdist = [[0.0] * m for _ in range(m)]
    for i in range(1, m):
        xi, yi = pts[i]
        ax, ay = arc[i]
        bx, by = body[i]
        for j in range(i):
            xj, yj = pts[j]
            lij = math.hypot(xi - xj, yi - yj)
            if j == 0:
                qij = qfix = lq0[i]
            else:
                qij = math.hypot(ax - arc[j][0], ay - arc[j][1])
                qfix = math.hypot(bx - body[j][0], by - body[j][1])
            dist[i][j] = dist[j][i] = lij
            qdist[i][j] = qdist[j][i] = qij
            e_D += abs(eps[j] - eps[i])
            e_L += abs(lij - qij)
            e_L_fixed += abs(lij - qfix)
    e_F = 0.5 * math.hypot(e_D, e_L)
    e_F_fixed = 0.5 * math.hypot(e_D, e_L_fixed)
    errs = {
        rid: FollowerError(d=d[i], l=dist[0][i], e_d=abs(eps[i]), e_l=abs(dist[0][i] - lq0[i]))
        for i, rid in enumerate(ids)
        if i
    }
    if not matrices:
        return FormationError(
            ids, None, None, None, None, e_D, e_L, e_F, errs, k, e_L_fixed, e_F_fixed
        )
    import numpy as np

    dv = np.asarray(d)
    qv = np.asarray(dq)
    return FormationError(
        ids,
        dv[None, :] - dv[:, None],
        qv[None, :] - qv[:, None],
        np.asarray(dist),
        np.asarray(qdist),
        e_D,
        e_L,
        e_F,
        errs,
        k,
        e_L_fixed,
        e_F_fixed,
    )


def rigid_floor(slots: Mapping[str, Slot], k: float) -> tuple[float, float]:
    """(e(F), e_F_fixed) [m] of a formation held rigid in the leader's frame at the straight
    segment's slots (:func:`slot_body_position`; what agents.baselines hold) on the arc of
    curvature k [1/m]: the least e(F) a rigid shape has there (0 on a straight segment)."""
    lead = Pose(0.0, 0.0, 0.0)
    poses = {"": lead}
    for f, s in slots.items():
        poses[f] = Pose(*slot_body_position(s), 0.0)
    fe = formation_error(poses, "", Twist(1.0, k), dict(slots), matrices=False, k=k)
    return fe.e_F, fe.e_F_fixed


# --- Formation shapes ---------------------------------------------------------------------


def formation_slots(shape: str, n_followers: int, offset: float, spacing: float) -> list[Slot]:
    """Desired slots for n followers, in follower order (Sec. 2, Fig. 1 and Sec. 4).

    offset [m] is the lateral step, spacing [m] the chord to the leader of the first rank.
    - "triangle" (the paper's, n = 2: d = +-offset, l = spacing), "wedge" and "v": rank
      r = i//2 + 1, alternating right/left: d = +-r offset, l = r spacing (a V of two lines).
    - "line" (abreast): d = +-r spacing, l = r spacing (the paper's line: d tends to l).
    - "column": d = 0, l = (i + 1) spacing.
    - "diamond": ranks r of three (right, left, centre), with b = sqrt(spacing^2 - offset^2)
      the longitudinal step: right/left at d = +-offset, (2r - 1) b behind the leader
      (l = hypot((2r - 1) b, offset)); the centre at d = 0, l = 2 r b.
    """
    if n_followers < 0:
        raise ValueError(f"n_followers must be >= 0, got {n_followers}")
    name = shape.lower()
    out: list[Slot] = []
    if name in ("triangle", "wedge", "v"):
        for i in range(n_followers):
            r = i // 2 + 1
            side = 1.0 if i % 2 == 0 else -1.0
            out.append(Slot(d_q=side * r * offset, l_q=r * spacing))
    elif name == "line":
        for i in range(n_followers):
            r = i // 2 + 1
            side = 1.0 if i % 2 == 0 else -1.0
            out.append(Slot(d_q=side * r * spacing, l_q=r * spacing))
    elif name == "column":
        out = [Slot(d_q=0.0, l_q=(i + 1) * spacing) for i in range(n_followers)]
    elif name == "diamond":
        b = math.sqrt(max(spacing**2 - offset**2, 0.0))
        for i in range(n_followers):
            r = i // 3 + 1
            j = i % 3
            back = (2 * r - 1) * b
            if j == 2:
                out.append(Slot(d_q=0.0, l_q=2.0 * r * b))
            else:
                side = 1.0 if j == 0 else -1.0
                out.append(Slot(d_q=side * offset, l_q=math.hypot(back, offset)))
    else:
        raise ValueError(
            f"unknown formation shape {shape!r}; known: triangle, wedge, v, line, column, diamond"
        )
    for s in out:
        if s.l_q <= 0.0:
            raise ValueError(f"spacing must be > 0, got slot {s}")
    return out
