"""The recorder's writing thread yields the CPU to the lockstep; zenoh's threads do not."""

from __future__ import annotations

import os
import sys
import threading

import pytest

from world.recorder import lower_thread_priority

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="a thread's nice value is Linux's")


def _nice(tid: int) -> int:
    return os.getpriority(os.PRIO_PROCESS, tid)


def test_the_writer_lowers_its_own_priority_and_no_other_threads() -> None:
    before = _nice(threading.get_native_id())
    other_ready, other_done = threading.Event(), threading.Event()
    other: dict[str, int] = {}
    seen: dict[str, int | None] = {}

    def bystander() -> None:  # stands for zenoh's threads, started before the call
        other["tid"] = threading.get_native_id()
        other_ready.set()
        other_done.wait(10)

    def writer() -> None:
        seen["first"] = lower_thread_priority(before + 7)
        seen["again"] = lower_thread_priority(before + 3)  # a priority is never raised back
        seen["own"] = _nice(threading.get_native_id())

    b = threading.Thread(target=bystander)
    b.start()
    assert other_ready.wait(10)
    w = threading.Thread(target=writer)
    w.start()
    w.join(10)
    try:
        assert _nice(other["tid"]) == before
    finally:
        other_done.set()
        b.join(10)
    want = min(before + 7, 19)
    assert seen == {"first": want, "again": want, "own": want}
    assert _nice(threading.get_native_id()) == before
