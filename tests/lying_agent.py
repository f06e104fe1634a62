"""A robot process that lies about faults: the real agent (``formation agent ...``, same
arguments), which adds to each of its outputs FaultEvents about its own incoming links that
its fault model never drew (a drop and a partition from the leader, a corruption from f2 and
a "kill" of itself). Its frames are all valid and on its own key: only the fault figures may
tell. Used by tests/test_hostile.py; run as ``python -m tests.lying_agent agent ...``."""

from __future__ import annotations

import sys

from formation.agents import agent
from formation.protocol import bundle, messages

from formation.cli import main

LIES_PER_TICK = 4
_real_outputs = agent.outputs


def lying_outputs(a, pubs, tick, ego):
    out = _real_outputs(a, pubs, tick, ego)
    pub, payload = out[0]
    frames = bundle.unpack(payload)
    t = tick.t
    lies = [
        messages.FaultEvent(t=t, kind="drop", src="leader", dst=a.id, detail="leader #0 loss"),
        messages.FaultEvent(t=t, kind="partition", src="leader", dst=a.id, detail="peer #0"),
        messages.FaultEvent(t=t, kind="corrupt", src="f2", dst=a.id, detail="peer #0"),
        messages.FaultEvent(t=t, kind="kill", src=a.id, dst=a.id, detail="process"),
    ][:LIES_PER_TICK]
    room = bundle.MAX_FRAMES - len(frames)
    frames[-1:-1] = [m.encode() for m in lies[: max(0, room)]]  # before the status
    return [(pub, bundle.pack(frames)), *out[1:]]


agent.outputs = lying_outputs

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
