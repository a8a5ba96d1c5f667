"""Telemetry of drives: per-step samples of one car, stored as Parquet in the database.

A drive's samples are a table with the columns of :data:`COLUMNS` (one row per control
step of an agent, or per robot tick of a built-in robot): where the car was (world
``x``, ``y``, ``z``, heading ``yaw``), how far along the track (``dist_from_start_m``,
``dist_raced_m``), the lap clock (``lap``, ``lap_time_s``; ``time_s`` since the green
light), its speed and gear, the commands it gave (``steer`` + = left, ``accel``,
``brake``), ``track_pos`` (0 centre, +-1 the road's edges) and damage and rpm.

Stored compactly: one row of ``telemetry`` per drive, pointing at its evaluation or
baseline, holding the table as a Parquet file in ``data`` (fixed-point integers,
:data:`SCALES`, delta-encoded and zstd-compressed: about 10 bytes a sample, so a lap at
50 Hz is ~25 KB and a 10-lap baseline ~250 KB). Portable: SQLite BLOB, PostgreSQL bytea.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING

import numpy as np
from sqlalchemy import select

from torcs_lab.db.api import SessionOrEngine, session_for
from torcs_lab.db.models import Evaluation, Telemetry

if TYPE_CHECKING:
    import pandas as pd

FORMAT = "parquet"
COLUMNS: dict[str, str] = {
    "time_s": "float32",
    "lap": "int16",
    "lap_time_s": "float32",
    "dist_from_start_m": "float32",
    "dist_raced_m": "float32",
    "x": "float32",
    "y": "float32",
    "z": "float32",
    "yaw": "float32",
    "speed_kmh": "float32",
    "steer": "float32",
    "accel": "float32",
    "brake": "float32",
    "gear": "int8",
    "track_pos": "float32",
    "damage": "float32",
    "rpm": "float32",
}
"""The telemetry table's columns and their stored types (see the module docstring)."""


class TelemetryError(ValueError):
    """Samples that cannot be stored (missing columns), or a stored file that cannot be read."""


@dataclass(frozen=True)
class TelemetryInfo:
    """A telemetry row without its samples."""

    id: int
    driver: str
    track: str
    car: str
    samples: int
    laps: int
    hz: float
    created: datetime
    evaluation_id: int | None
    baseline_id: int | None


def lap_numbers(lap_time_s: np.ndarray) -> np.ndarray:
    """The lap each sample belongs to, from the lap clock: 1 + the clock's restarts so far.

    The first lap is counted from the green light (the grid is behind the start line;
    crossing it the first time does not restart the clock).
    """
    t = np.asarray(lap_time_s, dtype=np.float64)
    if t.size == 0:
        return np.zeros(0, dtype=np.int16)
    restarts = np.concatenate([[0], (np.diff(t) < -1e-6).astype(np.int64)])
    return (1 + np.cumsum(restarts)).astype(np.int16)


def normalise(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with exactly :data:`COLUMNS`, in order and in their stored types.

    ``lap`` is derived from ``lap_time_s`` when absent. Raises :class:`TelemetryError`
    naming missing columns.
    """
    frame = frame.copy()
    if "lap" not in frame.columns and "lap_time_s" in frame.columns:
        frame["lap"] = lap_numbers(frame["lap_time_s"].to_numpy())
    missing = [c for c in COLUMNS if c not in frame.columns]
    if missing:
        raise TelemetryError(f"telemetry lacks the columns {', '.join(missing)}")
    out = frame[list(COLUMNS)].copy()
    ints = [c for c, t in COLUMNS.items() if t.startswith("int")]
    out[ints] = out[ints].fillna(0)
    return out.astype(COLUMNS).reset_index(drop=True)


def laps_completed(frame: pd.DataFrame) -> int:
    """Laps completed in a drive: restarts of its lap clock."""
    if len(frame) == 0:
        return 0
    return int(frame["lap"].iloc[-1]) - int(frame["lap"].iloc[0])


SCALES: dict[str, int] = {
    "time_s": 1000, "lap_time_s": 1000, "dist_from_start_m": 100, "dist_raced_m": 100,
    "x": 100, "y": 100, "z": 100, "yaw": 10_000, "speed_kmh": 100, "steer": 10_000,
    "accel": 10_000, "brake": 10_000, "track_pos": 10_000, "damage": 1, "rpm": 1,
}
"""Fixed-point steps of the stored float columns (1 / resolution): ms, cm, 1e-4 of the
commands, 0.01 km/h. Integers that change little from one sample to the next pack into
a few bits each (Parquet's delta encoding, then zstd): ~10 bytes a sample."""
_META_KEY = b"torcs_lab_telemetry"


def encode(frame: pd.DataFrame) -> bytes:
    """The samples as a compressed Parquet file (bytes): fixed-point integers
    (:data:`SCALES`), delta-encoded, zstd."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    norm = normalise(frame)
    cols = {}
    for c in COLUMNS:
        v = norm[c].to_numpy()
        if c in SCALES:
            v = np.round(np.nan_to_num(v.astype(np.float64), nan=0.0) * SCALES[c])
            v = np.clip(v, -2**31 + 1, 2**31 - 1)
        cols[c] = pa.array(v.astype(np.int32))
    meta = {"version": 1, "scales": SCALES, "types": COLUMNS}
    table = pa.table(cols).replace_schema_metadata({_META_KEY: json.dumps(meta).encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd", compression_level=9, use_dictionary=False,
                   column_encoding={c: "DELTA_BINARY_PACKED" for c in COLUMNS},
                   write_statistics=False)
    return buf.getvalue()


def decode(data: bytes) -> pd.DataFrame:
    """The samples back from :func:`encode`'s bytes (float32 within the fixed-point step)."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(io.BytesIO(data))
        meta = json.loads((table.schema.metadata or {})[_META_KEY])
    except Exception as e:  # noqa: BLE001 - a damaged blob: say what it is
        raise TelemetryError(f"stored telemetry is not a readable Parquet file: {e}") from None
    df = table.to_pandas()
    for c, scale in meta.get("scales", {}).items():
        if c in df.columns:
            df[c] = (df[c].to_numpy(np.float64) / scale).astype(np.float32)
    types = {c: t for c, t in meta.get("types", COLUMNS).items() if c in df.columns}
    return df.astype(types)


def _info(row: Telemetry) -> TelemetryInfo:
    return TelemetryInfo(row.id, row.driver, row.track, row.car, row.samples, row.laps,
                         row.hz, row.created, row.evaluation_id, row.baseline_id)


def store_telemetry(db: SessionOrEngine, frame: pd.DataFrame, *, driver: str, track: str,
                    car: str, hz: float, evaluation_id: int | None = None,
                    baseline_id: int | None = None) -> int:
    """Store one drive's samples (see :data:`COLUMNS`); returns the row's id.

    ``driver``: a run's name (``run12``), a built-in robot's module (``berniw``) or an
    agent file's name; ``hz``: samples per simulated second (nominal).
    """
    norm = normalise(frame)
    data = encode(norm)
    with session_for(db) as s:
        row = Telemetry(evaluation_id=evaluation_id, baseline_id=baseline_id, driver=driver,
                        track=track, car=car, samples=len(norm), laps=laps_completed(norm),
                        hz=float(hz), format=FORMAT, data=data)
        s.add(row)
        s.flush()
        return row.id


def find_telemetry(db: SessionOrEngine, *, track: str, driver: str | None = None,
                   run_id: int | None = None, car: str | None = None,
                   min_laps: int = 0) -> TelemetryInfo | None:
    """The newest telemetry on ``track`` of ``driver`` (a robot module or a name) or of a
    run's evaluations (``run_id``), in ``car`` if given, with at least ``min_laps`` laps."""
    q = select(Telemetry).where(Telemetry.track == track, Telemetry.laps >= min_laps)
    if run_id is not None:
        q = q.join(Evaluation, Evaluation.id == Telemetry.evaluation_id).where(
            Evaluation.run_id == run_id)
    if driver is not None:
        q = q.where(Telemetry.driver == driver)
    if car is not None:
        q = q.where(Telemetry.car == car)
    q = q.order_by(Telemetry.id.desc()).limit(1)
    with session_for(db) as s:
        row = s.scalars(q).first()
        return None if row is None else _info(row)


def load_telemetry(db: SessionOrEngine, telemetry_id: int) -> tuple[TelemetryInfo, pd.DataFrame]:
    """A telemetry row and its samples."""
    with session_for(db) as s:
        row = s.get(Telemetry, telemetry_id)
        if row is None:
            raise LookupError(f"no telemetry {telemetry_id} in the database")
        if row.format != FORMAT:
            raise TelemetryError(f"telemetry {telemetry_id} is stored as {row.format!r}, "
                                 f"this torcs-lab reads {FORMAT!r}")
        return _info(row), decode(row.data)


def telemetry_sizes(db: SessionOrEngine) -> list[tuple[int, str, str, int, int, int]]:
    """(id, driver, track, samples, laps, bytes) of every telemetry row, newest first."""
    from sqlalchemy import func

    q = select(Telemetry.id, Telemetry.driver, Telemetry.track, Telemetry.samples,
               Telemetry.laps, func.length(Telemetry.data)).order_by(Telemetry.id.desc())
    with session_for(db) as s:
        return [tuple(r) for r in s.execute(q).all()]
