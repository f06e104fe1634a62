"""``formation paper``: the paper's Sec. 4 experiments through the real system, claim by claim.

Every experiment is a real ``formation run`` (world, recorder and one process per robot over
zenoh, the pymunk world) of a scenario file written into ``DIR/scenarios/``: the built-in
scenario's own text with the ``[control]`` table or the followers' ``law`` lines changed
(:func:`variant_text`). The runs' MCAP logs are measured afresh every time (nothing measured is
stored in the code), and each claim of the paper's Sec. 4 (Chen, Zhuang, Wang, "A Dynamic
Regulation and Scheduling Scheme for Formation Control", Figs 4-10) is printed beside what this
system measured, with a verdict and the criterion behind it:

    formation paper [--out DIR] [--baselines] [--jobs N] [--quick] [--form FORM[:IDS]]

Every claim has a column per form of the follower laws (``[control] laws``: ``pursuit``, the
default, and ``printed``, eqs 18 and 21 themselves): the paper's runs are made in each form
(``--form`` selects the forms and, per form, the claims whose runs are made).
``--baselines`` adds the Desai l-psi and the gradient follower laws (``agents.baselines``) on
the triangle and both passages, with and without network faults. Writes ``DIR/paper.md``,
``DIR/paper.json``, the figures (``formation.review``) under ``DIR/figures/`` and one run directory
per experiment under ``DIR/runs/``. Definitions: ``docs/paper-comparison.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from formation.agents.core import plural
from formation.paper.claims import build_baselines, build_claims, build_form_claims
from formation.paper.measure import Measured, check_run, measure
from formation.paper.plan import (
    FAULT_TEXT,
    FORMS,
    QUICK_DURATION,
    RUN_TIMEOUT,
    Runner,
    RunResult,
    VariantError,
    experiments,
    write_variants,
)
from formation.paper.report import (
    figure_sets,
    format_baselines,
    format_claims,
    make_figures,
    to_json,
    to_markdown,
)

log = logging.getLogger("formation.paper")


# ---------------------------------------------------------------------------------------------


EXAMPLES = """examples:
  formation paper                          the six runs of Sec. 4 into runs/paper
  formation paper --baselines --jobs 2     and the Desai and gradient laws, with and without faults
  formation paper --quick --out runs/pq    shorter runs (a few minutes)
  formation paper --out runs/paper --force replace an earlier comparison in runs/paper
  formation paper --form pursuit --form printed:1a,1b,7a
                                           every claim in the pursuit form, three in the printed
"""


def claim_ids() -> list[str]:
    """The ids of the claims, in order."""
    return [r.id for r in build_claims({})]


def parse_forms(values: Sequence[str] | None) -> dict[str, list[str] | None]:
    """``--form FORM[:ID,ID...]`` (repeatable) -> form -> the claim ids measured in it (None:
    all). Default: every form, every claim. Raises argparse.ArgumentTypeError naming the bad
    part."""
    if not values:
        return {f: None for f in FORMS}
    ids = claim_ids()
    out: dict[str, list[str] | None] = {}
    for v in values:
        form, _, rest = v.partition(":")
        if form not in FORMS:
            raise argparse.ArgumentTypeError(
                f"--form {v}: expected a form of {', '.join(FORMS)}, got {form!r}"
            )
        if form in out:
            raise argparse.ArgumentTypeError(f"--form {v}: form {form!r} given twice")
        if not rest:
            out[form] = None
            continue
        want = [x.strip() for x in rest.split(",")]
        bad = [x for x in want if x not in ids]
        if bad:
            raise argparse.ArgumentTypeError(
                f"--form {v}: unknown claim {bad[0]!r} (claims: {', '.join(ids)})"
            )
        out[form] = want
    return out


def form_runs(forms: dict[str, list[str] | None]) -> dict[str, list[str] | None]:
    """form -> the paper's runs its selected claims need (None: all six)."""
    rows = {r.id: r.runs for r in build_claims({})}
    return {
        f: None if want is None else sorted({n for i in want for n in rows[i]})
        for f, want in forms.items()
    }


def _count(lo: int, what: str):
    def check(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"expected {what} >= {lo}, got {text!r}")
        return n

    check.__name__ = "integer"
    return check


def parser() -> argparse.ArgumentParser:
    from formation.overrides import HelpFormatter, Parser, positive

    p = Parser(
        prog="formation paper",
        description="Run the paper's Sec. 4 experiments through the real system (each a real\n"
        "`formation run`) and print each claim beside what this system measured. Writes\n"
        "DIR/paper.md, DIR/paper.json, DIR/figures/ and one run folder per experiment in\n"
        "DIR/runs/. Exit 0 when every run completed (a claim that differs is a finding), 1 when\n"
        "a run failed, 2 for bad input, 130 on Ctrl-C.",
        epilog=EXAMPLES,
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--out",
        default="runs/paper",
        metavar="DIR",
        help="output folder; one that holds a comparison is refused unless --force",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the comparison in --out (its paper.json, paper.md, figures/, runs/ and "
        "scenarios/ only; default: refuse)",
    )
    p.add_argument(
        "--baselines",
        action="store_true",
        help="add the Desai l-psi and gradient laws, with and without faults (default: off)",
    )
    p.add_argument(
        "--jobs",
        type=_count(1, "a number of runs"),
        default=2,
        metavar="N",
        help="runs in parallel, >= 1",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="shorter runs, baselines on the triangle only (default: off)",
    )
    p.add_argument(
        "--form",
        action="append",
        metavar="FORM[:IDS]",
        help=f"a law form ({', '.join(FORMS)}) to run the claims in, optionally only the claims "
        "IDS (comma-separated, e.g. printed:1a,1b,7a); repeatable (default: every form, every "
        "claim)",
    )
    p.add_argument(
        "--timeout",
        type=positive,
        default=RUN_TIMEOUT,
        metavar="S",
        help="wall-clock limit per run [s], > 0",
    )
    p.add_argument(
        "--retries",
        type=_count(0, "a number of retries"),
        default=2,
        metavar="N",
        help="run a failed run again up to N times, >= 0",
    )
    return p


class Progress:
    """``formation paper: [N/M] ...; ETA ...`` lines on stderr, one per finished run and per
    figure set drawn. The ETA is the runs still to go at the pace of the runs so far (with
    ``--jobs`` in parallel), plus the figure sets at the pace of those drawn (before the first
    one, FIGURE_GUESS each: an assumption, marked '~')."""

    FIGURE_GUESS = 5.0  # [s wall] per figure set, until one has been measured

    def __init__(self, runs: int, figure_sets: int, stream=None) -> None:
        import time

        self.clock = time.monotonic
        self.runs, self.figs = runs, figure_sets
        self.total = runs + figure_sets
        self.done_runs = self.done_figs = 0
        self.t0 = self.clock()
        self.t_figs: float | None = None  # when drawing began
        self.stream = stream if stream is not None else sys.stderr

    def _eta(self) -> str:
        now = self.clock()
        left_runs = self.runs - self.done_runs
        if self.done_runs:
            run_pace = ((self.t_figs or now) - self.t0) / self.done_runs
        else:
            run_pace = None
        guess = self.done_figs == 0
        fig_pace = self.FIGURE_GUESS if guess else (now - self.t_figs) / self.done_figs
        if left_runs and run_pace is None:
            return "ETA -"
        secs = left_runs * (run_pace or 0.0) + (self.figs - self.done_figs) * fig_pace
        mark = "~" if guess and self.done_figs < self.figs else ""
        return f"ETA {mark}{_duration(secs)}"

    def _line(self, n: int, what: str) -> None:
        print(
            f"formation paper: [{n}/{self.total}] {what}; {self._eta()}",
            file=self.stream,
            flush=True,
        )

    def run_done(self, res: RunResult) -> None:
        self.done_runs += 1
        state = "ok" if res.error is None else "FAILED"
        self._line(self.done_runs, f"run {res.name} {state} in {res.wall_s:.0f} s")

    def figure(self, tag: str) -> None:
        now = self.clock()
        if self.t_figs is None:
            self.t_figs = now
        else:
            self.done_figs += 1
        n = self.runs + self.done_figs
        self._line(n, f"drawing figures {tag} ({self.done_figs + 1} of {self.figs})")

    def figures_done(self) -> None:
        if self.t_figs is None:
            return
        self.done_figs = self.figs
        secs = self.clock() - self.t_figs
        self._line(self.total, f"figures drawn in {secs:.0f} s")


def _duration(secs: float) -> str:
    secs = max(0.0, secs)
    if secs < 90:
        return f"{secs:.0f} s"
    return f"{secs / 60:.0f} min"


def prepare_out(out: Path, force: bool) -> None:
    """The comparison's folder: created and writable; one holding a comparison (paper.json)
    only with ``force``. Raises CliError naming ``--out``."""
    from formation.overrides import CliError

    flag = f"--out {out}"
    if out.exists() and not out.is_dir():
        raise CliError(f"{flag}: is a file, not a folder")
    if (out / "paper.json").exists():
        if not force:
            raise CliError(f"{flag}: holds a comparison already; give a new folder, or --force")
        _clear_comparison(out, flag)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".formation-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise CliError(f"{flag}: cannot write there: {e.strerror or e}") from None


COMPARISON_ENTRIES = ("paper.json", "paper.md", "figures", "runs", "scenarios")


def _clear_comparison(out: Path, flag: str) -> None:
    """Remove what ``formation paper`` wrote into ``out`` (``COMPARISON_ENTRIES``), nothing
    else: no run of an earlier comparison is left beside the new one."""
    import shutil

    from formation.overrides import CliError

    try:
        for entry in COMPARISON_ENTRIES:
            p = out / entry
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
    except OSError as e:
        raise CliError(f"{flag}: cannot clear the earlier comparison: {e}") from None


def main(argv: Sequence[str] | None = None) -> int:
    """``formation paper [--out DIR] [--baselines] [--jobs N] [--quick]``; 0 when every run
    completed (a claim that differs is a finding, not a failure)."""
    from formation.overrides import CliError

    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["--"]:  # `formation paper -- --out DIR`: the separator is not ours
        args = args[1:]
    ns = parser().parse_args(args)
    try:
        forms = parse_forms(ns.form)
    except argparse.ArgumentTypeError as e:
        print(f"formation paper: error: {e}", file=sys.stderr)
        return 2
    try:
        prepare_out(Path(ns.out), ns.force)
    except CliError as e:
        print(f"formation paper: error: {e}", file=sys.stderr)
        return 2
    from formation.world.scenario import ScenarioError, load_scenario

    out = Path(ns.out).resolve()
    exps = experiments(ns.baselines, ns.quick, form_runs(forms))
    try:
        scenarios = write_variants(exps, out / "scenarios", ns.quick)
    except (ScenarioError, VariantError) as e:
        print(f"formation paper: error: {e}", file=sys.stderr)
        return 2
    progress = Progress(len(exps), len(figure_sets(ns.baselines, ns.quick, forms)))
    print(f"formation paper: {plural(len(exps), 'run')}, {ns.jobs} at a time -> {out}", flush=True)
    loaded = {e.name: load_scenario(str(scenarios[e.name])) for e in exps}

    def check(res: RunResult) -> str | None:
        try:
            return check_run(res.mcap, loaded[res.name])
        except (OSError, ValueError, KeyError) as err:
            return f"cannot read the log: {err}"

    runner = Runner(ns.jobs, ns.timeout, ns.retries, check, progress.run_done)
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
    claims = build_form_claims(ms, forms)
    base_rows = build_baselines(ms, ns.quick) if ns.baselines else []
    figures = make_figures(
        results, exps, out / "figures", ns.baselines, ns.quick, progress.figure, forms
    )
    progress.figures_done()
    data = to_json(claims, base_rows, results, exps, figures, ms, ns.quick)
    (out / "paper.json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    (out / "paper.md").write_text(to_markdown(claims, base_rows, figures, out, ns.quick), "utf-8")
    if ns.quick:  # the table's figures come from shortened runs: say so where they are read
        shortened = ", ".join(f"{b} {d:g} s" for b, d in sorted(QUICK_DURATION.items()))
        print(f"--quick: every run shortened ({shortened}); a row may differ from a full run's")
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
