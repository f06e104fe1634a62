"""The world server's liveliness bookkeeping, without zenoh: samples as zenoh hands them over."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from formation.world.server import RECORDER, Liveliness, await_recorder

PUT, DELETE = "put", "delete"


def sample(key: str, kind: str = PUT) -> SimpleNamespace:
    return SimpleNamespace(key_expr=key, kind=kind)


class Watched(Liveliness):
    """The world's liveliness set, telling when a wait on it has begun."""

    def __init__(self) -> None:
        super().__init__(lambda: None)
        self.bind(DELETE)
        self.waiting = threading.Event()

    def wait_for(self, pred, timeout, stop=None):
        self.waiting.set()
        return super().wait_for(pred, timeout, stop)


def in_background(fn, *args, **kwargs) -> tuple[threading.Thread, list]:
    """Run ``fn`` on a thread of its own; the list gets its result."""
    out: list = []
    th = threading.Thread(target=lambda: out.append(fn(*args, **kwargs)), daemon=True)
    th.start()
    return th, out


def test_tokens_come_and_go():
    alive = Watched()
    alive.on_sample(sample("run/alive/recorder/recorder"))
    alive.on_sample(sample("run/alive/agent/f1"))
    assert RECORDER in alive and ("agent", "f1") in alive
    alive.on_sample(sample("run/alive/recorder/recorder", DELETE))
    assert RECORDER not in alive and alive.snapshot() == {("agent", "f1")}


def test_the_recorder_wait_ends_when_its_token_comes_back():
    alive = Watched()
    th, out = in_background(await_recorder, alive, threading.Event(), timeout=30.0, t=12.0)
    assert alive.waiting.wait(5.0)
    assert th.is_alive()  # no token: it cannot end before its 30 s bound
    alive.on_sample(sample("run/alive/recorder/recorder"))
    th.join(5.0)
    assert not th.is_alive() and out[0] is not None and out[0] < 30.0


def test_the_recorder_wait_gives_up_after_its_bound():
    t0 = time.monotonic()
    assert await_recorder(Watched(), threading.Event(), timeout=0.3, t=0.0) is None
    assert 0.3 <= time.monotonic() - t0 < 5.0


def test_a_stop_ends_the_recorder_wait():
    alive, stop = Watched(), threading.Event()
    th, out = in_background(await_recorder, alive, stop, timeout=60.0, t=0.0)
    assert alive.waiting.wait(5.0)
    stop.set()
    th.join(5.0)  # in slices of 0.1 s, not the whole bound
    assert not th.is_alive() and out == [None]


class Publisher:
    """A publisher's matching status as zenoh reports it: the status now, then each change."""

    def __init__(self, matching: bool) -> None:
        self.matching_status = SimpleNamespace(matching=matching)
        self.listeners: list = []
        self.undeclared = 0
        self.declared = threading.Event()

    def declare_matching_listener(self, callback):
        self.listeners.append(callback)
        self.declared.set()
        return SimpleNamespace(undeclare=lambda: setattr(self, "undeclared", self.undeclared + 1))

    def match(self) -> None:
        self.matching_status = SimpleNamespace(matching=True)
        for cb in self.listeners:
            cb(self.matching_status)


def test_back_means_the_token_and_the_subscription():
    alive, truth = Watched(), Publisher(matching=False)
    alive.on_sample(sample("run/alive/recorder/recorder"))  # the token first
    th, out = in_background(
        await_recorder, alive, threading.Event(), timeout=30.0, t=0.0, truth=truth
    )
    assert truth.declared.wait(5.0)
    assert th.is_alive()  # the token alone does not end it
    truth.match()  # its subscription later
    th.join(5.0)
    assert not th.is_alive() and out[0] is not None
    assert truth.undeclared == 1


def test_a_subscription_that_never_comes_back_ends_the_wait_at_its_bound():
    alive, truth = Watched(), Publisher(matching=False)
    alive.on_sample(sample("run/alive/recorder/recorder"))
    assert await_recorder(alive, threading.Event(), timeout=0.3, t=0.0, truth=truth) is None
    assert truth.undeclared == 1
    matched = Publisher(matching=True)
    assert await_recorder(alive, threading.Event(), timeout=0.3, t=0.0, truth=matched) < 0.3
