"""The measured blocks of docs/control-extensions.md (:mod:`tools.figures`): both law forms on
every built-in, the leader slowing for its formation, Table 1 on the kinematic loop, the printed
form in closed loop, the state carried across switches (eqs 9-13) and the waypoints fit."""

from __future__ import annotations

import io
import math
import re
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

from tools.figures_readme import _paper, _t
from tools.figures_run import REUSE, ROOT, FiguresError, _cli, log

# --- docs/control-extensions.md: the law forms on every built-in, the leader of the paper ---

BUILTINS = ("paper-triangle", "s-curve", "wedge-9", "narrow-passage", "wide-passage", "waypoints")
FORMS_FIRST_ARC = (30.0, 50.0)  # [s] paper-triangle's first arc, after the start's transient


def _variant_run(work: Path, tag: str, text: str, *flags: str) -> dict:
    """A ``formation run`` of scenario ``text`` into ``work/tag`` (cleared first: runs are
    never overwritten); its summary.json."""
    import json

    (work / "scenarios").mkdir(parents=True, exist_ok=True)
    path = work / "scenarios" / f"{tag}.toml"
    path.write_text(text, encoding="utf-8")
    shutil.rmtree(work / tag, ignore_errors=True)
    _cli(["run", str(path), "--out", tag, "--quiet", *flags], work)
    return json.loads((work / tag / "summary.json").read_text(encoding="utf-8"))


def _form_text(name: str, form: str) -> str:
    from formation.paper.plan import builtin_text, set_table

    return set_table(builtin_text(name), "control", {"laws": form}, f"figures: {form} form")


def block_forms_builtins(work: Path) -> str:
    """Every built-in in both law forms over the network: final and largest e(F), the time to
    converge (graced; strict in brackets), collisions."""
    from formation.paper.plan import FORMS

    rows = [
        "| scenario | form | final e(F) | max e(F) | in band for good from (strict) | "
        "collisions r-r / r-o |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    out = work / "forms"
    for name in BUILTINS:
        for form in FORMS:
            s = _variant_run(out, f"{name}-{form}", _form_text(name, form))
            rows.append(
                f"| {name} | {form} | {_m(s['final_e_F'])} | {_m(s['max_e_F'])} | "
                f"{_t(s['time_to_converge'])} ({_t(s['time_to_converge_strict'])}) | "
                f"{s['collisions_robot_robot']} / {s['collisions_robot_obstacle']} |"
            )
    return "\n".join(rows) + "\n"


def _m(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.3f} m"


def block_leader_slows(work: Path) -> str:
    """The leader of the paper (eqs 4-5, slowing for its formation) on paper-triangle: f2 with
    v_wheel_max = 0.8 m/s, a 15 s cut of the leader's links, and Table 1 as it is."""
    from formation.world.mcaplog import read_log

    from formation.paper.plan import builtin_text

    base = builtin_text("paper-triangle")
    slow = base.replace(
        'id = "f2"\nrole = "follower"\n',
        'id = "f2"\nrole = "follower"\nlimits = { v_wheel_max = 0.8 }  # figures: slower f2\n',
    )
    if slow == base:
        raise FiguresError("paper-triangle: the f2 robot table is not where it was")
    runs = (
        ("f2 `v_wheel_max = 0.8`", "slow-f2", slow, ()),
        ("`--partition leader@60-75`", "cut", base, ("--partition", "leader@60-75")),
        ("Table 1", "table1", base, ()),
    )
    rows = [
        "| paper-triangle | in band for good from (strict) | max e(F) after 30 s | "
        "leader speed on the first arc (30-50 s) | the leader's reasons (ticks) |",
        "| --- | --- | --- | --- | --- |",
    ]
    out = work / "leader"
    free = total = 0
    for label, tag, text, flags in runs:
        s = _variant_run(out, tag, text, *flags)
        rl = read_log(str(out / tag / "run.mcap"))
        err = [float(m["e_F"]) for t, m in rl.channels.get("/formation/error", []) if t >= 30.0]
        a, b = FORMS_FIRST_ARC
        v = [
            float(m["robots"]["leader"]["v"])
            for t, m in rl.channels.get("/world/poses", [])
            if a <= t <= b and "leader" in m["robots"]
        ]
        reasons: dict[str, int] = {}
        for _, m in rl.channels.get("/wire/leader/group", []):
            reasons[str(m.get("reason"))] = reasons.get(str(m.get("reason")), 0) + 1
        why = ", ".join(f"{k} {n}" for k, n in sorted(reasons.items(), key=lambda x: -x[1]))
        free += reasons.get("free", 0)
        total += sum(reasons.values())
        rows.append(
            f"| {label} | {_t(s['time_to_converge'])} ({_t(s['time_to_converge_strict'])}) | "
            f"{_m(max(err) if err else None)} | "
            + (f"{sum(v) / len(v):.3f} m/s" if v else "-")
            + f" | {why or '-'} |"
        )
    # issue 30 item 4: eq 4's own speed ("free": no bound of the formation below it) against
    # the ticks on which a bound of the formation set the leader's speed instead
    rows.append(
        f"\nEq 4 set the leader's speed (reason `free`) on {free} of the {total} ticks of these "
        "runs; on the others a bound of the formation was lower (`limits`: the slowest "
        "member's speed on its own radius; the rest as named)."
    )
    return "\n".join(rows) + "\n"


TABLE1_CLAIMS = ("1a", "1b", "1c", "2a", "2b", "3a", "3b", "4a", "4b", "7a")
TABLE1_RUNS = ("triangle-variable", "triangle-constant", "triangle-r1to3", "triangle-r8to1")


def kinematic_measured(name: str, delayed: bool):
    """The paper's experiment ``name`` (formation.paper.plan) on the kinematic loop
    (tools.kinematic, the leader slowing for its formation as in the processes; followers one
    period late when ``delayed``), as a formation.paper Measured: the claims of ``formation
    paper`` judge it by the same criteria as the networked runs."""
    import dataclasses

    from formation.agents.core import Limits
    from formation.agents.trajectory import ArcSegment, GroupParams, LeaderPlan
    from formation.world.scenario import load_scenario

    from formation import metrics
    from formation.paper.measure import Measured, leader_arrival
    from formation.paper.plan import paper_experiments
    from tools.kinematic import paper_triangle_starts, simulate

    exp = next(e for e in paper_experiments() if e.name == name)
    sc = load_scenario(exp.base)
    gains = dataclasses.replace(sc.control, **dict(exp.control))
    st = paper_triangle_starts()
    plan = LeaderPlan.from_schedule(
        st["leader"], [ArcSegment(a.length, a.k) for a in sc.path.schedule]
    )
    slots = dict(sc.formation.followers)
    fs = [r.id for r in sc.robots if r.role == "follower"]
    run = simulate(
        plan, {f: st[f] for f in fs}, slots, gains, Limits(), sc.control_period, sc.duration,
        delayed=delayed, group=GroupParams(e_2=gains.e_2),
    )  # fmt: skip
    t = [float(x) for x in run.t]
    v = run.twists["leader"][:, 0]
    w = run.twists["leader"][:, 1]
    frames = [(ti, float(o / u) if u > 1e-9 else 0.0) for ti, u, o in zip(t, v, w, strict=True)]
    arrival = leader_arrival(t, [float(u) for u in v])
    segs = {}
    for f in fs:
        out: list[tuple[float, float, str]] = []
        for ti, mode in zip(t, run.modes[f], strict=True):
            if out and out[-1][2] == mode:
                out[-1] = (out[-1][0], ti, mode)
            else:
                out.append((ti, ti, str(mode)))
        segs[f] = out
    e_d = {f: [abs(float(x) - slots[f].d_q) for x in run.d[f]] for f in fs}
    return Measured(
        name=name,
        label=name,
        band=gains.e_2,
        followers=fs,
        t=t,
        e_F=[float(x) for x in run.e_F],
        d={f: [float(x) for x in run.d[f]] for f in fs},
        l={f: [float(x) for x in run.l[f]] for f in fs},
        d_q={f: [slots[f].d_q] * len(t) for f in fs},
        l_q={f: [slots[f].l_q] * len(t) for f in fs},
        x={f: [float(p[0]) for p in run.poses[f]] for f in fs},
        spec_times=[0.0],
        modes=segs,
        collisions_rr=0,
        collisions_ro=0,
        min_spacing=float(min(run.min_distance)),
        t_eval=t[-1] if arrival is None else min(t[-1], arrival),
        passage=None,
        switches=[x[0] for x in metrics.curvature_switches(frames)],
        grace=metrics.SWITCH_GRACE,
        law_mode={f: [str(m) for m in run.modes[f]] for f in fs},
        law_e_d=e_d,
        gains=gains,
        period=sc.control_period,
    )


def block_table1_loops(work: Path) -> str:
    """The claims of the triangle (Table 1) on the kinematic loop (same tick / one period late)
    and over the network (the runs of ``formation paper``), pursuit form, judged alike."""
    from formation.world.scenario import load_scenario

    from formation.paper.claims import build_claims
    from formation.paper.measure import measure
    from formation.paper.plan import RunResult

    _paper(work)
    loops: dict[str, dict] = {}
    for tag, delayed in (("kinematic", False), ("kinematic, delayed", True)):
        loops[tag] = {n: kinematic_measured(n, delayed) for n in TABLE1_RUNS}
    net = {}
    for n in TABLE1_RUNS:
        rd = work / "paper" / "runs" / n
        res = RunResult(n, str(work / "paper" / "scenarios" / f"{n}.toml"), str(rd),
                        str(rd / "run.mcap"), 0, 0.0)  # fmt: skip
        net[n] = measure(res, load_scenario(res.scenario))
    loops["networked (pymunk, zenoh)"] = net
    cols = {tag: {r.id: r for r in build_claims(ms)} for tag, ms in loops.items()}
    first = next(iter(cols.values()))
    rows = [
        "| # | claim | paper | " + " | ".join(cols) + " |",
        "|---|---|---|" + "---|" * len(cols),
    ]
    for cid in TABLE1_CLAIMS:
        r = first[cid]
        # the gains each law applied are in formation paper's table; here the times only
        cells = [f"{c[cid].measured.split('; gains')[0]} ({c[cid].verdict})" for c in cols.values()]
        rows.append(f"| {cid} | {r.claim} | {r.paper} | " + " | ".join(cells) + " |")
    spacing = [
        "-" if ms["triangle-variable"].min_spacing is None
        else f"{ms['triangle-variable'].min_spacing:.2f} m"
        for ms in loops.values()
    ]  # fmt: skip
    rows.append("| - | min distance between robots | > 0 | " + " | ".join(spacing) + " |")
    return "\n".join(rows) + "\n"


# --- docs/control-extensions.md: the printed form in closed loop, eqs 9-13, the waypoints fit ---

PRINTED_FIGURES = ("paths", "spacings")  # docs/figures/printed-vs-pursuit-NAME.png
PRINTED_ALIGNED = 0.01  # [rad] a follower "aligned" with the reference direction; [m/s] "stands"
CARRY_PATHS = (
    ("-1/12, +1/15, -1/10", ((40.0, -1 / 12), (30.0, 1 / 15), (40.0, -1 / 10))),
    ("-1/12, +1/15, -1/10, 0", ((40.0, -1 / 12), (30.0, 1 / 15), (40.0, -1 / 10), (30.0, 0.0))),
)  # [m, 1/m] arcs to arcs with two sign switches (tests/test_closed_loop.py), then a straight
CARRY_DURATION = 200.0  # [s] the longer path's end
_CARRIED = re.compile(
    r"(\w+): eqs 9-13 carried the state across (\d+) switches, max \|d - d\(poses\)\| (\S+) m"
)


def _heading_off(run, f: str, i: int) -> float:
    """[rad] follower f's heading off the reference direction at its own polar angle, tick i
    (the leader's input's frame), wrapped by the project's wrap_angle."""
    from formation.agents.core import Pose, wrap_angle
    from formation.agents.geometry import path_coords, path_heading

    lead = Pose(*(float(x) for x in run.poses[run.ids[0]][i]))
    v, w = (float(x) for x in run.twists[run.ids[0]][i])
    k = 0.0 if v < 1e-9 else w / v
    x, y, yaw = (float(q) for q in run.poses[f][i])
    sigma, _ = path_coords(lead, k, x, y)
    return wrap_angle(yaw - path_heading(lead, k, sigma))


def _spans(times: Sequence[float], gap: float = 1.5) -> str:
    """Ticks as spans ``a-b s`` (a new span after a gap > ``gap`` s)."""
    out: list[list[float]] = []
    for t in times:
        if out and t - out[-1][1] <= gap:
            out[-1][1] = t
        else:
            out.append([t, t])
    return ", ".join(f"{a:g} s" if a == b else f"{a:g}-{b:g} s" for a, b in out) or "-"


def printed_kinematic() -> dict[str, float | str]:
    """paper-triangle with ``laws = "printed"`` on the kinematic loop (tools.kinematic, the
    leader state of the same tick, the leader's own limits: the setup of
    tests/test_closed_loop.py::test_printed_form_on_paper_triangle_oscillates_in_otr_and_stops_in_sdr_on_straights):
    what the text's list of failures quotes."""
    import dataclasses

    import numpy as np
    from formation.agents.core import Limits
    from formation.agents.laws import otr_gains
    from formation.agents.trajectory import ArcSegment, LeaderPlan
    from formation.world.scenario import load_scenario

    from tools.kinematic import paper_triangle_starts, simulate

    sc = load_scenario("paper-triangle")
    sched = [ArcSegment(a.length, a.k) for a in sc.path.schedule]
    st = paper_triangle_starts()
    slots = dict(sc.formation.followers)
    gains = dataclasses.replace(sc.control, laws="printed")
    plan = LeaderPlan.from_schedule(st["leader"], sched)
    run = simulate(
        plan, {f: st[f] for f in slots}, slots, gains, Limits(), sc.control_period, sc.duration,
    )  # fmt: skip
    t = run.t
    T = sc.control_period
    ends = np.cumsum([s.length for s in sched])
    # the first arc, after the initial heading regulation (ALIGN)
    arc = np.flatnonzero((run.leader_s < ends[0]) & (run.modes["f1"] != "ALIGN"))
    f1, f2 = "f1", "f2"
    head = {f: np.array([_heading_off(run, f, i) for i in arc]) for f in (f1, f2)}
    i2 = arc[int(np.argmax(run.d[f2][arc]))]
    h2 = np.abs(head[f2])
    peak2 = float(h2.max())
    k1 = abs(sched[0].k)
    v_arc = float(run.twists["leader"][arc, 0].max())
    e_d1 = abs(float(run.d[f1][0]) - slots[f1].d_q)
    k_1, _ = otr_gains(e_d1, gains)
    straight = np.flatnonzero((run.leader_s >= ends[0]) & (run.leader_s < ends[1]))
    stand = {
        f: [
            i for i in straight
            if run.modes[f][i] == "SDR" and abs(_heading_off(run, f, i)) < PRINTED_ALIGNED
            and abs(run.twists[f][i][0]) < PRINTED_ALIGNED
        ]
        for f in slots
    }  # fmt: skip
    nxt = next(i for i in range(len(t)) if run.leader_s[i] >= ends[1])
    otr = [i for i in range(len(t)) if run.modes[f1][i] == "OTR"][:5]
    return {
        "f2_d0": float(run.d[f2][0]),
        "f2_dq": slots[f2].d_q,
        "f2_dmax": float(run.d[f2][i2]),
        "f2_t_dmax": float(t[i2]),
        "f2_head": peak2,
        "f2_head_at": _spans([float(t[arc[j]]) for j in np.flatnonzero(h2 >= peak2 - 0.05)]),
        "f1_dmin": float(run.d[f1][arc].min()),
        "f1_dmax": float(run.d[f1][arc].max()),
        "f1_dq": slots[f1].d_q,
        "f1_head": float(np.abs(head[f1]).max()),
        "e_d1": e_d1,
        "k1e": k_1 * e_d1,
        "omega_p": v_arc * k1,
        "f1_v0": ", ".join(f"{run.twists[f1][i][0]:.2f}" for i in otr),
        "t_f1_v0": _spans([float(t[i]) for i in otr]),
        "radius": 1.0 / k1,
        "v_arc": v_arc,
        "v_sdr": v_arc**2 * T * k1,  # rho_f omega_p^2 T on the leader's radius
        "dsigma": math.sqrt(v_arc * T / k1),  # |k| dsigma^2 / T = v_p
        "t_straight": _spans([float(t[i]) for i in straight]),
        "v_straight": float(run.twists["leader"][straight, 0].mean()),
        "stand": {
            f: (
                _spans([float(t[i]) for i in ix]),
                float(t[ix[0]]),
                float(run.l[f][ix[0]]),
                float(t[ix[-1]]),
                float(run.l[f][ix[-1]]),
            )
            for f, ix in stand.items()
            if ix
        },  # fmt: skip
        "t_switch": float(t[nxt]),
        "d1_switch": float(run.d[f1][nxt]),
        "d2_switch": float(run.d[f2][nxt]),
        "final_e_F": float(run.e_F[-1]),
    }


def printed_text(m: Mapping[str, float | str], net: Mapping[str, float] | None = None) -> str:
    """The list of what the printed form does on paper-triangle (kinematic ``m`` of
    printed_kinematic; ``net``: final e(F) [m] of the networked runs by form)."""
    stand = [
        f"{f} at {span} (l_{f[1:]} {la:.1f} m at {ta:g} s, {lb:.1f} m at {tb:g} s"
        + (f", {(lb - la) / (tb - ta):.2f} m/s)" if tb > ta else ")")
        for f, (span, ta, la, tb, lb) in sorted(m["stand"].items())
    ]
    lines = [
        "Kinematic loop (`tools.kinematic.simulate`, the leader state of the same tick):",
        f"- eq 18 on the first (clockwise) arc: f2's offset goes from {m['f2_d0']:.1f} m through "
        f"d_q = {m['f2_dq']:g} m to {m['f2_dmax']:+.1f} m at {m['f2_t_dmax']:g} s (its heading "
        f"up to {m['f2_head']:.2f} rad off the reference direction, at {m['f2_head_at']}); "
        f"f1's offset swings between {m['f1_dmin']:.1f} and {m['f1_dmax']:.1f} m (heading up to "
        f"+-{m['f1_head']:.2f} rad) with d_q = {m['f1_dq']:g} m;",
        f"- eq 18's polar slip at e(d_1) = {m['e_d1']:.1f} m: k_1 e = {m['k1e']:.3f} rad/s "
        f"against omega_p = {m['omega_p']:.3f} rad/s; f1's speed in its first OTR ticks "
        f"({m['t_f1_v0']}): {m['f1_v0']} m/s;",
        f"- eq 21 for an aligned follower at its slot on radius {m['radius']:g} m behind a leader "
        f"at {m['v_arc']:.2f} m/s: rho_f omega_p^2 T = {m['v_sdr']:.2f} m/s; it lags until "
        f"dsigma ~ {m['dsigma']:.1f} m;",
        f"- on the straight ({m['t_straight']}, the leader at {m['v_straight']:.2f} m/s) a "
        f"follower aligned in SDR stands (|v| < {PRINTED_ALIGNED:g} m/s): "
        + ("; ".join(stand) or "none")
        + ";",
        f"- at the next curvature switch (t = {m['t_switch']:g} s) the offsets of eq 14 in the "
        f"new frame are d_1 = {m['d1_switch']:.1f} m and d_2 = {m['d2_switch']:.1f} m; final "
        f"e(F) {m['final_e_F']:.1f} m.",
    ]
    if net:
        lines.append(
            "\nNetworked (`formation run paper-triangle`, `[control] laws` set), final e(F): "
            + ", ".join(f"{form} {e:.3f} m" for form, e in net.items())
            + "."
        )
    lines.append("")
    lines += [
        f"![{n}: printed and pursuit form, paper-triangle, networked]"
        f"(figures/printed-vs-pursuit-{n}.png)"
        for n in PRINTED_FIGURES
    ]
    return "\n".join(lines) + "\n"


_FORMS_DONE: set[Path] = set()  # run folders of _forms_runs made in this process


def _forms_runs(work: Path, name: str, forms: Sequence[str] = ("pursuit", "printed")):
    """The networked runs of built-in ``name`` in the law ``forms``: form -> folder in
    ``work/forms`` (forms-builtins' names; run once per process, kept with --reuse)."""
    out = work / "forms"
    runs = {}
    for form in forms:
        tag = f"{name}-{form}"
        done = REUSE["on"] and (out / tag / "summary.json").exists()
        if out / tag not in _FORMS_DONE and not done:
            _variant_run(out, tag, _form_text(name, form))
        _FORMS_DONE.add(out / tag)
        runs[form] = out / tag
    return runs


def block_printed_loop(work: Path) -> str:
    """The printed form on paper-triangle: the kinematic loop's figures of its failure, the
    networked runs' final e(F), and formation review's paths and spacings figures of the two
    networked runs (written to docs/figures/printed-vs-pursuit-*.png)."""
    import json

    from formation import review

    runs = _forms_runs(work, "paper-triangle")
    order = ("printed", "pursuit")
    data = [review.load_run(str(runs[f] / "run.mcap"), label=f"laws = {f}") for f in order]
    plots = {"paths": review.plot_paths, "spacings": review.plot_spacings}
    for n in PRINTED_FIGURES:
        buf = io.BytesIO()
        plots[n](data).savefig(buf, format="png", dpi=130)
        _write_if_changed(ROOT / "docs" / "figures" / f"printed-vs-pursuit-{n}.png", buf.getvalue())
    net = {
        f: float(json.loads((runs[f] / "summary.json").read_text(encoding="utf-8"))["final_e_F"])
        for f in order
    }
    return printed_text(printed_kinematic(), net)


def _write_if_changed(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` unless it holds them already (a fresh figure is not touched).
    The blocks get no --root and no --check: an image goes to this repository's docs/figures
    and is written even under --check when it differs."""
    if path.exists() and path.read_bytes() == data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    log.info("figures: wrote %s", path)


def carried_in_logs(texts: Sequence[str]) -> dict[str, tuple[int, float]]:
    """follower -> (switches carried, largest |d - d(poses)| [m]) from the agents' logs (the
    line each follower writes at exit, agents/agent.py)."""
    out = {}
    for text in texts:
        for m in _CARRIED.finditer(text):
            out[m.group(1)] = (int(m.group(2)), float(m.group(3)))
    return out


def carry_kinematic() -> list[tuple[str, bool, int, float]]:
    """Eqs 9-13 in the kinematic loop (tools.kinematic's carry_err) on CARRY_PATHS, same tick
    and one period late: (path, delayed, carried ticks, largest difference [m])."""
    import numpy as np
    from formation.agents.core import Gains, Limits
    from formation.agents.trajectory import ArcSegment, LeaderPlan
    from formation.world.scenario import load_scenario

    from tools.kinematic import paper_triangle_starts, simulate

    st = paper_triangle_starts()
    slots = dict(load_scenario("paper-triangle").formation.followers)
    rows = []
    for label, segs in CARRY_PATHS:
        plan = LeaderPlan.from_schedule(st["leader"], [ArcSegment(a, k) for a, k in segs])
        for delayed in (False, True):
            run = simulate(
                plan, {f: st[f] for f in slots}, slots, Gains(), Limits(), 1.0, CARRY_DURATION,
                delayed=delayed,
            )  # fmt: skip
            c = run.carry_err[~np.isnan(run.carry_err)]
            rows.append((label, delayed, int(c.size), float(c.max()) if c.size else math.nan))
    return rows


def carry_text(kin: Sequence[tuple[str, bool, int, float]], net: Mapping[str, tuple]) -> str:
    """The eqs 9-13 block: the kinematic rows of carry_kinematic, the networked followers'."""
    rows = [
        "| loop | leader path (curvature [1/m]) | leader state | carried ticks or switches | "
        "max difference to the state from the poses |",
        "| --- | --- | --- | --- | --- |",
    ]
    for label, delayed, n, worst in kin:
        rows.append(
            f"| kinematic, ticks (the larger of the followers) | {label} | "
            f"{'one period late' if delayed else 'same tick'} | {n} | {worst:.2g} m |"
        )
    for f, (n, worst) in sorted(net.items()):
        rows.append(
            f"| networked paper-triangle, {f}'s log | the built-in's | one period late, "
            f"predicted | {n} | {worst:.2g} m |"
        )
    return "\n".join(rows) + "\n"


def block_eqs_9_13(work: Path) -> str:
    """Eqs 9-13 in the loop: kinematic carry_err, and each follower's count and largest
    difference logged at exit in the networked paper-triangle run (the pursuit run of
    forms-builtins' paper-triangle)."""
    run = _forms_runs(work, "paper-triangle", ("pursuit",))["pursuit"]
    logs = [p.read_text(encoding="utf-8") for p in sorted((run / "logs").glob("*.log"))]
    net = carried_in_logs(logs)
    if not net:
        raise FiguresError(f"{run}/logs: no follower logged its eqs 9-13 line")
    return carry_text(carry_kinematic(), net)


WAYPOINT_VARIANTS = ((2, 1), (5, 1), (2, 0))  # (samples per arc, look-ahead): X8's, then not
NEAR_K_MAX = 0.9  # an arc "at k_max": |k| >= NEAR_K_MAX k_max


def waypoint_fit(
    name: str = "waypoints", step: float = 0.05, samples_per_arc: int = 2, look_ahead: int = 1
) -> dict[str, float]:
    """The fit of eqs 6-8 of built-in ``name`` (the leader's own call,
    LeaderPlan.from_waypoints, or with other ``samples_per_arc`` / ``look_ahead``): counts,
    largest |k|, arcs at k_max, each waypoint's distance to the fitted path (sampled every
    ``step`` m) and the end's distance to the last waypoint."""
    from formation.agents.trajectory import LeaderPlan, _polyline_curvatures, sample_count
    from formation.world.scenario import load_scenario

    sc = load_scenario(name)
    leader = next(r for r in sc.robots if r.role == "leader")
    plan = LeaderPlan.from_waypoints(
        leader.start, sc.path.waypoints, sc.path.k_max, samples_per_arc, look_ahead
    )
    n = max(2, math.ceil(plan.length / step) + 1)
    pts = [plan.pose_at(plan.length * i / (n - 1)) for i in range(n)]
    dist = [min(math.hypot(p.x - x, p.y - y) for p in pts) for x, y in sc.path.waypoints]
    end = pts[-1]
    wx, wy = sc.path.waypoints[-1]
    # eq 6's N on the points the leader fits (its start, then the waypoints), and the count
    # fit_arcs resamples to: max(N, the points, samples_per_arc + 1) (issue 30 item 4)
    fitted = [(leader.start.x, leader.start.y), *sc.path.waypoints]
    l_k = sum(math.dist(a, b) for a, b in zip(fitted, fitted[1:], strict=False))
    eq6 = sample_count(l_k, _polyline_curvatures(fitted))
    return {
        "eq6_n": eq6,
        "fitted_points": len(fitted),
        "samples": max(eq6, len(fitted), samples_per_arc + 1),
        "waypoints": len(sc.path.waypoints),
        "arcs": len(plan.segments),
        "k_abs_max": max(abs(s.k) for s in plan.segments),
        "k_max": sc.path.k_max,
        "dist_max": max(dist),
        "dist_mean": sum(dist) / len(dist),
        "end": math.hypot(end.x - wx, end.y - wy),
        "length": plan.length,
        "at_k_max": sum(abs(s.k) >= NEAR_K_MAX * sc.path.k_max for s in plan.segments),
        "samples_per_arc": samples_per_arc,
        "look_ahead": look_ahead,
    }


def waypoint_text(
    fit: Mapping[str, float], s: Mapping | None, variants: Sequence[Mapping] = ()
) -> str:
    """The arc-fitting block: the fit (waypoint_fit), the networked run's summary.json, and
    the fits of other ``variants`` (waypoint_fit's, X8's choice first) as a table."""
    lines = [
        f"{fit['waypoints']:g} waypoints fitted by {fit['arcs']:g} arcs ({fit['length']:.1f} m), "
        f"|k| <= {fit['k_abs_max']:.3f} 1/m (k_max = {fit['k_max']:g} 1/m); every waypoint "
        f"within {fit['dist_max']:.2f} m of the fitted path (mean {fit['dist_mean']:.2f} m); "
        f"the path ends {fit['end']:.2f} m from the last waypoint.",
        f"Eq 6 gives N = {fit['eq6_n']:g} samples for this path; the fit resamples to "
        f"{fit['samples']:g} ("
        + (
            "eq 6's N decides"
            if fit["samples"] == fit["eq6_n"]
            else f"the {fit['fitted_points']:g} points, start and waypoints, decide: eq 6 has "
            "no effect here"
        )
        + ").",
    ]
    if s is not None:
        lines.append(
            f"Networked run (pursuit form): e(F) in band for good from "
            f"{_t(s['time_to_converge'])} (strict {_t(s['time_to_converge_strict'])}), final "
            f"{_m(s['final_e_F'])}, collisions r-r / r-o {s['collisions_robot_robot']} / "
            f"{s['collisions_robot_obstacle']}."
        )
    if variants:
        lines += [
            "",
            "| samples per arc, look-ahead [groups] | arcs | end to the last waypoint | "
            f"largest waypoint distance | arcs at {NEAR_K_MAX:g} k_max or more |",
            "| --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {v['samples_per_arc']:g}, {v['look_ahead']:g} | {v['arcs']:g} | {v['end']:.2f} m "
            f"| {v['dist_max']:.2f} m | {v['at_k_max']:g} |"
            for v in variants
        ]
    return "\n".join(lines) + "\n"


def block_arc_fitting(work: Path) -> str:
    """Built-in waypoints: the fit of eqs 6-8 and the networked run (forms-builtins' pursuit
    run of it)."""
    import json

    run = _forms_runs(work, "waypoints", ("pursuit",))["pursuit"]
    s = json.loads((run / "summary.json").read_text(encoding="utf-8"))
    variants = [waypoint_fit(samples_per_arc=a, look_ahead=b) for a, b in WAYPOINT_VARIANTS]
    return waypoint_text(waypoint_fit(), s, variants)
