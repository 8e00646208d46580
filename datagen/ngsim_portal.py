"""NGSIM as the U.S. DOT data portal serves it: one CSV of every location and period
(``Next_Generation_Simulation__NGSIM__Vehicle_Trajectories_and_Supporting_Data.csv``), a filtered export
of it (one location), or a compressed copy (``.csv.gz``, ``.zip``), read in chunks so the 1.5 GB file
converts in bounded memory.

The layout: comma-separated, a header of :data:`COLUMNS` (any case), ``NA`` in the fields only the
arterials have, the column ``location`` naming the site. What becomes of the rows:

- locations: the rows of ``us-101`` and ``i-80`` are kept; every other location (the arterials
  ``lankershim`` and ``peachtree``) is counted and skipped.
- duplicates: a row equal to an earlier row of the file in every column (the portal's file repeats some)
  is dropped and counted.
- periods: vehicle ids restart in every period, so a vehicle is the rows of one location and id whose
  ``global_time`` (ms since the epoch) follow each other with gaps of at most :data:`TRACK_GAP_S`; it
  belongs to the period (:data:`datagen.ngsim.PERIODS`, windows in the site's local time) in whose window
  its first row lies, or, failing that, whose window starts at most :data:`WINDOW_MARGIN_S` after it.
  Rows of a vehicle first seen outside every window are counted and skipped.
- order: each period's rows are put in the order of the distributed text files (by vehicle, then frame,
  the file order kept among equal pairs), and from there follow the text files' rules
  (:mod:`datagen.ngsim`): a text file and the same rows in this layout convert to the same tables.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

from datagen.ngsim import (
    MIN_FT_VEHICLE_LENGTH,
    PERIOD_MINUTES,
    PERIODS,
    SITE_TIME_ZONE,
    NgsimError,
    NgsimFile,
    Period,
)

COLUMNS = (
    "vehicle_id", "frame_id", "total_frames", "global_time", "local_x", "local_y", "global_x", "global_y",
    "v_length", "v_width", "v_class", "v_vel", "v_acc", "lane_id", "o_zone", "d_zone", "int_id",
    "section_id", "direction", "movement", "preceding", "following", "space_headway", "time_headway",
    "location",
)  # fmt: skip
"""The 25 columns of the portal's CSV (its header may write them in any case)."""
REQUIRED = ("vehicle_id", "frame_id", "global_time", "local_x", "local_y", "v_length", "lane_id")
"""The columns a kept row must have a value in (the others may be ``NA``)."""
SUFFIXES = (".csv", ".csv.gz", ".zip")
"""File names the converter reads as the portal's layout (a ``.zip`` holds the one CSV)."""
CHUNK_ROWS = 500_000
"""rows read at once (~100 MB of parsed columns): bounds the memory of reading a file of any size."""
TRACK_GAP_S = 60.0
"""s: two rows of one location and vehicle id further apart in time are two vehicles (ids restart in
every period; a vehicle's rows are 0.1 s apart)."""
WINDOW_MARGIN_S = 120.0
"""s: a vehicle first seen up to this long before a period's window belongs to it (the distributed files
start a few seconds before their nominal times, e.g. US-101's at 07:49:40)."""
MS_PER_S = 1000.0
"""``global_time`` is in milliseconds."""


def is_portal_file(path: Path) -> bool:
    return path.name.lower().endswith(SUFFIXES)


def window_ms(period: Period) -> tuple[int, int]:
    """The period's window ``[start, end)`` in ms since the epoch (its start in the site's local time)."""
    start = datetime.fromisoformat(period.start).replace(tzinfo=ZoneInfo(SITE_TIME_ZONE))
    t0 = int(start.timestamp() * MS_PER_S)
    return t0, t0 + int(PERIOD_MINUTES * 60 * MS_PER_S)


@dataclass
class PortalFile:
    """The kept rows of one portal file, each with its period, in file order (duplicates dropped)."""

    path: Path
    sha256: str
    rows: int
    """data rows in the file."""
    duplicates: int
    skipped: dict[str, int]
    """rows of each location that is not converted (the arterials)."""
    outside: int
    """rows of kept locations whose vehicle is first seen outside every period's window."""
    ds: np.ndarray  # (n,) dsId of each kept row
    veh: np.ndarray
    frame: np.ndarray
    local_x: np.ndarray
    local_y: np.ndarray
    lane: np.ndarray
    length: np.ndarray
    periods: list[Period] = field(default_factory=list)

    def period_file(self, period: Period) -> NgsimFile:
        """One period's rows as a text file holds them (by vehicle, then frame); checked as
        :func:`datagen.ngsim.read_file` checks a text file."""
        rows = np.flatnonzero(self.ds == period.ds_id)
        rows = rows[np.lexsort((self.frame[rows], self.veh[rows]))]
        length = float(np.median(self.length[rows]))
        if length < MIN_FT_VEHICLE_LENGTH:
            raise NgsimError(
                f"'{self.path}': period {period.key}: median vehicle length {length:.2f} looks like metres; "
                "the NGSIM data are in feet"
            )
        return NgsimFile(
            period=period,
            path=self.path,
            sha256=self.sha256,
            veh=self.veh[rows].astype(np.int64),
            frame=self.frame[rows].astype(np.int64),
            local_x=self.local_x[rows],
            local_y=self.local_y[rows],
            lane=self.lane[rows].astype(np.int64),
            length=self.length[rows].astype(np.float64),
        )

    def describe(self) -> dict:
        return {
            "file": self.path.name,
            "sha256": self.sha256,
            "rows": self.rows,
            "duplicates_dropped": self.duplicates,
            "skipped_locations": dict(sorted(self.skipped.items())),
            "outside_periods": self.outside,
            "periods": [p.key for p in self.periods],
        }


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _header(path: Path) -> dict[str, str]:
    """The file's column names by their lower-case name; ``NgsimError`` if a column is missing."""
    import pandas as pd

    try:
        names = list(pd.read_csv(path, nrows=0).columns)
    except (ValueError, OSError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise NgsimError(f"'{path}': not a readable CSV ({str(exc).strip().splitlines()[0]})") from None
    by_lower = {str(n).strip().lower(): n for n in names}
    missing = [c for c in COLUMNS if c not in by_lower]
    if missing:
        raise NgsimError(
            f"'{path}': not the NGSIM data portal's CSV: no column {', '.join(missing)} (its header has the 25 "
            f"columns {', '.join(COLUMNS)}, in any case)"
        )
    return {c: by_lower[c] for c in COLUMNS}


def read_portal(path: Path) -> PortalFile:
    """Read one portal file in chunks of :data:`CHUNK_ROWS` rows; ``NgsimError`` (one line naming the file)
    if it is not the portal's layout or holds no US-101 / I-80 rows."""
    import pandas as pd

    names = _header(path)
    kept_locations = {loc: i for i, loc in enumerate(dict.fromkeys(p.location for p in PERIODS))}
    dtype = {names[c]: ("category" if c == "location" else np.float64) for c in COLUMNS}
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("loc", *REQUIRED, "hash")}
    skipped: dict[str, int] = {}
    n_rows = 0
    try:
        reader = pd.read_csv(
            path, usecols=list(names.values()), dtype=dtype, chunksize=CHUNK_ROWS, engine="c"
        )
        for chunk in reader:
            n_rows += len(chunk)
            # the location's few distinct names, normalised once per chunk; -1: not kept
            raw = chunk[names["location"]].cat
            labels = [str(c).strip().lower() for c in raw.categories] + ["(none)"]
            code_of = np.array([kept_locations.get(lb, -1) for lb in labels], dtype=np.int8)
            cats = raw.codes.to_numpy().astype(np.int64) % len(labels)  # NA (-1) -> "(none)"
            loc = code_of[cats]
            keep = loc >= 0
            for i, count in enumerate(np.bincount(cats[~keep], minlength=len(labels))):
                if count:
                    skipped[labels[i]] = skipped.get(labels[i], 0) + int(count)
            kept = chunk[keep]
            if not len(kept):
                continue
            for c, v in _required_values(path, kept, names, labels, cats[keep]).items():
                parts[c].append(v)
            parts["loc"].append(loc[keep])
            parts["hash"].append(pd.util.hash_pandas_object(kept, index=False).to_numpy())
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        if isinstance(exc, NgsimError):
            raise
        raise NgsimError(
            f"'{path}': not the NGSIM portal's layout: {str(exc).strip().splitlines()[-1]}"
        ) from None
    if not parts["loc"]:
        found = ", ".join(f"{k} {v}" for k, v in sorted(skipped.items())) or "none"
        raise NgsimError(
            f"'{path}': no rows of us-101 or i-80 (rows by location: {found}); the converter takes the "
            "freeway periods: export them from the portal (location us-101 or i-80)"
        )
    cols = {k: np.concatenate(v) for k, v in parts.items()}
    del parts
    # duplicates: the first of equal rows stays
    _, first = np.unique(cols.pop("hash"), return_index=True)
    first.sort()
    duplicates = len(cols["loc"]) - len(first)
    if duplicates:
        cols = {k: v[first] for k, v in cols.items()}
    del first
    ds = _periods(cols["loc"], cols["vehicle_id"], cols["global_time"].astype(np.int64), kept_locations)
    outside = int(np.sum(ds == 0))
    periods = [p for p in PERIODS if np.any(ds == p.ds_id)]
    if not periods:
        raise NgsimError(
            f"'{path}': none of its {len(ds)} US-101 / I-80 rows lies in the six periods' windows "
            f"({', '.join(p.key for p in PERIODS)}, local time {SITE_TIME_ZONE}): global_time is not NGSIM's"
        )
    return PortalFile(
        path=path,
        sha256=_sha256(path),
        rows=n_rows,
        duplicates=duplicates,
        skipped=skipped,
        outside=outside,
        ds=ds,
        veh=cols["vehicle_id"].astype(np.int32),
        frame=cols["frame_id"].astype(np.int32),
        local_x=cols["local_x"],
        local_y=cols["local_y"],
        lane=cols["lane_id"].astype(np.int32),
        length=cols["v_length"].astype(np.float32),
        periods=periods,
    )


def _required_values(
    path: Path, kept, names: dict[str, str], labels: list[str], codes: np.ndarray
) -> dict[str, np.ndarray]:
    """The :data:`REQUIRED` columns of a chunk's kept rows; ``NgsimError`` (one line, with the line number
    and the row's location, ``labels[codes[row]]``) for a missing value or an id that is not a whole
    non-negative number."""
    out = {}
    for c in REQUIRED:
        v = kept[names[c]].to_numpy()
        bad = np.flatnonzero(np.isnan(v))
        if len(bad):
            raise NgsimError(
                f"'{path}': line {int(kept.index[bad[0]]) + 2} ({labels[codes[bad[0]]]}) has no "
                f"{c}: every US-101 / I-80 row needs {', '.join(REQUIRED)}"
            )
        if c in ("vehicle_id", "frame_id", "lane_id") and (np.any(v != np.round(v)) or v.min() < 0):
            raise NgsimError(f"'{path}': {c} holds values that are not whole non-negative numbers: not NGSIM data")
        out[c] = v
    return out


def _periods(loc: np.ndarray, veh: np.ndarray, t_ms: np.ndarray, codes: dict[str, int]) -> np.ndarray:
    """The dsId of each row (0: outside every window) by its vehicle's first row (module docstring)."""
    order = np.lexsort((t_ms, veh, loc))
    loc_s, veh_s, t_s = loc[order], veh[order], t_ms[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = (loc_s[1:] != loc_s[:-1]) | (veh_s[1:] != veh_s[:-1]) | (np.diff(t_s) > TRACK_GAP_S * MS_PER_S)
    starts = np.flatnonzero(new)
    t0, loc0 = t_s[starts], loc_s[starts]
    ds_run = np.zeros(len(starts), dtype=np.int8)
    windows = [(p, codes[p.location], *window_ms(p)) for p in PERIODS]
    for p, code, a, b in windows:
        ds_run[(loc0 == code) & (t0 >= a) & (t0 < b)] = p.ds_id
    for p, code, a, _ in windows:
        early = (ds_run == 0) & (loc0 == code) & (t0 >= a - WINDOW_MARGIN_S * MS_PER_S) & (t0 < a)
        ds_run[early] = p.ds_id
    ds = np.empty(len(order), dtype=np.int8)
    ds[order] = np.repeat(ds_run, np.diff(np.r_[starts, len(order)]))
    return ds
