"""The recorder's derived work in batches (world.recorder.Derive, ``batched``) writes the log
that the per-tick work writes: the same messages, byte for byte, on every channel, in each
channel's order, whatever the batches' sizes (real LogWriter, MCAP read back)."""

from __future__ import annotations

import random
from collections import defaultdict
from pathlib import Path

from formation.protocol import bundle, keys, messages
from formation.world.mcaplog import LogWriter
from formation.world.recorder import Derive
from formation.world.scenario import load_scenario
from mcap.reader import make_reader

RUN = "batch"


def stream(sc, ticks: int) -> list[tuple[str, bytes]]:
    """A run's wire messages in the order a recorder takes them: each tick, then every robot's
    output of it; the leader's state of tick 12 never comes (e(F) of tick 12 in the held
    frame), and the leader changes the shape at tick 20."""
    T = sc.control_period
    slots = {f: (s.d_q, s.l_q) for f, s in sc.formation.followers.items()}
    out: list[tuple[str, bytes]] = []
    for k in range(ticks):
        t = k * T
        recs = {
            r.id: messages.PoseRecord(
                r.start.x + 0.5 * t, r.start.y + 0.01 * k * (i - 1), 0.02 * k, 0.5, 0.01 * i
            )
            for i, r in enumerate(sc.robots)
        }
        out.append((keys.clock(RUN), messages.Tick(k=k, t=t, poses=recs).encode()))
        for i, r in enumerate(sc.robots):
            p = recs[r.id]
            move = dict(src=r.id, k=k, t=t, x=p.x, y=p.y, yaw=p.yaw, v=0.5, omega=0.01 * i)
            frames = []
            if r.id == sc.leader:
                if k == 20:
                    slots = {f: (d * 1.5, l * 1.5) for f, (d, l) in slots.items()}
                    frames.append(
                        messages.FormationSpecMsg(t=t, leader=r.id, followers=slots).encode()
                    )
                if k != 12:
                    lead = messages.LeaderStateMsg(**move, curvature=0.01 * (k % 5))
                    frames.append(lead.encode())
            frames.append(messages.PeerState(**move).encode())
            frames.append(messages.Command(src=r.id, k=k, t=t, v=0.5, omega=0.0).encode())
            frames.append(
                messages.AgentStatus(
                    src=r.id,
                    k=k,
                    t=t,
                    mode="LEAD" if r.id == sc.leader else "OTR",
                    d=0.1 * i,
                    l=2.0,
                    e_d=0.0,
                    e_l=0.1,
                    e_F=0.05 * (k % 3),
                ).encode()  # fmt: skip
            )
            out.append((keys.output(RUN, r.id), bundle.pack(frames)))
    return out


def record(path: Path, sc, msgs, batched: bool, seed: int = 0) -> None:
    rng = random.Random(seed)
    with LogWriter(str(path), {"run_id": RUN}) as w:
        d = Derive(w, sc, RUN, batched=batched)
        i = 0
        while i < len(msgs):
            n = rng.randint(1, 40) if batched else 1
            for key, raw in msgs[i : i + n]:
                d.on(key, raw)
            d.settle()
            i += n
        d.flush()
        d.close()


def channels(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out[channel.topic].append((message.log_time, message.data))
    return dict(out)


def test_derived_work_in_batches_logs_exactly_what_per_tick_work_logs(tmp_path: Path) -> None:
    sc = load_scenario("paper-triangle")
    msgs = stream(sc, 60)
    record(tmp_path / "tick.mcap", sc, msgs, batched=False)
    want = channels(tmp_path / "tick.mcap")
    derived = ("/world/poses", "/formation/error", "/formation/frame", "/formation/spec", "/scene")
    assert all(want.get(c) for c in derived), sorted(want)
    assert len(want["/formation/error"]) == 60 and len(want["/formation/spec"]) == 2
    frames = [m for _, m in want["/formation/frame"]]
    assert any(b'"held"' in m for m in frames) and any(b'"command"' in m for m in frames)
    for seed in (1, 2, 3):
        record(tmp_path / f"batch-{seed}.mcap", sc, msgs, batched=True, seed=seed)
        assert channels(tmp_path / f"batch-{seed}.mcap") == want
