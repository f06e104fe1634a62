"""The review's ``info`` figure (formation.lawinfo): a law's own numbers from the statuses."""

from __future__ import annotations


def test_review_draws_info_when_a_law_logged_its_own_and_on_request() -> None:
    from types import SimpleNamespace

    from formation.world.mcaplog import RunLog

    from formation import lawinfo

    log = RunLog(path="x")
    log.channels["/agents/leader/status"] = [(t, {"t": t, "info": {"s": t}}) for t in (0.0, 1.0)]
    paper = SimpleNamespace(log=log, label="paper")
    assert not lawinfo.has_own_info([paper])
    assert lawinfo.info_series(log) == {"leader": {"s": ([0.0, 1.0], [0.0, 1.0])}}
    own = RunLog(path="y")
    own.channels["/agents/f1/status"] = [(1.0, {"t": 1.0, "info": {"gain": 2, "k": 1.0}})]
    own.channels["/agents/f1/cmd"] = [(1.0, {"t": 1.0, "info": {"nope": 1.0}})]
    user = SimpleNamespace(log=own, label="user")
    assert lawinfo.has_own_info([paper, user])
    assert lawinfo.info_series(own) == {"f1": {"gain": ([1.0], [2.0]), "k": ([1.0], [1.0])}}
    assert len(lawinfo.plot_info([paper, user]).axes) == 3  # gain, k, s
    assert len(lawinfo.plot_info([paper, user], built_in=False).axes) == 2
