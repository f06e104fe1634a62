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
``DIR/paper.json``, the figures (``formation.review``) under ``DIR/figures/`` and one run directory
per experiment under ``DIR/runs/``. Definitions: ``docs/paper-comparison.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from formation.paper.claims import build_baselines, build_claims
from formation.paper.measure import Measured, check_run, measure
from formation.paper.plan import (
    FAULT_TEXT,
    RUN_TIMEOUT,
    Runner,
    RunResult,
    VariantError,
    experiments,
    write_variants,
)
from formation.paper.report import (
    format_baselines,
    format_claims,
    make_figures,
    to_json,
    to_markdown,
)

log = logging.getLogger("formation.paper")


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
