"""The world server's liveliness bookkeeping, without zenoh: samples as zenoh hands them over."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from world.server import RECORDER, Liveliness, await_recorder

PUT, DELETE = "put", "delete"


def sample(key: str, kind: str = PUT) -> SimpleNamespace:
    return SimpleNamespace(key_expr=key, kind=kind)


def tracker() -> Liveliness:
    alive = Liveliness(lambda: None)
    alive.bind(DELETE)
    return alive


def later(delay: float, fn) -> threading.Timer:
    timer = threading.Timer(delay, fn)
    timer.start()
    return timer


def test_tokens_come_and_go():
    alive = tracker()
    alive.on_sample(sample("run/alive/recorder/recorder"))
    alive.on_sample(sample("run/alive/agent/f1"))
    assert RECORDER in alive and ("agent", "f1") in alive
    alive.on_sample(sample("run/alive/recorder/recorder", DELETE))
    assert RECORDER not in alive and alive.snapshot() == {("agent", "f1")}


def test_the_recorder_wait_ends_when_its_token_comes_back():
    alive = tracker()
    later(0.3, lambda: alive.on_sample(sample("run/alive/recorder/recorder")))
    waited = await_recorder(alive, threading.Event(), timeout=10.0, t=12.0)
    assert waited is not None and 0.25 <= waited < 5.0


def test_the_recorder_wait_gives_up_after_its_bound():
    t0 = time.monotonic()
    assert await_recorder(tracker(), threading.Event(), timeout=0.3, t=0.0) is None
    assert 0.3 <= time.monotonic() - t0 < 5.0


def test_a_stop_ends_the_recorder_wait():
    stop = threading.Event()
    later(0.2, stop.set)
    t0 = time.monotonic()
    assert await_recorder(tracker(), stop, timeout=60.0, t=0.0) is None
    assert time.monotonic() - t0 < 5.0  # in slices of 0.1 s, not the whole bound


class Publisher:
    """A publisher's matching status as zenoh reports it: the status now, then each change."""

    def __init__(self, matching: bool) -> None:
        self.matching_status = SimpleNamespace(matching=matching)
        self.listeners: list = []
        self.undeclared = 0

    def declare_matching_listener(self, callback):
        self.listeners.append(callback)
        return SimpleNamespace(undeclare=lambda: setattr(self, "undeclared", self.undeclared + 1))

    def match(self) -> None:
        self.matching_status = SimpleNamespace(matching=True)
        for cb in self.listeners:
            cb(self.matching_status)


def test_back_means_the_token_and_the_subscription():
    alive, truth = tracker(), Publisher(matching=False)
    alive.on_sample(sample("run/alive/recorder/recorder"))  # the token first
    later(0.3, truth.match)  # its subscription later
    waited = await_recorder(alive, threading.Event(), timeout=10.0, t=0.0, truth=truth)
    assert waited is not None and waited >= 0.25
    assert truth.undeclared == 1


def test_a_subscription_that_never_comes_back_ends_the_wait_at_its_bound():
    alive, truth = tracker(), Publisher(matching=False)
    alive.on_sample(sample("run/alive/recorder/recorder"))
    assert await_recorder(alive, threading.Event(), timeout=0.3, t=0.0, truth=truth) is None
    assert truth.undeclared == 1
    matched = Publisher(matching=True)
    assert await_recorder(alive, threading.Event(), timeout=0.3, t=0.0, truth=matched) < 0.3
