"""formation sweep: how far a law holds as any scenario field changes, several seeds per point.

Every cell is a real `formation run` (world, recorder and robot processes over zenoh) of the
scenario with the point's fields set. Axes are scenario fields (--set control.k_l=1,2,3, any
path of the scenario model) and the fault shorthands of `formation run` (--latency, --jitter,
--loss, --burst; --compensation on/off/both); the cells are their cartesian product (or --zip:
paired) times the seeds. Without any axis: latency 0 0.25 0.5 1 x loss 0 0.1 0.3 0.5, with
and without delay compensation. Cells run on this machine (--executor local, the default), or
on a Dask or Ray cluster (--executor dask|ray, embedded here or at --address).

Writes DIR/sweep.csv (one row per run), DIR/cells.csv (means over seeds per point),
DIR/sweep.png (heat maps, or line plots for one field), DIR/runs/<cell>/ (each run's log,
summary and scenario). Ctrl-C stops the running cells and writes what finished (exit 130);
--resume DIR runs what is missing. Exit 0 only when every run completed.

example: formation sweep paper-triangle --set control.k_l=1,2,3 --latency 0 0.5 1 --seeds 2
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import math
import os
import signal
import sys
import tarfile
import time
from pathlib import Path

from formation.agents.core import plural
from formation.overrides import CliError
from formation.sweep import executors, plan, report
from formation.sweep.plan import Axis
from formation.sweep.task import INTERRUPTED, RunSpec

log = logging.getLogger("formation.sweep")

DEFAULT_SCENARIO = "paper-triangle"
DEFAULT_GRID = {"latency": ["0", "0.25", "0.5", "1"], "loss": ["0", "0.1", "0.3", "0.5"]}
DEFAULT_JOBS = max(1, (os.cpu_count() or 2) // 2)
PLAN_FILE = "sweep.json"
ROWS_FILE = "rows.jsonl"
# what `--resume DIR` may change of the sweep that DIR holds
RESUMABLE = ("executor", "address", "jobs", "shared_out")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints the usage too)
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return v


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return v


def _shorthand(name: str):
    def check(text: str) -> str:
        try:
            plan.shorthand_axis(name, [text])
        except CliError as e:
            raise argparse.ArgumentTypeError(str(e).split(": ", 1)[1]) from None
        return text

    check.__name__ = name
    return check


def parser() -> argparse.ArgumentParser:
    doc = __doc__ or ""
    p = _Parser(
        prog="formation sweep",
        description=doc.split("\n\n", 1)[1].split("\nexample")[0],
        epilog=doc.rsplit("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help="built-in name or TOML file (default %(default)s)",
    )
    g = p.add_argument_group(
        "axes (no axis at all: latency 0 0.25 0.5 1 x loss 0 0.1 0.3 0.5 x compensation both)"
    )
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=V1,V2,...",
        help="sweep a scenario field (repeatable), e.g. control.k_l=1,2,3, "
        "formation.followers.f1.d_q=1.5,2, robots.f1.mass=5,10; values are TOML "
        "literals; faults.latency etc. are the shorthands below",
    )
    g.add_argument(
        "--latency",
        type=_shorthand("latency"),
        nargs="+",
        metavar="S",
        help="fixed latency on every agent link [s] (default: none swept)",
    )
    g.add_argument(
        "--jitter",
        type=_shorthand("jitter"),
        nargs="+",
        metavar="S",
        help="uniform jitter on every agent link [s] (default: none swept)",
    )
    g.add_argument(
        "--loss",
        type=_shorthand("loss"),
        nargs="+",
        metavar="P",
        help="Bernoulli loss probability on every agent link (default: none swept)",
    )
    g.add_argument(
        "--burst",
        nargs="+",
        metavar="P_GB,P_BG",
        help="Gilbert-Elliott burst loss; '' for none (default: none swept)",
    )
    g.add_argument(
        "--compensation",
        choices=("both", "on", "off"),
        help="delay compensation of the followers (default: both when only fault shorthands "
        "or no axes are swept, else the scenario's)",
    )
    g.add_argument(
        "--zip",
        action="store_true",
        help="pair the field and fault axes value by value (equal lengths) instead "
        "of their cartesian product; compensation and seeds are always crossed",
    )
    p.add_argument(
        "--seeds", type=_positive_int, default=2, help="seeds per point: 1..N (default %(default)s)"
    )
    p.add_argument(
        "--duration", type=_seconds, help="simulated duration per run [s] (default: the scenario's)"
    )
    e = p.add_argument_group("where the cells run")
    e.add_argument(
        "--executor",
        choices=("local", "dask", "ray"),
        default="local",
        help="local: threads of this process; dask or ray: a cluster, embedded "
        "here without --address (default %(default)s)",
    )
    e.add_argument(
        "--address",
        help="a Dask scheduler (tcp://host:8786) or a Ray head "
        "(host:6379) to run on (default: embedded)",
    )
    e.add_argument(
        "--jobs",
        type=_positive_int,
        default=DEFAULT_JOBS,
        help="runs at a time on this machine (local and embedded; default "
        "%(default)s: half the cores, a run takes about two)",
    )
    e.add_argument(
        "--shared-out",
        action="store_true",
        help="the cluster's workers see --out at the same path: runs write there "
        "(default: with --address, each run's files come back to --out)",
    )
    p.add_argument("--out", default="runs/sweep", help="output directory (default %(default)s)")
    p.add_argument(
        "--resume",
        metavar="DIR",
        help="go on with the sweep in DIR: run only the cells not done (only "
        "--executor, --address, --jobs, --shared-out may be given with it)",
    )
    return p


def _axes(ns: argparse.Namespace) -> list[Axis]:
    axes = [plan.parse_set(s) for s in ns.set]
    for name in plan.SHORTHANDS:
        texts = getattr(ns, name)
        if texts is not None:
            axes.append(plan.shorthand_axis(name, texts))
    default = not axes
    if default:
        axes = [plan.shorthand_axis(k, v) for k, v in DEFAULT_GRID.items()]
    seen: set[str] = set()
    for a in axes:
        if a.name in seen:
            raise CliError(f"--set {a.name}: the field is swept twice")
        seen.add(a.name)
    # a robustness study (no axis, or only fault shorthands) compares with and without
    faults_only = all(a.name in plan.SHORTHANDS for a in axes)
    comp = ns.compensation or ("both" if faults_only else None)
    if comp is not None:
        if "faults.compensation" in seen:
            raise CliError("--compensation: faults.compensation is swept by --set already")
        texts = {"both": ("on", "off"), "on": ("on",), "off": ("off",)}[comp]
        axes.append(Axis("compensation", texts, tuple(t == "on" for t in texts)))
    return axes


def _resume_ns(p: argparse.ArgumentParser, ns: argparse.Namespace) -> argparse.Namespace:
    d = Path(ns.resume)
    try:
        saved = json.loads((d / PLAN_FILE).read_text())["argv"]
    except (OSError, ValueError, KeyError, TypeError):
        raise CliError(
            f"--resume {d}: no sweep there ({d / PLAN_FILE} is missing or unreadable)"
        ) from None
    defaults = vars(p.parse_args([]))
    extra = [k for k, v in vars(ns).items() if k not in (*RESUMABLE, "resume") and v != defaults[k]]
    if extra:
        raise CliError(
            f"--resume: the sweep is the one in {d}; only --executor, --address, "
            f"--jobs, --shared-out may change (got --{extra[0].replace('_', '-')})"
        )
    old = p.parse_args(saved)
    for k in RESUMABLE:
        if getattr(ns, k) != defaults[k]:
            setattr(old, k, getattr(ns, k))
    old.out = str(d)
    old.resume = str(d)
    old.argv = saved
    return old


def _read_rows(path: Path) -> dict[str, dict]:
    rows: dict[str, dict] = {}
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return rows
    for line in lines:
        try:
            r = json.loads(line)
        except ValueError:  # a line cut short by a killed sweep
            continue
        if isinstance(r, dict) and "name" in r:
            rows[r["name"]] = r
    return rows


def _unpack(blob: bytes, d: Path) -> None:
    d.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
        tar.extractall(d, filter="data")


def _eta(done: int, total: int, started: int, elapsed: float) -> str:
    if done <= started or done >= total:
        return ""
    left = elapsed / (done - started) * (total - done)
    return f", ETA {_duration(left)}"


def _duration(s: float) -> str:
    s = int(round(s))
    return (
        f"{s // 3600}h{s % 3600 // 60:02d}m"
        if s >= 3600
        else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")
    )


def main(argv: list[str]) -> int:
    p = parser()
    ns = p.parse_args(argv)
    try:
        return _main(p, ns, list(argv))
    except CliError as e:
        print(f"formation sweep: error: {e}", file=sys.stderr)
        return 2


def _main(p: argparse.ArgumentParser, ns: argparse.Namespace, argv: list[str]) -> int:
    if ns.resume:
        ns = _resume_ns(p, ns)
        argv = ns.argv
    if ns.address is not None and ns.executor == "local":
        raise CliError("--address: only with --executor dask or ray")
    axes = _axes(ns)
    points = plan.points(ns.scenario, axes, ns.zip, ns.duration)  # validates every point
    seeds = list(range(1, ns.seeds + 1))
    cells = plan.cells(points, seeds)
    by_point = {pt.index: pt for pt in points}
    sc0 = points[0].scenario
    names = [a.name for a in axes]

    out = Path(ns.out)
    rows_path = out / ROWS_FILE
    done: dict[str, dict] = {}
    if ns.resume:
        done = {k: r for k, r in _read_rows(rows_path).items() if r.get("exit") == 0}
    wanted = {c.name() for c in cells}
    done = {k: r for k, r in done.items() if k in wanted}
    shared = ns.shared_out or ns.address is None
    todo = [c for c in cells if c.name() not in done]
    specs = [
        RunSpec(
            name=c.name(),
            scenario_toml=by_point[c.point].scenario.text,
            seed=c.seed,
            out_dir=str((out / "runs" / c.name()).resolve()) if shared else None,
            procs=len(by_point[c.point].scenario.robots) + 3,
        )
        for c in todo
    ]
    total = len(cells)
    rows = dict(done)
    interrupted = False
    old_term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    t0 = time.monotonic()
    try:  # the cluster first: a wrong --address must leave DIR as it was
        ex = executors.make(
            ns.executor, ns.address, ns.jobs, max(s.procs for s in specs) if specs else 1
        )
    except KeyboardInterrupt:
        signal.signal(signal.SIGTERM, old_term)
        return INTERRUPTED
    except CliError:
        signal.signal(signal.SIGTERM, old_term)
        raise
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not ns.resume:
            rows_path.write_text("")
        plan_text = json.dumps({"argv": argv, "cells": len(cells)}, indent=2) + "\n"
        (out / PLAN_FILE).write_text(plan_text)
    except OSError as e:
        ex.close()
        signal.signal(signal.SIGTERM, old_term)
        raise CliError(f"--out {out}: {e}") from None
    failed = 0
    try:
        print(
            f"sweep: {total} runs of {sc0.name} ({plural(len(points), 'point')} x "
            f"{plural(len(seeds), 'seed')})"
            + (f", {len(done)} done before" if done else "")
            + f" on {ex.describe()} -> {out}",
            flush=True,
        )
        ex.submit(specs)

        def take(r: dict) -> None:
            nonlocal failed
            blob = r.pop("files", None)
            if r.get("exit") == INTERRUPTED:
                return  # stopped: not a result (resume runs it again)
            if blob is not None:
                _unpack(blob, out / "runs" / r["name"])
            rows[r["name"]] = r
            with open(rows_path, "a") as f:
                f.write(json.dumps(r) + "\n")
            if r.get("exit") != 0:
                failed += 1
                log.error(
                    "run %s failed (exit %s): %s; see %s",
                    r["name"],
                    r.get("exit"),
                    r.get("failure") or "no summary",
                    out / "runs" / r["name"] / "run.log",
                )
            n = len(rows)
            el = time.monotonic() - t0
            print(
                f"sweep: {n}/{total} runs done"
                + (f" ({failed} failed)" if failed else "")
                + f", {_duration(el)} elapsed"
                + ("" if interrupted else _eta(n, total, len(done), el)),
                flush=True,
            )

        try:
            for r in ex.results():
                take(r)
        except KeyboardInterrupt:
            interrupted = True
            print("sweep: interrupted: stopping the running cells", file=sys.stderr, flush=True)
            ex.stop()
            try:
                for r in ex.results(timeout=executors.DRAIN):
                    take(r)
            except KeyboardInterrupt:
                pass
    finally:
        try:
            ex.close()
        except KeyboardInterrupt:
            interrupted = True
        signal.signal(signal.SIGTERM, old_term)

    fields = [*names, "seed", *report.RUN_FIELDS]
    report.write_csv(out / "sweep.csv", fields, report.run_rows(cells, rows, names))
    stats = report.aggregate(cells, rows)
    report.write_csv(
        out / "cells.csv", [*names, *report.CELL_FIELDS], [s.row(names) for s in stats]
    )
    wrote = [out / "sweep.csv", out / "cells.csv"]
    if stats:
        report.figure(stats, axes, sc0.control.e_2, sc0.duration, out / "sweep.png", sc0.name)
        wrote.append(out / "sweep.png")
        print(report.format_table(stats, names))
    print(f"wrote {', '.join(str(w) for w in wrote)}", flush=True)
    missing = total - len(rows)
    if interrupted:
        print(
            f"formation sweep: interrupted: {len(rows)}/{total} runs done; "
            f"formation sweep --resume {out} runs the rest",
            file=sys.stderr,
        )
        return INTERRUPTED
    bad = [r for r in rows.values() if r.get("exit") != 0]
    if bad or missing:
        print(f"formation sweep: {len(bad) + missing} of {total} runs failed", file=sys.stderr)
        return 1
    return 0
