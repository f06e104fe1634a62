"""Every measured block of the README and the docs, regenerated from real runs.

A measured block sits between two marker comments in a Markdown file::

    <!-- figures:NAME -->
    ... written by this module, never by hand ...
    <!-- /figures -->

``python3 dev.py figures`` (or ``python -m tools.figures``) runs what each block needs
(real ``formation run`` / ``formation paper`` / ``formation sweep`` runs: processes over zenoh,
the pymunk world) and replaces the text between its markers; ``--check`` writes nothing and
exits 1 if a block differs from a fresh run; ``--only NAME`` regenerates some blocks. Runs go
to ``--work DIR`` (default ``runs/figures``). Every block is deterministic (lockstep, seeded
faults) except where its text says otherwise, so ``--check`` holds on any machine.

Blocks (name: what it holds, the file it is in):

- ``run-sample``: ``formation run paper-triangle``'s summary (README);
- ``paper-claims``, ``paper-baselines``: ``formation paper --baselines``'s two tables
  (docs/control-scheme.md);
- ``sweep``: ``formation sweep paper-triangle`` over latency x loss, 2 seeds (docs/sweeps.md);
- ``frames``: the triangle's time to converge in each frame, networked and kinematic
  (docs/paper-comparison.md);
- ``circles``: wedges of 5 and 9 robots on circles of both signs, closed loop over the
  network, e(F) with the current frame's and the fixed Q(L) (docs/paper-comparison.md);
- ``forms-builtins``: every built-in in both law forms (``[control] laws``), networked
  (docs/control-extensions.md);
- ``leader-slows``: the paper's leader slowing for its formation: a slower follower, a cut
  of the leader's links, Table 1 (docs/control-extensions.md);
- ``table1-loops``: the triangle's claims on the kinematic loop (same tick, one period late)
  and over the network, judged by ``formation paper``'s criteria (docs/control-extensions.md).
- ``printed-loop``: the printed form's failure on paper-triangle, kinematic figures and
  ``formation review``'s paths and spacings of the two networked runs (written to
  docs/figures/printed-vs-pursuit-*.png) (docs/control-extensions.md);
- ``eqs-9-13``: the state carried across curvature switches, kinematic and networked
  (docs/control-extensions.md);
- ``arc-fitting``: the waypoints fit of eqs 6-8 and its networked run (docs/control-extensions.md);
- ``lockstep``: ``bench/bench_lockstep.py --json``'s performance table (docs/performance.md). A
  measurement of the machine, not deterministic: ``--check`` leaves it out unless named.

Here the markers, the table of blocks and the command; the blocks of the README and
docs/paper-comparison.md in :mod:`tools.figures_readme`, those of docs/control-extensions.md in
:mod:`tools.figures_extensions`, how a block runs ``formation`` in :mod:`tools.figures_run`.
"""

from __future__ import annotations

import argparse
import logging
import re
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from tools.figures_extensions import (  # noqa: F401  (re-exported: figures.BUILTINS, ...)
    _CARRIED,
    _FORMS_DONE,
    BUILTINS,
    CARRY_DURATION,
    CARRY_PATHS,
    FORMS_FIRST_ARC,
    NEAR_K_MAX,
    PRINTED_ALIGNED,
    PRINTED_FIGURES,
    TABLE1_CLAIMS,
    TABLE1_RUNS,
    WAYPOINT_VARIANTS,
    _form_text,
    _forms_runs,
    _heading_off,
    _m,
    _spans,
    _variant_run,
    _write_if_changed,
    block_arc_fitting,
    block_eqs_9_13,
    block_forms_builtins,
    block_leader_slows,
    block_printed_loop,
    block_table1_loops,
    carried_in_logs,
    carry_kinematic,
    carry_text,
    kinematic_measured,
    printed_kinematic,
    printed_text,
    waypoint_fit,
    waypoint_text,
)
from tools.figures_readme import (  # noqa: F401  (re-exported: figures.SWEEP_LATENCY, ...)
    _PAPER_DONE,
    CIRCLE_FROM,
    LOCKSTEP_ARGS,
    SWEEP_JITTER,
    SWEEP_LATENCY,
    SWEEP_LOSS,
    SWEEP_SEEDS,
    _cell_text,
    _f,
    _paper,
    _t,
    _table_after,
    _ticks,
    block_circles,
    block_frames,
    block_lockstep,
    block_paper_baselines,
    block_paper_claims,
    block_run_sample,
    block_sweep,
    circle_scenario,
    kinematic_triangle,
    lockstep_table,
)
from tools.figures_run import (  # noqa: F401  (re-exported: figures.log, ...)
    REUSE,
    ROOT,
    RUN_TIMEOUT,
    FiguresError,
    _cli,
    _fence,
    log,
)

FILES = (
    "README.md",
    "docs/control-scheme.md",
    "docs/sweeps.md",
    "docs/performance.md",
    "docs/paper-comparison.md",
    "docs/control-extensions.md",
)
_BLOCK = re.compile(r"(<!-- figures:([a-z0-9-]+) -->\n)(.*?)(<!-- /figures -->)", re.S)
_OPEN = re.compile(r"<!-- figures:([a-z0-9-]+) -->")


@dataclass(frozen=True, slots=True)
class Block:
    name: str
    make: Callable[[Path], str]
    deterministic: bool = True


BLOCKS = {
    b.name: b
    for b in (
        Block("run-sample", block_run_sample),
        Block("frames", block_frames),
        Block("circles", block_circles),
        Block("paper-claims", block_paper_claims),
        Block("paper-baselines", block_paper_baselines),
        Block("sweep", block_sweep),
        Block("forms-builtins", block_forms_builtins),
        Block("leader-slows", block_leader_slows),
        Block("table1-loops", block_table1_loops),
        Block("printed-loop", block_printed_loop),
        Block("eqs-9-13", block_eqs_9_13),
        Block("arc-fitting", block_arc_fitting),
        Block("lockstep", block_lockstep, deterministic=False),
    )
}


# --- the files -------------------------------------------------------------------------------


def blocks_in(text: str) -> dict[str, str]:
    """The measured blocks of a Markdown text: name -> content. FiguresError for a marker
    without its end or a name twice."""
    found = {m.group(2): m.group(3) for m in _BLOCK.finditer(text)}
    opened = _OPEN.findall(text)
    if len(opened) != len(found) or len(set(opened)) != len(opened):
        raise FiguresError(f"unclosed or repeated markers: {sorted(opened)}")
    return found


def replace_blocks(text: str, contents: Mapping[str, str]) -> str:
    """``text`` with the blocks named in ``contents`` replaced (others kept)."""
    blocks_in(text)

    def sub(m: re.Match) -> str:
        name = m.group(2)
        if name not in contents:
            return m.group(0)
        body = contents[name]
        return m.group(1) + body + ("" if body.endswith("\n") else "\n") + m.group(4)

    return _BLOCK.sub(sub, text)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="formation-figures",
        description="Regenerate the measured blocks of the README and docs from real runs.",
    )
    ap.add_argument("--only", nargs="+", metavar="NAME", help=f"blocks: {', '.join(BLOCKS)}")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if stale")
    ap.add_argument("--work", default="runs/figures", help="directory for the runs")
    ap.add_argument("--root", default=str(ROOT), help="the repository (README.md, docs/)")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="keep the finished runs of an earlier call in --work (formation paper's paper.md, "
        "formation sweep's runs with a summary.json)",
    )
    ns = ap.parse_args(argv)
    REUSE["on"] = ns.reuse
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    # a measurement of the machine (deterministic=False) is checked only when named
    names = list(ns.only or (n for n, b in BLOCKS.items() if b.deterministic or not ns.check))
    unknown = [n for n in names if n not in BLOCKS]
    if unknown:
        print(f"formation-figures: error: --only: unknown block {unknown[0]!r}", file=sys.stderr)
        return 2
    root = Path(ns.root)
    texts = {}
    try:
        for rel in FILES:
            texts[rel] = (root / rel).read_text(encoding="utf-8")
            blocks_in(texts[rel])
    except (OSError, FiguresError) as e:
        print(f"formation-figures: error: {rel}: {e}", file=sys.stderr)
        return 2
    work = Path(ns.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    contents: dict[str, str] = {}
    try:
        for n in names:
            contents[n] = BLOCKS[n].make(work)
    except (FiguresError, subprocess.TimeoutExpired) as e:
        print(f"formation-figures: {e}", file=sys.stderr)
        return 1
    stale = []
    for rel, text in texts.items():
        new = replace_blocks(text, contents)
        present = [n for n in contents if n in blocks_in(text)]
        for n in present:
            if blocks_in(new)[n] != blocks_in(text)[n]:
                stale.append(f"{rel}:{n}")
        if not ns.check and new != text:
            (root / rel).write_text(new, encoding="utf-8")
    missing = [n for n in contents if not any(n in blocks_in(t) for t in texts.values())]
    for n in missing:
        print(f"formation-figures: block {n!r} has no markers in {', '.join(FILES)}")
    if ns.check:
        for s in stale:
            print(f"stale: {s}")
        return 1 if stale else 0
    print(f"updated: {', '.join(stale) or 'nothing (all blocks fresh)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
