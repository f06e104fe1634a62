"""A follower law of one's own, outside the package: Kanayama's tracking law on the slot.

The law: Y. Kanayama, Y. Kimura, F. Miyazaki, T. Noguchi, "A stable tracking control method
for an autonomous mobile robot", Proc. IEEE ICRA 1990, pp. 384-389. A unicycle tracks a
reference robot of posture (x_r, y_r, theta_r) and velocities (v_r, omega_r); with the error
in the robot's frame

    e_x =  cos(theta) (x_r - x) + sin(theta) (y_r - y)
    e_y = -sin(theta) (x_r - x) + cos(theta) (y_r - y)
    e_theta = theta_r - theta

the command is (stable for v_r > 0 and positive gains, by a Lyapunov function)

    v     = v_r cos(e_theta) + K_x e_x
    omega = omega_r + v_r (K_y e_y + K_theta sin(e_theta))

Leader-follower formation control as the tracking of a virtual reference robot is a common use
of it; the reference here is the follower's slot as the formation spec defines it (offset d_q right
of the leader's trajectory, spacing l_q to the leader, Sec. 2 of the paper): on an arc of the
leader's curvature k, the point of the concentric arc of radius 1/k + d_q at distance l_q
behind the leader (law of cosines); on a straight, the point (-sqrt(l_q^2 - d_q^2), -d_q) of
the leader's frame. Its heading is the path's there, its speed v_L (1 + k d_q), its yaw rate
the leader's. The command is then scaled to the wheel limits keeping its curvature.

It imports only ``formation.laws`` and the standard library, keeps no clock and no random
numbers, and logs its tracking errors in ``info`` (the MCAP's agent status; review plots
them). Gains suit a control period of about 1 s: K_x T <= 1 keeps the discrete longitudinal
loop stable; K_y = K_theta^2 / 4 damps the lateral one critically at v_r = 1 m/s.

Run it (the robots' processes import it from PYTHONPATH):

    PYTHONPATH=examples/my_law formation run examples/my_law/scenario.toml
    PYTHONPATH=examples/my_law formation check-law law:SlotTracking
"""

from __future__ import annotations

import math

from formation.laws import Command, Observation, Setup

K_X = 0.5  # [1/s] longitudinal gain
K_THETA = 0.8  # [1/m] heading gain
K_Y = K_THETA**2 / 4.0  # [1/m^2] lateral gain (critical damping at v_r = 1 m/s)
STRAIGHT = 1e-4  # [1/m] below this curvature the leader's path is taken as straight


def slot_reference(
    x: float, y: float, yaw: float, k: float, d_q: float, l_q: float
) -> tuple[float, float, float, float]:
    """The slot's reference posture behind a leader at (x, y, yaw) [m, m, rad] on curvature k
    [1/m]: (x_r, y_r, theta_r, s) with s [m] the arc length from the leader back to it (<= 0).
    """
    if abs(k) < STRAIGHT or abs(1.0 + k * d_q) < 1e-9:
        bx, by = -math.sqrt(max(l_q * l_q - d_q * d_q, 0.0)), -d_q
        c, si = math.cos(yaw), math.sin(yaw)
        return x + c * bx - si * by, y + si * bx + c * by, yaw, bx
    b = 1.0 / k  # signed radius of the leader's arc: its centre is (0, b) in its frame
    a = b + d_q  # signed radius of the slot's arc
    cos_phi = max(-1.0, min(1.0, (a * a + b * b - l_q * l_q) / (2.0 * a * b)))
    phi = -math.acos(cos_phi) * (1.0 if k > 0 else -1.0)  # k s, behind the leader
    bx, by = a * math.sin(phi), b - a * math.cos(phi)  # in the leader's frame
    c, si = math.cos(yaw), math.sin(yaw)
    s = phi / k
    return x + c * bx - si * by, y + si * bx + c * by, yaw + phi, s


class SlotTracking:
    """Kanayama et al. (1990) tracking of the follower's slot; ``Setup.params`` may set the
    gains ``k_x``, ``k_y``, ``k_theta``."""

    def __init__(self, setup: Setup) -> None:
        self.k_x = float(setup.params.get("k_x", K_X))
        self.k_y = float(setup.params.get("k_y", K_Y))
        self.k_theta = float(setup.params.get("k_theta", K_THETA))

    def step(self, obs: Observation) -> Command:
        lead, slot = obs.leader, obs.slot
        if lead is None or slot is None:  # nothing heard yet: wait where it stands
            return Command(0.0, 0.0, mode="WAIT")
        k = lead.curvature if lead.v > 1e-6 else 0.0
        x_r, y_r, th_r, _ = slot_reference(
            lead.pose.x, lead.pose.y, lead.pose.yaw, k, slot.d_q, slot.l_q
        )
        v_r = max(lead.v * (1.0 + k * slot.d_q), 0.0)
        w_r = lead.omega
        p = obs.pose
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        e_x = c * (x_r - p.x) + s * (y_r - p.y)
        e_y = -s * (x_r - p.x) + c * (y_r - p.y)
        e_th = math.atan2(math.sin(th_r - p.yaw), math.cos(th_r - p.yaw))
        v = v_r * math.cos(e_th) + self.k_x * e_x
        omega = w_r + v_r * (self.k_y * e_y + self.k_theta * math.sin(e_th))
        # the wheels: |v| + |omega| b / 2 <= v_wheel_max, curvature kept
        lim = obs.limits
        peak = abs(v) + 0.5 * abs(omega) * lim.wheel_base
        if peak > lim.v_wheel_max:
            v, omega = v * lim.v_wheel_max / peak, omega * lim.v_wheel_max / peak
        info = {"e_x": e_x, "e_y": e_y, "e_theta": e_th, "v_r": v_r}
        return Command(v, omega, info=info, mode="TRACK")
