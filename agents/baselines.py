"""Baseline follower laws, for comparison with the paper's OTR/SDR scheme.

Two laws from the literature the paper cites or competes with, each a pure function of typed
state that returns a unicycle command within the robot's wheel limits:

- :func:`desai_step`: the separation-bearing (l-psi) leader-follower controller of Desai,
  Ostrowski and Kumar, "Modeling and control of formations of nonholonomic mobile robots",
  IEEE T-RA 17(6), 2001 (the paper's ref. 2). Input-output linearization of the separation
  ``l`` and bearing ``psi`` of an offset point at distance ``d`` ahead of the follower's axle,
  so that ``l_dot = k_l (l_d - l)`` and ``psi_dot = k_psi (psi_d - psi)``.
- :func:`gradient_step`: a distance-based formation gradient law (e.g. Krick, Broucke and
  Francis, IJC 82(3), 2009; the survey of Oh, Park and Ahn, Automatica 53, 2015): each
  follower descends ``V_i = sum_j (||p_i - p_j||^2 - d_ij^2)^2`` over its neighbours, the
  leader moving as a reference (its velocity fed forward); the single-integrator velocity is
  mapped to unicycle commands by projecting it onto the heading.

Both laws read the paper's slot ``(d_q, l_q)`` (Sec. 2: offset ``d_q > 0`` right of the
leader's reference trajectory, spacing distance ``l_q`` to the leader) with straight-line
geometry: the slot is a point fixed in the leader's frame, behind the leader. On an arc the
paper's offset is measured from the leader's curved trajectory instead, so both baselines keep
a rigid shape where the paper's scheme bends it along the path.

Stages, as in the rest of ``agents``: the geometric law, then :func:`saturate` to the wheel
limits keeping the curvature.

Leader frame: x forward along the leader's heading, y to its left. Units SI, angles in
radians; every angle difference goes through :func:`agents.core.wrap_angle`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from formation.agents.core import LeaderState, Limits, Pose, Slot, Twist, wrap_angle

__all__ = [
    "DesaiGains",
    "GradientGains",
    "desai_step",
    "desai_twist",
    "gradient_step",
    "gradient_velocity",
    "held_gradient_gains",
    "neighbour_distance_sum",
    "l_psi_of",
    "l_psi_to_slot",
    "saturate",
    "slot_point",
    "slot_positions",
    "slot_to_l_psi",
    "unicycle_from_velocity",
]


@dataclass(frozen=True, slots=True)
class DesaiGains:
    """Gains of the separation-bearing (l-psi) controller (Desai et al. 2001)."""

    k_l: float = 0.5  # [1/s] separation gain: l_dot = k_l (l_d - l)
    k_psi: float = 0.5  # [1/s] bearing gain: psi_dot = k_psi (psi_d - psi)
    d: float = 0.3  # [m] offset point ahead of the follower's axle, > 0


@dataclass(frozen=True, slots=True)
class GradientGains:
    """Gains of the distance-based gradient law and of its unicycle mapping.

    ``k_p`` and ``k_w`` are the continuous-time gains; a command held for a control period
    uses them bounded by the discrete-time bound of :func:`held_gradient_gains` (at T = 1 s
    on the paper's triangle: k_p 0.0083, k_w 1.0).
    """

    k_p: float = 0.05  # [1/(m^2 s)] gradient gain: u = -k_p sum_j (|e_ij|^2 - d_ij^2) e_ij
    k_v: float = 1.0  # [-] forward gain: v = k_v u . h
    k_w: float = 5.0  # [1/s] heading gain: omega = k_w wrap(atan2(u) - yaw)
    # [m] anchor: a reference point the leader carries, fixed in its frame (x forward, y left),
    # a neighbour of every follower. Distances to the leader alone leave the shape free to
    # rotate about it; a second point on the heading line leaves the mirror image across that
    # line (followers swapping sides); a point abeam leaves only the mirror image ahead of the
    # leader. Default: 6 m to the leader's right. (0, 0) disables it: leader + peer distances.
    a_x: float = 0.0
    a_y: float = -6.0
    u_min: float = 0.05  # [m/s] below this |u| the heading term fades out (atan2 of ~0 is noise)


# --- slot geometry ------------------------------------------------------------------------


def slot_point(slot: Slot) -> tuple[float, float]:
    """The slot as a point ``(x, y)`` [m] in the leader's frame (straight-line geometry).

    Offset ``d_q`` [m] right of the leader's trajectory (Sec. 2, ``d_q > 0``: right), at
    distance ``l_q`` [m] from the leader, behind it:
    ``x = -sqrt(l_q^2 - d_q^2)``, ``y = -d_q``. Requires ``|d_q| <= l_q``.
    """
    if not (slot.l_q > 0.0 and abs(slot.d_q) <= slot.l_q):
        raise ValueError(f"slot needs l_q > 0 and |d_q| <= l_q, got {slot}")
    return -math.sqrt(slot.l_q * slot.l_q - slot.d_q * slot.d_q), -slot.d_q


def l_psi_of(x: float, y: float) -> tuple[float, float]:
    """Separation ``l`` [m] and bearing ``psi`` [rad] of the leader-frame point ``(x, y)`` [m].

    ``psi`` is measured counter-clockwise from the leader's heading, in [-pi, pi): a follower
    behind the leader has ``|psi|`` near pi (the wrap boundary).
    """
    return math.hypot(x, y), wrap_angle(math.atan2(y, x))


def slot_to_l_psi(slot: Slot) -> tuple[float, float]:
    """The paper's slot ``(d_q, l_q)`` as Desai's desired separation and bearing.

    Returns ``(l_d, psi_d)``: ``l_d = l_q`` [m], ``psi_d = atan2(-d_q, -sqrt(l_q^2 - d_q^2))``
    [rad] relative to the leader's heading (behind the leader; ``d_q > 0`` right, so
    ``psi_d`` in (-pi, -pi/2]; ``d_q = 0`` gives ``psi_d = -pi``, the wrap boundary).
    """
    return l_psi_of(*slot_point(slot))


def l_psi_to_slot(l_d: float, psi_d: float) -> Slot:
    """Inverse of :func:`slot_to_l_psi` for a point behind the leader (``cos psi_d <= 0``).

    ``d_q = -l_d sin psi_d`` [m], ``l_q = l_d`` [m].
    """
    if math.cos(psi_d) > 1e-12:
        raise ValueError(f"bearing {psi_d} rad is ahead of the leader; slots are behind it")
    return Slot(d_q=-l_d * math.sin(psi_d), l_q=l_d)


def slot_positions(leader: Pose, slots: Mapping[str, Slot]) -> dict[str, tuple[float, float]]:
    """World positions ``{id: (x, y)}`` [m] of the slots, rigid in the leader's frame.

    These are the desired positions from which the gradient law takes its ``d_ij``.
    """
    c, s = math.cos(leader.yaw), math.sin(leader.yaw)
    out: dict[str, tuple[float, float]] = {}
    for rid, slot in slots.items():
        x, y = slot_point(slot)
        out[rid] = (leader.x + c * x - s * y, leader.y + s * x + c * y)
    return out


# --- saturation ---------------------------------------------------------------------------


def saturate(cmd: Twist, limits: Limits) -> Twist:
    """Scale ``(v, omega)`` so that both wheels stay within ``v_wheel_max``, keeping curvature.

    Wheel speeds ``v -+ omega b / 2`` (``b = wheel_base``); the largest is
    ``|v| + |omega| b / 2``. A command within the limits is returned unchanged; otherwise
    both components are divided by the same factor, so ``omega / v`` (the path's curvature)
    is kept; the result may exceed ``v_wheel_max`` by rounding only (a relative 1e-12).
    NaN propagates.
    """
    peak = abs(cmd.v) + 0.5 * abs(cmd.omega) * limits.wheel_base
    if peak <= limits.v_wheel_max * (1.0 + 1e-12):  # rounding slack keeps this idempotent
        return cmd
    scale = limits.v_wheel_max / peak
    return Twist(v=cmd.v * scale, omega=cmd.omega * scale)


# --- Desai, Ostrowski, Kumar (2001): separation-bearing control ---------------------------


def desai_twist(ego: Pose, leader: LeaderState, slot: Slot, gains: DesaiGains, dt: float) -> Twist:
    """The l-psi controller before saturation (Desai, Ostrowski, Kumar 2001, Sec. III).

    Kinematics of the follower's offset point ``q = p_f + d h_f`` (``h = (cos yaw, sin yaw)``)
    relative to the leader's reference point ``p_L``, with
    ``q - p_L = l (cos(yaw_L + psi), sin(yaw_L + psi))`` and ``gamma = yaw_L + psi - yaw_f``::

        l_dot   = v_f cos gamma - v_L cos psi + d omega_f sin gamma
        psi_dot = (v_L sin psi - v_f sin gamma + d omega_f cos gamma - l omega_L) / l

    The controller imposes ``l_dot = k_l (l_d - l)``, ``psi_dot = k_psi (psi_d - psi)``::

        rho     = (k_l (l_d - l) + v_L cos psi) / cos gamma
        omega_f = cos gamma / d (k_psi l (psi_d - psi) - v_L sin psi + l omega_L + rho sin gamma)
        v_f     = rho - d omega_f tan gamma

    computed here in the equivalent form that has no ``cos gamma`` singularity: the desired
    velocity of ``q``, ``u = v_L h_L + l_dot e + l (psi_dot + omega_L) e_perp``
    (``e`` the unit vector from ``p_L`` to ``q``), gives ``v_f = u . h_f`` and
    ``omega_f = (u . h_f_perp) / d``, because ``q_dot = v_f h_f + d omega_f h_f_perp``.

    The target ``(l_d, psi_d)`` is that of the slot shifted ``d`` forward along the leader's
    heading, so that in steady straight motion the axle, not the offset point, sits on the
    slot. ``psi_d - psi`` is wrapped (a follower behind the leader has ``|psi|`` near pi).

    ego : follower pose; leader : its state (pose, v [m/s], omega [rad/s]);
    slot : (d_q, l_q) [m]; dt : control period [s] > 0, the gains are capped at ``1 / dt``
    so that one period never corrects more than the whole error.
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if not gains.d > 0.0:
        raise ValueError(f"offset point distance d must be > 0, got {gains.d}")
    k_l = min(gains.k_l, 1.0 / dt)
    k_psi = min(gains.k_psi, 1.0 / dt)
    lp = leader.pose
    h_l = (math.cos(lp.yaw), math.sin(lp.yaw))
    h_f = (math.cos(ego.yaw), math.sin(ego.yaw))
    # offset point of the follower, and its separation and bearing to the leader
    q = (ego.x + gains.d * h_f[0], ego.y + gains.d * h_f[1])
    r = (q[0] - lp.x, q[1] - lp.y)
    l_ij = math.hypot(*r)
    psi = wrap_angle(math.atan2(r[1], r[0]) - lp.yaw)
    x_s, y_s = slot_point(slot)
    l_d, psi_d = l_psi_of(x_s + gains.d, y_s)
    l_dot = k_l * (l_d - l_ij)  # closed-loop separation dynamics
    psi_dot = k_psi * wrap_angle(psi_d - psi)  # closed-loop bearing dynamics
    phi = lp.yaw + psi
    e = (math.cos(phi), math.sin(phi))
    e_perp = (-e[1], e[0])
    turn = l_ij * (psi_dot + leader.omega)  # l_ij * d/dt(yaw_L + psi)
    u = (
        leader.v * h_l[0] + l_dot * e[0] + turn * e_perp[0],
        leader.v * h_l[1] + l_dot * e[1] + turn * e_perp[1],
    )
    v_f = u[0] * h_f[0] + u[1] * h_f[1]
    omega_f = (-u[0] * h_f[1] + u[1] * h_f[0]) / gains.d
    return Twist(v=v_f, omega=omega_f)


def desai_step(
    ego: Pose, leader: LeaderState, slot: Slot, gains: DesaiGains, limits: Limits, dt: float
) -> Twist:
    """The l-psi controller (:func:`desai_twist`), saturated to the wheel limits (:func:`saturate`).

    Returns the unicycle command ``(v [m/s], omega [rad/s])`` for the period ``dt`` [s].
    """
    return saturate(desai_twist(ego, leader, slot, gains, dt), limits)


# --- distance-based formation gradient law ------------------------------------------------


def gradient_velocity(
    ego: Pose,
    ego_id: str,
    leader: LeaderState,
    peers: Mapping[str, Pose],
    slots: Mapping[str, Slot],
    leader_id: str,
    gains: GradientGains,
) -> tuple[float, float]:
    """Single-integrator velocity ``u`` [m/s] of the distance-based gradient law.

    ``u_i = v_L h_L - k_p sum_j (||p_i - p_j||^2 - d_ij^2) (p_i - p_j)``, the descent of
    ``V_i = sum_j (||p_i - p_j||^2 - d_ij^2)^2`` (factor 4 absorbed in ``k_p``) plus the
    leader's velocity as feed-forward. Neighbours ``j``: the leader, the anchor point the
    leader carries at ``(a_x, a_y)`` in its frame (unless ``(0, 0)``), and every peer in
    ``peers`` that has a slot. ``d_ij`` are the distances between the desired positions
    (:func:`slot_positions`), the leader at its own position. The feed-forward is the leader's
    translation only: on an arc a follower off the leader's path needs ``omega_L x r`` more,
    which the gradient term supplies with a steady distance error (a lag).
    Entries of ``peers`` for ``ego_id`` or ``leader_id`` are ignored.
    """
    if ego_id not in slots:
        raise KeyError(f"no slot for {ego_id!r}")
    lp = leader.pose
    h_l = (math.cos(lp.yaw), math.sin(lp.yaw))
    desired = slot_positions(lp, slots)
    p_i = desired[ego_id]
    # (actual position, desired position) of each neighbour
    neighbours: list[tuple[tuple[float, float], tuple[float, float]]] = [
        ((lp.x, lp.y), (lp.x, lp.y))
    ]
    if gains.a_x != 0.0 or gains.a_y != 0.0:
        anchor = (
            lp.x + gains.a_x * h_l[0] - gains.a_y * h_l[1],
            lp.y + gains.a_x * h_l[1] + gains.a_y * h_l[0],
        )
        neighbours.append((anchor, anchor))
    for rid in sorted(peers):
        if rid in (ego_id, leader_id) or rid not in desired:
            continue
        peer = peers[rid]
        neighbours.append(((peer.x, peer.y), desired[rid]))
    u_x, u_y = leader.v * h_l[0], leader.v * h_l[1]
    for (x_j, y_j), (xd_j, yd_j) in neighbours:
        e_x, e_y = ego.x - x_j, ego.y - y_j
        d_ij_sq = (p_i[0] - xd_j) ** 2 + (p_i[1] - yd_j) ** 2
        err = e_x * e_x + e_y * e_y - d_ij_sq  # ||p_i - p_j||^2 - d_ij^2
        u_x -= gains.k_p * err * e_x
        u_y -= gains.k_p * err * e_y
    return u_x, u_y


def unicycle_from_velocity(u: tuple[float, float], yaw: float, gains: GradientGains) -> Twist:
    """Map a single-integrator velocity ``u`` [m/s] to a unicycle command at heading ``yaw``.

    ``v = k_v u . h`` (projection onto the heading ``h``), and
    ``omega = k_w wrap(atan2(u_y, u_x) - yaw) * min(1, |u| / u_min)``: the heading term fades
    out as ``|u|`` vanishes, where its direction is undefined.
    """
    speed = math.hypot(*u)
    v = gains.k_v * (u[0] * math.cos(yaw) + u[1] * math.sin(yaw))
    if speed == 0.0:
        return Twist(v=v, omega=0.0)
    fade = min(1.0, speed / gains.u_min) if gains.u_min > 0.0 else 1.0
    omega = gains.k_w * wrap_angle(math.atan2(u[1], u[0]) - yaw) * fade
    return Twist(v=v, omega=omega)


def neighbour_distance_sum(ego_id: str, slots: Mapping[str, Slot], gains: GradientGains) -> float:
    """sum_j d_ij^2 [m^2] over the neighbours of ``ego_id`` that the gradient law may use: the
    leader, the anchor (unless at (0, 0)) and every other slot (:func:`gradient_velocity`)."""
    desired = slot_positions(Pose(0.0, 0.0, 0.0), slots)
    p_i = desired[ego_id]
    pts = [(0.0, 0.0)] + [p for rid, p in desired.items() if rid != ego_id]
    if gains.a_x != 0.0 or gains.a_y != 0.0:
        pts.append((gains.a_x, gains.a_y))
    return sum((p_i[0] - x) ** 2 + (p_i[1] - y) ** 2 for x, y in pts)


def held_gradient_gains(gains: GradientGains, dt: float, d_sq_sum: float) -> GradientGains:
    """The gains bounded so that the law, held for ``dt`` [s], does not overshoot.

    Near the shape, the gradient term of :func:`gradient_velocity` is
    ``u = -H (p_i - p_i*)`` with ``H = 2 k_p sum_j e_ij e_ij^T`` (|e_ij| = d_ij), whose largest
    eigenvalue is at most ``2 k_p sum_j d_ij^2``; once the heading follows u the position moves
    by ``k_v dt u`` in a period, so one period multiplies the error by ``1 - k_v dt lambda``:
    no overshoot needs ``k_p <= 1 / (2 k_v dt sum_j d_ij^2)``. The held heading command
    multiplies the heading error by ``1 - k_w dt``: ``k_w <= 1/dt``. Gains below the bounds
    are kept (at T = 0.1 s the defaults are); ``d_sq_sum`` [m^2] is
    :func:`neighbour_distance_sum`. (With the defaults held for T = 1 s the factors are
    about -2.9 for the position, measured, and -4 for the heading: unstable.)
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    k_p = gains.k_p
    if d_sq_sum > 0.0 and gains.k_v > 0.0:
        k_p = min(k_p, 1.0 / (2.0 * gains.k_v * dt * d_sq_sum))
    k_w = min(gains.k_w, 1.0 / dt)
    if k_p == gains.k_p and k_w == gains.k_w:
        return gains
    return dataclasses.replace(gains, k_p=k_p, k_w=k_w)


def gradient_step(
    ego: Pose,
    ego_id: str,
    leader: LeaderState,
    peers: Mapping[str, Pose],
    slots: Mapping[str, Slot],
    leader_id: str,
    gains: GradientGains,
    limits: Limits,
    dt: float,
) -> Twist:
    """The distance-based gradient law mapped to a saturated unicycle command.

    :func:`gradient_velocity`, then :func:`unicycle_from_velocity`, then :func:`saturate`,
    with the gains of :func:`held_gradient_gains` for a command held ``dt`` [s] (> 0).
    Returns ``(v [m/s], omega [rad/s])``.
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if ego_id not in slots:
        raise KeyError(f"no slot for {ego_id!r}")
    gains = held_gradient_gains(gains, dt, neighbour_distance_sum(ego_id, slots, gains))
    u = gradient_velocity(ego, ego_id, leader, peers, slots, leader_id, gains)
    return saturate(unicycle_from_velocity(u, ego.yaw, gains), limits)
