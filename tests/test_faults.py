"""Fault models: statistics, determinism, partitions, configuration validation, CLI helpers."""

from __future__ import annotations

import math
import random

import pytest
from formation.agents.faults import (
    FaultInjector,
    FaultsConfig,
    GilbertElliott,
    LinkFault,
    Partition,
    ProcessFault,
    link_fault_from_flags,
    link_matches,
    parse_burst,
    parse_partition,
    stream_seed,
)
from formation.protocol.messages import Command, DecodeError, decode

DT = 0.1  # [s] control period


def run(cfg: FaultsConfig, n: int, src: str = "leader", seed: int = 1, kind: str = "leader"):
    fi = FaultInjector(cfg, seed, "f1")
    for i in range(n):
        fi.offer(src, kind, i * DT, i.to_bytes(4, "big"))
    return fi, fi.due(math.inf)


def one(**kw) -> FaultsConfig:
    return FaultsConfig(links=(LinkFault(**kw),))


def test_perfect_network_delivers_everything_in_order() -> None:
    fi, out = run(FaultsConfig(), 100)
    assert [int.from_bytes(d.payload, "big") for d in out] == list(range(100))
    assert all(d.t_due == d.t_sent for d in out)
    assert fi.drain_events() == []


@pytest.mark.parametrize("p", [0.05, 0.2, 0.5])
def test_bernoulli_loss_rate_within_binomial_tolerance(p: float) -> None:
    n = 20000
    fi, out = run(one(loss=p), n)
    lost = n - len(out)
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(lost - n * p) < 4.5 * sigma
    events = fi.drain_events()
    assert len(events) == lost and all(e.kind == "drop" for e in events)


def test_gilbert_elliott_mean_burst_and_loss() -> None:
    ge = GilbertElliott(p_gb=0.01, p_bg=0.1)  # mean burst 10 messages, stationary loss 1/11
    n = 200_000
    fi, out = run(one(burst=ge), n)
    got = {int.from_bytes(d.payload, "big") for d in out}
    bursts, run_len = [], 0
    for i in range(n):
        if i not in got:
            run_len += 1
        elif run_len:
            bursts.append(run_len)
            run_len = 0
    mean = sum(bursts) / len(bursts)
    assert abs(mean - ge.mean_burst) < 0.1 * ge.mean_burst, mean
    loss = 1 - len(out) / n
    assert abs(loss - ge.loss_rate) < 0.15 * ge.loss_rate, loss
    kinds = {e.kind for e in fi.drain_events()}
    assert kinds == {"drop", "burst"}


@pytest.mark.parametrize("dist", ["uniform", "normal", "exponential"])
def test_latency_and_jitter_bounds(dist: str) -> None:
    lat, jit = 0.3, 0.1
    _, out = run(one(latency=lat, jitter=jit, jitter_dist=dist), 5000)
    delays = [d.t_due - d.t_sent for d in out]
    assert min(delays) >= lat
    mean_extra = sum(delays) / len(delays) - lat
    expected = {"uniform": jit / 2, "normal": jit * math.sqrt(2 / math.pi), "exponential": jit}
    assert abs(mean_extra - expected[dist]) < 0.1 * expected[dist]
    if dist == "uniform":
        assert max(delays) <= lat + jit
    if dist == "exponential":
        assert max(delays) > lat + 3 * jit  # the tail is there


def test_due_releases_by_time_then_src_then_order() -> None:
    fi = FaultInjector(one(latency=0.25, jitter=0.3), 3, "f1")
    for i in range(50):
        for src in ("b", "a", "c"):
            fi.offer(src, "peer", i * DT, b"%d" % i)
    released = []
    t = 0.0
    while fi.pending():
        t += DT
        batch = fi.due(t)
        assert all(d.t_due <= t for d in batch)
        released += batch
    assert len(released) == 150
    keys = [(d.t_due, d.src) for d in released]
    assert keys == sorted(keys)


def test_reordering_and_duplication() -> None:
    fi, out = run(one(reorder=0.3, reorder_delay=0.5, duplicate=0.2), 2000)
    order = [int.from_bytes(d.payload, "big") for d in out]
    assert order != sorted(order)
    assert len(out) > 2000 + 300  # ~400 duplicates
    kinds = {e.kind for e in fi.drain_events()}
    assert kinds == {"reorder", "duplicate"}


def test_corruption_is_caught_by_the_codec() -> None:
    cfg = one(corrupt=0.05)
    fi = FaultInjector(cfg, 5, "world")
    sent = [Command("f1", k, k * DT, 0.5, 0.1).encode() for k in range(4000)]
    for k, data in enumerate(sent):
        fi.offer("f1", "cmd", k * DT, data)
    bad = 0
    for d in fi.due(math.inf):
        try:
            decode(d.payload)
        except DecodeError:
            bad += 1
    events = [e for e in fi.drain_events() if e.kind == "corrupt"]
    assert bad == len(events) == fi.counts["corrupted"]
    assert abs(bad - 200) < 4.5 * math.sqrt(4000 * 0.05 * 0.95)


def fates(seed: int, order: list[tuple[str, str, int]]) -> dict:
    cfg = one(latency=0.1, jitter=0.2, loss=0.3, burst=GilbertElliott(0.05, 0.3), duplicate=0.1)
    fi = FaultInjector(cfg, seed, "f1")
    for src, kind, i in order:
        fi.offer(src, kind, i * DT, f"{src}{kind}{i}".encode())
    return {(d.src, d.payload, round(d.t_due, 12)) for d in fi.due(math.inf)}


def test_same_seed_same_fates_independent_of_interleaving() -> None:
    msgs = [(src, kind, i) for i in range(300) for src in ("leader", "f2") for kind in ("peer",)]
    msgs += [("leader", "leader", i) for i in range(300)]
    base = fates(11, msgs)
    shuffled = msgs[:]
    random.Random(0).shuffle(shuffled)
    # keep each (src, kind) stream in its own order: only the interleaving changes
    streams: dict = {}
    for m in msgs:
        streams.setdefault(m[:2], []).append(m)
    pos = {k: 0 for k in streams}
    interleaved = []
    for m in shuffled:
        k = m[:2]
        interleaved.append(streams[k][pos[k]])
        pos[k] += 1
    assert fates(11, interleaved) == base
    assert fates(11, msgs) == base
    assert fates(12, msgs) != base


def test_stream_seed_is_stable_and_distinct() -> None:
    assert stream_seed(1, "a", "b", "peer") == stream_seed(1, "a", "b", "peer")
    assert stream_seed(1, "a", "b", "peer") != stream_seed(1, "b", "a", "peer")
    assert stream_seed(1, "a", "b", "peer") != stream_seed(2, "a", "b", "peer")
    # a fixed value: the same in every process and Python version (no hash() randomization)
    assert stream_seed(0, "leader", "f1", "leader") == int.from_bytes(
        __import__("hashlib").blake2b(b"0|leader|f1|leader", digest_size=16).digest(), "big"
    )


def test_links_and_kinds_filters() -> None:
    cfg = FaultsConfig(links=(LinkFault(links=("leader->f*",), kinds=("leader",), loss=1.0),))
    _, out = run(cfg, 10, src="leader", kind="leader")
    assert out == []
    _, out = run(cfg, 10, src="leader", kind="status")
    assert len(out) == 10
    _, out = run(cfg, 10, src="f2", kind="leader")
    assert len(out) == 10
    assert link_matches("*", "a", "b") and link_matches("*->b", "a", "b")
    assert not link_matches("a->c", "a", "b")


def test_partition_isolates_in_its_window() -> None:
    cfg = FaultsConfig(partitions=(Partition(start=2.0, end=3.0, isolate=("leader",)),))
    fi, out = run(cfg, 50)
    sent = sorted(d.t_sent for d in out)
    assert all(not 2.0 <= t < 3.0 for t in sent)
    assert len(out) == 40
    assert {e.kind for e in fi.drain_events()} == {"partition"}
    _, out = run(cfg, 50, src="f2")  # f2 -> f1 is not cut
    assert len(out) == 50


def test_partition_by_link_pattern() -> None:
    cfg = FaultsConfig(partitions=(parse_partition("leader->*@0-1"),))
    _, out = run(cfg, 20)
    assert len(out) == 10


def test_parse_partition() -> None:
    assert parse_partition("leader@60-70") == Partition(60.0, 70.0, isolate=("leader",))
    assert parse_partition("f1,f2@10-20.5") == Partition(10.0, 20.5, isolate=("f1", "f2"))
    for bad in ("leader", "leader@70-60", "@1-2", "a@1", "a@x-2", "a/b@1-2", "a@1-2@3", "a@-1-2"):
        with pytest.raises(ValueError):
            parse_partition(bad)


def test_link_fault_from_flags() -> None:
    f = link_fault_from_flags(0.3, 0.1, 0.2, (0.01, 0.05))
    assert f.latency == 0.3 and f.loss == 0.2 and f.burst == GilbertElliott(0.01, 0.05)
    assert parse_burst("0.01,0.05") == (0.01, 0.05)
    for kwargs, flag in (
        ({"latency": -1.0}, "--latency"),
        ({"jitter": math.nan}, "--jitter"),
        ({"loss": 1.5}, "--loss"),
        ({"burst": (0.1, 0.0)}, "--burst"),
        ({"burst": (2.0, 0.5)}, "--burst"),
    ):
        with pytest.raises(ValueError, match=flag):
            link_fault_from_flags(**kwargs)
    with pytest.raises(ValueError):
        parse_burst("0.1")


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (LinkFault, {"loss": -0.1}),
        (LinkFault, {"latency": math.inf}),
        (LinkFault, {"jitter_dist": "cauchy"}),
        (LinkFault, {"links": ("a-b",)}),
        (LinkFault, {"links": ()}),
        (LinkFault, {"kinds": ("video",)}),
        (LinkFault, {"links": "leader->f1"}),
        (GilbertElliott, {"p_gb": 1.2}),
        (Partition, {"start": 5.0, "end": 5.0, "isolate": ("a",)}),
        (Partition, {"start": 1.0, "end": 2.0}),
        (Partition, {"start": 1.0, "end": 2.0, "isolate": ("a b",)}),
        (ProcessFault, {"robot": "f1", "kind": "explode", "at": 1.0}),
        (ProcessFault, {"robot": "f1", "kind": "kill", "at": 5.0, "until": 4.0}),
        (FaultsConfig, {"stale_after": 5.0, "slow_after": 4.0}),
        (FaultsConfig, {"command_timeout": 0.0}),
        (FaultsConfig, {"links": ({"loss": 0.1},)}),
    ],
)
def test_invalid_config_is_refused(cls: type, kwargs: dict) -> None:
    with pytest.raises(ValueError):
        cls(**kwargs)


def test_lists_from_a_parser_become_tuples() -> None:
    f = LinkFault(links=["leader->*"], kinds=["leader"])
    assert f.links == ("leader->*",) and f.kinds == ("leader",)
    c = FaultsConfig(links=[f])
    assert c.links == (f,)
