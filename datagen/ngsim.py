"""Raw NGSIM US-101 and I-80 trajectories to the tables of the reference preprocessing (Deo & Trivedi 2018,
``preprocess_data.m`` of their conv-social-pooling code), vectorised.

Input: the trajectory text files as distributed (18 whitespace-separated columns, feet, 10 Hz), one
dataset (``dsId``) per period in the reference's order (:data:`PERIODS`), or the same rows in the U.S. DOT
data portal's CSV (:mod:`datagen.ngsim_portal`, every period in one file). The reference's rules:

- rows: every row of a file is a sample candidate ``[dsId, Vehicle_ID, Frame_ID, Local_X, Local_Y,
  Lane_ID]``; a vehicle's track is its rows in file order.
- lanes: on US-101 every lane id from 6 on (auxiliary lane 6, on-ramp 7, off-ramp 8) becomes 6; I-80's
  ids are kept (its on-ramp, lane 7, too).
- lateral maneuver (:func:`datagen.labels.lateral_labels`, ``left_step = -1``): the lane 40 rows ahead and
  behind in the track against the row's own; a higher id is a right change (3), a lower id a left change
  (2), the right change winning when both occur.
- longitudinal maneuver (:func:`datagen.labels.longitudinal_labels` with ``speed_ratio``): braking (2) if
  ``v_fut / v_hist < 0.8``, the mean speeds over the next 50 and the past 30 rows of the track.
- a row whose vehicle has several rows at its frame takes the labels of the first of them.
- social grid (:func:`datagen.grid.social_grid`, 3 x 13 cells of 15 ft): every row of the frame in the
  lanes id - 1 (left), id and id + 1 (right) within +-90 ft; when two round into one cell, the later row of
  the file wins.
- split per dataset by vehicle id: train ``id <= round(0.7 max id)``, val ``id <= round(0.8 max id)``, test
  the rest; each split's tracks hold its own vehicles only (a neighbour from another split has no track
  there, and the data loader leaves it out).
- edge filter: a row is kept when its track's 31st frame is at most its frame and the track's last frame
  is after its frame + 1 (3 s of history, and the next frames).

Where this differs from the reference, on purpose: values stay float64 (the reference casts to single);
the target is kept out of its own lane's cells by its id (the reference: by the offset 0); a track of
fewer than 31 rows gives no samples (the reference stops there with an index error).
"""

from __future__ import annotations

import hashlib
import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.dataset import N_TRAJ_META, Tracks
from datagen.grid import GridSpec, frame_grids
from datagen.labels import LabelSpec, lateral_labels, longitudinal_labels

COLUMNS = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X", "Global_Y",
    "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding", "Following",
    "Space_Headway", "Time_Headway",
)  # fmt: skip
"""The 18 columns of a raw NGSIM trajectory file, in order (feet, feet per second, milliseconds)."""
MIN_FT_VEHICLE_LENGTH = 8.0
"""ft: a file whose median ``v_Length`` is below this is in metres (a car is ~15 ft = ~4.5 m long)."""
FRAME_RATE_HZ = 10.0
"""NGSIM's frame rate (Hz)."""
SITE_TIME_ZONE = "America/Los_Angeles"
"""The time zone of both sites' clock times (the periods' windows)."""
PERIOD_MINUTES = 15
"""min: the length of each period's window."""


class NgsimError(ValueError):
    """A raw NGSIM input that cannot be converted (one-line message naming the file)."""


@dataclass(frozen=True)
class Period:
    """One of the six recorded periods; ``ds_id`` is its place in the reference's order."""

    ds_id: int
    key: str
    road: str
    distributed: str
    """The file's name as distributed; the reference renames it ``<key>.txt``."""
    location: str
    """The site's name in the data portal's ``location`` column."""
    start: str
    """The window's start, local time of the site (:data:`SITE_TIME_ZONE`); it lasts :data:`PERIOD_MINUTES`."""

    @property
    def names(self) -> tuple[str, str]:
        return (self.distributed, f"{self.key}.txt")


PERIODS = (
    Period(1, "us101-0750-0805", "us101", "trajectories-0750am-0805am.txt", "us-101", "2005-06-15T07:50"),
    Period(2, "us101-0805-0820", "us101", "trajectories-0805am-0820am.txt", "us-101", "2005-06-15T08:05"),
    Period(3, "us101-0820-0835", "us101", "trajectories-0820am-0835am.txt", "us-101", "2005-06-15T08:20"),
    Period(4, "i80-1600-1615", "i80", "trajectories-0400-0415.txt", "i-80", "2005-04-13T16:00"),
    Period(5, "i80-1700-1715", "i80", "trajectories-0500-0515.txt", "i-80", "2005-04-13T17:00"),
    Period(6, "i80-1715-1730", "i80", "trajectories-0515-0530.txt", "i-80", "2005-04-13T17:15"),
)


def expected_names() -> str:
    return ", ".join(f"{p.distributed} or {p.names[1]}" for p in PERIODS)


def period_of(name: str) -> Period | None:
    for p in PERIODS:
        if name in p.names:
            return p
    return None


def find_files(raw_dir: Path, names: list[str] | None = None) -> tuple[list[tuple[Period, Path]], list[Path]]:
    """The text files of periods in ``raw_dir`` (in dsId order) and its data portal CSVs
    (:data:`datagen.ngsim_portal.SUFFIXES`): every such file there, or the files ``names``."""
    from datagen.ngsim_portal import SUFFIXES, is_portal_file

    if names is None:
        paths = sorted(
            p for p in raw_dir.iterdir() if p.is_file() and (p.suffix.lower() == ".txt" or is_portal_file(p))
        )
        if not paths:
            raise NgsimError(
                f"raw_dir '{raw_dir}' holds no NGSIM trajectory file: expected the data portal's CSV "
                f"({', '.join('*' + s for s in SUFFIXES)}) or the text files {expected_names()}"
            )
    else:
        paths = [raw_dir / n for n in names]
        for p in paths:
            if not p.is_file():
                raise NgsimError(f"'{p}' does not exist (source.files names files in raw_dir)")
    found: dict[int, tuple[Period, Path]] = {}
    portal = []
    for path in paths:
        if is_portal_file(path):
            portal.append(path)
            continue
        period = period_of(path.name)
        if period is None:
            raise NgsimError(
                f"'{path}': not an NGSIM US-101 / I-80 trajectory file name; expected the data portal's CSV "
                f"(*.csv, *.csv.gz, *.zip) or {expected_names()}"
            )
        if period.ds_id in found:
            raise NgsimError(
                f"'{path}' and '{found[period.ds_id][1]}' are both period {period.key}: keep one"
            )
        found[period.ds_id] = (period, path)
    return [found[k] for k in sorted(found)], portal


# ---------------------------------------------------------------------------------------- reading
@dataclass
class NgsimFile:
    """The columns of one raw file the reference uses, in file order."""

    period: Period
    path: Path
    sha256: str
    veh: np.ndarray  # (n,) int64 Vehicle_ID
    frame: np.ndarray  # (n,) int64 Frame_ID
    local_x: np.ndarray  # (n,) ft, lateral, growing to the right
    local_y: np.ndarray  # (n,) ft, longitudinal position of the front bumper
    lane: np.ndarray  # (n,) int64 Lane_ID, 1 = leftmost
    length: np.ndarray | None = None  # (n,) ft v_Length (the closed loop's replay places vehicles of it)
    width: np.ndarray | None = None  # (n,) ft v_Width (None: the data portal's CSV read without it)


_NUMBER = re.compile(rb"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def read_file(period: Period, path: Path) -> NgsimFile:
    """Read and check one raw trajectory file; ``NgsimError`` (one line, naming the file) if it is not one."""
    import pandas as pd

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise NgsimError(f"'{path}': cannot be read ({exc.strerror})") from None
    digest = hashlib.sha256(data).hexdigest()
    first = data[: data.find(b"\n") if b"\n" in data else len(data)].split()
    if not first:
        raise NgsimError(
            f"'{path}': empty first line, not an NGSIM trajectory file (18 columns {', '.join(COLUMNS)})"
        )
    header = not all(_NUMBER.match(t) for t in first)
    if header and [t.decode(errors="replace").lower() for t in first] != [c.lower() for c in COLUMNS]:
        hint = "; it looks like the data portal's CSV: give it a .csv name" if b"," in data[:4096] else ""
        raise NgsimError(
            f"'{path}': line 1 is neither NGSIM trajectory data nor its header: expected 18 "
            f"whitespace-separated numbers ({' '.join(COLUMNS)}){hint}"
        )
    if not header and len(first) != len(COLUMNS):
        raise NgsimError(
            f"'{path}': line 1 has {len(first)} columns, expected the 18 of NGSIM ({' '.join(COLUMNS)})"
        )
    try:
        df = pd.read_csv(
            io.BytesIO(data),
            sep=r"\s+",
            header=None,
            names=list(COLUMNS),
            skiprows=int(header),
            dtype=np.float64,
            engine="c",
        )
    except pd.errors.ParserError as exc:
        raise NgsimError(f"'{path}': not the NGSIM format: {str(exc).strip().splitlines()[-1]}") from None
    except (ValueError, TypeError) as exc:
        raise NgsimError(f"'{path}': a value is not a number ({str(exc).splitlines()[0]})") from None
    if df.empty:
        raise NgsimError(f"'{path}': no trajectory rows")
    a = df.to_numpy()
    bad = np.flatnonzero(np.isnan(a).any(axis=1))
    if len(bad):
        raise NgsimError(
            f"'{path}': line {bad[0] + 1 + int(header)} has fewer than the 18 columns of NGSIM "
            f"({len(bad)} such lines)"
        )
    cols = {c: a[:, i] for i, c in enumerate(COLUMNS)}
    for c in ("Vehicle_ID", "Frame_ID", "Lane_ID"):
        v = cols[c]
        if np.any(v != np.round(v)) or v.min() < 0:
            raise NgsimError(
                f"'{path}': {c} holds values that are not whole non-negative numbers: not NGSIM data"
            )
    length = float(np.median(cols["v_Length"]))
    if length < MIN_FT_VEHICLE_LENGTH:
        raise NgsimError(
            f"'{path}': median vehicle length {length:.2f} looks like metres; the raw NGSIM files are in "
            "feet (convert them back, or leave this file out)"
        )
    return NgsimFile(
        period=period,
        path=path,
        sha256=digest,
        veh=cols["Vehicle_ID"].astype(np.int64),
        frame=cols["Frame_ID"].astype(np.int64),
        local_x=cols["Local_X"],
        local_y=cols["Local_Y"],
        lane=cols["Lane_ID"].astype(np.int64),
        length=cols["v_Length"],
        width=cols["v_Width"],
    )


# ---------------------------------------------------------------------------------------- the rules
@dataclass(frozen=True)
class ReferenceRules:
    """The reference preprocessing's settings (conf/source/ngsim.yaml)."""

    grid: GridSpec
    labels: LabelSpec
    merged_lanes: dict[str, int]
    """Per road: every lane id from this one on becomes it (US-101: 6)."""
    history_frames: int = 30
    """Edge filter: a row's frame must be at least its track's frame at index ``history_frames``."""
    future_frames: int = 1
    """Edge filter: the track's last frame must be after the row's frame + ``future_frames``."""
    split_ids: tuple[float, float] = (0.7, 0.8)
    """Vehicle-id thresholds of train and val as fractions of the dataset's largest id."""


@dataclass
class PeriodTables:
    """One period's kept rows (file order) and every vehicle's track (vehicles ascending)."""

    ds_id: int
    traj: np.ndarray  # (rows, 8 + 3 G)
    track_veh: np.ndarray  # (V,) vehicle ids, ascending
    track_length: np.ndarray  # (V,)
    track_data: np.ndarray  # (3, n) frame, Local_X, Local_Y; the tracks one after the other
    max_id: int
    n_rows: int


def mround(x: np.ndarray | float) -> np.ndarray:
    """MATLAB's ``round`` (half away from zero)."""
    x = np.asarray(x, dtype=np.float64)
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def merged_lanes(f: NgsimFile, rules: ReferenceRules) -> np.ndarray:
    top = rules.merged_lanes.get(f.period.road)
    return f.lane if top is None else np.minimum(f.lane, top)


def period_tables(f: NgsimFile, rules: ReferenceRules, progress: bool = False) -> PeriodTables:
    """Labels, edge filter and social grids of one period, by the reference's rules (module docstring)."""
    veh, frame, x, y = f.veh, f.frame, f.local_x, f.local_y
    lane = merged_lanes(f, rules)
    n = len(veh)
    order = np.argsort(veh, kind="stable")  # tracks: a vehicle's rows in file order
    v_s, f_s, lane_s, y_s = veh[order], frame[order], lane[order], y[order]
    cut = np.flatnonzero(np.diff(v_s)) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, n]
    # the first row of the track at each row's frame (the reference's ``ind(1)``), as a sorted position
    _, first, inverse = np.unique(v_s * (1 << 32) + f_s, return_index=True, return_inverse=True)
    first_pos = first[inverse.reshape(-1)]
    lat_s = np.empty(n, dtype=np.int64)
    lon_s = np.empty(n, dtype=np.int64)
    for s, e in zip(starts, ends, strict=True):
        lat_s[s:e] = lateral_labels(lane_s[s:e], rules.labels, left_step=rules.grid.left_step)
        lon_s[s:e] = longitudinal_labels(y_s[s:e], rules.labels, speed_ratio=True)
    length = ends - starts
    track = np.repeat(np.arange(len(starts)), length)
    h = rules.history_frames
    hist_frame = np.where(length > h, f_s[np.minimum(starts + h, n - 1)], np.iinfo(np.int64).max)
    keep_s = (hist_frame[track] <= f_s) & (f_s[ends - 1][track] > f_s + rules.future_frames)
    keep = np.empty(n, dtype=bool)
    keep[order] = keep_s
    lat = np.empty(n, dtype=np.int64)
    lat[order] = lat_s[first_pos]
    lon = np.empty(n, dtype=np.int64)
    lon[order] = lon_s[first_pos]

    rows = np.flatnonzero(keep)
    traj = np.zeros((len(rows), N_TRAJ_META + rules.grid.size))
    traj[:, :N_TRAJ_META] = np.column_stack(
        [
            np.full(len(rows), f.period.ds_id),
            veh[rows],
            frame[rows],
            x[rows],
            y[rows],
            lane[rows],
            lat[rows],
            lon[rows],
        ]
    )
    # Social grids among every row of the row's frame; the later file row wins a shared cell.
    traj[:, N_TRAJ_META:] = frame_grids(
        frame, lane, y, veh, rules.grid, rows, progress=progress, desc=f"{f.period.key:>15}"
    )
    return PeriodTables(
        ds_id=f.period.ds_id,
        traj=traj,
        track_veh=v_s[starts],
        track_length=length.astype(np.int64),
        track_data=np.vstack([f_s.astype(np.float64), x[order], y_s]),
        max_id=int(veh.max()),
        n_rows=n,
    )


def split_ids(max_id: int, rules: ReferenceRules) -> tuple[int, int]:
    """The reference's vehicle-id thresholds ``(round(0.7 max), round(0.8 max))`` of one dataset."""
    a, b = mround(np.array(rules.split_ids) * max_id)
    return int(a), int(b)


def split_period(p: PeriodTables, rules: ReferenceRules) -> dict[str, tuple[np.ndarray, Tracks]]:
    """Train / val / test of one period by the reference's vehicle-id thresholds: each split's rows of
    ``p.traj`` (a mask) and its tracks, those of its own vehicles only."""
    ul1, ul2 = split_ids(p.max_id, rules)
    row_veh = p.traj[:, 1]
    col_track = np.repeat(np.arange(len(p.track_veh)), p.track_length)
    out = {}
    for name, lo, hi in (("train", -np.inf, ul1), ("val", ul1, ul2), ("test", ul2, np.inf)):
        sel = (p.track_veh > lo) & (p.track_veh <= hi)
        length = p.track_length[sel]
        tracks = Tracks(
            keys=np.column_stack([np.full(int(sel.sum()), p.ds_id), p.track_veh[sel]])
            .astype(np.int64)
            .reshape(-1, 2),
            start=np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64),
            length=length,
            data=p.track_data[:, sel[col_track]],
        )
        out[name] = ((row_veh > lo) & (row_veh <= hi), tracks)
    return out


def concat_tracks(parts: list[Tracks]) -> Tracks:
    """The periods' tracks of one split one after the other (in dsId order, as the reference concatenates
    them)."""
    length = np.concatenate([t.length for t in parts]).astype(np.int64)
    return Tracks(
        keys=np.vstack([t.keys for t in parts]).astype(np.int64).reshape(-1, 2),
        start=np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64),
        length=length,
        data=np.concatenate([t.data for t in parts], axis=1),
    )
