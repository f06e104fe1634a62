"""A tour of formation.api: run a scenario with faults, read its summary and frames, load it.

    python examples/api_tour.py [--out DIR]

One real run of paper-triangle (world, recorder and robots over zenoh, 40 s simulated) with
10 % loss and 0.3 s latency on every link; tests/test_examples.py runs this file.
"""

from __future__ import annotations

import argparse

import formation.api as fa


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", help="the run's folder (default: a new temporary one)")
    ns = p.parse_args()

    run = fa.run(
        "paper-triangle",
        seed=1,
        duration=40.0,
        faults={"loss": 0.1, "latency": 0.3},
        out=ns.out,
    )
    s = run.summary  # the dict of DIR/summary.json, as `formation run` wrote it
    print(f"run: {run.path}")
    print(f"final e(F) [m]: {s['final_e_F']:.3f}")
    print(f"time to converge [s]: {s['time_to_converge']}")
    print(f"messages dropped: {s['messages']['dropped']} of {s['messages']['sent']} sent")

    df = run.frames()  # one row per tick and robot
    followers = df[df.robot != "leader"]
    last = followers[followers.t == followers.t.max()]
    print(last[["t", "robot", "x", "y", "mode", "d", "l"]].to_string(index=False))
    ticks = followers.groupby(["robot", "mode"]).size().unstack(fill_value=0)
    print(f"ticks per mode:\n{ticks.to_string()}")
    worst = df.groupby("t").e_F.first().idxmax()
    print(f"largest e(F) at t = {worst:g} s")

    again = fa.load(run.mcap)  # a finished run, from its folder or its .mcap file
    assert again.summary == s and again.frames().equals(df)


if __name__ == "__main__":
    main()
