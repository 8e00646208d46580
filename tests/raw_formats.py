"""Writers of raw NGSIM and highD files in their published formats, for the converter's tests and benchmark.

NGSIM: the trajectory text files as distributed (18 whitespace-separated columns, no header, feet, 10 Hz),
and the U.S. DOT data portal's CSV (25 columns, a header, ``NA`` in the arterial-only fields, a
``location`` column; plain, ``.csv.gz`` or ``.zip``).
highD: ``XX_tracks.csv``, ``XX_tracksMeta.csv``, ``XX_recordingMeta.csv`` with the LevelX column names
(metres, 25 Hz, image coordinates: x to the right, y downwards, (x, y) the bounding box's top-left corner).
"""

from __future__ import annotations

import gzip
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from datagen import highd
from datagen.ngsim import Period
from datagen.ngsim_portal import window_ms

NGSIM_FMT = "%d %d %d %d %.3f %.3f %.3f %.3f %.1f %.1f %d %.2f %.2f %d %d %d %.2f %.2f"


@dataclass
class NgsimVehicle:
    """One vehicle's rows: frames, Local_X (ft, right), Local_Y (ft, front bumper), Lane_ID (1 = left)."""

    vid: int
    frames: np.ndarray
    x: np.ndarray
    y: np.ndarray
    lane: np.ndarray
    length: float = 15.0
    width: float = 6.0


def ngsim_rows(vehicles: list[NgsimVehicle]) -> np.ndarray:
    """The 18-column rows of ``vehicles`` in the distributed order (by vehicle, then frame)."""
    out = []
    for v in vehicles:
        n = len(v.frames)
        frames = np.asarray(v.frames, dtype=np.float64)
        y = np.broadcast_to(np.asarray(v.y, dtype=np.float64), (n,))
        vel = np.gradient(y) * 10.0 if n > 1 else np.zeros(n)
        acc = np.gradient(vel) * 10.0 if n > 1 else np.zeros(n)
        out.append(
            np.column_stack(
                [
                    np.full(n, v.vid),
                    frames,
                    np.full(n, n),
                    1118846980200 + frames * 100,
                    np.broadcast_to(v.x, (n,)),
                    y,
                    6451137.641 + y,
                    1873344.622 + np.broadcast_to(v.x, (n,)),
                    np.full(n, v.length),
                    np.full(n, v.width),
                    np.full(n, 2),
                    vel,
                    acc,
                    np.broadcast_to(v.lane, (n,)),
                    np.zeros(n),
                    np.zeros(n),
                    np.zeros(n),
                    np.zeros(n),
                ]
            )
        )
    return np.vstack(out)


def write_ngsim(path: Path, rows: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, fmt=NGSIM_FMT)
    return path


PORTAL_HEADER = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X", "Global_Y",
    "v_length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "O_Zone", "D_Zone", "Int_ID",
    "Section_ID", "Direction", "Movement", "Preceding", "Following", "Space_Headway", "Time_Headway",
    "Location",
)  # fmt: skip
"""The portal's 25 column names, here in mixed case (its exports write them lower or mixed case)."""
ARTERIAL_FIELDS = 6
"""The fields between ``lane_id`` and ``preceding`` (o_zone .. movement): ``NA`` on the freeways."""
FRAME_MS = 100
"""ms between two frames (10 Hz)."""


def portal_fields(rows: np.ndarray, period: Period, location: str | None = None, start_s: float = 1.0):
    """The 18-column text rows as the portal's 25 fields (strings), the numbers written exactly as
    :func:`write_ngsim` writes them; ``global_time`` from ``start_s`` into the period's window, one frame
    every 100 ms from the rows' first frame; ``location`` the period's unless given."""
    fmts = NGSIM_FMT.split()
    t0 = window_ms(period)[0] + int(start_s * 1000)
    f0 = rows[:, 1].min()
    out = []
    for r in rows:
        tok = [f % v for f, v in zip(fmts, r, strict=True)]
        tok[3] = str(int(t0 + (r[1] - f0) * FRAME_MS))
        out.append([*tok[:14], *["NA"] * ARTERIAL_FIELDS, *tok[14:], location or period.location])
    return out


def write_portal(path: Path, fields: list[list[str]], header: tuple[str, ...] = PORTAL_HEADER) -> Path:
    """A portal CSV of ``fields`` (rows of 25 strings); gzip or zip by the name's suffix."""
    text = ",".join(header) + "\n" + "".join(",".join(f) + "\n" for f in fields)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.name.endswith(".gz"):
        with gzip.open(path, "wt") as f:
            f.write(text)
    elif path.suffix == ".zip":
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr(path.stem + ".csv", text)
    else:
        path.write_text(text)
    return path


# Full-size files at the speed of numpy: every number a zero-padded fixed-point field (NGSIM's readers
# parse "0012.345" as 12.345), a row of such fields one line of a uint8 matrix.
@dataclass(frozen=True)
class Field:
    decimals: int
    width: int
    """characters, the sign's place and the point included."""
    signed: bool = False


TEXT_FIELDS = (
    Field(0, 5), Field(0, 6), Field(0, 5), Field(0, 13), Field(3, 9, True), Field(3, 9), Field(3, 11),
    Field(3, 11), Field(1, 5), Field(1, 5), Field(0, 1), Field(2, 7, True), Field(2, 7, True), Field(0, 1),
    Field(0, 5), Field(0, 5), Field(2, 8), Field(2, 7),
)  # fmt: skip
"""The 18 text columns' fields (:data:`datagen.ngsim.COLUMNS`)."""


def _fixed(v: np.ndarray, f: Field) -> np.ndarray:
    """(n, f.width) uint8: ``v`` as zero-padded fixed-point text."""
    k = np.rint(np.abs(v) * 10**f.decimals).astype(np.int64)
    out = np.empty((len(v), f.width), dtype=np.uint8)
    pos = f.width - 1
    for _ in range(f.decimals):
        out[:, pos] = 48 + k % 10
        k //= 10
        pos -= 1
    if f.decimals:
        out[:, pos] = ord(".")
        pos -= 1
    stop = 0
    if f.signed:
        out[:, 0] = np.where(v < 0, ord("-"), ord("0"))
        stop = 1
    while pos >= stop:
        out[:, pos] = 48 + k % 10
        k //= 10
        pos -= 1
    if np.any(k):
        raise ValueError(f"a value does not fit a field of {f.width} characters")
    return out


def _const(s: str, n: int) -> np.ndarray:
    return np.broadcast_to(np.frombuffer(s.encode(), dtype=np.uint8), (n, len(s)))


def fast_lines(rows: np.ndarray, sep: str, extra: list[tuple[int, str]] = ()) -> bytes:
    """The 18-column rows as lines of fixed-point fields separated by ``sep``; ``extra`` inserts constant
    fields (position among the output fields, text)."""
    n = len(rows)
    parts = [_fixed(rows[:, i], f) for i, f in enumerate(TEXT_FIELDS)]
    for pos, text in sorted(extra):
        parts.insert(pos, _const(text, n))
    out = []
    for i, p in enumerate(parts):
        out += [p, _const(sep if i < len(parts) - 1 else "\n", n)]
    return np.ascontiguousarray(np.concatenate(out, axis=1)).tobytes()


def write_ngsim_fast(path: Path, rows: np.ndarray, chunk: int = 250_000) -> Path:
    """:func:`write_ngsim` at full size: the same columns, fixed-point fields."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        for i in range(0, len(rows), chunk):
            f.write(fast_lines(rows[i : i + chunk], " "))
    return path


def portal_lines(
    rows: np.ndarray, period: Period, location: str, arterial: bool, first_frame: int, start_s: float = 1.0
) -> bytes:
    """Portal CSV lines (no header) of 18-column rows placed in ``period``'s window (as
    :func:`portal_fields`, ``first_frame`` at ``start_s``); arterial rows get numbers in o_zone ..
    movement, the freeways ``NA``."""
    rows = rows.copy()
    rows[:, 3] = window_ms(period)[0] + int(start_s * 1000) + (rows[:, 1] - first_frame) * FRAME_MS
    zones = ["101", "201", "3", "4", "1", "2"] if arterial else ["NA"] * ARTERIAL_FIELDS
    extra = [(14 + i, z) for i, z in enumerate(zones)] + [(18 + ARTERIAL_FIELDS, location)]
    return fast_lines(rows, ",", extra)


@dataclass
class HighdVehicle:
    """One vehicle at 25 Hz in image coordinates (m): top-left corner x, y; width = length along x,
    height = width across."""

    vid: int
    frames: np.ndarray
    x: np.ndarray
    y: np.ndarray
    direction: int  # 1: upper half, driving left (x decreasing); 2: lower half, driving right
    width: float = 4.5
    height: float = 1.8
    cls: str = "Car"


@dataclass
class HighdRecording:
    rid: int
    vehicles: list[HighdVehicle]
    upper: tuple[float, ...] = (
        4.40,
        8.20,
        11.90,
        15.70,
    )  # the upper half's lane markings (image y, m): 3 lanes
    lower: tuple[float, ...] = (20.10, 23.90, 27.60, 31.50)
    frame_rate: int = 25
    meta_extra: dict = field(default_factory=dict)


def _lane_id(y_center: np.ndarray, rec: HighdRecording) -> np.ndarray:
    """highD's laneId: lanes counted from the top of the image, 1 above the upper half."""
    marks = np.r_[rec.upper, rec.lower]
    return np.searchsorted(marks, y_center) + 1


def write_highd(raw_dir: Path, rec: HighdRecording, drop: tuple[str, ...] = ()) -> dict[str, Path]:
    """Write the recording's three files (leave out the files named in ``drop``: tracks, tracksMeta,
    recordingMeta)."""
    raw_dir.mkdir(parents=True, exist_ok=True)
    cols: dict[str, list] = {c: [] for c in highd.TRACKS_COLUMNS}
    meta = []
    dt = 1.0 / rec.frame_rate
    for v in rec.vehicles:
        n = len(v.frames)
        x = np.broadcast_to(np.asarray(v.x, dtype=np.float64), (n,))
        y = np.broadcast_to(np.asarray(v.y, dtype=np.float64), (n,))
        xv = np.gradient(x, dt) if n > 1 else np.zeros(n)
        yv = np.gradient(y, dt) if n > 1 else np.zeros(n)
        given = {
            "frame": np.asarray(v.frames, dtype=np.int64),
            "id": np.full(n, v.vid),
            "x": x,
            "y": y,
            "width": np.full(n, v.width),
            "height": np.full(n, v.height),
            "xVelocity": xv,
            "yVelocity": yv,
            "xAcceleration": np.gradient(xv, dt) if n > 1 else np.zeros(n),
            "laneId": _lane_id(y + v.height / 2, rec),
        }
        for c in highd.TRACKS_COLUMNS:
            cols[c].append(given.get(c, np.zeros(n)))
        speed = np.abs(xv)
        meta.append(
            {
                "id": v.vid,
                "width": v.width,
                "height": v.height,
                "initialFrame": int(v.frames[0]),
                "finalFrame": int(v.frames[-1]),
                "numFrames": n,
                "class": v.cls,
                "drivingDirection": v.direction,
                "traveledDistance": float(abs(x[-1] - x[0])),
                "minXVelocity": speed.min(),
                "maxXVelocity": speed.max(),
                "meanXVelocity": speed.mean(),
                "minDHW": -1,
                "minTHW": -1,
                "minTTC": -1,
                "numLaneChanges": 0,
            }
        )
    tracks = pd.DataFrame({c: np.concatenate(v) for c, v in cols.items()})
    for c in ("frame", "id", "laneId") + tuple(c for c in highd.TRACKS_COLUMNS if c.endswith("Id")):
        tracks[c] = tracks[c].astype(np.int64)
    paths = {
        "tracks": raw_dir / f"{rec.rid:02d}_tracks.csv",
        "tracksMeta": raw_dir / f"{rec.rid:02d}_tracksMeta.csv",
        "recordingMeta": raw_dir / f"{rec.rid:02d}_recordingMeta.csv",
    }
    recording = {
        "id": rec.rid,
        "frameRate": rec.frame_rate,
        "locationId": 2,
        "speedLimit": -1.0,
        "month": "09.2017",
        "weekDay": "Wed",
        "startTime": "08:38",
        "duration": float(tracks["frame"].max()) / rec.frame_rate,
        "totalDrivenDistance": 0.0,
        "totalDrivenTime": 0.0,
        "numVehicles": len(rec.vehicles),
        "numCars": sum(v.cls == "Car" for v in rec.vehicles),
        "numTrucks": sum(v.cls == "Truck" for v in rec.vehicles),
        "upperLaneMarkings": ";".join(f"{m:.2f}" for m in rec.upper),
        "lowerLaneMarkings": ";".join(f"{m:.2f}" for m in rec.lower),
        **rec.meta_extra,
    }
    if "tracks" not in drop:
        tracks[list(highd.TRACKS_COLUMNS)].to_csv(paths["tracks"], index=False, float_format="%.2f")
    if "tracksMeta" not in drop:
        pd.DataFrame(meta)[list(highd.TRACKS_META_COLUMNS)].to_csv(
            paths["tracksMeta"], index=False, float_format="%.2f"
        )
    if "recordingMeta" not in drop:
        pd.DataFrame([recording])[list(highd.RECORDING_META_COLUMNS)].to_csv(
            paths["recordingMeta"], index=False
        )
    return paths


# ------------------------------------------------------------------------------- full-size inputs
def synthetic_ngsim_period(n_vehicles: int = 2200, seed: int = 0, road: str = "us101") -> np.ndarray:
    """A full-size raw period: ``n_vehicles`` entering over ~15 min, each crossing the 2100 ft section at
    25-60 ft/s, with lane changes and slow-downs; about 1.2 M rows at the defaults (US-101: 5 lanes + the
    auxiliary lane and ramps 6-8)."""
    rng = np.random.default_rng(seed)
    section = 2100.0
    n_lanes = 6 if road == "us101" else 6
    out = []
    entry = np.sort(rng.uniform(0, 9000, n_vehicles)).astype(np.int64) + 10
    for vid in range(1, n_vehicles + 1):
        v0 = rng.uniform(25.0, 60.0)
        n = int(section / v0 * 10)
        t = np.arange(n) / 10.0
        slow = rng.uniform(0, t[-1])
        v = v0 * (1 - 0.4 * np.exp(-(((t - slow) / 3.0) ** 2)))
        y = np.cumsum(v) / 10.0
        lane = np.full(n, rng.integers(1, n_lanes + 1))
        if rng.random() < 0.3:
            c = rng.integers(n // 4, 3 * n // 4)
            lane[c:] = np.clip(lane[0] + rng.choice([-1, 1]), 1, n_lanes)
        if road == "us101" and rng.random() < 0.05:
            lane[: n // 5] = rng.choice([7, 8])
        x = (lane - 0.5) * 12.0 + rng.normal(0, 0.3, n)
        out.append(NgsimVehicle(vid, entry[vid - 1] + np.arange(n), x, y, lane, length=rng.uniform(13, 18)))
    return ngsim_rows(out)


def synthetic_highd_recording(
    rid: int = 1, duration_s: float = 120.0, headway_s: float = 2.5, seed: int = 0, frame_rate: int = 25
) -> HighdRecording:
    """Both halves of a 420 m highD scene with 3 lanes each: vehicles entering every ``headway_s`` per lane
    (on average) at 22-38 m/s, some changing lanes over 4 s or braking; trucks 15 %."""
    rng = np.random.default_rng(seed)
    rec = HighdRecording(rid, [], frame_rate=frame_rate)
    length = 420.0
    vid = 0
    for direction, marks in ((1, rec.upper), (2, rec.lower)):
        centers = (np.array(marks[:-1]) + np.array(marks[1:])) / 2
        for lane in range(len(centers)):
            t = rng.uniform(0, headway_s)
            while t < duration_s:
                vid += 1
                truck = rng.random() < 0.15
                w, h = (rng.uniform(10, 16), 2.5) if truck else (rng.uniform(4, 5), 1.9)
                v = rng.uniform(22, 28) if truck else rng.uniform(25, 38)
                n = int((length + w) / v * frame_rate)
                tau = np.arange(n) / frame_rate
                if rng.random() < 0.3:  # a slow-down of 2 s
                    b0 = rng.uniform(0, tau[-1])
                    s = np.cumsum(v - 8.0 * np.clip((tau - b0) / 2.0, 0, 1) * (tau > b0)) / frame_rate
                else:
                    s = v * tau
                yc = np.full(n, centers[lane])
                if rng.random() < 0.25 and n > 8 * frame_rate:
                    to = int(np.clip(lane + rng.choice([-1, 1]), 0, len(centers) - 1))
                    to = to if to != lane else lane + (1 if lane == 0 else -1)
                    c0 = rng.uniform(1.0, tau[-1] - 5.0)
                    ramp = np.clip((tau - c0) / 4.0, 0, 1)
                    yc = centers[lane] + (centers[to] - centers[lane]) * 0.5 * (1 - np.cos(np.pi * ramp))
                frames = int(round(t * frame_rate)) + 1 + np.arange(n)
                x = (
                    length - s if direction == 1 else s - w
                )  # the box's left edge; the front is x (upper) or x + w
                rec.vehicles.append(
                    HighdVehicle(vid, frames, x, yc - h / 2, direction, w, h, "Truck" if truck else "Car")
                )
                t += rng.exponential(headway_s) + 0.8
    return rec
