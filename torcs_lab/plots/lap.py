"""A lap as a race engineer looks at it: the line on the track map, the channels against
distance, and the time gained or lost against another driver.

Inputs are plain data, so that this module needs neither TORCS nor the database:

- an *outline* (the dict ``torcs_lab.torcs.outline.track_outline`` returns: ``edges``
  with ``dist``, ``left_x``, ``left_y``, ``right_x``, ``right_y``; ``start_line``;
  ``segments`` with ``type``, ``start``, ``length``, ``radius``; ``length``; ``track``);
- telemetry tables (``torcs_lab.db.telemetry.COLUMNS``), cut into one lap of one driver
  by :func:`driver_lap`.

:func:`lap_figure` draws the map (the agent's line coloured by speed, the other driver's
line beside it, numbered corners, distance marks, the start line, a cross where a car
left the road) above six channels against distance from the start line: speed, the time
delta (agent minus the other: above zero the agent is behind, red where it loses time,
green where it gains), steering, throttle, brake and the position across the road
(trackPos; beyond +-1 the car is off the road, shaded red in every channel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

AGENT_COLOUR = "#0072B2"
OTHER_COLOUR = "#E69F00"
OFFROAD_COLOUR = "#D55E00"
CORNER_MIN_ARC = 0.35  # rad (20 deg): less is a kink, not a corner
MARK_EVERY_M = 500.0


@dataclass
class DriverLap:
    """One driver's lap: its samples with ``d`` (m from the start line, negative on the
    grid before it) and ``t`` (s on the lap clock), whether it was completed, its time."""

    label: str
    lap: int
    samples: pd.DataFrame
    complete: bool
    lap_time_s: float | None
    offroad: pd.DataFrame = field(default_factory=pd.DataFrame)  # start_d, end_d, x, y

    @property
    def distance_m(self) -> float:
        return float(self.samples["d"].max()) if len(self.samples) else 0.0

    def describe(self) -> str:
        if self.complete and self.lap_time_s is not None:
            text = f"{self.label} {self.lap_time_s:.2f} s"
        else:
            text = f"{self.label} did not finish the lap ({self.distance_m:,.0f} m)"
        if len(self.offroad):
            n = len(self.offroad)
            text += f", off the road {n}x (first at {self.offroad['start_d'].iloc[0]:,.0f} m)"
        return text


def driver_lap(telemetry: pd.DataFrame, lap: int, track_length: float, label: str) -> DriverLap:
    """Lap ``lap`` (1 = from the green light) of a telemetry table.

    ``ValueError`` when the drive never reached that lap.
    """
    tel = telemetry.reset_index(drop=True)
    rows = tel[tel["lap"] == lap]
    if rows.empty:
        have = int(tel["lap"].max()) if len(tel) else 0
        raise ValueError(f"{label}: no lap {lap} in its telemetry (it has {have} lap(s), "
                         "the last maybe incomplete)")
    df = rows.copy()
    # distance along this lap: distRaced starts at -25 m on the grid and grows by the
    # track length per lap
    df["d"] = (df["dist_raced_m"].astype(np.float64) - (lap - 1) * track_length).clip(
        -100.0, track_length + 5.0)
    df["t"] = df["lap_time_s"].astype(np.float64)
    nxt = tel[tel["lap"] == lap + 1]
    complete = not nxt.empty
    lap_time = None
    if complete:
        start = float(df["time_s"].iloc[0] - df["lap_time_s"].iloc[0])
        end = float(nxt["time_s"].iloc[0] - nxt["lap_time_s"].iloc[0])
        lap_time = end - start
    return DriverLap(label, lap, df.reset_index(drop=True), complete, lap_time,
                     _excursions(df))


def _excursions(df: pd.DataFrame) -> pd.DataFrame:
    off = (df["track_pos"].abs() > 1.0).to_numpy()
    cols = ["start_d", "end_d", "x", "y"]
    if not off.any():
        return pd.DataFrame(columns=cols)
    edges = np.diff(np.concatenate([[0], off.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    d, x, y = df["d"].to_numpy(), df["x"].to_numpy(), df["y"].to_numpy()
    return pd.DataFrame({"start_d": d[starts], "end_d": d[ends], "x": x[starts],
                         "y": y[starts]})


def time_at(lap: DriverLap, d: np.ndarray) -> np.ndarray:
    """The lap clock when the driver first reached each distance ``d`` (NaN beyond reach)."""
    s = lap.samples
    dist = np.maximum.accumulate(s["d"].to_numpy(np.float64))
    keep = np.concatenate([[True], np.diff(dist) > 1e-6])
    dist, t = dist[keep], s["t"].to_numpy(np.float64)[keep]
    out = np.interp(d, dist, t)
    out[(d < dist[0]) | (d > dist[-1])] = np.nan
    return out


def lap_delta(agent: DriverLap, other: DriverLap, step_m: float = 2.0) -> pd.DataFrame:
    """``d``, ``delta_s``: the agent's lap clock minus the other's at each distance
    (positive: the agent is behind), where both drove."""
    lo = max(agent.samples["d"].min(), other.samples["d"].min(), 0.0)
    hi = min(agent.distance_m, other.distance_m)
    if hi <= lo:
        return pd.DataFrame({"d": [], "delta_s": []})
    d = np.arange(lo, hi, step_m)
    delta = time_at(agent, d) - time_at(other, d)
    return pd.DataFrame({"d": d, "delta_s": delta}).dropna()


# ------------------------------------------------------------------ track geometry


def corners(outline: dict[str, Any]) -> pd.DataFrame:
    """Numbered corners: runs of curved segments turning one way by at least
    :data:`CORNER_MIN_ARC`; ``name`` (T1, T2, ...), ``direction``, ``start``, ``end``,
    ``apex`` (m from the start line)."""
    rows: list[dict[str, Any]] = []
    cur: dict[str, Any] | None = None
    for seg in outline["segments"]:
        kind = seg["type"]
        if kind in ("left", "right") and seg["radius"] > 0:
            arc = seg["length"] / seg["radius"]
            if cur is not None and cur["direction"] == kind:
                cur["end"] = seg["start"] + seg["length"]
                cur["arc"] += arc
                continue
            if cur is not None:
                rows.append(cur)
            cur = {"direction": kind, "start": seg["start"],
                   "end": seg["start"] + seg["length"], "arc": arc}
        elif cur is not None:
            rows.append(cur)
            cur = None
    if cur is not None:
        rows.append(cur)
    df = pd.DataFrame(rows, columns=["direction", "start", "end", "arc"])
    df = df[df["arc"] >= CORNER_MIN_ARC].reset_index(drop=True)
    df["apex"] = 0.5 * (df["start"] + df["end"])
    df["name"] = [f"T{i + 1}" for i in range(len(df))]
    return df


def _edges(outline: dict[str, Any]) -> pd.DataFrame:
    return pd.DataFrame(outline["edges"])


def _at(edges: pd.DataFrame, d: float, offset: float, side: str) -> tuple[float, float]:
    """A point ``offset`` m outside the ``side`` edge at distance ``d``."""
    dist = edges["dist"].to_numpy()
    lx = np.interp(d, dist, edges["left_x"]), np.interp(d, dist, edges["left_y"])
    rx = np.interp(d, dist, edges["right_x"]), np.interp(d, dist, edges["right_y"])
    vx, vy = lx[0] - rx[0], lx[1] - rx[1]
    n = math.hypot(vx, vy) or 1.0
    vx, vy = vx / n, vy / n
    if side == "left":
        return lx[0] + offset * vx, lx[1] + offset * vy
    return rx[0] - offset * vx, rx[1] - offset * vy


def road_polygons(outline: dict[str, Any], chunk: int = 12) -> pd.DataFrame:
    """The road surface as quads of ``chunk`` outline steps (``x``, ``y``, ``piece``)."""
    e = _edges(outline)
    lx, ly = e["left_x"].to_numpy(), e["left_y"].to_numpy()
    rx, ry = e["right_x"].to_numpy(), e["right_y"].to_numpy()
    xs, ys, ids = [], [], []
    n = len(e)
    for k, i in enumerate(range(0, n - 1, chunk)):
        j = min(i + chunk, n - 1)
        xs.append(np.concatenate([lx[i:j + 1], rx[i:j + 1][::-1]]))
        ys.append(np.concatenate([ly[i:j + 1], ry[i:j + 1][::-1]]))
        ids.append(np.full(2 * (j - i + 1), k))
    return pd.DataFrame({"x": np.concatenate(xs), "y": np.concatenate(ys),
                         "piece": np.concatenate(ids)})


def _map_labels(outline: dict[str, Any]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(corner labels, distance marks): text positions just outside the road."""
    e = _edges(outline)
    width = float(np.median(np.hypot(e["left_x"] - e["right_x"], e["left_y"] - e["right_y"])))
    span = max(np.ptp(e[["left_x", "right_x"]].to_numpy()),
               np.ptp(e[["left_y", "right_y"]].to_numpy()))
    off = max(2.5 * width, 0.03 * span)
    rows = []
    for c in corners(outline).itertuples():
        outside = "right" if c.direction == "left" else "left"
        x, y = _at(e, c.apex, off, outside)
        rows.append({"x": x, "y": y, "label": c.name})
    marks = []
    length = float(outline["length"])
    for d in np.arange(MARK_EVERY_M, length - 0.5 * MARK_EVERY_M, MARK_EVERY_M):
        x0, y0 = _at(e, d, 0.0, "left")
        x1, y1 = _at(e, d, 0.0, "right")
        xt, yt = _at(e, d, 0.6 * off, "left")
        marks.append({"x": x0, "y": y0, "xend": x1, "yend": y1, "tx": xt, "ty": yt,
                      "label": f"{d / 1000:g} km"})
    return (pd.DataFrame(rows, columns=["x", "y", "label"]),
            pd.DataFrame(marks, columns=["x", "y", "xend", "yend", "tx", "ty", "label"]))


# ------------------------------------------------------------------ the figure


def _title(outline: dict[str, Any], agent: DriverLap, other: DriverLap | None) -> str:
    head = f"{outline.get('track', '?')}, lap {agent.lap}: {agent.describe()}"
    if other is None:
        return head
    line = f"vs {other.describe()}"
    if agent.complete and other.complete and agent.lap_time_s and other.lap_time_s:
        diff = agent.lap_time_s - other.lap_time_s
        line += f"; {agent.label} {'+' if diff >= 0 else '-'}{abs(diff):.2f} s"
    return f"{head}\n{line}"


def map_plot(outline: dict[str, Any], agent: DriverLap, other: DriverLap | None) -> Any:
    """The track map: road, the other driver's line, the agent's line coloured by speed."""
    import plotnine as p9

    e = _edges(outline)
    road = road_polygons(outline)
    corner_labels, marks = _map_labels(outline)
    sl = outline["start_line"]
    start = pd.DataFrame({"x": [sl["left"][0]], "y": [sl["left"][1]],
                          "xend": [sl["right"][0]], "yend": [sl["right"][1]]})
    a = agent.samples
    plot = (
        p9.ggplot()
        + p9.geom_polygon(p9.aes("x", "y", group="piece"), road, fill="#d9d9d9",
                          color="#d9d9d9", size=0.2)
        + p9.geom_path(p9.aes("left_x", "left_y"), e, color="#555555", size=0.35)
        + p9.geom_path(p9.aes("right_x", "right_y"), e, color="#555555", size=0.35)
        + p9.geom_segment(p9.aes("x", "y", xend="xend", yend="yend"), marks, color="#999999",
                          size=0.3)
        + p9.geom_text(p9.aes("tx", "ty", label="label"), marks, size=7, color="#777777")
        + p9.geom_segment(p9.aes("x", "y", xend="xend", yend="yend"), start, color="black",
                          size=1.6)
        + p9.annotate("text", x=sl["left"][0], y=sl["left"][1], label=" start/finish",
                      size=8, ha="left", va="bottom")
        + p9.geom_text(p9.aes("x", "y", label="label"), corner_labels, size=8,
                       fontweight="bold", color="#333333")
    )
    # the agent's line wide and coloured by speed; the other's thin and dashed on top of
    # it, so that both show where they run together
    a = a.assign(speed_kmh=a["speed_kmh"].clip(lower=0.0))  # reversing: 0 on the scale
    plot += p9.geom_path(p9.aes("x", "y", color="speed_kmh"), a, size=1.4)
    if other is not None:
        o = other.samples
        plot += p9.geom_path(p9.aes("x", "y"), o, color="#222222", size=0.45,
                             linetype="dashed")
        if len(other.offroad):
            plot += p9.geom_point(p9.aes("x", "y"), other.offroad, shape="x", size=3.5,
                                  color="#222222", stroke=1.0)
    if len(agent.offroad):
        plot += p9.geom_point(p9.aes("x", "y"), agent.offroad, shape="x", size=4.5,
                              color=OFFROAD_COLOUR, stroke=1.5)
        plot += p9.geom_text(p9.aes("x", "y"), agent.offroad.assign(label="off"), label="off",
                             color=OFFROAD_COLOUR, size=8, nudge_y=0, va="bottom",
                             ha="left", fontweight="bold")
    legend = f"{agent.label}\nspeed (km/h)"
    plot = (
        plot
        + p9.scale_color_cmap("plasma", name=legend,
                              limits=(0.0, max(50.0, float(a["speed_kmh"].max()))))
        + p9.coord_fixed(ratio=1)
        + p9.labs(title=_title(outline, agent, other), x="", y="",
                  caption=(f"solid: {agent.label}, coloured by speed" +
                           (f"; dashed: {other.label}" if other is not None else "") +
                           "; x: left the road; T1...: corners"))
        + p9.theme_void()
        + p9.theme(plot_title=p9.element_text(size=11, ha="left"),
                   plot_caption=p9.element_text(size=8, color="#555555"),
                   legend_position="right", plot_background=p9.element_rect(fill="white"))
    )
    return plot


CHANNELS = ("speed (km/h)", "delta (s)", "steer (+ left)", "throttle", "brake",
            "trackPos")


def channel_frame(agent: DriverLap, other: DriverLap | None) -> pd.DataFrame:
    """Long table ``d``, ``value``, ``channel``, ``driver`` of the lines in the channels."""
    parts = []
    for lap in (agent, other):
        if lap is None:
            continue
        s = lap.samples
        for ch, col in (("speed (km/h)", "speed_kmh"), ("steer (+ left)", "steer"),
                        ("throttle", "accel"), ("brake", "brake"), ("trackPos", "track_pos")):
            parts.append(pd.DataFrame({"d": s["d"].to_numpy(), "value": s[col].to_numpy(
                np.float64), "channel": ch, "driver": lap.label}))
    df = pd.concat(parts, ignore_index=True)
    df["channel"] = pd.Categorical(df["channel"], categories=CHANNELS)
    df["driver"] = pd.Categorical(df["driver"], categories=[agent.label] + (
        [other.label] if other is not None and other.label != agent.label else []))
    return df


def channels_plot(outline: dict[str, Any], agent: DriverLap, other: DriverLap | None) -> Any:
    """Speed, time delta, steer, throttle, brake and trackPos against distance."""
    import plotnine as p9

    lines = channel_frame(agent, other)
    cat = pd.Categorical
    length = float(outline["length"])
    plot = p9.ggplot()
    # where the agent was off the road: shaded in every channel
    if len(agent.offroad):
        spans = agent.offroad.merge(pd.DataFrame({"channel": cat(CHANNELS, categories=CHANNELS)}),
                                    how="cross")
        spans["end_d"] = np.maximum(spans["end_d"], spans["start_d"] + 5.0)
        plot += p9.geom_rect(p9.aes(xmin="start_d", xmax="end_d"), spans, ymin=-math.inf,
                             ymax=math.inf, fill=OFFROAD_COLOUR, alpha=0.18)
    cs = corners(outline)
    if len(cs):
        marks = cs.merge(pd.DataFrame({"channel": cat(CHANNELS, categories=CHANNELS)}),
                         how="cross")
        plot += p9.geom_vline(p9.aes(xintercept="apex"), marks, color="#cccccc", size=0.3)
        top = cs.assign(channel=cat([CHANNELS[0]] * len(cs), categories=CHANNELS))
        plot += p9.geom_text(p9.aes("apex", label="name"), top, y=math.inf, va="top", size=6.5,
                             color="#777777")
    if other is not None:
        delta = lap_delta(agent, other)
        if len(delta):
            delta["channel"] = cat(["delta (s)"] * len(delta), categories=CHANNELS)
            delta["lost"] = np.maximum(delta["delta_s"], 0.0)
            delta["gained"] = np.minimum(delta["delta_s"], 0.0)
            plot += p9.geom_ribbon(p9.aes("d", ymin=0, ymax="lost"), delta, fill="#d62728",
                                   alpha=0.35)
            plot += p9.geom_ribbon(p9.aes("d", ymin="gained", ymax=0), delta, fill="#2ca02c",
                                   alpha=0.35)
            plot += p9.geom_line(p9.aes("d", "delta_s"), delta, color="#333333", size=0.5)
    ref = pd.DataFrame({"channel": cat(["trackPos", "trackPos", "delta (s)"],
                                       categories=CHANNELS), "y": [1.0, -1.0, 0.0]})
    plot += p9.geom_hline(p9.aes(yintercept="y"), ref, color="#888888", size=0.3,
                          linetype="dotted")
    colours = {agent.label: AGENT_COLOUR}
    if other is not None:
        colours.setdefault(other.label, OTHER_COLOUR)
    # the other driver first: the agent's line on top
    order = list(lines["driver"].cat.categories)[::-1]
    for name in order:
        plot += p9.geom_line(p9.aes("d", "value", color="driver"),
                             lines[lines["driver"] == name], size=0.45)
    plot = (
        plot
        + p9.facet_grid("channel ~ .", scales="free_y")
        + p9.scale_color_manual(values=colours, breaks=list(colours), name=" ")
        + p9.scale_x_continuous(limits=(min(0.0, float(lines["d"].min())), length),
                                expand=(0, 0))
        + p9.labs(x="distance from the start line (m)", y="",
                  caption="delta: agent minus other on the lap clock at the same distance "
                          "(above 0: behind; red: losing time, green: gaining); shaded: "
                          "agent off the road")
        + p9.theme_bw()
        + p9.theme(legend_position="top", strip_text_y=p9.element_text(size=8, angle=0),
                   strip_background=p9.element_rect(fill="#eeeeee"),
                   axis_text=p9.element_text(size=7), panel_grid_minor=p9.element_blank(),
                   plot_caption=p9.element_text(size=7, color="#555555"))
    )
    return plot


def lap_figure(outline: dict[str, Any], agent: DriverLap, other: DriverLap | None = None,
               *, size: tuple[float, float] = (11.0, 15.0)) -> Any:
    """The map above the channels (a plotnine composition)."""
    import plotnine as p9

    return (map_plot(outline, agent, other) / channels_plot(outline, agent, other)) & \
        p9.theme(figure_size=size)


def write_lap_figure(outline: dict[str, Any], agent: DriverLap, other: DriverLap | None,
                     out: Path, *, dpi: int = 110) -> Path:
    """Save :func:`lap_figure` as ``out`` (PNG, PDF or SVG by its suffix)."""
    import warnings

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = lap_figure(outline, agent, other)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # plotnine: removed rows outside the scale, ...
        fig.save(out, dpi=dpi)
    plt.close("all")
    return out
