"""``formation sweep``: a robustness grid over latency x loss, several seeds per cell.

Every cell and seed is a real ``formation run`` (world, recorder and robot processes over
zenoh), with and without delay compensation; runs go in parallel on the available cores.
Writes ``DIR/sweep.csv`` (one row per run), ``DIR/cells.csv`` (means per cell) and
``DIR/sweep.png`` (heat maps of final e(F), time to converge and collisions).

    formation sweep [SCENARIO] --latency 0 0.25 0.5 1 --loss 0 0.1 0.3 0.5 --seeds 2 --out DIR
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import logging
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("formation.sweep")

FIELDS = (
    "latency",
    "loss",
    "jitter",
    "burst",
    "compensation",
    "seed",
    "final_error",
    "time_to_converge",
    "collisions",
    "min_distance",
    "dropped",
    "invalid",
    "exit",
)


@dataclass(frozen=True, slots=True)
class Cell:
    latency: float
    loss: float
    jitter: float
    burst: str
    compensation: bool
    seed: int

    def name(self) -> str:
        c = "comp" if self.compensation else "nocomp"
        b = f"_b{self.burst.replace(',', '-')}" if self.burst else ""
        return f"lat{self.latency:g}_loss{self.loss:g}_jit{self.jitter:g}{b}_{c}_s{self.seed}"


def _probability(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text}")
    return v


def _seconds(text: str) -> float:
    v = float(text)
    if not (v >= 0.0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a non-negative time in seconds, got {text}")
    return v


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="formation sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", default="paper-triangle")
    p.add_argument("--latency", type=_seconds, nargs="+", default=[0.0, 0.25, 0.5, 1.0])
    p.add_argument("--loss", type=_probability, nargs="+", default=[0.0, 0.1, 0.3, 0.5])
    p.add_argument("--jitter", type=_seconds, nargs="+", default=[0.0])
    p.add_argument(
        "--burst", nargs="+", default=[""], metavar="P_GB,P_BG", help="burst settings ('' none)"
    )
    p.add_argument("--seeds", type=int, default=2, help="seeds per cell (1..)")
    p.add_argument("--compensation", choices=("both", "on", "off"), default="both")
    p.add_argument("--duration", type=float, help="simulated duration per run [s]")
    p.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) // 2))
    p.add_argument("--out", default="runs/sweep")
    p.add_argument("--reuse", action="store_true", help="keep runs whose summary.json exists")
    return p


def run_cell(
    scenario: str, cell: Cell, out: Path, duration: float | None, reuse: bool = False
) -> dict:
    d = out / "runs" / cell.name()
    args = [sys.executable, "-m", "formation.cli", "run", scenario, "--out", str(d), "--quiet"]
    args += ["--seed", str(cell.seed), "--latency", str(cell.latency), "--loss", str(cell.loss)]
    args += ["--jitter", str(cell.jitter)]
    if cell.burst:
        args += ["--burst", cell.burst]
    if not cell.compensation:
        args.append("--no-compensation")
    if duration is not None:
        args += ["--duration", str(duration)]
    summary = d / "summary.json"
    if reuse and summary.exists():
        rc = 0
    else:
        rc = subprocess.run(
            args, capture_output=True, text=True, stdin=subprocess.DEVNULL
        ).returncode
    row = {
        "latency": cell.latency,
        "loss": cell.loss,
        "jitter": cell.jitter,
        "burst": cell.burst,
        "compensation": cell.compensation,
        "seed": cell.seed,
        "exit": rc,
    }
    try:
        s = json.loads(summary.read_text())
    except (OSError, ValueError):
        log.error("run %s left no summary (see %s)", cell.name(), d / "logs")
        return row
    msgs = s.get("messages") or {}
    row["final_error"] = s.get("final_e_F")
    row["time_to_converge"] = s.get("time_to_converge")
    row["collisions"] = s.get("collisions")
    row["min_distance"] = s.get("min_spacing")
    row["dropped"] = msgs.get("dropped")
    row["invalid"] = msgs.get("invalid")
    return row


def aggregate(rows: list[dict]) -> list[dict]:
    """Means over seeds per (latency, loss, jitter, burst, compensation)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (r["latency"], r["loss"], r["jitter"], r["burst"], r["compensation"])
        groups.setdefault(key, []).append(r)
    cells = []
    for key, rs in sorted(groups.items()):
        fe = [r["final_error"] for r in rs if r.get("final_error") is not None]
        tc = [r["time_to_converge"] for r in rs if r.get("time_to_converge") is not None]
        co = [r["collisions"] for r in rs if r.get("collisions") is not None]
        cells.append(
            {
                "latency": key[0],
                "loss": key[1],
                "jitter": key[2],
                "burst": key[3],
                "compensation": key[4],
                "runs": len(rs),
                "converged": len(tc),
                "final_error": sum(fe) / len(fe) if fe else math.nan,
                "time_to_converge": sum(tc) / len(tc) if tc else math.nan,
                "collisions": sum(co) / len(co) if co else math.nan,
            }
        )
    return cells


def heatmaps(cells: list[dict], latencies, losses, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    comps = sorted({c["compensation"] for c in cells}, reverse=True)
    metrics = (
        ("final_error", "final e(F) [m]"),
        ("time_to_converge", "time to converge [s]"),
        ("collisions", "collisions per run"),
    )
    fig, axes = plt.subplots(len(comps), 3, figsize=(15, 4.2 * len(comps)), squeeze=False)
    for i, comp in enumerate(comps):
        for j, (key, label) in enumerate(metrics):
            grid = np.full((len(latencies), len(losses)), np.nan)
            for c in cells:
                if (
                    c["compensation"] != comp
                    or c["jitter"] != cells[0]["jitter"]
                    or c["burst"] != cells[0]["burst"]
                ):
                    continue
                grid[latencies.index(c["latency"]), losses.index(c["loss"])] = c[key]
            ax = axes[i][j]
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(losses)), [f"{x:g}" for x in losses])
            ax.set_yticks(range(len(latencies)), [f"{x:g}" for x in latencies])
            ax.set_xlabel("loss probability")
            ax.set_ylabel("latency [s]")
            ax.set_title(f"{label}, compensation {'on' if comp else 'off'}")
            for (a, b), v in np.ndenumerate(grid):
                ax.text(
                    b,
                    a,
                    "—" if np.isnan(v) else f"{v:.2f}" if key != "time_to_converge" else f"{v:.0f}",
                    ha="center",
                    va="center",
                    color="k" if np.isnan(v) else "w",
                    fontsize=8,
                )
            fig.colorbar(im, ax=ax)
    fig.suptitle("Robustness sweep (mean over seeds; '—': never converged)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_cells(cells: list[dict]) -> str:
    lines = [
        f"{'latency':>7} {'loss':>5} {'comp':>4} {'conv':>5} "
        f"{'final e(F)':>10} {'t_conv [s]':>10} {'coll':>5}"
    ]
    for c in cells:
        lines.append(
            f"{c['latency']:>7g} {c['loss']:>5g} {'on' if c['compensation'] else 'off':>4} "
            f"{c['converged']:>2}/{c['runs']:<2} {c['final_error']:>10.3f} "
            f"{c['time_to_converge']:>10.1f} "
            f"{c['collisions']:>5.1f}"
        )
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ns = parser().parse_args(argv)
    if ns.seeds < 1 or ns.jobs < 1:
        print("formation sweep: error: --seeds and --jobs must be at least 1", file=sys.stderr)
        return 2
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    comps = {"both": (True, False), "on": (True,), "off": (False,)}[ns.compensation]
    cells = [
        Cell(lat, loss, jit, burst, comp, seed)
        for lat, loss, jit, burst, comp, seed in itertools.product(
            ns.latency, ns.loss, ns.jitter, ns.burst, comps, range(1, ns.seeds + 1)
        )
    ]
    print(f"sweep: {len(cells)} runs of {ns.scenario}, {ns.jobs} at a time -> {out}", flush=True)
    with ThreadPoolExecutor(max_workers=ns.jobs) as pool:
        rows = list(pool.map(lambda c: run_cell(ns.scenario, c, out, ns.duration, ns.reuse), cells))
    with open(out / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in FIELDS})
    agg = aggregate(rows)
    with open(out / "cells.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(agg[0]))
        w.writeheader()
        w.writerows(agg)
    heatmaps(agg, list(ns.latency), list(ns.loss), out / "sweep.png")
    print(format_cells(agg))
    print(f"wrote {out / 'sweep.csv'}, {out / 'cells.csv'}, {out / 'sweep.png'}")
    failed = [r for r in rows if r.get("final_error") is None]
    return 1 if failed else 0
