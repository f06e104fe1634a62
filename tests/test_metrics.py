"""Run metrics on known data: a synthetic run written by the channel contract, and small logs."""

from __future__ import annotations

import itertools
import json
import math
import re
from pathlib import Path

import pytest
from formation.world.mcaplog import LogWriter, RunLog, read_log

from formation import metrics
from tests.test_mcaplog import CONTACTS, HANDOVER, Synthetic, write_synthetic_run


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Synthetic:
    return write_synthetic_run(tmp_path_factory.mktemp("metrics") / "run.mcap")


@pytest.fixture(scope="module")
def summary(synthetic) -> metrics.RunSummary:
    return metrics.summarize(read_log(synthetic.path))


def brute_converge(series, band):
    """Reference: the earliest tick from which every later e(F) is within the band."""
    for i in range(len(series)):
        if all(e <= band for _, e in series[i:]):
            return series[i][0]
    return None


def test_final_error_and_time_to_converge(synthetic, summary):
    assert summary.band == 0.5  # from the run's metadata
    assert summary.final_e_F == pytest.approx(synthetic.e_F[-1][1], abs=1e-12)
    assert summary.max_e_F == pytest.approx(max(e for _, e in synthetic.e_F))
    expected = brute_converge(synthetic.e_F, 0.5)
    assert expected is not None and 20.0 < expected < 60.0
    assert summary.time_to_converge == pytest.approx(expected, abs=1e-9)
    tighter = metrics.summarize(read_log(synthetic.path), band=0.05)
    assert tighter.time_to_converge == pytest.approx(brute_converge(synthetic.e_F, 0.05))
    assert tighter.time_to_converge > summary.time_to_converge
    never = metrics.summarize(read_log(synthetic.path), band=1e-6)
    assert never.time_to_converge is None


@pytest.mark.parametrize(
    ("values", "band", "expected"),
    [
        ([3.0, 2.0, 0.4, 0.3], 0.5, 2.0),
        ([3.0, 0.4, 0.6, 0.3], 0.5, 3.0),  # leaving the band restarts the clock
        ([0.1, 0.2], 0.5, 0.0),
        ([1.0, 0.2, 0.9], 0.5, None),
        ([1.0, float("nan"), 0.1], 0.5, 2.0),  # NaN counts as outside
        ([], 0.5, None),
    ],
)
def test_time_to_converge_cases(values, band, expected):
    series = [(float(i), v) for i, v in enumerate(values)]
    assert metrics.time_to_converge(series, band) == expected


def test_collisions_counted_by_kind(summary):
    assert summary.collisions == len(CONTACTS) == 2
    assert summary.collisions_robot_robot == 1
    assert summary.collisions_robot_obstacle == 1


def test_min_spacing_against_brute_force(synthetic, summary):
    best = (math.inf, None, None)
    for t, robots in synthetic.poses:
        for a, b in itertools.combinations(sorted(robots), 2):
            dist = math.dist(robots[a][:2], robots[b][:2])
            if dist < best[0]:
                best = (dist, (a, b), t)
    assert summary.min_spacing == pytest.approx(best[0], abs=1e-12)
    assert summary.min_spacing_pair == best[1]
    assert summary.min_spacing_t == pytest.approx(best[2])


def test_message_counters_sum_of_last_statuses(synthetic, summary):
    for key in ("received", "dropped", "invalid", "sent", "safety_acts"):
        assert summary.messages[key] == sum(c[key] for c in synthetic.counters.values())
    assert summary.messages["invalid"] == 1


def test_modes_and_handover(synthetic, summary):
    assert summary.followers == ["f1", "f2"] and summary.leader == "L"
    for f, t_h in HANDOVER.items():
        segs = summary.modes[f]
        assert [s[2] for s in segs] == ["OTR", "SDR"]
        assert segs[0][0] == 0.0
        assert segs[0][1] == pytest.approx(t_h) == segs[1][0]
        assert segs[1][1] == pytest.approx(synthetic.duration)
        assert summary.handover[f] == pytest.approx(t_h)


def test_faults_counted_and_windows(synthetic, summary):
    assert summary.faults == 2
    assert summary.faults_by_kind == {"partition": 1, "corrupt": 1}
    windows = metrics.fault_windows(read_log(synthetic.path))
    assert windows == [(60.0, 65.0, "partition"), (pytest.approx(80.0), None, "corrupt")]


def _small_log(tmp_path, writes) -> RunLog:
    p = tmp_path / "small.mcap"
    with LogWriter(str(p), {"scenario": "small"}) as w:
        for channel, t, obj in writes:
            w.write(channel, t, obj)
    return read_log(str(p))


def test_fault_windows_from_start_end_pairs(tmp_path):
    rl = _small_log(
        tmp_path,
        [
            ("/faults/events", 1.0, {"t": 1.0, "kind": "partition_start", "src": "a", "dst": "b"}),
            ("/faults/events", 2.0, {"t": 2.0, "kind": "crash", "src": "b", "dst": ""}),
            ("/faults/events", 4.0, {"t": 4.0, "kind": "partition_end", "src": "a", "dst": "b"}),
            ("/faults/events", 5.0, {"t": 5.0, "kind": "freeze", "detail": {"duration": 2.0}}),
        ],
    )
    assert metrics.fault_windows(rl) == [
        (1.0, 4.0, "partition"),
        (2.0, None, "crash"),
        (5.0, 7.0, "freeze"),
    ]


def test_mode_segments_alternating(tmp_path):
    modes = ["ALIGN", "OTR", "OTR", "SDR", "OTR", "SDR", "SDR"]
    rl = _small_log(
        tmp_path,
        [
            ("/agents/f/status", float(k), {"t": float(k), "mode": m, "received": k})
            for k, m in enumerate(modes)
        ],
    )
    segs = metrics.mode_segments(rl, "f")
    assert segs == [
        (0.0, 1.0, "ALIGN"),
        (1.0, 3.0, "OTR"),
        (3.0, 4.0, "SDR"),
        (4.0, 5.0, "OTR"),
        (5.0, 6.0, "SDR"),
    ]
    assert metrics.handover_time(segs) == 3.0
    assert metrics.message_counters(rl) == {"received": 6}


def test_error_recomputed_from_poses_and_spec_alone(synthetic):
    """e(F) from /world/poses + /formation/spec through agents.geometry agrees with the
    logged e(F), which the synthetic writer computed by its own eq 3 from exact geometry."""
    rl = read_log(synthetic.path)
    del rl.channels["/formation/error"]  # nothing but poses and spec is used
    rec = metrics.recompute_error(rl)
    assert len(rec) == len(synthetic.e_F)
    for (t, e), (t_ref, e_ref) in zip(rec, synthetic.e_F, strict=True):
        assert t == pytest.approx(t_ref)
        assert e == pytest.approx(e_ref, abs=1e-6)
    # and the summary falls back to it when /formation/error is absent
    s = metrics.summarize(rl)
    assert s.time_to_converge == pytest.approx(brute_converge(synthetic.e_F, 0.5))


def test_summary_json_and_table(summary):
    d = json.loads(summary.to_json())
    assert d["final_e_F"] == pytest.approx(summary.final_e_F)
    assert d["collisions"] == 2 and d["handover"]["f1"] == pytest.approx(30.0)
    assert d["truncated"] is False
    table = summary.format_table()
    for row in ("final e(F) [m]", "time to converge [s]", "collisions", "min spacing [m]"):
        assert row in table
    assert f"{summary.time_to_converge:.1f}" in table
    assert "msgs recv/drop/invalid" in table and "4800/48/1" in table


def test_truncated_summary_reports_loss(synthetic, tmp_path):
    data = Path(synthetic.path).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    s = metrics.summarize(read_log(str(cut)))
    assert s.truncated and s.bytes_lost > 0
    # neither the world's last tick nor the plan is known: the loss is unknown, not guessed
    assert math.isnan(s.seconds_lost) and s.world_end is None
    assert s.t_end < synthetic.duration
    assert "log lost" in s.format_table() and "world's last tick unknown" in s.format_table()
    json.loads(s.to_json())
    # the world's last tick known (the launcher's): the loss is measured from it
    s = metrics.summarize(read_log(str(cut)), world_end=(synthetic.duration, "the test"))
    assert s.seconds_lost == pytest.approx(synthetic.duration - s.t_end)
    assert s.seconds_unlogged == pytest.approx(synthetic.duration - s.t_end)
    assert f"world's last tick t={synthetic.duration:.1f} s (the test)" in s.format_table()


def _poses(times):
    return [("/world/poses", t, {"t": t, "robots": {}}) for t in times]


@pytest.mark.parametrize(
    ("ks", "expected"),
    [
        (range(10), []),
        ([0, 1, 2, 6, 7], [(0.3, 0.5, 3)]),
        ([0, 2, 3, 9], [(0.1, 0.1, 1), (0.4, 0.8, 5)]),
        ([0], []),
        ([], []),
    ],
)
def test_log_gaps_are_the_ticks_missing_between_logged_ones(ks, expected):
    got = metrics.log_gaps([k * 0.1 for k in ks], 0.1)
    assert [(round(a, 9), round(b, 9), n) for a, b, n in got] == expected


def test_summary_reports_the_ticks_missing_from_the_log(tmp_path):
    ks = [*range(0, 40), *range(52, 60)]  # ticks 40-51 never logged
    rl = _small_log(tmp_path, _poses([k * 0.25 for k in ks]))
    assert rl.metadata["run"].get("control_period") is None  # T from the ticks themselves
    s = metrics.summarize(rl)
    assert s.ticks_missing == 12
    assert s.log_gaps == [pytest.approx((10.0, 12.75))]
    assert "12 ticks (t=10.0-12.8 s)" in s.format_table()
    assert json.loads(s.to_json())["ticks_missing"] == 12
    whole = metrics.summarize(_small_log(tmp_path, _poses([k * 0.25 for k in range(60)])))
    assert whole.ticks_missing == 0 and whole.log_gaps == []
    assert re.search(r"log gaps\s+none", whole.format_table())


def test_control_period_comes_from_the_run_metadata(tmp_path):
    p = tmp_path / "meta.mcap"
    with LogWriter(str(p), {"scenario": "small", "control_period": "0.5"}) as w:
        for t in (0.0, 1.0, 2.0, 3.0):  # every other tick: the shortest step is not T
            w.write("/world/poses", t, {"t": t, "robots": {}})
    s = metrics.summarize(read_log(str(p)))
    assert s.ticks_missing == 3
    assert s.log_gaps == [pytest.approx((0.5, 0.5)), pytest.approx((1.5, 1.5)), (2.5, 2.5)]
    assert "3 ticks (3 gaps)" in s.format_table()


# --- the frame of the leader's input, switch transients, graced time to converge ------------


def test_switches_and_their_transients():
    """Two jumps of the frame's curvature (the second decays over ticks: one switch), e(F)
    leaving its band for two ticks after the first switch and never after the second."""
    frames = [
        (float(t), 0.0 if t < 10 else (-0.08 if t < 20 else 0.05 - 0.03 * (t == 20)))
        for t in range(30)
    ]
    frames[21] = (21.0, 0.025)  # the leader's correction settling: part of the switch at 20
    sw = metrics.curvature_switches(frames)
    assert [s[0] for s in sw] == [10.0, 20.0]
    assert sw[0][1:] == (0.0, -0.08)
    e = [2.0 - 0.2 * t if t < 8 else 0.1 for t in range(30)]
    e[10], e[11] = 0.9, 0.6  # the transient of the switch at 10
    series = [(float(t), v) for t, v in enumerate(e)]
    tr = metrics.switch_transients(series, sw, 0.5)
    assert [(w.t, w.peak_e_F, w.t_back, w.recovery) for w in tr] == [
        (10.0, 0.9, 12.0, 2.0),
        (20.0, 0.1, 20.0, 0.0),
    ]
    assert metrics.time_to_converge(series, 0.5) == 12.0  # strict
    assert metrics.time_to_converge_graced(series, 0.5, [s[0] for s in sw], 10.0) == 8.0
    # outside the grace window the transient counts again; a run ending out of band never
    assert metrics.time_to_converge_graced(series, 0.5, [s[0] for s in sw], 1.0) == 12.0
    assert metrics.time_to_converge_graced([*series, (30.0, 0.7)], 0.5, [29.5], 10.0) is None
    # a switch before the band was first entered is not a transient
    assert metrics.switch_transients(series, [(5.0, 0.0, 0.1)], 0.5) == []


def test_recorder_uses_the_leaders_input_as_the_frame():
    """world.recorder.Derive: e(F) of tick k in the frame of the leader's state of tick k,
    whichever comes first; 'held' when the leader's state of a tick never comes; the logged
    e(F) equals metrics.recompute from /world/poses, /formation/spec and /formation/frame."""
    from formation.agents.core import Pose, Twist
    from formation.agents.geometry import formation_error, path_point, slot_path_position
    from formation.protocol import bundle, keys
    from formation.protocol import messages as m
    from formation.world.recorder import Derive
    from formation.world.scenario import load_scenario

    class Sink:
        def __init__(self):
            self.channels: dict[str, list] = {}

        def write(self, topic, t, obj):
            self.channels.setdefault(topic, []).append((t, obj))

        def scene(self, *a, **kw):
            pass

        def log(self, *a, **kw):
            pass

    sc = load_scenario("paper-triangle")
    sink = Sink()
    dv = Derive(sink, sc)
    slots = dict(sc.formation.followers)
    k_cmd = -1 / 12
    lead = Pose(0.0, 12.0, 0.0)

    def tick(k):  # the world's tick (without sensor noise its poses are the ground truth)
        recs = {"leader": m.PoseRecord(lead.x, lead.y, lead.yaw, 1.0, 0.0)}  # measured: straight
        for f, s in slots.items():
            x, y = path_point(lead, k_cmd, *slot_path_position(s, k_cmd))
            recs[f] = m.PoseRecord(x, y + 0.01 * k, 0.0, 1.0, 0.0)
        return m.Tick(k=k, t=float(k), poses=recs)

    def state(k):  # the leader's state of tick k, in its output on its own key
        msg = m.LeaderStateMsg(
            "leader", k, float(k), lead.x, lead.y, lead.yaw, 0.7, 0.7 * k_cmd, k_cmd
        )
        return bundle.pack([msg.encode()])

    run = "r"
    dv.on(keys.clock(run), tick(0).encode())
    dv.on(keys.output(run, "leader"), state(0))  # after its tick
    dv.on(keys.output(run, "leader"), state(1))  # before its tick
    dv.on(keys.clock(run), tick(1).encode())
    for k in (2, 3, 4):  # the leader's state of tick 2 never comes
        dv.on(keys.clock(run), tick(k).encode())
        if k != 2:
            dv.on(keys.output(run, "leader"), state(k))
    dv.flush()
    frames = sorted(sink.channels["/formation/frame"], key=lambda tm: tm[0])
    assert [f["source"] for _, f in frames] == ["command", "command", "held", "command", "command"]
    assert all(f["k"] == pytest.approx(k_cmd) for _, f in frames)
    errs = dict(sink.channels["/formation/error"])
    assert sorted(errs) == [0.0, 1.0, 2.0, 3.0, 4.0]
    poses0 = {r: Pose(p.x, p.y, p.yaw) for r, p in tick(0).poses.items()}
    assert errs[0.0]["e_F"] < 1e-9  # in their eq 20 slots of the commanded arc
    want_meas = formation_error(poses0, "leader", Twist(1.0, 0.0), slots).e_F
    assert errs[0.0]["e_F_measured"] == pytest.approx(want_meas) and want_meas > 0.1
    assert errs[0.0]["e_F_fixed"] > 0.01
    # the independent recomputation from the contract channels agrees
    rl = RunLog(path="mem", channels={k: v for k, v in sink.channels.items()}, metadata={})
    rec = dict((t, fe.e_F) for t, fe in metrics.recompute(rl))
    for t, msg in errs.items():
        assert rec[t] == pytest.approx(msg["e_F"], abs=1e-9)
