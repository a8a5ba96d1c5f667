"""An animated lap: the car (and the other driver as a ghost) moving on the track map.

Frames are drawn with matplotlib (the static map once, then only the moving parts:
blitting) and encoded by ffmpeg through imageio / imageio-ffmpeg (whose wheel ships the
ffmpeg binary): H.264 for ``.mp4``, a palette-optimised GIF for ``.gif``. Time runs at
``speedup`` x the simulated time; each frame shows both cars where they were at the same
time on their lap clocks, with speed, lap clock and the gap between them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from torcs_lab.plots.lap import AGENT_COLOUR, OTHER_COLOUR, DriverLap, corners, time_at

FORMATS = (".mp4", ".gif")


@dataclass(frozen=True)
class AnimationInfo:
    path: Path
    frames: int
    fps: float
    speedup: float
    video_s: float  # length of the video
    lap_s: float  # simulated seconds shown
    wall_s: float  # time it took to render


def frame_count(agent: DriverLap, other: DriverLap | None, fps: float, speedup: float,
                hold_s: float = 1.0) -> int:
    """Frames of the animation: the longer lap at ``speedup``, plus ``hold_s`` of video at
    the end."""
    return len(_frame_times(agent, other, fps, speedup)) + int(round(hold_s * fps))


def _lap_span(lap: DriverLap) -> float:
    if lap.complete and lap.lap_time_s is not None:
        return float(lap.lap_time_s)
    return float(lap.samples["t"].iloc[-1])


def _frame_times(agent: DriverLap, other: DriverLap | None, fps: float,
                 speedup: float) -> np.ndarray:
    span = max(_lap_span(agent), _lap_span(other) if other is not None else 0.0)
    n = int(math.floor(span * fps / speedup)) + 1
    return np.arange(n) * (speedup / fps)


class _Track:
    """One driver's state interpolated on its lap clock."""

    def __init__(self, lap: DriverLap):
        s = lap.samples
        t = s["t"].to_numpy(np.float64)
        keep = np.concatenate([[True], np.diff(t) > 1e-9])
        self.t = t[keep]
        self.x = s["x"].to_numpy(np.float64)[keep]
        self.y = s["y"].to_numpy(np.float64)[keep]
        self.d = s["d"].to_numpy(np.float64)[keep]
        self.v = s["speed_kmh"].to_numpy(np.float64)[keep]
        yaw = np.unwrap(s["yaw"].to_numpy(np.float64)[keep])
        self.yaw = yaw
        self.off = (np.abs(s["track_pos"].to_numpy(np.float64)[keep]) > 1.0)
        self.lap = lap

    def at(self, t: float) -> tuple[float, float, float, float, float, bool]:
        """x, y, yaw, speed, distance, off-road at lap clock ``t`` (held at the end)."""
        t = min(max(t, self.t[0]), self.t[-1])
        i = int(np.clip(np.searchsorted(self.t, t), 0, len(self.t) - 1))
        return (float(np.interp(t, self.t, self.x)), float(np.interp(t, self.t, self.y)),
                float(np.interp(t, self.t, self.yaw)), float(np.interp(t, self.t, self.v)),
                float(np.interp(t, self.t, self.d)), bool(self.off[i]))

    def finished(self, t: float) -> bool:
        return t >= self.t[-1]


def _car_marker(yaw: float) -> Any:
    from matplotlib.markers import MarkerStyle
    from matplotlib.transforms import Affine2D

    # an arrow head pointing along the heading
    verts = [(1.0, 0.0), (-0.7, 0.55), (-0.35, 0.0), (-0.7, -0.55), (1.0, 0.0)]
    return MarkerStyle(verts, transform=Affine2D().rotate(yaw))


class _GifWriter:
    """GIF through imageio-ffmpeg's frame pipe (imageio's own FFMPEG writer refuses .gif):
    one palette for the whole animation (palettegen / paletteuse)."""

    def __init__(self, out: Path, fps: float, size: tuple[int, int]):
        import imageio_ffmpeg

        self._gen = imageio_ffmpeg.write_frames(
            str(out), size, fps=fps, codec="gif", pix_fmt_in="rgb24", pix_fmt_out=None,
            macro_block_size=1, ffmpeg_log_level="error",
            output_params=["-filter_complex",
                           "split[a][b];[a]palettegen=max_colors=128[p];[b][p]paletteuse"])
        self._gen.send(None)

    def append_data(self, frame: np.ndarray) -> None:
        self._gen.send(frame)

    def close(self) -> None:
        self._gen.close()


def _writer(out: Path, fps: float, size: tuple[int, int]) -> Any:
    if out.suffix.lower() == ".gif":
        return _GifWriter(out, fps, size)
    import imageio.v2 as imageio

    return imageio.get_writer(out, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                              quality=7, pixelformat="yuv420p", macro_block_size=16,
                              ffmpeg_log_level="error")


def animate_lap(outline: dict[str, Any], agent: DriverLap, other: DriverLap | None,
                out: Path, *, speedup: float = 4.0, fps: float | None = None,
                size: tuple[int, int] | None = None, trail_s: float = 3.0) -> AnimationInfo:
    """Write the animation of ``agent``'s lap (``other`` as a ghost) to ``out`` (.mp4/.gif).

    ``speedup``: simulated seconds per video second; ``fps``: 25 for MP4, 12 for GIF;
    ``size``: pixels (default 960x720 for MP4, 640x480 for GIF).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise ValueError(f"{out}: the animation is written as {' or '.join(FORMATS)}")
    if not speedup > 0:
        raise ValueError(f"speedup {speedup}: must be > 0")
    gif = out.suffix.lower() == ".gif"
    fps = float(fps or (12.0 if gif else 25.0))
    w, h = size or ((640, 480) if gif else (960, 720))
    t0 = time.perf_counter()

    fig = Figure(figsize=(w / 100, h / 100), dpi=100, facecolor="white")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.01, 0.01, 0.98, 0.86))
    ax.set_aspect("equal")
    ax.axis("off")

    e = outline["edges"]
    lx, ly = np.asarray(e["left_x"]), np.asarray(e["left_y"])
    rx, ry = np.asarray(e["right_x"]), np.asarray(e["right_y"])
    # the road: the left loop and the right loop backwards, so the infield is a hole
    verts = np.concatenate([np.column_stack([lx, ly]), np.column_stack([rx, ry])[::-1]])
    codes = np.full(len(verts), MplPath.LINETO)
    codes[0] = codes[len(lx)] = MplPath.MOVETO
    ax.add_patch(PathPatch(MplPath(verts, codes), facecolor="#d9d9d9", edgecolor="none"))
    ax.plot(lx, ly, color="#555555", lw=0.7)
    ax.plot(rx, ry, color="#555555", lw=0.7)
    sl = outline["start_line"]
    ax.plot([sl["left"][0], sl["right"][0]], [sl["left"][1], sl["right"][1]], color="black",
            lw=2.5, solid_capstyle="butt")
    pad = 0.04 * max(np.ptp(np.concatenate([lx, rx])), np.ptp(np.concatenate([ly, ry])))
    ax.set_xlim(min(lx.min(), rx.min()) - pad, max(lx.max(), rx.max()) + pad)
    ax.set_ylim(min(ly.min(), ry.min()) - pad, max(ly.max(), ry.max()) + pad)
    dist = np.asarray(e["dist"])
    for c in corners(outline).itertuples():
        i = int(np.clip(np.searchsorted(dist, c.apex), 0, len(dist) - 1))
        side = (rx[i], ry[i]) if c.direction == "left" else (lx[i], ly[i])
        other_side = (lx[i], ly[i]) if c.direction == "left" else (rx[i], ry[i])
        vx, vy = side[0] - other_side[0], side[1] - other_side[1]
        n = math.hypot(vx, vy) or 1.0
        ax.text(side[0] + 0.8 * pad * vx / n, side[1] + 0.8 * pad * vy / n, c.name,
                ha="center", va="center", fontsize=8, color="#555555", fontweight="bold")

    a = _Track(agent)
    g = _Track(other) if other is not None else None
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=max(50.0, float(np.nanmax(a.v))))
    cmap = matplotlib.colormaps["plasma"]
    pts = np.column_stack([a.x, a.y])
    full = LineCollection(np.stack([pts[:-1], pts[1:]], axis=1), cmap=cmap, norm=norm,
                          linewidths=1.2, alpha=0.25)
    full.set_array(a.v[:-1])
    ax.add_collection(full)
    if g is not None:
        ax.plot(g.x, g.y, color="#222222", lw=0.6, ls="--", alpha=0.35)
    title = (f"{outline.get('track', '')}  lap {agent.lap}   x{speedup:g}")
    fig.text(0.02, 0.955, title, fontsize=13, fontweight="bold", va="center")

    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    trail = LineCollection([], cmap=cmap, norm=norm, linewidths=3.0, animated=True)
    ax.add_collection(trail)
    (car,) = ax.plot([], [], marker=_car_marker(0.0), markersize=17, color=AGENT_COLOUR,
                     markeredgecolor="white", markeredgewidth=1.0, ls="none", animated=True)
    ghost = None
    if g is not None:
        (ghost,) = ax.plot([], [], marker=_car_marker(0.0), markersize=16, color=OTHER_COLOUR,
                           alpha=0.6, markeredgecolor="#333333", markeredgewidth=0.6,
                           ls="none", animated=True)
    t_agent = fig.text(0.02, 0.905, "", fontsize=11, color=AGENT_COLOUR, va="center",
                       family="monospace", fontweight="bold", animated=True)
    t_other = fig.text(0.52, 0.905, "", fontsize=11, color="#b07800", va="center",
                       family="monospace", fontweight="bold", animated=True)
    t_clock = fig.text(0.98, 0.955, "", fontsize=13, ha="right", va="center",
                       family="monospace", animated=True)
    t_gap = fig.text(0.98, 0.905, "", fontsize=11, ha="right", va="center",
                     family="monospace", animated=True)

    times = _frame_times(agent, other, fps, speedup)
    hold = int(round(1.0 * fps))
    writer = _writer(out, fps, (w, h))
    frames = 0
    try:
        for k in range(len(times) + hold):
            t = float(times[min(k, len(times) - 1)])
            canvas.restore_region(background)
            x, y, yaw, v, d, off = a.at(t)
            sel = (a.t >= t - trail_s) & (a.t <= t)
            if sel.sum() >= 2:
                p = np.column_stack([a.x[sel], a.y[sel]])
                trail.set_segments(np.stack([p[:-1], p[1:]], axis=1))
                trail.set_array(a.v[sel][:-1])
            else:
                trail.set_segments([])
            car.set_data([x], [y])
            car.set_marker(_car_marker(yaw))
            car.set_color("#d62728" if off else AGENT_COLOUR)
            ax.draw_artist(trail)
            if g is not None and ghost is not None:
                gx, gy, gyaw, gv, gd, _ = g.at(t)
                ghost.set_data([gx], [gy])
                ghost.set_marker(_car_marker(gyaw))
                ax.draw_artist(ghost)
                t_other.set_text(_status(other, g, t, gv))
                fig.draw_artist(t_other)
                gap = None
                if d > 0:
                    tg = time_at(other, np.array([d]))[0]
                    ta = time_at(agent, np.array([d]))[0]
                    if np.isfinite(tg) and np.isfinite(ta):
                        gap = ta - tg
                t_gap.set_text("" if gap is None else f"gap {gap:+6.2f} s")
                fig.draw_artist(t_gap)
            ax.draw_artist(car)
            t_agent.set_text(_status(agent, a, t, v) + ("  OFF ROAD" if off else ""))
            fig.draw_artist(t_agent)
            t_clock.set_text(f"{t:6.2f} s")
            fig.draw_artist(t_clock)
            frame = np.asarray(canvas.buffer_rgba())[..., :3]
            writer.append_data(np.ascontiguousarray(frame))
            frames += 1
    finally:
        writer.close()
    return AnimationInfo(path=out, frames=frames, fps=fps, speedup=speedup,
                         video_s=frames / fps, lap_s=float(times[-1]),
                         wall_s=time.perf_counter() - t0)


def _status(lap: DriverLap, tr: _Track, t: float, v: float) -> str:
    label = lap.label if len(lap.label) <= 18 else lap.label[:17] + "~"
    if tr.finished(t):
        if lap.complete and lap.lap_time_s is not None:
            return f"{label}  lap {lap.lap_time_s:6.2f} s"
        return f"{label}  stopped at {tr.d[-1]:,.0f} m"
    return f"{label}  {v:5.0f} km/h"
