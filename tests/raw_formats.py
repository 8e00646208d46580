"""Writers of raw NGSIM and highD files in their published formats, for the converter's tests and benchmark.

NGSIM: the trajectory text files as distributed (18 whitespace-separated columns, no header, feet, 10 Hz).
highD: ``XX_tracks.csv``, ``XX_tracksMeta.csv``, ``XX_recordingMeta.csv`` with the LevelX column names
(metres, 25 Hz, image coordinates: x to the right, y downwards, (x, y) the bounding box's top-left corner).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from datagen import highd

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
