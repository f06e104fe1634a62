"""Review of recorded runs: a summary table and the figures a paper would print.

``formation review RUN [RUN2 ...] [--out DIR] [--label ...] [--format png|pdf|svg]
[--animate]`` takes each run's folder (holding ``run.mcap``) or its MCAP file (also a
truncated one: what is complete is used, and the loss is reported), prints a summary per run
and writes the figures with every run overlaid, by default into ``RUN/figures`` next to the
first run's log:

- ``offsets``: offsets d_i vs time with their desired values d_q (paper Figs 4-5);
- ``spacings``: spacings l_i vs time with their desired values l_q (Figs 6-7);
- ``error``: e(F) (eq 3) vs time with its permitted band e_2, and the messages the network
  faults dropped per second;
- ``modes``: each follower's OTR/SDR mode timeline, a dead or frozen process as an outage
  (Fig. 10);
- ``paths``: paths with synchronized formation snapshots joined, obstacles, and a zoomed
  panel on the narrowest passage (Fig. 8; Fig. 9 for the passages).

Fault windows (process outages, partitions, burst-loss states) are shaded on the time axes,
one colour per kind, and each dropped message is a tick of a rug at the bottom; collisions
(``/world/contacts``) are marked. Overlaid runs of one scenario are labelled by what differs
between them (``loss 0.2``, ``kill f1@60-70``), read from each run's recorded scenario.
``--animate`` adds the run's animation (:mod:`formation.animate`). matplotlib (Agg, no pyplot
state) is imported only here and there.

Where things are: the run read for review (its series, fault windows, labels) in
:mod:`formation.review_data`, the time-axis figures and their colours in
:mod:`formation.review_plots`, the paths figure in :mod:`formation.review_paths`; here
:func:`review` and the command.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field

from formation import metrics
from formation.agents.core import plural
from formation.animate import FPS

# The parts, re-exported: `from formation.review import load_run, plot_paths, ...` keeps working.
from formation.review_data import (  # noqa: F401
    RUN_FILE,
    FollowerSeries,
    ReviewError,
    RunData,
    _unique_labels,
    describe_faults,
    difference_labels,
    fault_spans,
    load_run,
    message_drops,
    resolve_run,
)
from formation.review_paths import (  # noqa: F401
    obstacle_boxes,
    passage_window,
    plot_paths,
    waypoint_path,
)
from formation.review_plots import (  # noqa: F401
    COLLISION_COLOR,
    DROP_COLORS,
    FAULT_COLORS,
    FAULT_NAMES,
    FIGURES,
    GAP_COLOR,
    MODE_COLORS,
    MODE_HATCH,
    OTHER_FAULT_COLOR,
    paper_figure,
    plot_error,
    plot_modes,
    plot_offsets,
    plot_spacings,
    sensed_width,
)

log = logging.getLogger(__name__)

FORMATS = ("png", "pdf", "svg")


@dataclass(slots=True)
class ReviewResult:
    """What :func:`review` produced: one summary per run and the figure files."""

    summaries: list[metrics.RunSummary]
    figures: dict[str, str]  # name -> file path
    runs: list[RunData] = field(default_factory=list, repr=False)

    def format_table(self) -> str:
        return metrics.format_tables(self.summaries)


PLOTTERS = {
    "offsets": plot_offsets,
    "spacings": plot_spacings,
    "error": plot_error,
    "modes": plot_modes,
    "paths": plot_paths,
}


def read_runs(
    paths: Sequence[str], labels: Sequence[str] | None = None, band: float | None = None
) -> list[RunData]:
    """The runs in ``paths`` (folders or MCAP files) read for review, labelled (from
    ``labels``, else the runs' metadata and what differs between them)."""
    if labels is not None and len(labels) != len(paths):
        raise ReviewError(
            f"--label: {plural(len(labels), 'label')} for {plural(len(paths), 'run')}"
        )
    mcaps = [resolve_run(p) for p in paths]
    runs = [
        load_run(p, labels[i] if labels is not None else None, band) for i, p in enumerate(mcaps)
    ]
    for p, r in zip(mcaps, runs, strict=True):
        if not r.log.messages_read:
            raise ReviewError(f"{p}: no messages in this MCAP file (not a run's log)")
    if labels is None:
        _unique_labels(runs)
    return runs


def write_figures(
    runs: Sequence[RunData], out_dir: str, dpi: int = 130, fmt: str = "png", info: bool = False
) -> dict[str, str]:
    """Every figure of ``runs`` (overlaid) in ``out_dir`` (made if need be), in ``fmt``; the
    laws' own numbers (``info``) with ``info``, or when a law logged numbers of its own."""
    if fmt not in FORMATS:
        raise ReviewError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    check_out_dir(out_dir)  # the inputs are good: now the folder may be made
    written: dict[str, str] = {}
    for name, plot in PLOTTERS.items():
        fig = plot(runs)
        out = os.path.join(out_dir, f"{name}.{fmt}")
        fig.savefig(out, dpi=dpi)
        written[name] = out
    from formation import lawinfo  # the laws' own numbers: with --info, or when present

    if info or lawinfo.has_own_info(runs):
        out = os.path.join(out_dir, f"info.{fmt}")
        lawinfo.plot_info(runs, built_in=info).savefig(out, dpi=dpi)
        written["info"] = out
    return written


def review(
    paths: Sequence[str],
    out_dir: str,
    labels: Sequence[str] | None = None,
    band: float | None = None,
    dpi: int = 130,
    fmt: str = "png",
    figures: bool = True,
    info: bool = False,
) -> ReviewResult:
    """Summaries of the runs in ``paths`` (folders or MCAP files) and every figure (in
    ``fmt``: png, pdf or svg) in ``out_dir``, runs overlaid and labelled (from ``labels``,
    else the runs' metadata and what differs between them)."""
    if fmt not in FORMATS:
        raise ReviewError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    runs = read_runs(paths, labels, band)
    written = write_figures(runs, out_dir, dpi, fmt, info) if figures else {}
    return ReviewResult([r.summary for r in runs], written, runs)


def stills_of(runs: Sequence[RunData], times: Sequence[float], out_dir: str) -> list:
    """``(run, t, path)`` of each ``--still T``: every run's frame at each T, in
    ``animation-tT.png`` (``animation-tT-runN.png``, N = 1, 2, ... in order, for several runs).
    A T outside a run's span [s] is refused with one line naming ``--still`` and the span."""
    out = []
    for t in times:
        for i, r in enumerate(runs, 1):
            t0, t1 = r.summary.t_start, r.summary.t_end
            if t0 is None or t1 is None:
                raise ReviewError(f"--still {t:g}: run {r.label} has no poses to draw")
            if not t0 - 1e-9 <= t <= t1 + 1e-9:
                which = f" of {r.label}" if len(runs) > 1 else ""
                raise ReviewError(
                    f"--still {t:g}: outside the run's span{which}, {t0:g} to {t1:g} s"
                )
            name = f"animation-t{t:g}.png" if len(runs) == 1 else f"animation-t{t:g}-run{i}.png"
            out.append((r, t, os.path.join(out_dir, name)))
    return out


# ---------------------------------------------------------------------------------------------
# The command


def default_out(paths: Sequence[str]) -> str:
    """``RUN/figures`` next to the first run's log (``RUN/figures-overlay`` for several)."""
    first = paths[0]
    folder = first if os.path.isdir(first) else os.path.dirname(os.path.abspath(first))
    return os.path.join(folder, "figures" if len(paths) == 1 else "figures-overlay")


def check_out_dir(out: str, create: bool = True) -> None:
    """Refuse an output that is a file, or a folder that cannot be made or written; make it
    when ``create`` (else only check what can be checked without touching the disk)."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ReviewError(f"--out: {out} is a file, not a folder")
    if not create:
        up = os.path.abspath(out)
        while not os.path.exists(up):
            up = os.path.dirname(up)
        if not os.path.isdir(up):
            raise ReviewError(f"--out: cannot make folder {out}: {up} is a file")
        return
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise ReviewError(f"--out: cannot make folder {out}: {e.strerror or e}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ReviewError(f"--out: folder {out} is not writable")


def _float_arg(what: str, ok):
    """An argparse type: a finite float for which ``ok(v)`` holds; ``what`` names it."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not (math.isfinite(v) and ok(v)):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
        return v

    return parse


_positive = _float_arg("a number [m] > 0", lambda v: v > 0.0)
_speed = _float_arg("a factor > 0", lambda v: v > 0.0)
_time = _float_arg("a time [s] >= 0", lambda v: v >= 0.0)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number > 0, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a whole number > 0, got {text}")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints the usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="formation review",
        description="Summaries and figures of recorded runs (runs overlaid), and an animation.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
        "  formation review runs/paper-triangle-1\n"
        "  formation review runs/a runs/b --format pdf --out figs\n"
        "  formation review runs/narrow-passage-1 --animate --still 120",
    )
    ap.add_argument(
        "runs", nargs="+", metavar="RUN", help="a run's folder (with run.mcap) or its MCAP file"
    )
    ap.add_argument(
        "--out",
        metavar="DIR",
        help="folder for the figures (default: RUN/figures next to the first run's log; "
        "RUN/figures-overlay for several runs)",
    )
    ap.add_argument(
        "--label", action="append", help="a label per run, in order (default: from metadata)"
    )
    ap.add_argument(
        "--band", type=_positive, help="permitted band e_2 of e(F) [m] > 0 (default: the run's)"
    )
    ap.add_argument("--format", choices=FORMATS, default="png", help="figure format (default png)")
    ap.add_argument(
        "--dpi", type=_positive_int, default=130, help="raster resolution (default 130)"
    )
    ap.add_argument("--json", action="store_true", help="print the summaries as JSON")
    ap.add_argument(
        "--animate",
        action="store_true",
        help="also write the first run's animation: animation.gif (and .mp4 where ffmpeg exists)",
    )
    ap.add_argument(
        "--speed",
        type=_speed,
        default=10.0,
        help="animation: simulated seconds per second of video (default 10)",
    )
    ap.add_argument(
        "--fps",
        type=_positive_int,
        default=FPS,
        help="animation: frames per second of video, a frame every SPEED/FPS simulated seconds "
        "(default 10: one a second at --speed 10; fewer frames draw faster)",
    )
    ap.add_argument(
        "--still",
        type=_time,
        action="append",
        metavar="T",
        help="also write the animation's frame at simulated time T [s] (within the run) as "
        "animation-tT.png, each run's for several runs (repeatable)",
    )
    ap.add_argument("--no-figures", action="store_true", help="no static figures")
    ap.add_argument(
        "--info",
        action="store_true",
        help="also draw info (the laws' own numbers, Command.info) when only the built-ins' "
        "are logged (default: drawn when a law logged numbers of its own)",
    )
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """``formation review RUN [RUN2 ...] [--out DIR] [--label L ...] [--format F] [--animate]``."""
    args = build_parser().parse_args(argv)
    try:
        for p in args.runs:
            resolve_run(p)
        if args.label is not None and len(args.label) != len(args.runs):
            raise ReviewError(
                f"--label: {plural(len(args.label), 'label')} for {plural(len(args.runs), 'run')}"
            )
        out = args.out if args.out is not None else default_out(args.runs)
        check_out_dir(out, create=False)  # made once the runs are read
        runs = read_runs(args.runs, args.label, args.band)
        stills = stills_of(runs, args.still or (), out)  # refused before anything is written
        figures = (
            {} if args.no_figures else write_figures(runs, out, args.dpi, args.format, args.info)
        )
        result = ReviewResult([r.summary for r in runs], figures, runs)
        movies: list[str] = []
        if args.animate or stills:
            from formation import animate

            check_out_dir(out)
            for run, t, path in stills:
                movies.append(animate.still(run, t, path))
            if args.animate:
                movies.extend(
                    animate.animate(
                        runs[0], out, speed=args.speed, fps=args.fps, progress=sys.stderr
                    )
                )
    except ReviewError as e:
        print(f"formation review: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        name = e.filename or ""
        print(f"formation review: error: {name}: {e.strerror or e}", file=sys.stderr)
        return 2
    if args.json:
        print("[" + ",\n".join(s.to_json() for s in result.summaries) + "]")
    else:
        print(result.format_table())
    for s in result.summaries:
        if s.truncated or s.seconds_lost:  # measured: the world's last tick, the planned end
            loss = metrics.loss_text(
                s.t_end,
                s.planned,
                s.seconds_lost,
                s.world_end,
                s.world_end_source,
                s.seconds_unlogged,
            )
            if not s.truncated:
                cut = "short of the world's run"
            elif s.bytes_lost:
                cut = f"cut, {s.bytes_lost} of {s.bytes_total} bytes of a cut record lost"
            else:
                cut = "cut at a record's end, without its summary section"
            hint = " (`formation repair` rewrites it whole)" if s.truncated else ""
            print(f"{s.path}: {cut}; {loss}{hint}")
    for name, path in result.figures.items():
        print(f"{name:9s} {path}")
    for path in movies:
        print(f"{'animation':9s} {path}")
    where = out if result.figures or movies else "(nothing written)"
    print(f"review: figures in {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
