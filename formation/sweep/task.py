"""One cell of a sweep as a task: a real ``formation run`` in its own process group.

The task is what every executor runs (a thread here, a Dask or Ray worker elsewhere): it
writes the cell's scenario file, starts ``formation run`` on it, and returns the run's result.
It asks the run to stop (SIGINT, the launcher's clean stop) when its executor says so, and it
SIGKILLs the run's process group before it returns, so no child process outlives its task.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

POLL = 0.2  # [s wall] how often a task looks whether it should stop
STOP_WAIT = 20.0  # [s wall] for a run to stop after SIGINT (its launcher stops each child)
INTERRUPTED = 130  # the launcher's exit code after SIGINT


@dataclass(frozen=True, slots=True)
class RunSpec:
    """What a worker needs to run one cell (plain data: it is pickled to remote workers)."""

    name: str  # the cell's directory name
    scenario_toml: str  # the cell's whole scenario (the point's overrides applied)
    seed: int
    out_dir: str | None  # where the run writes, if the worker sees it; None: a temporary dir
    procs: int  # processes of the run: launcher, world, recorder, one per robot


def _summary_fields(s: dict) -> dict:
    msgs = s.get("messages") or {}
    return {
        "final_error": s.get("final_e_F"),
        "time_to_converge": s.get("time_to_converge"),
        "collisions": s.get("collisions"),
        "min_distance": s.get("min_spacing"),
        "dropped": msgs.get("dropped"),
        "invalid": msgs.get("invalid"),
        "failure": s.get("failure"),
    }


def _killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _pack(d: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        tar.add(d, arcname=".")
    return buf.getvalue()


def run_spec(spec: RunSpec, should_stop: Callable[[], bool] = lambda: False) -> dict:
    """Run one cell; the result row (``exit`` 130 when it was stopped) and, from a temporary
    directory, the run's files packed (``files``, a tar.gz of the run directory)."""
    if spec.out_dir is None:
        with tempfile.TemporaryDirectory(prefix="formation-sweep-") as tmp:
            row = _run_in(spec, Path(tmp), should_stop)
            row["files"] = _pack(Path(tmp))
            return row
    return _run_in(spec, Path(spec.out_dir), should_stop)


def _run_in(spec: RunSpec, d: Path, should_stop: Callable[[], bool]) -> dict:
    row: dict = {"name": spec.name, "seed": spec.seed}
    if should_stop():  # stopped before it began: nothing ran
        row["exit"] = INTERRUPTED
        return row
    d.mkdir(parents=True, exist_ok=True)
    (d / "scenario.toml").write_text(spec.scenario_toml, encoding="utf-8")
    argv = [sys.executable, "-m", "formation.cli", "run", str(d / "scenario.toml")]
    # the cell's folder is the sweep's own: a cell run again (--resume) replaces its run there
    argv += ["--out", str(d), "--force", "--quiet", "--seed", str(spec.seed)]
    t0 = time.monotonic()
    with open(d / "run.log", "wb") as fh:
        proc = subprocess.Popen(
            argv,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # its own group: a terminal's Ctrl-C is the sweep's to pass on
        )
    try:
        rc = _wait(proc, should_stop)
    except BaseException:  # Ray's cancel raises KeyboardInterrupt here: stop the run, then go
        _stop(proc)
        raise
    finally:
        _killpg(proc.pid, signal.SIGKILL)  # whatever of the run is left
    row["exit"] = rc
    row["wall_s"] = round(time.monotonic() - t0, 3)
    try:
        row.update(_summary_fields(json.loads((d / "summary.json").read_text())))
        row["summary"] = True
    except (OSError, ValueError):
        row["summary"] = False
    return row


def _wait(proc: subprocess.Popen, should_stop: Callable[[], bool]) -> int:
    while True:
        try:
            return proc.wait(timeout=POLL)
        except subprocess.TimeoutExpired:
            if should_stop():
                return _stop(proc)


def _stop(proc: subprocess.Popen) -> int:
    """SIGINT to the launcher (it stops its children cleanly), then SIGKILL to the group."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=STOP_WAIT)
        except subprocess.TimeoutExpired:
            _killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode if proc.returncode != -signal.SIGINT else INTERRUPTED
