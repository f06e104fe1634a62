"""The paper's Sec. 4 experiments: which runs, their scenario files, and running them.

Each experiment is a built-in scenario's own text with the ``[control]`` table or the
followers' ``law`` lines changed (:func:`variant_text`), run as a real ``formation run``.
"""

from __future__ import annotations

import copy
import json
import logging
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Collection, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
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
# The two forms of the paper's follower laws (`[control] laws`, agents.laws.follower_step):
# "pursuit" (the default: the targets of eqs 15-17 and 20 driven by a pursuit arc) and
# "printed" (the (v, omega) of eqs 18 and 21 themselves). Every claim has a column per form.
FORMS = ("pursuit", "printed")
DEFAULT_FORM = "pursuit"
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
# --quick: shorter runs [s]; the narrow passage's runs long enough for the sensed recovery (the
# leader is through the passage at x = 105 m at about 150 s) and 20 s of the offset after it
QUICK_DURATION = {TRIANGLE: 100.0, NARROW: 190.0, WIDE: 160.0}
RUN_TIMEOUT = 900.0  # [s wall] per run
STOP_GRACE = 15.0  # [s wall] for a timed-out run to stop after SIGINT

AGREES = "agrees"
DIFFERS = "differs"
NOT_MEASURED = "not measured"
BY_CONSTRUCTION = "by construction"  # holds because the scenario sets it, not the law
REPORTED = "reported"  # a figure of the law with no paper value to judge it by


@dataclass(frozen=True, slots=True)
class Experiment:
    """One run: a built-in scenario with ``[control]`` keys and/or the followers' law changed."""

    name: str  # run directory and scenario file stem
    base: str  # built-in scenario it is made from
    label: str  # legend label in the figures
    control: tuple[tuple[str, Any], ...] = ()  # [control] keys set
    law: str | None = None  # every follower's law; None: as in the built-in file
    faults: bool = False  # run with FAULT_FLAGS
    form: str = DEFAULT_FORM  # the follower law form it runs ([control] laws)


def form_name(name: str, form: str) -> str:
    """The run of the paper's experiment ``name`` in law form ``form`` (the default form's
    runs keep their names: the baselines' table and the figures refer to them)."""
    return name if form == DEFAULT_FORM else f"{name}-{form}"


def in_form(exp: Experiment, form: str) -> Experiment:
    """``exp`` run in law form ``form``: ``[control] laws`` set (the default form: unchanged)."""
    if form == DEFAULT_FORM:
        return exp
    return Experiment(
        form_name(exp.name, form),
        exp.base,
        f"{exp.label}, {form} form",
        control=(*exp.control, ("laws", form)),
        law=exp.law,
        faults=exp.faults,
        form=form,
    )


def paper_experiments() -> list[Experiment]:
    """The paper's six runs of Sec. 4, in the default form."""
    return [
        Experiment("triangle-variable", TRIANGLE, "variable gains (Sec. 4)"),
        Experiment(
            "triangle-constant", TRIANGLE, "constant k_1 = 0.02, k_2 = 0.6", control=CONSTANT_GAINS
        ),
        Experiment("triangle-r1to3", TRIANGLE, "r_1 : r_2 = 1 : 3", control=RATIO_FAST),
        Experiment("triangle-r8to1", TRIANGLE, "r_1 : r_2 = 8 : 1", control=RATIO_SLOW),
        Experiment("narrow", NARROW, "narrow passage (Fig. 9 left)"),
        Experiment("wide", WIDE, "wide passage (Fig. 9 right)"),
    ]


def experiments(
    baselines: bool = False,
    quick: bool = False,
    forms: Mapping[str, Collection[str] | None] | None = None,
) -> list[Experiment]:
    """The runs of ``formation paper``: the paper's six in each law form, then the baselines'
    (``--quick``: on the triangle only; the baselines run the default form). ``forms``: form ->
    the names of the paper's runs to make in it (None: all six); default: every form, all six."""
    forms = {f: None for f in FORMS} if forms is None else forms
    out = []
    for form in FORMS:
        if form not in forms:
            continue
        want = forms[form]
        out += [in_form(e, form) for e in paper_experiments() if want is None or e.name in want]
    if baselines:
        # the paper law's own rows of the baselines are the default form's runs: made even
        # where --form left them out
        have = {e.name for e in out}
        for base in (TRIANGLE,) if quick else (TRIANGLE, NARROW, WIDE):
            own = baseline_name(base, "paper", False)
            if own not in have:
                out.append(next(e for e in paper_experiments() if e.name == own))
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
    return (
        resources.files("formation.world").joinpath("scenarios", f"{name}.toml").read_text("utf-8")
    )


def write_variants(exps: Sequence[Experiment], out: Path, quick: bool = False) -> dict[str, Path]:
    """Write every experiment's scenario file into ``out`` and check it loads."""
    from formation.world.scenario import load_scenario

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
    """The ``formation run`` command line of one experiment. ``--force``: the run directory is
    the experiment's own, and an attempt after a failed one (or a second ``formation paper
    --force``) replaces the run in it."""
    args = [sys.executable, "-m", "formation.cli", "run", str(scenario), "--out", str(run_dir)]
    args += ["--quiet", "--force"]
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
        progress: Callable[[RunResult], None] | None = None,
    ) -> None:
        self.jobs = jobs
        self.timeout = timeout
        self.retries = retries
        self.check = check  # a completed run's log -> what is wrong with it, or None
        self.progress = progress  # called with each run's final result, one call at a time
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
                if self.progress is not None and not self._stopping.is_set():
                    with self._lock:
                        self.progress(res)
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
