"""The launcher's reasons for stopping a run, without processes."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

from formation.run import STALLED, Child, _recorder_gone


def child(name: str, returncode: int | None = None) -> Child:
    c = Child(name, [], Path(f"logs/{name}.log"))
    c.proc = SimpleNamespace(returncode=returncode)
    return c


def test_a_recorder_that_gave_up_on_a_stalled_run_points_at_the_world():
    why = _recorder_gone(child("recorder", 0), child("world"), STALLED + 90.0, 75.0)
    assert why.startswith("the run made no progress for 120 s after t=75.0 s")
    assert "the recorder gave up (exit 0)" in why and why.endswith("logs/world.log")


def test_a_recorder_that_died_mid_run_is_named():
    why = _recorder_gone(child("recorder", -9), child("world"), 0.3, 75.0)
    assert why == "the recorder died (exit -9); see logs/recorder.log"
