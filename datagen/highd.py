"""highD recordings (Krajewski et al. 2018, the LevelX CSV files) to the recorder's tables.

Input per recording ``XX``: ``XX_tracks.csv`` (25 Hz rows: frame, id, the bounding box x, y, width, height,
...), ``XX_tracksMeta.csv`` (per vehicle: drivingDirection, class, ...) and ``XX_recordingMeta.csv``
(frameRate, the lane markings of both halves). Image coordinates in metres: x to the right, y downwards;
(x, y) is the box's top-left corner, ``width`` its extent along x (the vehicle's length), ``height`` across.
drivingDirection 1 is the upper half, driving left (x decreasing), 2 the lower half, driving right.

Each carriageway (recording, drivingDirection) becomes one dataset, ``dsId = 2 (recording - 1) +
drivingDirection``, so that grids never mix the two directions, in the recorder's frame (datagen/road.py):

- ``localY``, longitudinal, the front bumper along the direction of travel: ``x + width`` on the lower
  half, ``L - x`` on the upper half (``L`` the recording's largest ``x + width``); both grow forwards from
  where the carriageway enters the image.
- ``localX``, lateral, the box centre's offset from the carriageway's left edge (the marking next to the
  median), left positive: ``lower[0] - y_c`` on the lower half, ``y_c - upper[-1]`` on the upper half; the
  left edge is at 0 and the lanes at negative values, as the recorder's.
- ``laneId`` from the markings in that frame (:class:`MarkedRoad`): 0 the rightmost lane, growing to the
  left (``left_step = +1``, the recorder's).
- 10 Hz: the 25 Hz positions linearly interpolated at ``t = m / 10`` s (every other 10 Hz frame is a 25 Hz
  one, the others lie midway between two); frames ``m`` count 0.1 s from the recording's frame 0.

Rows, labels and social grids are then built by the recorder's own table builder
(:func:`datagen.build.flow_tables`: the same labels, anchor rows and grid). The split keeps every
vehicle's rows in one split and no sample's future in another split's data: ``by="time"`` cuts each
recording's time at 70 % and 80 % and gives a vehicle the split its whole track lies in (a vehicle across
a cut is the sample of no split, but still a neighbour); ``by="recording"`` gives whole recordings, in id
order, 70/10/20.
"""

from __future__ import annotations

import hashlib
import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.dataset import SplitData, Tracks
from datagen.grid import GridSpec
from datagen.labels import LabelSpec
from datagen.road import Road
from datagen.simulate import FlowRecording
from datagen.tables import SampleSpec, flow_tables

TRACKS_COLUMNS = (
    "frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "xAcceleration", "yAcceleration",
    "frontSightDistance", "backSightDistance", "dhw", "thw", "ttc", "precedingXVelocity", "precedingId",
    "followingId", "leftPrecedingId", "leftAlongsideId", "leftFollowingId", "rightPrecedingId",
    "rightAlongsideId", "rightFollowingId", "laneId",
)  # fmt: skip
TRACKS_META_COLUMNS = (
    "id", "width", "height", "initialFrame", "finalFrame", "numFrames", "class", "drivingDirection",
    "traveledDistance", "minXVelocity", "maxXVelocity", "meanXVelocity", "minDHW", "minTHW", "minTTC",
    "numLaneChanges",
)  # fmt: skip
RECORDING_META_COLUMNS = (
    "id", "frameRate", "locationId", "speedLimit", "month", "weekDay", "startTime", "duration",
    "totalDrivenDistance", "totalDrivenTime", "numVehicles", "numCars", "numTrucks", "upperLaneMarkings",
    "lowerLaneMarkings",
)  # fmt: skip
PUBLISHED = {
    "tracks": TRACKS_COLUMNS,
    "tracksMeta": TRACKS_META_COLUMNS,
    "recordingMeta": RECORDING_META_COLUMNS,
}
"""The published LevelX columns of each file."""
USED = {
    "tracks": ("frame", "id", "x", "y", "width", "height"),
    "tracksMeta": ("id", "drivingDirection", "class"),
    "recordingMeta": ("id", "frameRate", "upperLaneMarkings", "lowerLaneMarkings"),
}
"""The columns the conversion reads (a file without one of them is refused)."""
RECORDING_INFO = ("locationId", "speedLimit", "duration", "month", "weekDay", "startTime")
"""recordingMeta columns copied into meta.json when present."""
UPPER, LOWER = 1, 2
"""drivingDirection: the upper half drives left (x decreasing), the lower half right."""
MAX_M_VEHICLE_LENGTH = 8.0
"""m: a recording whose median vehicle length is above this is not in metres (a car is ~4.5 m = ~15 ft)."""
MAX_OFF_ROAD = 0.01
"""Largest share of rows whose centre lies more than a lane outside their carriageway's markings."""
_FILE = re.compile(r"^(\d+)_(tracks|tracksMeta|recordingMeta)\.csv$")


class HighdError(ValueError):
    """A highD input that cannot be converted (one-line message naming the file)."""


def find_recordings(raw_dir: Path, ids: list[int] | None = None) -> dict[int, dict[str, Path]]:
    """``{recording id: {"tracks": path, "tracksMeta": path, "recordingMeta": path}}`` of ``raw_dir``."""
    found: dict[int, dict[str, Path]] = {}
    for p in sorted(raw_dir.iterdir()):
        m = _FILE.match(p.name)
        if m and p.is_file():
            found.setdefault(int(m.group(1)), {})[m.group(2)] = p
    if not found:
        raise HighdError(
            f"raw_dir '{raw_dir}' holds no highD recording: expected XX_tracks.csv, XX_tracksMeta.csv and "
            "XX_recordingMeta.csv (the highD data folder)"
        )
    if ids is not None:
        missing = sorted(set(ids) - set(found))
        if missing:
            raise HighdError(
                f"raw_dir '{raw_dir}' has no recording {missing[0]:02d}: it holds {sorted(found)}"
            )
        found = {k: found[k] for k in sorted(set(ids))}
    for rid, files in found.items():
        for kind in PUBLISHED:
            if kind not in files:
                have = next(iter(files.values()))
                raise HighdError(
                    f"'{have}': recording {rid:02d} has no {rid:02d}_{kind}.csv in '{raw_dir}' (every "
                    "recording needs its tracks, tracksMeta and recordingMeta files)"
                )
    return found


# ---------------------------------------------------------------------------------------- reading
@dataclass
class Recording:
    """One recording's rows (sorted by vehicle, then frame) and what the conversion needs of its meta."""

    rid: int
    frame_rate: int
    upper: np.ndarray  # the upper half's lane markings (image y, m), increasing
    lower: np.ndarray
    info: dict
    sha256: dict[str, str]
    names: dict[str, str]
    veh: np.ndarray  # (n,) int64
    frame: np.ndarray  # (n,) int64
    x: np.ndarray
    y: np.ndarray
    width: np.ndarray
    height: np.ndarray
    direction: np.ndarray  # (n,) drivingDirection of each row
    classes: dict[int, str]


def _read_csv(path: Path, kind: str, numeric: tuple[str, ...]):
    import pandas as pd

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise HighdError(f"'{path}': cannot be read ({exc.strerror})") from None
    try:
        df = pd.read_csv(io.BytesIO(data), engine="c")
    except ValueError as exc:  # pandas' parser errors, empty or binary files
        raise HighdError(f"'{path}': not a highD {kind} file ({str(exc).strip().splitlines()[-1]})") from None
    missing = [c for c in USED[kind] if c not in df.columns]
    if missing:
        raise HighdError(
            f"'{path}': no column {', '.join(missing)}: not a highD {kind} file (its columns: "
            f"{', '.join(PUBLISHED[kind])})"
        )
    if df.empty:
        raise HighdError(f"'{path}': no rows")
    for c in numeric:
        if not pd.api.types.is_numeric_dtype(df[c]) or df[c].isna().any():
            raise HighdError(
                f"'{path}': column {c} holds values that are not numbers: not a highD {kind} file"
            )
    return df, hashlib.sha256(data).hexdigest()


def _markings(path: Path, text, name: str) -> np.ndarray:
    try:
        m = np.array([float(v) for v in str(text).split(";") if v.strip()])
    except ValueError:
        m = np.zeros(0)
    if len(m) < 2 or np.any(np.diff(m) <= 0) or not np.all(np.isfinite(m)):
        raise HighdError(
            f"'{path}': {name} '{text}' is not a list of at least 2 increasing positions 'y1;y2;...'"
        )
    return m


def read_recording(rid: int, files: dict[str, Path]) -> Recording:
    """Read and check one recording's three files; ``HighdError`` naming the file on the first problem."""
    rm, sha_r = _read_csv(files["recordingMeta"], "recordingMeta", ("id", "frameRate"))
    tm, sha_m = _read_csv(files["tracksMeta"], "tracksMeta", ("id", "drivingDirection"))
    tr, sha_t = _read_csv(files["tracks"], "tracks", USED["tracks"])
    p = files["recordingMeta"]
    if len(rm) != 1 or int(rm["id"].iloc[0]) != rid:
        raise HighdError(f"'{p}': expected one row with id {rid}, found ids {rm['id'].tolist()[:5]}")
    rate = float(rm["frameRate"].iloc[0])
    if rate != round(rate) or rate < 1:
        raise HighdError(f"'{p}': frameRate {rate} is not a whole number of frames per second")
    upper = _markings(p, rm["upperLaneMarkings"].iloc[0], "upperLaneMarkings")
    lower = _markings(p, rm["lowerLaneMarkings"].iloc[0], "lowerLaneMarkings")
    if upper[-1] > lower[0]:
        raise HighdError(
            f"'{p}': the upper half's markings reach below the lower half's ({upper[-1]} > {lower[0]})"
        )
    info = {
        k: (v.item() if hasattr(v, "item") else v) for k in RECORDING_INFO if k in rm for v in [rm[k].iloc[0]]
    }

    pm = files["tracksMeta"]
    meta_id = tm["id"].to_numpy(np.int64)
    meta_dir = tm["drivingDirection"].to_numpy()
    if len(np.unique(meta_id)) != len(meta_id):
        raise HighdError(f"'{pm}': a track id appears twice")
    if not np.all(np.isin(meta_dir, (UPPER, LOWER))):
        raise HighdError(f"'{pm}': drivingDirection must be {UPPER} (upper half) or {LOWER} (lower half)")

    pt = files["tracks"]
    a = {c: tr[c].to_numpy(np.float64) for c in USED["tracks"]}
    for c in ("frame", "id"):
        if np.any(a[c] != np.round(a[c])):
            raise HighdError(
                f"'{pt}': column {c} holds values that are not whole numbers: not a highD tracks file"
            )
    veh, frame = a["id"].astype(np.int64), a["frame"].astype(np.int64)
    order = np.lexsort((frame, veh))
    veh, frame = veh[order], frame[order]
    same = veh[1:] == veh[:-1]
    if np.any(same & (frame[1:] != frame[:-1] + 1)):
        bad = int(veh[1:][same & (frame[1:] != frame[:-1] + 1)][0])
        raise HighdError(f"'{pt}': the frames of track {bad} are not consecutive (a gap or a repeated frame)")
    pos = np.searchsorted(meta_id, veh, sorter=np.argsort(meta_id))
    ok = pos < len(meta_id)
    sorted_ids = np.sort(meta_id)
    ok[ok] = sorted_ids[pos[ok]] == veh[ok]
    if not ok.all():
        raise HighdError(f"'{pt}': track {int(veh[~ok][0])} has no row in '{pm.name}'")
    dir_sorted = meta_dir[np.argsort(meta_id)]
    direction = dir_sorted[pos].astype(np.int64)
    rec = Recording(
        rid=rid,
        frame_rate=int(rate),
        upper=upper,
        lower=lower,
        info=info,
        sha256={"tracks": sha_t, "tracksMeta": sha_m, "recordingMeta": sha_r},
        names={k: files[k].name for k in PUBLISHED},
        veh=veh,
        frame=frame,
        x=a["x"][order],
        y=a["y"][order],
        width=a["width"][order],
        height=a["height"][order],
        direction=direction,
        classes={int(i): str(c) for i, c in zip(meta_id, tm["class"], strict=True)},
    )
    _check_units(rec, pt)
    return rec


def _check_units(rec: Recording, path: Path) -> None:
    """Metres throughout: vehicle lengths of cars, centres on their carriageway's markings."""
    first = np.r_[True, rec.veh[1:] != rec.veh[:-1]]
    length = float(np.median(rec.width[first]))
    if length > MAX_M_VEHICLE_LENGTH:
        raise HighdError(
            f"'{path}': median vehicle length {length:.2f} is not metres (feet?): highD is in metres"
        )
    yc = rec.y + rec.height / 2
    off = np.zeros(len(yc), dtype=bool)
    for d, m in ((UPPER, rec.upper), (LOWER, rec.lower)):
        lane = float(np.mean(np.diff(m)))
        sel = rec.direction == d
        off[sel] = (yc[sel] < m[0] - lane) | (yc[sel] > m[-1] + lane)
    if off.mean() > MAX_OFF_ROAD:
        raise HighdError(
            f"'{path}': {off.mean():.0%} of the positions lie off their drivingDirection's lane markings in "
            f"'{rec.names['recordingMeta']}' (mixed units, or the meta of another recording?)"
        )


# ---------------------------------------------------------------------------------- normalisation
@dataclass(frozen=True)
class MarkedRoad(Road):
    """A carriageway in the recorder's frame with its lanes between ``markings`` (lateral positions, m,
    increasing, the left edge at 0); lane 0 the rightmost."""

    markings: tuple[float, ...] = (-3.2, 0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.markings) != self.n_lanes + 1 or np.any(np.diff(self.markings) <= 0):
            raise ValueError(f"road: need n_lanes + 1 increasing markings, got {self}")

    @classmethod
    def from_markings(cls, markings: np.ndarray, length: float, speed_limit: float) -> MarkedRoad:
        m = tuple(float(v) for v in markings)
        return cls(
            n_lanes=len(m) - 1,
            lane_width=(m[-1] - m[0]) / (len(m) - 1),
            length=length,
            warmup=0.0,
            speed_limit=speed_limit,
            markings=m,
        )

    @property
    def y_min(self) -> float:
        return self.markings[0]

    @property
    def y_max(self) -> float:
        return self.markings[-1]

    def lane_center(self, lane: int | np.ndarray) -> float | np.ndarray:
        m = np.asarray(self.markings)
        lane = np.asarray(lane)
        return (m[lane] + m[lane + 1]) / 2.0

    @property
    def lane_widths(self) -> tuple[float, ...]:
        return tuple(float(w) for w in np.diff(self.markings))

    def lane_of(self, y: float | np.ndarray) -> int | np.ndarray:
        lane = np.searchsorted(np.asarray(self.markings), np.asarray(y, dtype=float), side="right") - 1
        lane = np.clip(lane, 0, self.n_lanes - 1)
        return int(lane) if lane.ndim == 0 else lane


@dataclass
class Carriageway:
    """One direction of one recording in the recorder's frame, at the target frame rate."""

    rid: int
    direction: int
    ds_id: int
    road: MarkedRoad
    rec: FlowRecording


def ds_id(rid: int, direction: int) -> int:
    return 2 * (rid - 1) + direction


def recorder_frame(rec: Recording) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """Longitudinal front-bumper and lateral centre positions of every 25 Hz row in the recorder's frame
    (module docstring), and each direction's markings in it (increasing, 0 at the left edge)."""
    length = float(np.max(rec.x + rec.width))
    yc = rec.y + rec.height / 2
    upper = rec.direction == UPPER
    lon = np.where(upper, length - rec.x, rec.x + rec.width)
    lat = np.where(upper, yc - rec.upper[-1], rec.lower[0] - yc)
    marks = {UPPER: rec.upper - rec.upper[-1], LOWER: (rec.lower[0] - rec.lower)[::-1]}
    return lon, lat, marks


def resample(veh: np.ndarray, frame: np.ndarray, values: list[np.ndarray], rate: int, target: int):
    """Linear interpolation of per-track ``values`` (rows sorted by vehicle, consecutive frames at ``rate``
    Hz) at every ``target`` Hz frame ``m`` inside each track (time ``m / target``); exact integer frame
    arithmetic. Returns (vehicle, target frame, resampled values)."""
    n = len(veh)
    cut = np.flatnonzero(veh[1:] != veh[:-1]) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, n]
    f0, f1 = frame[starts], frame[ends - 1]
    m0 = -((-f0 * target) // rate)
    m1 = (f1 * target) // rate
    counts = np.maximum(m1 - m0 + 1, 0)
    total = int(counts.sum())
    base = np.repeat(np.cumsum(counts) - counts, counts)
    m = np.repeat(m0, counts) + (np.arange(total) - base)
    num = m * rate
    src_frame, rem = num // target, num % target
    src = np.repeat(starts - f0, counts) + src_frame
    nxt = src + (rem > 0)
    w = rem / target
    out = [v[src] * (1.0 - w) + v[nxt] * w for v in values]
    return np.repeat(veh[starts], counts), m, out


def carriageways(rec: Recording, target_hz: int) -> list[Carriageway]:
    """Both directions of a recording in the recorder's frame, at ``target_hz`` (module docstring)."""
    lon, lat, marks = recorder_frame(rec)
    length = float(np.max(lon)) + 1.0
    speed_limit = float(rec.info.get("speedLimit", -1.0))
    first = np.r_[True, rec.veh[1:] != rec.veh[:-1]]
    length_of = dict(zip(rec.veh[first].tolist(), rec.width[first].tolist(), strict=True))
    out = []
    for d in (UPPER, LOWER):
        sel = rec.direction == d
        if not sel.any():
            continue
        veh, frame, (lo, la) = resample(
            rec.veh[sel], rec.frame[sel], [lon[sel], lat[sel]], rec.frame_rate, target_hz
        )
        if len(veh) == 0:
            continue
        ids = np.unique(veh)
        flow = FlowRecording(
            name=f"{rec.rid:02d}-{'upper' if d == UPPER else 'lower'}",
            frame=frame.astype(np.int64),
            veh=veh.astype(np.int64),
            lat=la,
            lon=lo,
            sumo_ids=[str(int(i)) for i in ids],
            vtypes=[rec.classes.get(int(i), "") for i in ids],
            lengths=np.array([length_of[int(i)] for i in ids]),
        )
        road = MarkedRoad.from_markings(
            marks[d], length=length, speed_limit=speed_limit if speed_limit > 0 else 0.0
        )
        out.append(Carriageway(rec.rid, d, ds_id(rec.rid, d), road, flow))
    return out


# ---------------------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class HighdRules:
    """The conversion's settings (conf/source/highd.yaml)."""

    grid: GridSpec
    labels: LabelSpec
    samples: SampleSpec
    frame_rate_hz: int = 10
    split_by: str = "time"
    split: tuple[float, float, float] = (0.7, 0.1, 0.2)


@dataclass
class CarriagewayTables:
    cw: Carriageway
    traj: np.ndarray
    tracks: dict[tuple[int, int], np.ndarray]
    dropped_vehicles: int


def carriageway_tables(cw: Carriageway, rules: HighdRules) -> CarriagewayTables:
    ft = flow_tables(cw.rec, cw.ds_id, cw.road, rules.grid, rules.labels, rules.samples)
    return CarriagewayTables(cw, ft.traj, ft.tracks, ft.dropped_vehicles)


def _round_half_up(x: float) -> int:
    return int(np.floor(x + 0.5))


def split_assignment(tables: list[CarriagewayTables], rules: HighdRules) -> tuple[dict, dict]:
    """``{(dsId, vehId): split}`` of every vehicle that is a sample of a split, and what the cuts were."""
    f_train, f_val, _ = rules.split
    out: dict[tuple[int, int], str] = {}
    rids = sorted({t.cw.rid for t in tables})
    if rules.split_by == "recording":
        n = len(rids)
        b1, b2 = _round_half_up(f_train * n), _round_half_up((f_train + f_val) * n)
        groups = {"train": rids[:b1], "val": rids[b1:b2], "test": rids[b2:]}
        for name, g in groups.items():
            if not g:
                raise HighdError(
                    f"split.by=recording: {n} recording(s) leave the {name} split empty; convert at least "
                    f"{_min_recordings(rules.split)} recordings, or split.by=time"
                )
        which = {r: name for name, g in groups.items() for r in g}
        for t in tables:
            for key in t.tracks:
                out[key] = which[t.cw.rid]
        return out, {"by": "recording", "recordings": groups}
    cuts = {}
    for rid in rids:
        frames = np.concatenate([trk[0] for t in tables if t.cw.rid == rid for trk in t.tracks.values()])
        lo, hi = float(frames.min()), float(frames.max())
        cuts[rid] = (lo + f_train * (hi - lo), lo + (f_train + f_val) * (hi - lo))
    for t in tables:
        c1, c2 = cuts[t.cw.rid]
        for key, trk in t.tracks.items():
            first, last = trk[0, 0], trk[0, -1]
            if last < c1:
                out[key] = "train"
            elif first >= c1 and last < c2:
                out[key] = "val"
            elif first >= c2:
                out[key] = "test"
    return out, {"by": "time", "frame_cuts": {f"{r:02d}": [round(c, 1) for c in cuts[r]] for r in rids}}


def _min_recordings(fractions: tuple[float, float, float]) -> int:
    for n in range(3, 1000):
        b1 = _round_half_up(fractions[0] * n)
        b2 = _round_half_up((fractions[0] + fractions[1]) * n)
        if 0 < b1 < b2 < n:
            return n
    return 1000


def split_tables(tables: list[CarriagewayTables], rules: HighdRules) -> tuple[dict[str, SplitData], dict]:
    """Each split's rows (its vehicles') and tracks (its vehicles' and every neighbour its grids name)."""
    which, info = split_assignment(tables, rules)
    parts: dict[str, list] = {"train": [], "val": [], "test": []}
    for t in tables:
        ids, inverse = np.unique(t.traj[:, 1].astype(np.int64), return_inverse=True)
        keys = np.array([which.get((t.cw.ds_id, int(v)), "") for v in ids], dtype=object)[inverse.reshape(-1)]
        for name in parts:
            rows = t.traj[keys == name]
            needed = np.union1d(rows[:, 1], rows[:, 8:].ravel()).astype(np.int64)
            needed = needed[needed > 0]
            parts[name].append((rows, {(t.cw.ds_id, int(v)): t.tracks[(t.cw.ds_id, int(v))] for v in needed}))
    out = {}
    width = 8 + rules.grid.size
    for name, items in parts.items():
        traj = np.vstack([r for r, _ in items]) if items else np.zeros((0, width))
        tracks: dict = {}
        for _, trk in items:
            tracks.update(trk)
        out[name] = SplitData(traj.reshape(-1, width), Tracks.from_dict(tracks))
    n_samples = {s: len({k for k, v in which.items() if v == s}) for s in parts}
    info["vehicles"] = n_samples
    info["vehicles_in_no_split"] = sum(len(t.tracks) for t in tables) - len(which)
    return out, info
