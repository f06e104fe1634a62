"""An animation of a recorded run: what MVSim, ARGoS or Gazebo users watch live.

Each frame shows the robots as oriented bodies (to scale, drawn no smaller than a visible
minimum) with their trails, the obstacles and arena walls, the formation links (leader to
each follower), the simulated time, e(F) (eq 3) and each follower's mode, a dead or frozen
process shown as such. The view follows the formation at one fixed scale. GIF always
(pillow, a dependency of matplotlib), MP4 as well where ffmpeg
is installed. Everything comes from the run's MCAP log (:func:`formation.review.load_run`).

``formation review RUN --animate [--speed X] [--fps N] [--still T]``.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import logging
import math
import os
import time
from collections.abc import Sequence
from typing import Any

from formation import metrics
from formation.review_data import RunData
from formation.review_paths import _draw_obstacles
from formation.review_plots import MODE_COLORS, _colors

log = logging.getLogger(__name__)

TRAIL = 20.0  # [s] simulated time of trail behind each robot
FPS = 10  # frames per second of video
MIN_BODY = 1 / 45  # a body is drawn at least this fraction of the view's width long
DEFAULT_RADIUS = 0.3  # [m] a robot's footprint radius when the recorded scenario has none


class _Track:
    """The recorded poses, indexed by time."""

    def __init__(self, r: RunData):
        self.times, self.msgs = r.log.series(metrics.POSES)
        ids = sorted({rid for m in self.msgs for rid in m["robots"]})
        leader = r.summary.leader
        if leader in ids:
            ids.remove(leader)
            ids.insert(0, leader)
        self.ids = ids
        self.leader = leader

    def index(self, t: float) -> int:
        """The last tick at or before ``t`` [s] (the first one before any)."""
        return max(0, bisect.bisect_right(self.times, t + 1e-9) - 1)

    def pose(self, k: int, rid: str) -> tuple[float, float, float] | None:
        r = self.msgs[k]["robots"].get(rid)
        return None if r is None else (float(r["x"]), float(r["y"]), float(r["yaw"]))


def _radii(r: RunData) -> dict[str, float]:
    out: dict[str, float] = {}
    for spec in r.scenario.get("robots") or ():
        lim = spec.get("limits") or {}
        out[str(spec.get("id"))] = float(lim.get("radius", DEFAULT_RADIUS))
    return out


def _view_size(track: _Track, margin: float = 6.0) -> tuple[float, float]:
    """Width and height [m] of a view that holds the whole formation at every tick."""
    w = h = 0.0
    for m in track.msgs:
        xs = [p["x"] for p in m["robots"].values()]
        ys = [p["y"] for p in m["robots"].values()]
        if xs:
            w, h = max(w, max(xs) - min(xs)), max(h, max(ys) - min(ys))
    w, h = w + 2 * margin, h + 2 * margin
    aspect = 16 / 10
    return (w, w / aspect) if w / h >= aspect else (h * aspect, h)


def _body(x: float, y: float, yaw: float, length: float) -> list[tuple[float, float]]:
    """An arrow-head polygon [m] of the given length pointing along ``yaw`` [rad]."""
    pts = [(0.6, 0.0), (-0.4, 0.45), (-0.2, 0.0), (-0.4, -0.45)]
    c, s = math.cos(yaw), math.sin(yaw)
    return [(x + length * (px * c - py * s), y + length * (px * s + py * c)) for px, py in pts]


def _mode_at(r: RunData, fid: str, t: float) -> str:
    mode = "-"
    for t0, t1, m in r.summary.modes.get(fid, ()):
        if t0 <= t + 1e-9:
            mode = m
            if t < t1:
                break
    return mode


def _error_at(r: RunData, t: float) -> float | None:
    k = bisect.bisect_right(r.t_err, t + 1e-9) - 1
    return r.e_F[k] if k >= 0 else None


class _Scene:
    """A figure whose artists :meth:`draw` moves to a time."""

    def __init__(self, r: RunData, dpi: int = 90):
        from matplotlib.figure import Figure
        from matplotlib.patches import Polygon

        self.r = r
        self.track = _Track(r)
        self.view = _view_size(self.track)
        self.radii = _radii(r)
        self.fig = Figure(figsize=(8.0, 5.6), dpi=dpi, layout="constrained")
        ax = self.ax = self.fig.subplots()
        _draw_obstacles(ax, r.obstacles, r.arena)
        colors = dict(zip(self.track.ids, _colors(len(self.track.ids)), strict=True))
        self.colors = colors
        for rid in self.track.ids:  # the whole path, faint, for orientation
            xs = [m["robots"][rid]["x"] for m in self.track.msgs if rid in m["robots"]]
            ys = [m["robots"][rid]["y"] for m in self.track.msgs if rid in m["robots"]]
            ax.plot(xs, ys, color=colors[rid], lw=0.6, alpha=0.25)
        self.trails = {rid: ax.plot([], [], color=colors[rid], lw=1.8)[0] for rid in self.track.ids}
        self.links = {
            rid: ax.plot([], [], color="#444444", lw=0.9, ls="--")[0]
            for rid in self.track.ids
            if rid != self.track.leader
        }
        self.bodies = {
            rid: ax.add_patch(
                Polygon([(0, 0)] * 4, closed=True, fc=colors[rid], ec="black", lw=0.8)
            )
            for rid in self.track.ids
        }
        self.names = {
            rid: ax.text(
                0,
                0,
                rid,
                fontsize=8,
                ha="left",
                va="bottom",
                color="black",
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7},
            )
            for rid in self.track.ids
        }
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.3)
        box = {"boxstyle": "round,pad=0.3", "fc": "white", "ec": "#999999", "alpha": 0.9}
        self.clock = ax.text(
            0.01,
            0.99,
            "",
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=10,
            family="monospace",
            bbox=box,
        )
        self.mode_rows = {  # every follower's mode, one line each, in its mode's colour
            fid: ax.text(
                0.99,
                0.985 - 0.05 * i,
                "",
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=8,
                family="monospace",
                color="white",
                bbox={"boxstyle": "round,pad=0.2", "fc": "#999999", "ec": "none"},
            )
            for i, fid in enumerate(r.summary.followers)
        }
        ax.set_title(r.label, fontsize=10)

    def draw(self, t: float) -> None:
        tr, ax = self.track, self.ax
        k = tr.index(t)
        k0 = tr.index(t - TRAIL)
        w, h = self.view
        here = {rid: tr.pose(k, rid) for rid in tr.ids}
        xs = [p[0] for p in here.values() if p]
        ys = [p[1] for p in here.values() if p]
        cx = 0.5 * (min(xs) + max(xs)) if xs else 0.0
        cy = 0.5 * (min(ys) + max(ys)) if ys else 0.0
        ax.set_xlim(cx - w / 2, cx + w / 2)
        ax.set_ylim(cy - h / 2, cy + h / 2)
        lead = here.get(tr.leader) if tr.leader else None
        dead = {rid: m for rid, a, b, m in self.r.summary.outages if a <= tr.times[k] < b}
        for rid in tr.ids:
            p = here[rid]
            trail = [tr.pose(i, rid) for i in range(k0, k + 1)]
            trail = [q for q in trail if q]
            self.trails[rid].set_data([q[0] for q in trail], [q[1] for q in trail])
            body, name = self.bodies[rid], self.names[rid]
            if p is None:
                body.set_visible(False)
                name.set_visible(False)
                continue
            length = max(2.0 * self.radii.get(rid, DEFAULT_RADIUS), MIN_BODY * w)
            body.set_xy(_body(p[0], p[1], p[2], length))
            body.set_visible(True)
            body.set_facecolor("#bbbbbb" if rid in dead else self.colors[rid])
            body.set_hatch("xx" if rid in dead else None)
            name.set_position((p[0] + 0.5 * length, p[1] + 0.5 * length))
            name.set_text(f"{rid} ({dead[rid].lower()})" if rid in dead else rid)
            name.set_visible(True)
            if rid in self.links:
                if lead is not None:
                    self.links[rid].set_data([lead[0], p[0]], [lead[1], p[1]])
                    self.links[rid].set_alpha(0.25 if rid in dead else 1.0)  # link broken
                else:
                    self.links[rid].set_data([], [])
        e = _error_at(self.r, t)
        self.clock.set_text(
            f"t    = {tr.times[k]:6.1f} s\ne(F) = {'-' if e is None else f'{e:6.2f}'} m"
        )
        for fid, row in self.mode_rows.items():
            mode = _mode_at(self.r, fid, tr.times[k])
            row.set_text(f"{fid}: {mode:<6s}")
            row.get_bbox_patch().set_facecolor(MODE_COLORS.get(mode, "#999999"))
            row.set_color("black" if mode in ("WAIT", "FROZEN") else "white")

    @property
    def modes_text(self) -> str:
        """The mode box's lines, joined (what a viewer reads)."""
        return "\n".join(t.get_text() for t in self.mode_rows.values())


def frame_times(r: RunData, speed: float, fps: int = FPS) -> list[float]:
    """The simulated times [s] of the frames: every ``speed / fps`` seconds of the run."""
    s = r.summary
    if s.t_start is None or s.t_end is None:
        return []
    step = speed / fps
    n = int(math.floor((s.t_end - s.t_start) / step + 1e-9)) + 1
    return [s.t_start + i * step for i in range(n)]


def still(r: RunData, t: float, path: str, dpi: int = 110) -> str:
    """One frame of the animation at simulated time ``t`` [s], as a PNG at ``path``."""
    scene = _Scene(r, dpi=dpi)
    scene.draw(t)
    scene.fig.savefig(path, dpi=dpi)
    return path


class _Progress:
    """Frames n of N on a stream: a counter rewritten in place on a terminal, else a line every
    ``every`` seconds of wall time (and the last frame always)."""

    def __init__(self, stream, total: int, what: str, every: float = 5.0):
        self.stream, self.total, self.what, self.every = stream, total, what, every
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.t0 = self.shown = time.monotonic()

    def __call__(self, n: int) -> None:
        if self.stream is None:
            return
        now = time.monotonic()
        last = n == self.total
        if not last and now - self.shown < (0.2 if self.tty else self.every):
            return
        self.shown = now
        text = f"{self.what}: frame {n} of {self.total} ({now - self.t0:.0f} s)"
        if self.tty:
            self.stream.write("\r" + text + ("\n" if last else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _gif_writer(fps: int):
    """A GIF writer (matplotlib's writer protocol) that quantizes each frame as it comes, with
    pillow's fast octree to 256 colours: matplotlib's PillowWriter leaves it to pillow's GIF
    save, which quantizes every RGBA frame at the end (~0.09 s a frame here, 2.5 ms this way)."""
    from matplotlib.animation import AbstractMovieWriter
    from PIL import Image

    class GifWriter(AbstractMovieWriter):
        def setup(self, fig, outfile, dpi=None):
            super().setup(fig, outfile, dpi=dpi)
            self.frames: list[Any] = []

        def grab_frame(self, **savefig_kwargs):
            buf = io.BytesIO()
            self.fig.savefig(buf, **{**savefig_kwargs, "format": "rgba", "dpi": self.dpi})
            rgba = Image.frombuffer("RGBA", self.frame_size, buf.getbuffer(), "raw", "RGBA", 0, 1)
            self.frames.append(rgba.convert("RGB").quantize(256, Image.Quantize.FASTOCTREE))

        def finish(self):
            first, *rest = self.frames
            ms = int(1000 / self.fps)
            first.save(self.outfile, save_all=True, append_images=rest, duration=ms, loop=0)

    return GifWriter(fps=fps)


def _freeze_layout(scene: _Scene, times: Sequence[float], samples: int = 9) -> None:
    """Lay the figure out once and keep that layout: the constrained layout would otherwise be
    solved again (and the figure drawn twice) on every frame, and the axes would shift with
    the width of their tick labels. The axes get the box that fits the layouts of ``samples``
    frames spread over ``times`` [s] (tick labels of every width seen), not only the first."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.transforms import Bbox

    FigureCanvasAgg(scene.fig)
    picks = sorted({round(i * (len(times) - 1) / max(1, samples - 1)) for i in range(samples)})
    x0 = y0 = 0.0
    x1 = y1 = 1.0
    for i in picks:
        scene.draw(times[i])
        scene.fig.draw_without_rendering()
        box = scene.ax.get_position(original=True)
        x0, y0, x1, y1 = max(x0, box.x0), max(y0, box.y0), min(x1, box.x1), min(y1, box.y1)
    scene.fig.set_layout_engine(None)  # not "none": a placeholder that savefig lays out again
    scene.ax.set_position(Bbox([[x0, y0], [x1, y1]]))


def animate(
    r: RunData,
    out_dir: str,
    speed: float = 10.0,
    fps: int = FPS,
    dpi: int = 80,
    progress=None,
) -> list[str]:
    """The run's animation in ``out_dir``: ``animation.gif`` (always) and ``animation.mp4``
    where ffmpeg is available; ``speed`` simulated seconds per second of video, ``fps`` frames
    per second of video. Each frame moves the artists of one figure (drawn once per frame, for
    every file); ``progress``, a text stream (stderr), is told frames n of N."""
    from matplotlib.animation import FFMpegWriter, writers

    times = frame_times(r, speed, fps)
    if not times:
        return []
    makers: list[tuple[str, Any]] = [("gif", _gif_writer(fps))]
    if writers.is_available("ffmpeg"):
        makers.append(("mp4", FFMpegWriter(fps=fps, codec="h264")))
    else:
        log.info("animation: no ffmpeg here, GIF only")
    scene = _Scene(r, dpi=dpi)
    _freeze_layout(scene, times)
    paths = [os.path.join(out_dir, f"animation.{ext}") for ext, _ in makers]
    names = " and ".join(os.path.basename(p) for p in paths)
    tell = _Progress(progress, len(times), f"animation {names}")
    with contextlib.ExitStack() as stack:
        for (_, writer), path in zip(makers, paths, strict=True):
            stack.enter_context(writer.saving(scene.fig, path, dpi))
        for n, t in enumerate(times, 1):
            scene.draw(t)
            for _, writer in makers:
                writer.grab_frame()
            tell(n)
    return paths


def frames_of(path: str) -> int:
    """How many frames a GIF holds (pillow)."""
    from PIL import Image

    with Image.open(path) as im:
        return int(getattr(im, "n_frames", 1))


__all__: Sequence[str] = ("animate", "still", "frame_times", "frames_of")
