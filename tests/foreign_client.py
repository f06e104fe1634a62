"""A foreign process on the machine that tries to join a local run (tests/test_hostile.py).

    python -m tests.foreign_client ENDPOINT RUN ROBOT SECONDS ATTEMPTS_JSON

ATTEMPTS_JSON is a list of ``{"name", "mode", "user", "password"}`` (user and password may be
null: no credentials; ``"quiet": true``: it puts nothing, a positive control). Each attempt
opens a real zenoh session to ENDPOINT with multicast scouting off. Every session that opens
subscribes to the whole run (what others send, not its own puts) and, for SECONDS [s wall],
puts forged frames on ROBOT's own key, the clock and the world's events, as a hostile process
would. Prints one JSON object: per attempt, whether the session opened, whether it got a link
to the router (a peer opens without one), how many samples of the run it heard, and how many
rounds of forgeries it sent.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import zenoh
from formation.protocol import bundle, keys, messages


def config(endpoint: str, attempt: dict) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(attempt["mode"]))
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("listen/endpoints", json.dumps([]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if attempt.get("user") is not None:
        usrpwd = {"user": attempt["user"], "password": attempt["password"]}
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return cfg


def forgeries(run: str, robot: str) -> list[tuple[str, bytes]]:
    """(key, payload): a command claiming ``robot`` on its own key, a tick far ahead on the
    clock and a world "end" event."""
    cmd = messages.Command(src=robot, k=1, t=0.1, v=1.0, omega=1.0).encode()
    return [
        (keys.output(run, robot), bundle.pack([cmd])),
        (keys.clock(run), messages.Tick(k=2**53, t=1e9, poses={}).encode()),
        (keys.world_event(run), messages.WorldEvent(t=1.0, kind="end", detail="{}").encode()),
    ]


def main(argv: list[str]) -> int:
    endpoint, run, robot, seconds, attempts = argv
    result: dict[str, dict] = {}
    sessions: list[tuple[str, zenoh.Session]] = []
    quiet: list[tuple[str, zenoh.Session]] = []
    heard: dict[str, int] = {}
    lock = threading.Lock()
    for attempt in json.loads(attempts):
        name = attempt["name"]
        try:
            s = zenoh.open(config(endpoint, attempt))
        except zenoh.ZError as e:
            result[name] = {"opened": False, "error": " ".join(str(e).split())[:200]}
            continue
        heard[name] = 0

        def on(_sample, name=name) -> None:
            with lock:
                heard[name] += 1

        s.declare_subscriber(keys.everything(run), on, allowed_origin=zenoh.Locality.REMOTE)
        if not attempt.get("quiet"):
            sessions.append((name, s))
        else:
            quiet.append((name, s))
        result[name] = {"opened": True}
    end = time.monotonic() + float(seconds)
    rounds = 0
    puts = forgeries(run, robot)
    while (sessions or quiet) and time.monotonic() < end:
        for _, s in sessions:
            for key, payload in puts:
                s.put(key, payload)
        rounds += 1
        time.sleep(0.02)
    for name, s in sessions + quiet:
        linked = bool(list(s.info.routers_zid()) or list(s.info.peers_zid()))
        with lock:
            result[name].update({"linked": linked, "heard": heard[name], "rounds": rounds})
        s.close()
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
