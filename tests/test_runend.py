"""The end of a run as a state machine (formation.runend) and the stalls of a log
(formation.stall), without processes: the tables against docs/CONTRACTS.md, the exit codes,
the law-failed event, and stalls found on logs built here."""

from __future__ import annotations

import signal
from pathlib import Path
from types import SimpleNamespace

import pytest
from formation.world.mcaplog import RunLog
from formation.world.server import EXIT, EXIT_MEANING

from formation import runend
from formation.fleet import Child
from formation.run import Progress, _robot_exit
from formation.runend import LOSS_CHECKS, TRANSITIONS, VERDICT, Event, RunEnd, State
from formation.stall import STALL_AFTER, find_stalls, stalls_text

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- runend tables: python -m formation.runend -->\n", "<!-- runend tables end -->"


def test_the_contracts_tables_are_the_codes():
    text = (ROOT / "docs" / "CONTRACTS.md").read_text()
    assert BEGIN in text and END in text
    assert text.split(BEGIN, 1)[1].split(END, 1)[0] == runend.markdown()


def test_every_state_but_done_has_a_way_on_and_every_event_a_row():
    leaving = {s for s, _ in TRANSITIONS}
    assert leaving == set(State) - {State.DONE}
    assert {e for _, e in TRANSITIONS} == set(Event)
    assert {r.next for r in TRANSITIONS.values()} == set(State) - {State.STARTING}
    assert set(LOSS_CHECKS) <= {c.name for c in VERDICT}
    assert set(EXIT) == set(EXIT_MEANING) and sorted(EXIT.values()) == [0, 1, 2, 3]


def test_a_signal_exits_128_plus_it_whatever_the_reason_says():
    m = RunEnd()
    m.on(Event.LISTENING)
    m.on(Event.SIGNAL, signum=signal.SIGINT)
    m.on(Event.SIGNAL, signum=signal.SIGTERM)  # a second one changes nothing
    m.on(Event.STOPPED)
    m.judged(None)
    m.amend("the log's last tick t=2.5 s")  # what a cut log lost, said in the reason
    assert m.state is State.DONE and m.exit_code() == 130
    assert m.reason.startswith("interrupted; ")


def test_an_end_that_judges_well_exits_0_and_no_transition_is_invented():
    m = RunEnd()
    for e in (Event.LISTENING, Event.FAULT, Event.ROBOT_LEFT, Event.WORLD_END, Event.SIGNAL):
        m.on(e, signum=signal.SIGINT)
    assert m.ended
    m.on(Event.STOPPED)
    facts = runend.Facts(Path("w.log"), Path("r.log"), {"end": 1, "t": 1.0, "complete": True}, 0)
    facts.recorder_rc = 0
    facts.summary = SimpleNamespace(ticks_missing=0, truncated=False, t_end=1.0, stalled=[])
    m.judged(facts)
    assert (m.reason, m.exit_code()) == (None, 0)
    with pytest.raises(ValueError, match="no transition from DONE on WORLD_END"):
        m.on(Event.WORLD_END)


@pytest.mark.parametrize(
    "line",
    [
        "law failed: ZeroDivisionError: division by zero in FollowerLaw.step",
        "2026-12-21 19:00:00,001 ERROR formation.agent: law failed: ZeroDivisionError: division "
        "by zero in FollowerLaw.step",
    ],
)
def test_an_agent_whose_law_failed_stops_the_run_with_its_line(tmp_path: Path, line: str):
    log_path = tmp_path / "f1.log"
    log_path.write_text(
        "law failed: an earlier one\nTraceback (most recent call last):\n  ...\n" + line + "\n"
    )
    c = Child("f1", [], log_path)
    m = RunEnd()
    m.on(Event.LISTENING)
    deaths: list[str] = []
    _robot_exit(m, c, runend.LAW_FAILED, Progress(t=4.0), deaths)
    assert m.state is State.STOPPING and not m.ended and deaths == []
    assert m.reason == "law failed: ZeroDivisionError: division by zero in FollowerLaw.step"
    m.on(Event.STOPPED)
    m.judged(None)
    assert m.exit_code() == 1


def test_a_robot_that_dies_otherwise_is_named_and_the_run_goes_on(tmp_path: Path):
    m = RunEnd()
    m.on(Event.LISTENING)
    deaths: list[str] = []
    _robot_exit(m, Child("f2", [], tmp_path / "f2.log"), -9, Progress(t=3.0), deaths)
    assert m.state is State.RUNNING and m.reason is None
    assert deaths == ["robot f2 died (exit -9) at t=3.0 s"]


# -- stalls ------------------------------------------------------------------------------------


def _log(xs: dict[str, list[float]], e_F: list[float], T: float = 1.0, **statuses) -> RunLog:
    """A log of len(e_F) ticks: robot r at (xs[r][k], 0); statuses[r]: a list of status dicts."""
    log = RunLog(path="built")
    n = len(e_F)
    log.channels["/world/poses"] = [
        (k * T, {"t": k * T, "robots": {r: {"x": x[k], "y": 0.0} for r, x in xs.items()}})
        for k in range(n)
    ]
    log.channels["/formation/error"] = [(k * T, {"t": k * T, "e_F": e_F[k]}) for k in range(n)]
    for r, sts in statuses.items():
        log.channels[f"/agents/{r}/status"] = [
            (k * T, {"t": k * T, **s}) for k, s in enumerate(sts)
        ]
    return log


N = 40  # ticks of 1 s


def test_a_robot_still_out_of_the_band_for_the_stated_time_stalled():
    moving = [0.5 * k for k in range(N)]
    still = [3.0] * 10 + [3.0 + 0.001 * k for k in range(N - 10)]  # jitters, never goes
    log = _log({"leader": moving, "f1": still}, [2.0] * N)
    found = find_stalls(log, band=0.5)
    assert [(s["robot"], s["t"], s["until"]) for s in found] == [("f1", 0.0, N - 1.0)]
    assert found[0]["why"] == "stopped"
    assert stalls_text(found) == "f1 from t=0.0 s for 39 s (stopped)"


def test_no_stall_in_the_band_when_moving_or_shorter_than_the_stated_time():
    still = [0.0] * N
    assert find_stalls(_log({"f1": still}, [0.4] * N), band=0.5) == []  # in the band
    creeping = [0.2 * k for k in range(N)]  # 0.2 m/s: slow, but progress
    assert find_stalls(_log({"f1": creeping}, [2.0] * N), band=0.5) == []
    short = int(STALL_AFTER) - 2  # still for less than STALL_AFTER, then in the band
    e = [2.0] * short + [0.1] * (N - short)
    assert find_stalls(_log({"f1": still}, e), band=0.5) == []
    # a killed robot's outage is no stall
    assert find_stalls(_log({"f1": still}, [2.0] * N), 0.5, [("f1", 0.0, 100.0, "DEAD")]) == []


@pytest.mark.parametrize(
    "status, why",
    [
        ({"mode": "SDR", "degraded": "stale", "safety_acts": 0}, "stale state"),
        ({"mode": "WAIT", "degraded": "ok", "safety_acts": 0}, "waiting for the leader"),
        ({"mode": "SDR", "degraded": "ok", "safety_acts": "grows"}, "safety"),
    ],
)
def test_why_a_robot_stalled_comes_from_its_statuses(status: dict, why: str):
    sts = [
        {**status, "safety_acts": k if status["safety_acts"] == "grows" else 0} for k in range(N)
    ]
    log = _log({"f1": [0.0] * N}, [2.0] * N, f1=sts)
    assert [s["why"] for s in find_stalls(log, band=0.5)] == [why]
