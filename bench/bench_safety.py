"""The safety layer beside its anchors, on the same seeded starts, in the kinematic loop of the
real agents (tests/safety_harness.py; issue 28, items 1 and 5).

For every filter (the layer of agents.safety; the layer as it was at 9566bf9; the Robotarium's
barrier certificates; ORCA: bench/safety_anchors.py) and every family of starts (crowded wedges
of 5, 9 and 12 robots, crossing triangles on the s-curve), ``--starts`` seeds each: the smallest
centre distance of a pair that hears each other, the runs that came under d_s, the runs not in
their band by the deadline or whose leader stood more than 5 s (deadlocks), the median time to
the band, and the CPU per robot-tick of the filter beside the law's (the rest of the agent's
decision: the law, degradation, the leader's plan).

    python -m bench.bench_safety [--starts N] [--filters layer cbf ...] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from formation.agents import safety  # noqa: E402

from bench import safety_anchors  # noqa: E402
from tests.safety_harness import crossing_triangle, crowded_wedge, run_kinematic  # noqa: E402

FILTERS = {
    "layer": safety.safety_filter,
    "9566bf9": safety_anchors.filter_9566bf9,
    "cbf": safety_anchors.cbf_filter,
    "orca": safety_anchors.orca_filter,
}
FAMILIES = {
    "wedge-5": (lambda s: crowded_wedge(5, s), 90.0),
    "wedge-9": (lambda s: crowded_wedge(9, s), 90.0),
    "wedge-12": (lambda s: crowded_wedge(12, s), 90.0),
    "crossing": (crossing_triangle, 60.0),
}
STUCK_MAX = 5.0  # [s]


def measure(name: str, family: str, starts: int, first: int = 0) -> dict:
    make, deadline = FAMILIES[family]
    fn = FILTERS[name]
    rows = []
    c0 = time.process_time()
    for seed in range(first, first + starts):
        sc = make(seed)
        o = run_kinematic(sc, deadline + 1, 4, until_band=True, filter_fn=fn)
        rows.append((seed, o))
    cpu = time.process_time() - c0
    d_s = 1.2
    ticks = sum(o.robot_ticks for _, o in rows)
    bands = [o.t_band for _, o in rows]
    under = [s for s, o in rows if o.d_min < d_s - 1e-9]
    dead = [s for s, o in rows if o.t_band > deadline or o.stuck > STUCK_MAX]
    return {
        "filter": name,
        "family": family,
        "starts": starts,
        "first_seed": first,
        "deadline_s": deadline,
        "d_min_m": min(o.d_min for _, o in rows),
        "d_min_any_pair_m": min(o.d_min_all for _, o in rows),
        "under_d_s": len(under),
        "under_d_s_seeds": under,
        "deadlocks": len(dead),
        "deadlock_seeds": dead,
        "t_band_median_s": statistics.median(bands) if bands else math.nan,
        "t_band_max_s": max(bands) if bands else math.nan,
        "filter_us_per_robot_tick": 1e6 * sum(o.cpu_filter for _, o in rows) / max(ticks, 1),
        "law_us_per_robot_tick": 1e6
        * sum(o.cpu_total - o.cpu_filter for _, o in rows)
        / max(ticks, 1),
        "cpu_s": cpu,
    }


def table(results: list[dict]) -> str:
    head = (
        "| filter | family | starts | min distance [m] (any pair) | under d_s | deadlocks "
        "| in band, median / max [s] | CPU per robot-tick: filter / law [us] |"
    )
    lines = [head, "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        lines.append(
            f"| {r['filter']} | {r['family']} | {r['starts']} | {r['d_min_m']:.3f} "
            f"({r['d_min_any_pair_m']:.3f}) | {r['under_d_s']} | {r['deadlocks']} "
            f"| {r['t_band_median_s']:.0f} / {r['t_band_max_s']:.0f} "
            f"| {r['filter_us_per_robot_tick']:.0f} / {r['law_us_per_robot_tick']:.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=10, help="seeds per family (default 10)")
    ap.add_argument("--first", type=int, default=0, help="the first seed (default 0)")
    ap.add_argument("--filters", nargs="+", default=list(FILTERS), choices=list(FILTERS))
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    ap.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    args = ap.parse_args(argv)
    if args.starts < 1:
        print("bench_safety: --starts: expected a count >= 1", file=sys.stderr)
        return 2
    results = []
    for name in args.filters:
        for family in args.families:
            r = measure(name, family, args.starts, args.first)
            results.append(r)
            print(table([r]).splitlines()[-1], flush=True)
    print()
    print(table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
