"""``formation paper``: the paper's Sec. 4 experiments through the real system, claim by claim.

Every experiment is a real ``formation run`` (world, recorder and one process per robot over
zenoh, the pymunk world) of a scenario file written into ``DIR/scenarios/``: the built-in
scenario's own text with the ``[control]`` table or the followers' ``law`` lines changed
(:func:`variant_text`). The runs' MCAP logs are measured afresh every time (nothing measured is
stored in the code), and each claim of the paper's Sec. 4 (Chen, Zhuang, Wang, "A Dynamic
Regulation and Scheduling Scheme for Formation Control", Figs 4-10) is printed beside what this
system measured, with a verdict and the criterion behind it:

    formation paper [--out DIR] [--baselines] [--jobs N] [--quick]

``--baselines`` adds the Desai l-psi and the gradient follower laws (``agents.baselines``) on
the triangle and both passages, with and without network faults. Writes ``DIR/paper.md``,
``DIR/paper.json``, the figures (``world.review``) under ``DIR/figures/`` and one run directory
per experiment under ``DIR/runs/``. Definitions: ``docs/paper-comparison.md``.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

log = logging.getLogger("formation.paper")

# -- what the experiments are ---------------------------------------------------------------
TRIANGLE = "paper-triangle"
NARROW = "narrow-passage"
WIDE = "wide-passage"
SHORT = {TRIANGLE: "triangle", NARROW: "narrow", WIDE: "wide"}
LAWS = ("paper", "desai", "gradient")
# Sec. 4, Figs 4-5: the constant gains the variable ones are compared with.
CONSTANT_GAINS = (("variable_gains", False), ("k_1", 0.02), ("k_2", 0.6))
# Sec. 4, Figs 6-7: the spacing recursion weights r_1 : r_2 of eq 19.
RATIO_FAST = (("r_1", 1.0), ("r_2", 3.0))
RATIO_SLOW = (("r_1", 8.0), ("r_2", 1.0))
# The faulty network of the baselines' rows (flags of `formation run`).
FAULT_FLAGS = ("--latency", "0.3", "--jitter", "0.1", "--loss", "0.2")
FAULT_TEXT = "latency 0.3 s + U(0, 0.1) s jitter, loss 0.2 on every agent link"

# -- how they are measured (docs/paper-comparison.md) ---------------------------------------
REG_TOL = 0.5  # [m] "regulated": |x - x_q| <= REG_TOL ...
REG_HOLD = 20.0  # [s] ... for at least REG_HOLD from then on (docs/paper-comparison.md)
STEADY_WINDOW = 20.0  # [s] steady values: mean over the last 20 s before the leader arrives
V_MOVING = 0.05  # [m/s] the leader has arrived once its speed stays below this
# --quick: shorter runs [s] (the narrow passage's recovery at 170 s falls outside: row 5e)
QUICK_DURATION = {TRIANGLE: 100.0, NARROW: 160.0, WIDE: 160.0}
RUN_TIMEOUT = 900.0  # [s wall] per run
STOP_GRACE = 15.0  # [s wall] for a timed-out run to stop after SIGINT

AGREES = "agrees"
DIFFERS = "differs"
NOT_MEASURED = "not measured"


@dataclass(frozen=True, slots=True)
class Experiment:
    """One run: a built-in scenario with ``[control]`` keys and/or the followers' law changed."""

    name: str  # run directory and scenario file stem
    base: str  # built-in scenario it is made from
    label: str  # legend label in the figures
    control: tuple[tuple[str, Any], ...] = ()  # [control] keys set
    law: str | None = None  # every follower's law; None: as in the built-in file
    faults: bool = False  # run with FAULT_FLAGS


def experiments(baselines: bool = False, quick: bool = False) -> list[Experiment]:
    """The runs of ``formation paper``: the paper's six, then the baselines' (``--quick``: on
    the triangle only)."""
    out = [
        Experiment("triangle-variable", TRIANGLE, "variable gains (Sec. 4)"),
        Experiment(
            "triangle-constant", TRIANGLE, "constant k_1 = 0.02, k_2 = 0.6", control=CONSTANT_GAINS
        ),
        Experiment("triangle-r1to3", TRIANGLE, "r_1 : r_2 = 1 : 3", control=RATIO_FAST),
        Experiment("triangle-r8to1", TRIANGLE, "r_1 : r_2 = 8 : 1", control=RATIO_SLOW),
        Experiment("narrow", NARROW, "narrow passage (Fig. 9 left)"),
        Experiment("wide", WIDE, "wide passage (Fig. 9 right)"),
    ]
    if baselines:
        for base in (TRIANGLE,) if quick else (TRIANGLE, NARROW, WIDE):
            for law in LAWS:
                for faults in (False, True):
                    if law == "paper" and not faults:
                        continue  # the paper's own run above
                    name = f"{SHORT[base]}-{law}" + ("-faults" if faults else "")
                    label = f"{law}" + (" + faults" if faults else "")
                    out.append(Experiment(name, base, label, law=law, faults=faults))
    return out


def baseline_name(base: str, law: str, faults: bool) -> str:
    """The experiment that holds (scenario, law, faults) of the baselines' table."""
    if law == "paper" and not faults:
        return {TRIANGLE: "triangle-variable", NARROW: "narrow", WIDE: "wide"}[base]
    return f"{SHORT[base]}-{law}" + ("-faults" if faults else "")


# ---------------------------------------------------------------------------------------------
# Scenario variants: the built-in file's text with a few lines changed, checked by re-parsing.

_HEADER = re.compile(r"^\s*(\[\[|\[)\s*([A-Za-z0-9_.\-]+)\s*(\]\]|\])\s*(#.*)?$")
_KEY = r"^\s*{}\s*="


class VariantError(ValueError):
    """A scenario variant could not be written as intended."""


@dataclass(frozen=True, slots=True)
class _Section:
    name: str | None  # None: the top level before any header
    array: bool  # [[name]]
    start: int  # line index of the header (-1 for the top level)
    end: int  # line index after the section's last line


def _sections(lines: Sequence[str]) -> list[_Section]:
    heads = []
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if m and (m.group(1) == "[[") == (m.group(3) == "]]"):
            heads.append((i, m.group(2), m.group(1) == "[["))
    out = [_Section(None, False, -1, heads[0][0] if heads else len(lines))]
    for j, (i, name, array) in enumerate(heads):
        end = heads[j + 1][0] if j + 1 < len(heads) else len(lines)
        out.append(_Section(name, array, i, end))
    return out


def _toml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    raise VariantError(f"cannot write {v!r} as a TOML scalar")


def _set_in_section(lines: list[str], sec: _Section, key: str, value: Any, why: str) -> None:
    """Set ``key = value`` in a section (replace its line, else add it after the last key)."""
    pat = re.compile(_KEY.format(re.escape(key)))
    new = f"{key} = {_toml_scalar(value)}  # {why}"
    lo = sec.start + 1
    for i in range(lo, sec.end):
        if pat.match(lines[i]):
            lines[i] = new
            return
    last = sec.start
    for i in range(lo, sec.end):
        s = lines[i].strip()
        if s and not s.startswith("#"):
            last = i
    lines.insert(last + 1, new)


def _edit(text: str, edits: Sequence[Callable[[list[str]], None]]) -> str:
    lines = text.splitlines()
    for e in edits:
        e(lines)
    return "\n".join(lines) + "\n"


def set_table(text: str, table: str | None, values: Mapping[str, Any], why: str) -> str:
    """``text`` with the keys of ``[table]`` (``None``: the top level) set to ``values``; the
    table is appended if the file has none."""

    def edit(lines: list[str]) -> None:
        for key, value in values.items():
            secs = [s for s in _sections(lines) if s.name == table and not s.array]
            if not secs:
                lines += ["", f"[{table}]"]
                secs = [_Section(table, False, len(lines) - 1, len(lines))]
            _set_in_section(lines, secs[0], key, value, why)

    return _edit(text, [edit])


def set_array_key(text: str, array: str, index: int, key: str, value: Any, why: str) -> str:
    """``text`` with ``key = value`` in the ``index``-th ``[[array]]`` table."""

    def edit(lines: list[str]) -> None:
        secs = [s for s in _sections(lines) if s.name == array and s.array]
        if index >= len(secs):
            raise VariantError(f"no [[{array}]] table number {index + 1} in the file")
        _set_in_section(lines, secs[index], key, value, why)

    return _edit(text, [edit])


def drop_array_items(text: str, array: str, indices: Sequence[int]) -> str:
    """``text`` without the ``[[array]]`` tables of the given indices."""
    lines = text.splitlines()
    secs = [s for s in _sections(lines) if s.name == array and s.array]
    for i in sorted(set(indices), reverse=True):
        if i >= len(secs):
            raise VariantError(f"no [[{array}]] table number {i + 1} in the file")
        del lines[secs[i].start : secs[i].end]
    return "\n".join(lines) + "\n"


def variant_text(base_text: str, exp: Experiment, duration: float | None = None) -> str:
    """The scenario text of ``exp``: ``base_text`` with its ``[control]`` keys, the followers'
    ``law`` and (``duration`` [s]) the duration changed; shape changes after the new end are
    dropped. The result is re-parsed and compared with the intended change of the parsed base,
    so an edit that went astray raises :class:`VariantError`."""
    raw = tomllib.loads(base_text)
    want = copy.deepcopy(raw)
    text = base_text
    notes = []
    if exp.control:
        values = dict(exp.control)
        text = set_table(text, "control", values, f"formation paper: {exp.name}")
        want.setdefault("control", {}).update(values)
        notes.append("[control] " + ", ".join(f"{k} = {_toml_scalar(v)}" for k, v in exp.control))
    if exp.law is not None:
        for i, r in enumerate(raw.get("robots", [])):
            if r.get("role") == "follower":
                text = set_array_key(text, "robots", i, "law", exp.law, "formation paper")
                want["robots"][i]["law"] = exp.law
        notes.append(f"every follower's law = {exp.law!r}")
    if duration is not None:
        text = set_table(text, None, {"duration": duration}, "formation paper --quick")
        want["duration"] = duration
        changes = raw.get("formation", {}).get("changes", [])
        late = [i for i, c in enumerate(changes) if float(c["t"]) >= duration]
        if late:
            text = drop_array_items(text, "formation.changes", late)
            want["formation"]["changes"] = [c for c in changes if float(c["t"]) < duration]
        notes.append(f"duration = {duration:g} s (--quick)")
    try:
        got = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise VariantError(f"{exp.name}: the edited file of {exp.base} is not TOML: {e}") from None
    if got != want:
        raise VariantError(f"{exp.name}: the edited file of {exp.base} does not parse as intended")
    what = "; ".join(notes) if notes else "unchanged"
    header = (
        f"# Written by `formation paper` ({exp.name}): builtin:{exp.base} with {what}.\n"
        f"# Field reference: docs/scenario-reference.md.\n"
    )
    return header + text


def builtin_text(name: str) -> str:
    """The text of a built-in scenario file."""
    return resources.files("world").joinpath("scenarios", f"{name}.toml").read_text("utf-8")


def write_variants(exps: Sequence[Experiment], out: Path, quick: bool = False) -> dict[str, Path]:
    """Write every experiment's scenario file into ``out`` and check it loads."""
    from world.scenario import load_scenario

    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for exp in exps:
        duration = QUICK_DURATION.get(exp.base) if quick else None
        text = variant_text(builtin_text(exp.base), exp, duration)
        p = (out / f"{exp.name}.toml").resolve()
        p.write_text(text, encoding="utf-8")
        load_scenario(str(p))  # raises ScenarioError naming the file and field
        paths[exp.name] = p
    return paths


# ---------------------------------------------------------------------------------------------
# Running: each experiment is a `formation run` subprocess.


@dataclass(slots=True)
class RunResult:
    """How one experiment's run went."""

    name: str
    scenario: str  # scenario file
    out: str  # run directory
    mcap: str
    exit: int | None
    wall_s: float  # [s wall], of the last attempt
    error: str | None = None
    attempts: int = 0
    earlier_failures: list[str] = field(default_factory=list)  # of attempts that were retried

    @property
    def ok(self) -> bool:
        return self.error is None and Path(self.mcap).is_file()


def run_command(scenario: Path, run_dir: Path, faults: bool) -> list[str]:
    """The ``formation run`` command line of one experiment."""
    args = [sys.executable, "-m", "world.cli", "run", str(scenario), "--out", str(run_dir)]
    args.append("--quiet")
    if faults:
        args += list(FAULT_FLAGS)
    return args


class Runner:
    """Runs experiments as subprocesses, ``jobs`` at a time; a failed run is run again up to
    ``retries`` times (each failure is kept in its result); stops them on request."""

    def __init__(
        self,
        jobs: int,
        timeout: float = RUN_TIMEOUT,
        retries: int = 1,
        check: Callable[[RunResult], str | None] | None = None,
    ) -> None:
        self.jobs = jobs
        self.timeout = timeout
        self.retries = retries
        self.check = check  # a completed run's log -> what is wrong with it, or None
        self._lock = threading.Lock()
        self._live: set[subprocess.Popen] = set()
        self._stopping = threading.Event()

    def run_one(self, exp: Experiment, scenario: Path, run_dir: Path) -> RunResult:
        """Run one experiment (again after a failure, up to ``retries`` times)."""
        failures: list[str] = []
        while True:
            res = self._attempt(exp, scenario, run_dir)
            res.attempts = len(failures) + 1
            res.earlier_failures = list(failures)
            if res.error is None or len(failures) >= self.retries or self._stopping.is_set():
                return res
            log.warning("%s: %s; running it again", exp.name, res.error)
            failures.append(res.error)

    def _attempt(self, exp: Experiment, scenario: Path, run_dir: Path) -> RunResult:
        run_dir.mkdir(parents=True, exist_ok=True)
        argv = run_command(scenario, run_dir, exp.faults)
        res = RunResult(exp.name, str(scenario), str(run_dir), str(run_dir / "run.mcap"), None, 0)
        if self._stopping.is_set():
            res.error = "not started (stopped)"
            return res
        t0 = time.monotonic()
        with open(run_dir / "paper-run.log", "ab") as fh:
            proc = subprocess.Popen(
                argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
            with self._lock:
                self._live.add(proc)
            try:
                res.exit = proc.wait(timeout=self.timeout)
            except subprocess.TimeoutExpired:
                res.error = f"timed out after {self.timeout:.0f} s"
                res.exit = self._stop(proc)
            finally:
                with self._lock:
                    self._live.discard(proc)
        res.wall_s = time.monotonic() - t0
        if res.error is None and res.exit != 0:
            res.error = f"formation run exited {res.exit} (see {run_dir / 'paper-run.log'})"
        if res.error is None and not Path(res.mcap).is_file():
            res.error = "no MCAP log was written"
        if res.error is None and self.check is not None:
            res.error = self.check(res)
        log.info("%s: %s in %.1f s", exp.name, res.error or "ok", res.wall_s)
        return res

    def _stop(self, proc: subprocess.Popen) -> int:
        """SIGINT (the launcher stops its processes cleanly), then SIGKILL after a grace."""
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout=STOP_GRACE)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()

    def stop_all(self) -> None:
        """Stop every live run (on Ctrl-C)."""
        self._stopping.set()
        with self._lock:
            live = list(self._live)
        for p in live:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)

    def run_all(
        self, exps: Sequence[Experiment], scenarios: Mapping[str, Path], runs_dir: Path
    ) -> dict[str, RunResult]:
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            futures = {
                e.name: pool.submit(self.run_one, e, scenarios[e.name], runs_dir / e.name)
                for e in exps
            }
            try:
                return {name: f.result() for name, f in futures.items()}
            except KeyboardInterrupt:
                self.stop_all()
                raise


# ---------------------------------------------------------------------------------------------
# Measuring a run (from its MCAP log, through world.review / world.metrics).


@dataclass(slots=True)
class Measured:
    """What the claims need of one run; times [s], lengths [m]."""

    name: str
    label: str
    band: float  # e_2 of the run's scenario
    followers: list[str]  # in the scenario's order: d_1 is the first one's offset
    t: list[float]  # sample times of /formation/error
    e_F: list[float]
    d: dict[str, list[float]]
    l: dict[str, list[float]]  # noqa: E741  (the paper's symbol)
    d_q: dict[str, list[float]]  # desired values in force at each sample
    l_q: dict[str, list[float]]
    x: dict[str, list[float]]  # each follower's x at each sample (NaN if unknown)
    spec_times: list[float]  # when a desired shape took effect
    modes: dict[str, list[tuple[float, float, str]]]
    collisions_rr: int
    collisions_ro: int
    min_spacing: float | None
    t_eval: float  # end of the evaluation window: the leader's arrival (or the last sample)
    passage: tuple[float, float] | None  # x-span of the passage, from the scenario's obstacles
    summary: dict[str, Any] = field(default_factory=dict)


def passage_span(obstacles: Sequence[Any]) -> tuple[float, float] | None:
    """The x-span shared by the polygon obstacles (the blocks either side of a passage)."""
    spans = [
        (min(p[0] for p in o.points), max(p[0] for p in o.points))
        for o in obstacles
        if o.kind == "polygon" and o.points
    ]
    if len(spans) < 2:
        return None
    lo, hi = max(s[0] for s in spans), min(s[1] for s in spans)
    return (lo, hi) if hi > lo else None


def leader_arrival(times: Sequence[float], speeds: Sequence[float]) -> float | None:
    """The last time [s] the leader moved (speed >= V_MOVING); None if it never did."""
    last = None
    for t, v in zip(times, speeds, strict=True):
        if abs(v) >= V_MOVING:
            last = t
    return last


def check_run(mcap: str, scenario: Any) -> str | None:
    """What makes a completed run unusable, or None: a robot that never sent a status, or a
    leader that never moved (the world ran, but the robots did not take part)."""
    from world import metrics
    from world.mcaplog import read_log

    rl = read_log(mcap, exclude=("/wire/",))
    silent = [
        r.id
        for r in scenario.robots
        if not rl.channels.get(f"{metrics.STATUS_PREFIX}{r.id}{metrics.STATUS_SUFFIX}")
    ]
    if silent:
        return f"no status from {', '.join(silent)} in the log"
    leader = scenario.leader or next(r.id for r in scenario.robots if r.role == "leader")
    _, msgs = rl.series(metrics.POSES)
    speeds = [m["robots"][leader]["v"] for m in msgs if leader in m["robots"]]
    if leader_arrival(range(len(speeds)), speeds) is None:
        return "the leader never moved"
    return None


def measure(result: RunResult, scenario: Any) -> Measured:
    """Read one run's log and derive the series the claims use."""
    from world import metrics
    from world.review import load_run

    band = scenario.control.e_2
    r = load_run(result.mcap, label=result.name, band=band)
    followers = [s.id for s in scenario.robots if s.role == "follower"]
    leader = scenario.leader or next(s.id for s in scenario.robots if s.role == "leader")
    t = list(r.t_err)
    ptimes, pmsgs = r.log.series(metrics.POSES)
    pos = {tp: m["robots"] for tp, m in zip(ptimes, pmsgs, strict=True)}
    lt = [tp for tp, m in zip(ptimes, pmsgs, strict=True) if leader in m["robots"]]
    lv = [m["robots"][leader]["v"] for m in pmsgs if leader in m["robots"]]
    arrival = leader_arrival(lt, lv)
    last = t[-1] if t else 0.0
    t_eval = last if arrival is None else min(last, arrival)
    timeline = r.spec
    d: dict[str, list[float]] = {}
    ll: dict[str, list[float]] = {}
    dq: dict[str, list[float]] = {}
    lq: dict[str, list[float]] = {}
    xs: dict[str, list[float]] = {}
    for f in followers:
        s = r.followers.get(f)
        by_t = dict(zip(s.t, zip(s.d, s.l, strict=True), strict=True)) if s else {}
        d[f] = [by_t.get(tt, (math.nan, math.nan))[0] for tt in t]
        ll[f] = [by_t.get(tt, (math.nan, math.nan))[1] for tt in t]
        dq[f], lq[f] = [], []
        for tt in t:
            spec = metrics.spec_at(timeline, tt)
            slot = spec[2].get(f) if spec else None
            dq[f].append(slot.d_q if slot else math.nan)
            lq[f].append(slot.l_q if slot else math.nan)
        xs[f] = [float(pos[tt][f]["x"]) if tt in pos and f in pos[tt] else math.nan for tt in t]
    s = r.summary
    return Measured(
        name=result.name,
        label=r.label,
        band=band,
        followers=followers,
        t=t,
        e_F=list(r.e_F),
        d=d,
        l=ll,
        d_q=dq,
        l_q=lq,
        x=xs,
        spec_times=[item[0] for item in timeline],
        modes={f: list(s.modes.get(f, [])) for f in followers},
        collisions_rr=s.collisions_robot_robot,
        collisions_ro=s.collisions_robot_obstacle,
        min_spacing=s.min_spacing,
        t_eval=t_eval,
        passage=passage_span(scenario.obstacles),
        summary={
            "final_e_F": s.final_e_F,
            "time_to_converge_whole_run": s.time_to_converge,
            "collisions": s.collisions,
            "faults": s.faults,
            "handover": s.handover,
        },
    )


# -- pure measures on series ----------------------------------------------------------------


def settling_time(
    t: Sequence[float], err: Sequence[float], bound: float, t_end: float | None = None
) -> float | None:
    """First sample time [s] from which ``err <= bound`` holds at every sample up to
    ``t_end`` (default: the last); None if it does not hold at the last one. NaN is outside."""
    idx = [i for i, ti in enumerate(t) if t_end is None or ti <= t_end + 1e-9]
    if not idx:
        return None
    last_out = None
    for i in idx:
        if not (err[i] <= bound):
            last_out = i
    if last_out is None:
        return t[idx[0]]
    if last_out == idx[-1]:
        return None
    return t[last_out + 1]


def window_mean(t: Sequence[float], x: Sequence[float], t0: float, t1: float) -> float | None:
    """Mean of the finite samples with ``t0 <= t <= t1``; None if there are none."""
    vals = [
        v for ti, v in zip(t, x, strict=True) if t0 - 1e-9 <= ti <= t1 + 1e-9 and math.isfinite(v)
    ]
    return sum(vals) / len(vals) if vals else None


def mode_switches(segs: Sequence[tuple[float, float, str]], t0: float, t1: float) -> int:
    """Number of OTR <-> SDR switches that happen within [t0, t1] [s]."""
    n = 0
    for prev, cur in zip(segs, segs[1:], strict=False):
        if {prev[2], cur[2]} == {"OTR", "SDR"} and t0 - 1e-9 <= cur[0] <= t1 + 1e-9:
            n += 1
    return n


def first_regulation(segs: Sequence[tuple[float, float, str]]) -> str | None:
    """The first of OTR / SDR a follower runs (after WAIT and the initial ALIGN)."""
    for seg in segs:
        if seg[2] in ("OTR", "SDR"):
            return seg[2]
    return None


def handovers(segs: Sequence[tuple[float, float, str]]) -> tuple[float | None, float | None]:
    """(first, last) OTR -> SDR switch times [s]."""
    times = [
        cur[0]
        for prev, cur in zip(segs, segs[1:], strict=False)
        if (prev[2], cur[2]) == ("OTR", "SDR")
    ]
    return (times[0], times[-1]) if times else (None, None)


def abs_error(x: Sequence[float], x_q: Sequence[float]) -> list[float]:
    return [abs(a - b) for a, b in zip(x, x_q, strict=True)]


# ---------------------------------------------------------------------------------------------
# The claims of Sec. 4 and the baselines' rows.


@dataclass(slots=True)
class Row:
    """One claim of the paper beside what was measured."""

    id: str
    claim: str
    paper: str
    measured: str
    verdict: str  # AGREES, DIFFERS or NOT_MEASURED (a run failed or was too short)
    criterion: str
    runs: list[str]
    values: dict[str, float | int | str | None] = field(default_factory=dict)


def _s(v: float | None, unit: str = " s", digits: int = 0) -> str:
    if v is None or not math.isfinite(v):
        return "never"
    return f"{v:.{digits}f}{unit}"


def _m(v: float | None, digits: int = 2) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f} m"


def _verdict(ok: bool) -> str:
    return AGREES if ok else DIFFERS


def _missing(row: Row, why: str) -> Row:
    row.measured = why
    row.verdict = NOT_MEASURED
    return row


def _within(v: float | None, target: float, tol: float) -> bool:
    return v is not None and math.isfinite(v) and abs(v - target) <= tol


def _need(ms: Mapping[str, Measured | None], *names: str) -> str | None:
    bad = [n for n in names if ms.get(n) is None]
    return f"run failed: {', '.join(bad)}" if bad else None


def first_hold(
    t: Sequence[float], err: Sequence[float], bound: float, hold: float, t_end: float
) -> float | None:
    """First sample time [s] from which ``err <= bound`` holds for at least ``hold`` [s]
    (at every sample up to ``t_end``, if that comes first); None if never."""
    start = None
    for ti, e in zip(t, err, strict=True):
        if ti > t_end + 1e-9:
            break
        if e <= bound:
            if start is None:
                start = ti
            if ti - start >= hold - 1e-9:
                return start
        else:
            start = None
    return start if start is not None and t_end - start < hold else None


def _reg_time(m: Measured, f: str, what: str) -> float | None:
    """Regulated: |x - x_q| <= REG_TOL for at least REG_HOLD (or until the leader arrives)."""
    x, xq = (m.d[f], m.d_q[f]) if what == "d" else (m.l[f], m.l_q[f])
    return first_hold(m.t, abs_error(x, xq), REG_TOL, REG_HOLD, m.t_eval)


def _reg_final(m: Measured, f: str, what: str) -> float | None:
    """|x - x_q| <= REG_TOL from then on until the leader arrives."""
    x, xq = (m.d[f], m.d_q[f]) if what == "d" else (m.l[f], m.l_q[f])
    return settling_time(m.t, abs_error(x, xq), REG_TOL, m.t_eval)


def _diff_text(delta: float | None, pos: str, neg: str) -> str:
    if delta is None:
        return "-"
    return f"{_s(delta)} {pos}" if delta >= 0 else f"{_s(-delta)} {neg}"


def claims_gains(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Figs 4-5: d_i regulated earlier with variable than with constant gains (rows 1a-1c)."""
    v, c = "triangle-variable", "triangle-constant"
    reg = f"|d_i - d_iq| <= {REG_TOL:g} m for >= {REG_HOLD:g} s (or until the leader arrives)"
    rows = [
        Row(
            "1a",
            "d_1 regulated with variable gains k_1 = 0.2e^{-0.8e(d)}, k_2 = 0.6e^{0.7e(d)}",
            "~48 s",
            "",
            "",
            f"regulated: {reg}; agrees if within 48 +/- 12 s",
            [v],
        ),
        Row(
            "1b",
            "constant gains k_1 = 0.02, k_2 = 0.6 regulate d_1 later",
            "~16 s later",
            "",
            "",
            "delay = t_reg(constant) - t_reg(variable); agrees if within 16 +/- 8 s",
            [v, c],
        ),
        Row(
            "1c",
            "the same for d_2 ('almost the same')",
            "~16 s later",
            "",
            "",
            "as 1b for d_2; agrees if within 16 +/- 8 s",
            [v, c],
        ),
    ]
    mv, mc = ms.get(v), ms.get(c)
    if mv is None:
        _missing(rows[0], f"run failed: {v}")
    else:
        t1v = _reg_time(mv, mv.followers[0], "d")
        rows[0].measured = f"{_s(t1v)}"
        rows[0].verdict = _verdict(_within(t1v, 48.0, 12.0))
        rows[0].values = {
            "t_reg_variable": t1v,
            "t_final_variable": _reg_final(mv, mv.followers[0], "d"),
        }
    why = _need(ms, v, c)
    if why:
        return [rows[0], *(_missing(r, why) for r in rows[1:])]
    for row, f in ((rows[1], mv.followers[0]), (rows[2], mv.followers[1])):
        tv, tc = _reg_time(mv, f, "d"), _reg_time(mc, f, "d")
        delay = tc - tv if tv is not None and tc is not None else None
        row.measured = (
            _diff_text(delay, "later", "earlier") + f" (variable {_s(tv)}, constant {_s(tc)})"
        )
        row.verdict = _verdict(_within(delay, 16.0, 8.0))
        row.values = {
            "t_reg_variable": tv,
            "t_reg_constant": tc,
            "delay": delay,
            "t_final_variable": _reg_final(mv, f, "d"),
            "t_final_constant": _reg_final(mc, f, "d"),
        }
    return rows


def claims_decline(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Sec. 4 on Figs 4-5: the offset errors decline by ~3 m and ~7 m (rows 2a-2b)."""
    v = "triangle-variable"
    rows = []
    for i, target in ((1, 3.0), (2, 7.0)):
        rows.append(
            Row(
                f"2{'ab'[i - 1]}",
                f"offset error e(d_{i}) declines by (variable gains)",
                f"~{target:g} m",
                "",
                "",
                f"e(d_{i}) at the first sample minus its mean over the last "
                f"{STEADY_WINDOW:g} s before the leader arrives; agrees if within +/- 25 %",
                [v],
            )
        )
    why = _need(ms, v)
    if why:
        return [_missing(r, why) for r in rows]
    m = ms[v]
    for row, f, target in ((rows[0], m.followers[0], 3.0), (rows[1], m.followers[1], 7.0)):
        e = abs_error(m.d[f], m.d_q[f])
        e0 = next((x for x in e if math.isfinite(x)), None)
        e1 = window_mean(m.t, e, m.t_eval - STEADY_WINDOW, m.t_eval)
        decline = e0 - e1 if e0 is not None and e1 is not None else None
        row.measured = f"{_m(decline)} ({_m(e0)} -> {_m(e1)})"
        row.verdict = _verdict(_within(decline, target, 0.25 * target))
        row.values = {"e_start": e0, "e_steady": e1, "decline": decline}
    return rows


def claims_ratio(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Figs 6-7: spacing regulated ~30 s faster with r_1 : r_2 = 1 : 3 than 8 : 1 (3a-3b)."""
    fast, slow = "triangle-r1to3", "triangle-r8to1"
    rows = [
        Row(
            f"3{'ab'[i - 1]}",
            f"spacing l_{i} regulated sooner with r_1 : r_2 = 1 : 3 than 8 : 1",
            "~30 s sooner",
            "",
            "",
            f"regulated: |l_{i} - l_q| <= {REG_TOL:g} m for >= {REG_HOLD:g} s (or until the "
            "leader arrives); "
            "gain = t_reg(8:1) - t_reg(1:3); agrees if within 30 +/- 15 s",
            [fast, slow],
        )
        for i in (1, 2)
    ]
    why = _need(ms, fast, slow)
    if why:
        return [_missing(r, why) for r in rows]
    mf, msl = ms[fast], ms[slow]
    for row, f in zip(rows, mf.followers[:2], strict=True):
        tf, tsl = _reg_time(mf, f, "l"), _reg_time(msl, f, "l")
        gain = tsl - tf if tf is not None and tsl is not None else None
        row.measured = _diff_text(gain, "sooner", "later") + f" (1:3 {_s(tf)}, 8:1 {_s(tsl)})"
        row.verdict = _verdict(_within(gain, 30.0, 15.0))
        row.values = {
            "t_reg_1to3": tf,
            "t_reg_8to1": tsl,
            "gain": gain,
            "t_final_1to3": _reg_final(mf, f, "l"),
            "t_final_8to1": _reg_final(msl, f, "l"),
        }
    return rows


def claims_modes(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Figs 6-7 and 10: OTR acts first, then hands over to SDR at ~30-40 s (4a-4c)."""
    v = "triangle-variable"
    crit = "first OTR -> SDR switch of every follower; agrees if within [25, 45] s"
    rows = [
        Row(
            "4a",
            "OTR acts first (triangle)",
            "OTR first",
            "",
            "",
            "the first of OTR/SDR each follower runs (after WAIT and the initial ALIGN)",
            [v],
        ),
        Row(
            "4b",
            "handover from OTR to SDR (triangle, Figs 6-7)",
            "~30-40 s (l_2 30 s, l_1 40 s)",
            "",
            "",
            crit + " (last switch shown too)",
            [v],
        ),
        Row(
            "4c",
            "handover from OTR to SDR (passages, Fig. 10)",
            "~35 s",
            "",
            "",
            crit,
            ["narrow", "wide"],
        ),
    ]
    m = ms.get(v)
    if m is None:
        _missing(rows[0], f"run failed: {v}")
        _missing(rows[1], f"run failed: {v}")
    else:
        firsts = {f: first_regulation(m.modes[f]) for f in m.followers}
        align = {f: next((s for s in m.modes[f] if s[2] == "ALIGN"), None) for f in m.followers}
        rows[0].measured = ", ".join(
            f"{f}: {firsts[f] or '-'}"
            + (f" (after ALIGN {align[f][0]:.0f}-{align[f][1]:.0f} s)" if align[f] else "")
            for f in m.followers
        )
        rows[0].verdict = _verdict(all(x == "OTR" for x in firsts.values()))
        rows[0].values = dict(firsts)
        parts, ok, vals = [], True, {}
        for f in m.followers:
            first, last = handovers(m.modes[f])
            ok = ok and first is not None and 25.0 <= first <= 45.0
            parts.append(f"{f} {_s(first)} (last {_s(last)})")
            vals[f"{f}_first"], vals[f"{f}_last"] = first, last
        rows[1].measured = ", ".join(parts)
        rows[1].verdict = _verdict(ok)
        rows[1].values = vals
    why = _need(ms, "narrow", "wide")
    if why:
        _missing(rows[2], why)
    else:
        parts, ok, vals = [], True, {}
        for name in ("narrow", "wide"):
            mm = ms[name]
            for f in mm.followers:
                first, _ = handovers(mm.modes[f])
                ok = ok and first is not None and 25.0 <= first <= 45.0
                parts.append(f"{name} {f} {_s(first)}")
                vals[f"{name}_{f}"] = first
        rows[2].measured = ", ".join(parts)
        rows[2].verdict = _verdict(ok)
        rows[2].values = vals
    return rows


def _in_passage(m: Measured, f: str) -> list[int]:
    if m.passage is None:
        return []
    lo, hi = m.passage
    return [i for i, x in enumerate(m.x[f]) if lo <= x <= hi and m.t[i] <= m.t_eval + 1e-9]


def _collision_text(m: Measured) -> str:
    n = m.collisions_rr + m.collisions_ro
    return (
        f"{n} (robot-robot {m.collisions_rr}, robot-obstacle {m.collisions_ro}); "
        f"min spacing {_m(m.min_spacing)}"
    )


def claims_narrow(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Fig. 9 left and Fig. 10 upper: the narrow passage (rows 5a-5e)."""
    n = "narrow"
    rows = [
        Row(
            "5a",
            "narrow passage: offset before the shape change",
            "5 m",
            "",
            "",
            f"mean d_1 over the {STEADY_WINDOW:g} s before the first shape change; agrees if "
            "within 5 +/- 0.5 m",
            [n],
        ),
        Row(
            "5b",
            "narrow passage: offset in the passage (district b)",
            "1 m",
            "",
            "",
            "mean d_1 while the follower is between the passage's blocks (their shared x-span); "
            "agrees if within 1 +/- 0.5 m",
            [n],
        ),
        Row(
            "5c",
            "narrow passage: no collision",
            "none",
            "",
            "",
            "contacts robot-robot and robot-obstacle over the whole run; agrees if 0",
            [n],
        ),
        Row(
            "5d",
            "narrow passage: OTR and SDR alternate while the shape changes",
            "alternate (100 s < t < 138 s)",
            "",
            "",
            "OTR <-> SDR switches from the shape change to its recovery (or the leader's arrival); "
            "agrees if >= 2",
            [n],
        ),
        Row(
            "5e",
            "narrow passage: the follower recovers its position after the passage",
            "back to 5 m",
            "",
            "",
            f"mean d_1 over the last {STEADY_WINDOW:g} s before the leader arrives, after the "
            "recovery; agrees if within the original d_q +/- 0.5 m",
            [n],
        ),
    ]
    m = ms.get(n)
    if m is None:
        return [_missing(r, f"run failed: {n}") for r in rows]
    f = m.followers[0]
    d0 = m.d_q[f][0] if m.d_q[f] else math.nan
    changes = [t for t in m.spec_times if t > 0.0]
    if changes:
        t_c = changes[0]
        before = window_mean(m.t, m.d[f], t_c - STEADY_WINDOW, t_c)
        rows[0].measured = f"{_m(before)} (d_q {d0:g} m until {t_c:g} s)"
        rows[0].verdict = _verdict(_within(before, 5.0, 0.5))
        rows[0].values = {"d_before": before, "t_change": t_c}
    else:
        _missing(rows[0], "no shape change in the run")
    idx = _in_passage(m, f)
    if idx:
        vals = [m.d[f][i] for i in idx]
        mean = sum(vals) / len(vals)
        span = f"t {m.t[idx[0]]:.0f}-{m.t[idx[-1]]:.0f} s"
        rows[1].measured = f"{_m(mean)} ({min(vals):.2f}-{max(vals):.2f} m, {span})"
        rows[1].verdict = _verdict(_within(mean, 1.0, 0.5))
        rows[1].values = {"d_passage": mean, "d_min": min(vals), "d_max": max(vals)}
    else:
        _missing(rows[1], "the follower did not reach the passage")
    rows[2].measured = _collision_text(m)
    rows[2].verdict = _verdict(m.collisions_rr + m.collisions_ro == 0)
    rows[2].values = {"robot_robot": m.collisions_rr, "robot_obstacle": m.collisions_ro}
    if changes:
        t1 = changes[1] if len(changes) > 1 else m.t_eval
        k = mode_switches(m.modes[f], changes[0], t1)
        rows[3].measured = f"{k} switches in {changes[0]:g}-{t1:g} s"
        rows[3].verdict = _verdict(k >= 2)
        rows[3].values = {"switches": k, "t0": changes[0], "t1": t1}
    else:
        _missing(rows[3], "no shape change in the run")
    if len(changes) > 1 and changes[1] < m.t_eval:
        t0 = max(changes[1], m.t_eval - STEADY_WINDOW)
        after = window_mean(m.t, m.d[f], t0, m.t_eval)
        rows[4].measured = f"{_m(after)} (recovery at {changes[1]:g} s)"
        rows[4].verdict = _verdict(_within(after, d0, 0.5))
        rows[4].values = {"d_after": after}
    else:
        _missing(rows[4], "no recovery within the run (shortened?)")
    return rows


def claims_wide(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Fig. 9 right: the wide passage with a rigid shape (rows 6a-6b)."""
    w = "wide"
    rows = [
        Row(
            "6a",
            "wide passage: rigid shape through the passage",
            "shape kept (5 m)",
            "",
            "",
            f"no shape change, and |d_1 - d_q| <= {REG_TOL:g} m while the follower is in the "
            "passage",
            [w],
        ),
        Row(
            "6b",
            "wide passage: no collision",
            "none",
            "",
            "",
            "contacts robot-robot and robot-obstacle over the whole run; agrees if 0",
            [w],
        ),
    ]
    m = ms.get(w)
    if m is None:
        return [_missing(r, f"run failed: {w}") for r in rows]
    f = m.followers[0]
    idx = _in_passage(m, f)
    changes = [t for t in m.spec_times if t > 0.0]
    if idx:
        err = max(abs(m.d[f][i] - m.d_q[f][i]) for i in idx)
        mean = sum(m.d[f][i] for i in idx) / len(idx)
        rows[0].measured = (
            f"d_1 {_m(mean)} in the passage, max |d_1 - d_q| {_m(err)}; "
            f"{len(changes)} shape changes"
        )
        rows[0].verdict = _verdict(err <= REG_TOL and not changes)
        rows[0].values = {"d_passage": mean, "max_error": err, "changes": len(changes)}
    else:
        _missing(rows[0], "the follower did not reach the passage")
    rows[1].measured = _collision_text(m)
    rows[1].verdict = _verdict(m.collisions_rr + m.collisions_ro == 0)
    rows[1].values = {"robot_robot": m.collisions_rr, "robot_obstacle": m.collisions_ro}
    return rows


def claims_convergence(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Sec. 4 conclusion: e(F) converges (below its permitted band e_2) (rows 7a-7c)."""
    rows = []
    for rid, name, what in (
        ("7a", "triangle-variable", "triangle"),
        ("7b", "narrow", "narrow passage"),
        ("7c", "wide", "wide passage"),
    ):
        row = Row(
            rid,
            f"e(F) converges below its band e_2 ({what})",
            "converges (to ~0)",
            "",
            "",
            "e(F) (eq 3) <= e_2 from then on until the leader arrives; agrees if it does",
            [name],
        )
        m = ms.get(name)
        if m is None:
            rows.append(_missing(row, f"run failed: {name}"))
            continue
        tc = settling_time(m.t, m.e_F, m.band, m.t_eval)
        steady = window_mean(m.t, m.e_F, m.t_eval - STEADY_WINDOW, m.t_eval)
        row.measured = (
            f"{'at ' + _s(tc) if tc is not None else 'never'} (e_2 {m.band:g} m; steady "
            f"e(F) {_m(steady)})"
        )
        row.verdict = _verdict(tc is not None)
        row.values = {"time_to_converge": tc, "steady_e_F": steady, "band": m.band}
        rows.append(row)
    return rows


def build_claims(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Every claim row of Sec. 4, in order."""
    return [
        *claims_gains(ms),
        *claims_decline(ms),
        *claims_ratio(ms),
        *claims_modes(ms),
        *claims_narrow(ms),
        *claims_wide(ms),
        *claims_convergence(ms),
    ]


@dataclass(slots=True)
class BaselineRow:
    """One (scenario, law, faults) run of the baselines' comparison."""

    scenario: str
    law: str
    faults: str  # "none" or FAULT_TEXT
    run: str
    time_to_converge: float | None  # [s] e(F) <= e_2 from then on until the leader arrives
    steady_e_F: float | None  # [m] mean e(F) over the last STEADY_WINDOW before arrival
    max_e_F: float | None  # [m]
    collisions_rr: int | None
    collisions_ro: int | None
    min_spacing: float | None  # [m]
    ok: bool


def build_baselines(ms: Mapping[str, Measured | None], quick: bool = False) -> list[BaselineRow]:
    """Rows for every law on every scenario of the baselines' comparison."""
    rows = []
    for base in (TRIANGLE,) if quick else (TRIANGLE, NARROW, WIDE):
        for law in LAWS:
            for faults in (False, True):
                name = baseline_name(base, law, faults)
                m = ms.get(name)
                fault_text = FAULT_TEXT if faults else "none"
                if m is None:
                    rows.append(
                        BaselineRow(
                            base, law, fault_text, name, None, None, None, None, None, None, False
                        )
                    )
                    continue
                tc = settling_time(m.t, m.e_F, m.band, m.t_eval)
                steady = window_mean(m.t, m.e_F, m.t_eval - STEADY_WINDOW, m.t_eval)
                finite = [e for e in m.e_F if math.isfinite(e)]
                rows.append(
                    BaselineRow(
                        base,
                        law,
                        fault_text,
                        name,
                        tc,
                        steady,
                        max(finite) if finite else None,
                        m.collisions_rr,
                        m.collisions_ro,
                        m.min_spacing,
                        True,
                    )
                )
    return rows


# ---------------------------------------------------------------------------------------------
# Output: tables (markdown, also what is printed), JSON, figures.


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    cells = [list(header), *[[c.replace("|", "/") for c in r] for r in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    out = []
    for k, r in enumerate(cells):
        out.append("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |")
        if k == 0:
            out.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(out)


def format_claims(rows: Sequence[Row], criteria: bool = False) -> str:
    """The claims table; with ``criteria``, the criterion of each row as a last column."""
    header = ["#", "claim (paper Sec. 4)", "paper", "this system", "verdict"]
    body = [[r.id, r.claim, r.paper, r.measured, r.verdict] for r in rows]
    if criteria:
        header.append("how it is measured")
        for b, r in zip(body, rows, strict=True):
            b.append(r.criterion)
    table = _md_table(header, body)
    differs = [r.id for r in rows if r.verdict == DIFFERS]
    missing = [r.id for r in rows if r.verdict == NOT_MEASURED]
    agree = sum(1 for r in rows if r.verdict == AGREES)
    tail = f"\n{agree} of {len(rows)} claims agree."
    if differs:
        tail += f" Differs: {', '.join(differs)}."
    if missing:
        tail += f" Not measured: {', '.join(missing)}."
    return table + tail


def format_baselines(rows: Sequence[BaselineRow]) -> str:
    """The baselines' table."""
    header = [
        "scenario",
        "law",
        "faults",
        "time to converge",
        "steady e(F)",
        "max e(F)",
        "collisions r-r / r-o",
        "min spacing",
    ]
    body = []
    for r in rows:
        if not r.ok:
            body.append(
                [r.scenario, r.law, _faults_short(r.faults), "run failed", "-", "-", "-", "-"]
            )
            continue
        body.append(
            [
                r.scenario,
                r.law,
                _faults_short(r.faults),
                _s(r.time_to_converge),
                _m(r.steady_e_F),
                _m(r.max_e_F),
                f"{r.collisions_rr} / {r.collisions_ro}",
                _m(r.min_spacing),
            ]
        )
    return _md_table(header, body)


def _faults_short(text: str) -> str:
    return "none" if text == "none" else "lat 0.3 + jit 0.1 s, loss 0.2"


FIGURE_SETS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    (
        "gains",
        ("triangle-variable", "triangle-constant"),
        "offsets d_i: variable vs constant gains (Figs 4-5)",
    ),
    (
        "ratio",
        ("triangle-r1to3", "triangle-r8to1"),
        "spacings l_i: r_1 : r_2 = 1 : 3 vs 8 : 1 (Figs 6-7)",
    ),
    ("triangle", ("triangle-variable",), "the triangle manoeuvre: paths (Fig. 8), e(F), modes"),
    ("passages", ("narrow", "wide"), "the passages: paths (Fig. 9), modes (Fig. 10), offsets"),
)


def make_figures(
    results: Mapping[str, RunResult],
    exps: Sequence[Experiment],
    out: Path,
    baselines: bool,
    quick: bool,
) -> dict[str, dict[str, str]]:
    """The review figures of each comparison (``world.review``), runs overlaid and labelled."""
    from world.review import review

    labels = {e.name: e.label for e in exps}
    sets = list(FIGURE_SETS)
    if baselines:
        for base in (TRIANGLE,) if quick else (TRIANGLE, NARROW, WIDE):
            for faults in (False,) if quick else (False, True):
                names = tuple(baseline_name(base, law, faults) for law in LAWS)
                tag = f"baselines-{SHORT[base]}" + ("-faults" if faults else "")
                sets.append((tag, names, f"paper vs Desai vs gradient on {base}"))
    written: dict[str, dict[str, str]] = {}
    for tag, names, _ in sets:
        ok = [n for n in names if n in results and results[n].ok]
        if not ok:
            continue
        try:
            res = review(
                [results[n].mcap for n in ok],
                str(out / tag),
                labels=[labels[n] for n in ok],
                dpi=110 if quick else 130,
            )
        except (OSError, ValueError) as e:
            log.error("figures %s: %s", tag, e)
            continue
        written[tag] = res.figures
    return written


def to_json(
    claims: Sequence[Row],
    base_rows: Sequence[BaselineRow],
    results: Mapping[str, RunResult],
    exps: Sequence[Experiment],
    figures: Mapping[str, Mapping[str, str]],
    ms: Mapping[str, Measured | None],
    quick: bool,
) -> dict[str, Any]:
    """Everything of the comparison, for DIR/paper.json (NaN as null)."""

    def finite(o: Any) -> Any:
        if isinstance(o, float):
            return o if math.isfinite(o) else None
        if isinstance(o, dict):
            return {k: finite(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [finite(v) for v in o]
        return o

    runs = {}
    for e in exps:
        r = results.get(e.name)
        m = ms.get(e.name)
        runs[e.name] = {
            "experiment": asdict(e),
            "result": asdict(r) if r is not None else None,
            "t_eval": m.t_eval if m is not None else None,
            "summary": m.summary if m is not None else None,
        }
    return finite(
        {
            "quick": quick,
            "definitions": {
                "regulated_tolerance_m": REG_TOL,
                "regulated_hold_s": REG_HOLD,
                "steady_window_s": STEADY_WINDOW,
                "leader_moving_speed_m_s": V_MOVING,
                "faults": FAULT_TEXT,
            },
            "claims": [asdict(r) for r in claims],
            "differs": [r.id for r in claims if r.verdict == DIFFERS],
            "baselines": [asdict(r) for r in base_rows],
            "runs": runs,
            "figures": figures,
        }
    )


def to_markdown(
    claims: Sequence[Row],
    base_rows: Sequence[BaselineRow],
    figures: Mapping[str, Mapping[str, str]],
    out: Path,
    quick: bool,
) -> str:
    lines = [
        "# The paper's Sec. 4 claims, measured on this system",
        "",
        "Written by `formation paper`"
        + (" --quick (durations shortened)" if quick else "")
        + "; every value is measured from the runs' MCAP logs under `runs/`. Definitions: "
        "docs/paper-comparison.md.",
        "",
        format_claims(claims, criteria=True),
        "",
    ]
    if base_rows:
        lines += [
            "## Baselines",
            "",
            f"Every follower runs the given law. Time to converge: e(F) <= e_2 from then on "
            f"until the leader arrives; steady e(F): mean over the last {STEADY_WINDOW:g} s "
            f"before it arrives. Faults: {FAULT_TEXT}.",
            "",
            format_baselines(base_rows),
            "",
        ]
    if figures:
        lines += ["## Figures", ""]
        for tag, figs in figures.items():
            rel = ", ".join(f"[{k}]({Path(p).relative_to(out)})" for k, p in figs.items())
            lines.append(f"- {tag}: {rel}")
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="formation paper",
        description="Run the paper's Sec. 4 experiments through the real system and print each "
        "claim beside what this system measured.",
    )
    p.add_argument("--out", default="runs/paper", help="output directory (default runs/paper)")
    p.add_argument(
        "--baselines",
        action="store_true",
        help="add the Desai l-psi and gradient laws, with and without faults",
    )
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="shorter runs, baselines on the triangle only (for tests)",
    )
    p.add_argument(
        "--timeout", type=float, default=RUN_TIMEOUT, help="wall-clock limit per run [s]"
    )
    p.add_argument(
        "--retries", type=int, default=2, help="run a failed run again up to N times (default 2)"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``formation paper [--out DIR] [--baselines] [--jobs N] [--quick]``; 0 when every run
    completed (a claim that differs is a finding, not a failure)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["--"]:  # `formation paper -- --out DIR`: the separator is not ours
        args = args[1:]
    ns = parser().parse_args(args)
    if ns.jobs < 1:
        print("formation paper: error: --jobs must be at least 1", file=sys.stderr)
        return 2
    if ns.retries < 0:
        print("formation paper: error: --retries must be >= 0", file=sys.stderr)
        return 2
    if not ns.timeout > 0:
        print("formation paper: error: --timeout must be positive", file=sys.stderr)
        return 2
    from world.scenario import ScenarioError, load_scenario

    out = Path(ns.out).resolve()
    exps = experiments(ns.baselines, ns.quick)
    try:
        scenarios = write_variants(exps, out / "scenarios", ns.quick)
    except (ScenarioError, VariantError) as e:
        print(f"formation paper: error: {e}", file=sys.stderr)
        return 2
    print(f"formation paper: {len(exps)} runs, {ns.jobs} at a time -> {out}", flush=True)
    loaded = {e.name: load_scenario(str(scenarios[e.name])) for e in exps}

    def check(res: RunResult) -> str | None:
        try:
            return check_run(res.mcap, loaded[res.name])
        except (OSError, ValueError, KeyError) as err:
            return f"cannot read the log: {err}"

    runner = Runner(ns.jobs, ns.timeout, ns.retries, check)
    try:
        results = runner.run_all(exps, scenarios, out / "runs")
    except KeyboardInterrupt:
        print("formation paper: interrupted", file=sys.stderr)
        return 130
    ms: dict[str, Measured | None] = {}
    for e in exps:
        r = results[e.name]
        if not r.ok:
            log.error("%s: %s", e.name, r.error)
            ms[e.name] = None
            continue
        try:
            ms[e.name] = measure(r, loaded[e.name])
        except (OSError, ValueError, KeyError) as err:
            r.error = f"cannot measure: {err}"
            log.error("%s: %s", e.name, r.error)
            ms[e.name] = None
    claims = build_claims(ms)
    base_rows = build_baselines(ms, ns.quick) if ns.baselines else []
    figures = make_figures(results, exps, out / "figures", ns.baselines, ns.quick)
    data = to_json(claims, base_rows, results, exps, figures, ms, ns.quick)
    (out / "paper.json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    (out / "paper.md").write_text(to_markdown(claims, base_rows, figures, out, ns.quick), "utf-8")
    print(format_claims(claims))
    if base_rows:
        print("\nBaselines (e(F) to the leader's arrival; faults: " + FAULT_TEXT + ")")
        print(format_baselines(base_rows))
    failed = [r for r in results.values() if not r.ok]
    for r in results.values():
        if r.ok and r.earlier_failures:
            print(
                f"formation paper: run {r.name} needed {r.attempts} attempts: "
                + "; ".join(r.earlier_failures),
                file=sys.stderr,
            )
    for r in failed:
        print(f"formation paper: run {r.name} failed: {r.error}", file=sys.stderr)
    print(f"wrote {out / 'paper.md'}, {out / 'paper.json'}, figures in {out / 'figures'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
