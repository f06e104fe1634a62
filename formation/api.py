"""The Python API: run a scenario, read a run's figures as a pandas DataFrame, sweep.

A run here is the real thing: :func:`run` starts ``formation run`` (world, recorder and one
process per robot over zenoh) in a child process, exactly as the command line does, and
returns a :class:`Run` over the folder it wrote; its ``summary`` is that run's
``summary.json``. :func:`load` opens a finished run (its folder or its ``.mcap`` log);
:func:`sweep` runs ``formation sweep`` and returns its cells. docs/python-api.md is the guide.

    import formation.api as fa
    r = fa.run("paper-triangle", seed=1, faults={"latency": 0.3}, set={"duration": 60})
    r.summary["final_e_F"]          # [m]
    df = r.frames()                 # one row per tick and robot

pandas is an optional dependency: ``pip install 'formation-zenoh[api]'``; :meth:`Run.frames`
and :func:`sweep` say so when it is missing. Units are SI (m, s, rad), as in the log.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pandas is the optional `api` extra
    import pandas as pd

    from formation.world.mcaplog import RunLog

__all__ = ["FRAME_COLUMNS", "Run", "RunError", "load", "run", "sweep"]

# Run.frames(): the columns always there, in this order (then ``info.<key>`` of the laws' info)
FRAME_COLUMNS = (
    "t",  # [s] simulated time of the tick
    "robot",
    "x",  # [m] ground-truth pose (/world/poses)
    "y",  # [m]
    "yaw",  # [rad]
    "v",  # [m/s] measured forward speed (/world/poses)
    "omega",  # [rad/s] measured yaw rate
    "mode",  # the robot's mode (/agents/<id>/status): OTR, SDR, ALIGN, LEAD, ...
    "d",  # [m] offset to the leader's trajectory (/formation/error, eq 2); NaN for the leader
    "l",  # [m] spacing distance to the leader (eq 2); NaN for the leader
    "e_F",  # [m] the formation error of the tick (eq 3), the same on every robot's row
    "v_cmd",  # [m/s] the command the robot sent for the period from t (/wire/robot/<id>/cmd)
    "omega_cmd",  # [rad/s]
)
# faults=: the keys and the `formation run` flags they become
_SCALAR_FAULTS = ("latency", "jitter", "loss", "burst", "corrupt")
_LIST_FAULTS = ("partition", "kill", "freeze")
STOP_WAIT = 20.0  # [s wall] for a run to stop after SIGINT (its launcher stops every child)


class RunError(RuntimeError):
    """A run that did not complete (``formation run`` exit 1, or 130 when interrupted).

    ``returncode`` is the launcher's exit code; ``run`` the :class:`Run` over what it wrote
    (None when it wrote no summary), so a failed run can still be looked at."""

    def __init__(self, message: str, returncode: int, run: Run | None) -> None:
        super().__init__(message)
        self.returncode = returncode
        self.run = run


def _pandas():
    try:
        import pandas
    except ImportError:
        raise ImportError(
            "formation.api needs pandas for DataFrames: pip install 'formation-zenoh[api]' "
            "(or pip install 'pandas>=2')"
        ) from None
    return pandas


class Run:
    """A run's folder: its log (``mcap``), its summary and its frames.

    ``path`` is the run's folder (for :func:`load` of a bare ``.mcap`` file: the file's
    folder); ``returncode`` the exit code of ``formation run`` (None for a loaded run);
    ``output`` what the launcher printed when it ran quiet (its summary table, or why it
    failed)."""

    def __init__(
        self, path: Path, mcap: Path, returncode: int | None = None, output: str = ""
    ) -> None:
        self.path = path
        self.mcap = mcap
        self.returncode = returncode
        self.output = output

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"

    @cached_property
    def log(self) -> RunLog:
        """The log as the project's reader reads it (:func:`formation.world.mcaplog.read_log`),
        its channels' shapes checked."""
        from formation.world.mcaplog import check_contract, read_log

        return check_contract(read_log(str(self.mcap)))

    @cached_property
    def summary(self) -> dict[str, Any]:
        """The run's ``summary.json`` as a dict; for a log without one (a bare ``.mcap``), the
        same figures computed from the log (:func:`formation.metrics.summarize`)."""
        if self.mcap.parent == self.path:
            try:
                return json.loads((self.path / "summary.json").read_text(encoding="utf-8"))
            except FileNotFoundError:
                pass
        from formation.metrics import summarize

        return json.loads(summarize(self.log).to_json())

    def frames(self) -> pd.DataFrame:
        """One row per tick (each /world/poses message) and robot; columns FRAME_COLUMNS, then
        ``info.<key>`` for each number a law logged in its Command.info (NaN where absent).

        A value the log does not hold at a tick (a robot's status lost, the leader's d and
        l, a command not sent) is NaN, or None for ``mode``."""
        return _pandas().DataFrame(_frame_rows(self.log))


def _key(t: float) -> int:
    """A tick's time as an integer key [ns]: the log's times are whole nanoseconds."""
    return round(t * 1e9)


def _frame_rows(log: RunLog) -> dict[str, list[Any]]:
    from formation.metrics import ERROR, POSES

    errors = {_key(t): m for t, m in log.channels.get(ERROR, ())}
    status: dict[tuple[str, int], dict] = {}
    cmds: dict[tuple[str, int], dict] = {}
    for topic, items in log.channels.items():
        parts = topic.split("/")
        if len(parts) == 4 and parts[1] == "agents" and parts[3] == "status":
            status.update({(parts[2], _key(t)): m for t, m in items})
        elif len(parts) == 5 and parts[1:3] == ["wire", "robot"] and parts[4] == "cmd":
            cmds.update({(parts[3], _key(t)): m for t, m in items})
    info_keys = sorted(
        {k for m in status.values() if isinstance(m.get("info"), dict) for k in m["info"]}
    )
    cols: dict[str, list[Any]] = {c: [] for c in FRAME_COLUMNS}
    cols.update({f"info.{k}": [] for k in info_keys})
    nan = math.nan
    for t, msg in sorted(log.channels.get(POSES, ()), key=lambda tm: tm[0]):
        k = _key(t)
        err = errors.get(k, {})
        fol = err.get("followers") or {}
        for rid, p in msg["robots"].items():
            st = status.get((rid, k), {})
            cmd = cmds.get((rid, k), {})
            here = fol.get(rid) or {}
            info = st.get("info") if isinstance(st.get("info"), dict) else {}
            row = {
                "t": t,
                "robot": rid,
                "x": p["x"],
                "y": p["y"],
                "yaw": p["yaw"],
                "v": p["v"],
                "omega": p["omega"],
                "mode": st.get("mode"),
                "d": here.get("d", nan),
                "l": here.get("l", nan),
                "e_F": err.get("e_F", nan),
                "v_cmd": cmd.get("speed", nan),
                "omega_cmd": cmd.get("omega", nan),
            }
            row.update({f"info.{q}": info.get(q, nan) for q in info_keys})
            for c, v in row.items():
                cols[c].append(nan if v is None and c != "mode" else v)
    return cols


def load(path: str | os.PathLike[str]) -> Run:
    """A finished run: its folder (with ``run.mcap``) or an ``.mcap`` log file.

    Raises FileNotFoundError when there is no log there, ValueError when the file is not an
    MCAP log."""
    from formation.world.mcaplog import MCAP_MAGIC

    p = Path(path)
    if p.is_dir():
        mcap, folder = p / "run.mcap", p
        if not mcap.exists():
            raise FileNotFoundError(f"{p}: no run.mcap in this folder (is it a run's folder?)")
    elif p.exists():
        mcap, folder = p, p.parent
    else:
        raise FileNotFoundError(f"{p}: no such run folder or MCAP file")
    with open(mcap, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ValueError(f"{mcap}: not an MCAP log")
    return Run(folder, mcap)


def _fault_argv(faults: Mapping[str, Any]) -> list[str]:
    argv: list[str] = []
    for key, value in faults.items():
        if key in _SCALAR_FAULTS:
            argv += [f"--{key}", str(value)]
        elif key in _LIST_FAULTS:
            for spec in [value] if isinstance(value, str) else value:
                argv += [f"--{key}", str(spec)]
        elif key == "compensation":
            if not isinstance(value, bool):
                raise ValueError(f"faults['compensation']: expected True or False, got {value!r}")
            if not value:
                argv.append("--no-compensation")
        else:
            known = ", ".join((*_SCALAR_FAULTS, *_LIST_FAULTS, "compensation"))
            raise ValueError(f"faults[{key!r}]: no such fault (known: {known})")
    return argv


def _scenario_with(scenario: str, fields: Mapping[str, Any]) -> str:
    """The TOML text of ``scenario`` with each dotted field set (``formation sweep --set``'s
    engine: any path of the scenario model, validated)."""
    from formation.overrides import CliError
    from formation.sweep.plan import set_field
    from formation.world.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(scenario)
        for path, value in fields.items():
            sc = set_field(sc, path, value)
    except (CliError, ScenarioError) as e:
        raise ValueError(str(e).removeprefix("--")) from None
    return sc.text


def run(
    scenario: str | os.PathLike[str] = "paper-triangle",
    *,
    seed: int | None = None,
    set: Mapping[str, Any] | None = None,  # noqa: A002 - the name of the CLI's --set
    faults: Mapping[str, Any] | None = None,
    out: str | os.PathLike[str] | None = None,
    quiet: bool = True,
    duration: float | None = None,
    env: Mapping[str, str] | None = None,
) -> Run:
    """Run ``scenario`` (a built-in name or a TOML file) as ``formation run`` does.

    seed : the run's seed (``--seed``; default the scenario's).
    set : scenario fields by dotted path, e.g. ``{"control.k_l": 1.0, "duration": 60}`` (the
        paths of ``formation sweep --set``); the scenario so changed is written to
        ``OUT/scenario.toml`` and run from there.
    faults : the fault flags of ``formation run``: ``latency``, ``jitter`` [s], ``loss``,
        ``corrupt`` (probabilities), ``burst`` ("P_GB,P_BG"), ``partition``, ``kill``,
        ``freeze`` (a spec or a list of specs) and ``compensation`` (False: off).
    out : the run's folder (a new one; a folder that holds a run is refused); default a new
        temporary folder (``Run.path`` says where).
    quiet : capture what the launcher prints (``Run.output``); False shows the progress line
        and the summary table.
    duration : simulated duration [s] (``--duration``).
    env : environment variables for the run's processes, over this process's (e.g.
        ``{"PYTHONPATH": "examples/my_law"}`` so that the robots import a law of one's own).

    Returns the :class:`Run`. Raises ValueError for bad input (what ``formation run`` refuses
    with exit 2: its one line), :class:`RunError` for a run that did not complete.
    """
    name = os.fspath(scenario)
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="formation-run-"))
    target = name
    if set:
        from formation.cli import is_run_dir

        if folder.is_dir() and is_run_dir(folder):  # before its files are touched
            raise ValueError(f"out {folder}: holds a run already; give a new folder")
        folder.mkdir(parents=True, exist_ok=True)
        target = str(folder / "scenario.toml")
        Path(target).write_text(_scenario_with(name, set), encoding="utf-8")
    argv = [sys.executable, "-m", "formation.cli", "run", target, "--out", str(folder)]
    if seed is not None:
        argv += ["--seed", str(int(seed))]
    if duration is not None:
        argv += ["--duration", repr(float(duration))]
    argv += _fault_argv(faults or {})
    if quiet:
        argv.append("--quiet")
    child_env = {**os.environ, **(env or {})}
    rc, output = _launch(argv, quiet, child_env)
    if rc == 2:
        lines = [ln for ln in output.splitlines() if ln.strip()]
        raise ValueError(lines[-1] if lines else f"formation run {name}: bad input (exit 2)")
    result = Run(folder, folder / "run.mcap", rc, output)
    if rc != 0:
        summary = folder / "summary.json"
        why = None
        if summary.exists():
            why = json.loads(summary.read_text(encoding="utf-8")).get("failure")
        if why is None:
            lines = [ln for ln in output.splitlines() if "run failed" in ln or "error" in ln]
            why = lines[-1] if lines else f"exit {rc}"
        raise RunError(f"formation run {name}: {why}", rc, result if summary.exists() else None)
    return result


def _launch(argv: list[str], quiet: bool, env: dict[str, str]) -> tuple[int, str]:
    """Run the launcher to its end; its exit code and, when quiet, what it printed. Ctrl-C
    here stops it cleanly (SIGINT, as at a terminal), then goes on up."""
    pipe = subprocess.PIPE if quiet else None
    proc = subprocess.Popen(
        argv,
        stdout=pipe,
        stderr=subprocess.STDOUT if quiet else None,
        stdin=subprocess.DEVNULL,
        env=env,
        start_new_session=True,  # its own group: this process decides when it stops
    )
    try:
        out, _ = proc.communicate()
    except BaseException:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=STOP_WAIT)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        raise
    return proc.returncode, (out or b"").decode("utf-8", "replace")


def sweep(
    scenario: str | os.PathLike[str] = "paper-triangle",
    *,
    set: Mapping[str, Sequence[Any]] | None = None,  # noqa: A002 - the CLI's --set
    latency: Sequence[float] | None = None,
    jitter: Sequence[float] | None = None,
    loss: Sequence[float] | None = None,
    burst: Sequence[str] | None = None,
    compensation: str | None = None,
    seeds: int = 2,
    duration: float | None = None,
    zip: bool = False,  # noqa: A002 - the CLI's --zip
    jobs: int | None = None,
    out: str | os.PathLike[str] | None = None,
    runs: bool = False,
    quiet: bool = True,
    env: Mapping[str, str] | None = None,
) -> pd.DataFrame:
    """Run ``formation sweep`` and return its cells (``cells.csv``: one row per point, the
    means over the seeds) as a DataFrame; ``runs=True``: one row per run (``sweep.csv``).

    The axes are those of ``formation sweep``: ``set`` maps a scenario field to its values
    (``{"control.k_l": [1, 2, 3]}``); ``latency``, ``jitter``, ``loss``, ``burst`` the fault
    shorthands; ``compensation`` "on", "off" or "both"; ``seeds`` 1..N per point. With no axis
    at all, the CLI's default grid. ``out`` default: a new temporary folder (in
    ``df.attrs["path"]``, with each run's folder under ``runs/``). A time to converge that
    never came is NaN (the CSV's ``never``; ``converged`` counts the runs that did).

    Raises ValueError for bad input, RunError when a run of the sweep failed (its message
    names how many; the folder keeps what finished).
    """
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="formation-sweep-"))
    argv = [sys.executable, "-m", "formation.cli", "sweep", os.fspath(scenario)]
    for path, values in (set or {}).items():
        texts = [_toml(v) for v in ([values] if isinstance(values, str | int | float) else values)]
        argv += ["--set", f"{path}={','.join(texts)}"]
    for flag, values in (("latency", latency), ("jitter", jitter), ("loss", loss)):
        if values is not None:
            argv += [f"--{flag}", *(str(v) for v in values)]
    if burst is not None:
        argv += ["--burst", *burst]
    if compensation is not None:
        argv += ["--compensation", compensation]
    argv += ["--seeds", str(seeds), "--out", str(folder)]
    if duration is not None:
        argv += ["--duration", repr(float(duration))]
    if zip:
        argv.append("--zip")
    if jobs is not None:
        argv += ["--jobs", str(jobs)]
    rc, output = _launch(argv, quiet, {**os.environ, **(env or {})})
    if rc == 2:
        lines = [ln for ln in output.splitlines() if ln.strip()]
        raise ValueError(lines[-1] if lines else "formation sweep: bad input (exit 2)")
    if rc != 0:
        lines = [ln for ln in output.splitlines() if ln.startswith("formation sweep")]
        raise RunError(lines[-1] if lines else f"formation sweep: exit {rc}", rc, None)
    pd_ = _pandas()
    df = pd_.read_csv(folder / ("sweep.csv" if runs else "cells.csv"), na_values=["never"])
    df.attrs["path"] = str(folder)
    return df


def _toml(v: Any) -> str:
    """A value as the TOML literal ``--set`` takes (strings quoted, booleans lower case)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)
