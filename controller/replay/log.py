"""A recording as the closed loop replays it: every vehicle's track at 0.1 s frames in the project's frame
(datagen/road.py: x the front bumper along the direction of travel, y the centre, left positive, the road's
left edge at 0 and its lanes at negative y, lane 0 the rightmost), with the road its lanes make.

- highD (:func:`highd_logs`): one log per carriageway (recording, drivingDirection), the converter's frame
  and 10 Hz resampling (:func:`datagen.highd.carriageways`), the lanes between the recording's markings
  (``upperLaneMarkings`` / ``lowerLaneMarkings`` of ``XX_recordingMeta.csv``).
- NGSIM US-101 / I-80 (:func:`ngsim_logs`): one log per period, feet to metres, ``Local_Y`` the front
  bumper, ``y = -Local_X`` (``Local_X`` is measured from the left edge to the right); straight lanes of
  the recorded widths: each lane's centre is the median ``Local_X`` of its rows (lane ids merged as the
  converter merges them, conf/source/ngsim.yaml), the lane lines lie midway between neighbouring centres,
  the right edge as far beyond the last centre as the line before it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen import highd, ngsim
from datagen.dataset import UNIT_TO_M
from datagen.highd import MarkedRoad

FRAME_RATE_HZ = 10
"""Hz: the replay's frames, the closed loop's 0.1 s step."""


class ReplayError(ValueError):
    """A recording that cannot be replayed (one line, naming the file or the setting)."""


@dataclass(frozen=True)
class Track:
    """One recorded vehicle: its front bumper ``lon`` and centre ``lat`` (m) at the frames
    ``first .. first + len(lon) - 1`` (every 0.1 s, no gaps), its length and width (m) and class."""

    vid: str
    first: int
    lon: np.ndarray
    lat: np.ndarray
    length: float
    width: float
    kind: str = ""

    @property
    def last(self) -> int:
        return self.first + len(self.lon) - 1

    def covers(self, frame: int) -> bool:
        return self.first <= frame <= self.last

    def at(self, frame: int) -> tuple[float, float]:
        """(lon, lat) at ``frame`` (m)."""
        i = frame - self.first
        return float(self.lon[i]), float(self.lat[i])

    def speed(self, frame: int) -> float:
        """m/s at ``frame``: the central difference of the positions (one-sided at the track's ends)."""
        i = frame - self.first
        if len(self.lon) < 2:
            return 0.0
        a, b = max(i - 1, 0), min(i + 1, len(self.lon) - 1)
        return float(np.hypot(self.lon[b] - self.lon[a], self.lat[b] - self.lat[a]) * FRAME_RATE_HZ / (b - a))

    def yaw(self, frame: int) -> float:
        """rad, the heading of the motion at ``frame`` (0 along +x, left positive)."""
        i = frame - self.first
        if len(self.lon) < 2:
            return 0.0
        a, b = max(i - 1, 0), min(i + 1, len(self.lon) - 1)
        return float(np.arctan2(self.lat[b] - self.lat[a], self.lon[b] - self.lon[a]))


@dataclass(frozen=True)
class ReplayLog:
    """One replayable stretch of road: ``name`` (e.g. ``highd01-lower``), its ``road`` (the lanes; x from
    0 to ``road.length``) and ``tracks`` by vehicle id (the recording's ids as strings)."""

    name: str
    road: MarkedRoad
    tracks: dict[str, Track]
    source: str

    def present(self, frame: int) -> list[Track]:
        return [t for t in self.tracks.values() if t.covers(frame)]

    @property
    def first_frame(self) -> int:
        return min(t.first for t in self.tracks.values())

    @property
    def start_x(self) -> float:
        """m: the smallest rear-bumper position of the log (the network starts before it)."""
        return min(float(np.min(t.lon)) - t.length for t in self.tracks.values())


def _tracks(veh: np.ndarray, frame: np.ndarray, lon: np.ndarray, lat: np.ndarray, size: dict, kinds: dict):
    """Per vehicle (rows sorted by vehicle, then frame), its :class:`Track`; a frame missing inside a
    track is interpolated linearly from its neighbours."""
    out = {}
    cut = np.flatnonzero(veh[1:] != veh[:-1]) + 1
    for s, e in zip(np.r_[0, cut], np.r_[cut, len(veh)], strict=True):
        v, f = int(veh[s]), frame[s:e]
        full = np.arange(f[0], f[-1] + 1)
        length, width = size[v]
        out[str(v)] = Track(
            vid=str(v),
            first=int(f[0]),
            lon=np.interp(full, f, lon[s:e]),
            lat=np.interp(full, f, lat[s:e]),
            length=float(length),
            width=float(width),
            kind=str(kinds.get(v, "")),
        )
    return out


def highd_logs(raw_dir: Path, recordings: list[int] | None = None) -> list[ReplayLog]:
    """Every carriageway of the highD recordings in ``raw_dir`` (``recordings``: their ids; None: all)."""
    logs = []
    for rid, files in highd.find_recordings(raw_dir, recordings).items():
        rec = highd.read_recording(rid, files)
        first = np.r_[True, rec.veh[1:] != rec.veh[:-1]]
        size = {
            int(v): (float(w), float(h))
            for v, w, h in zip(rec.veh[first], rec.width[first], rec.height[first], strict=True)
        }
        for cw in highd.carriageways(rec, FRAME_RATE_HZ):
            r = cw.rec
            order = np.lexsort((r.frame, r.veh))
            tracks = _tracks(r.veh[order], r.frame[order], r.lon[order], r.lat[order], size, rec.classes)
            logs.append(ReplayLog(f"highd{r.name}", cw.road, tracks, "highd"))
    return logs


def ngsim_road(lat: np.ndarray, lane: np.ndarray, length: float, path: Path) -> MarkedRoad:
    """Straight lanes of the recorded widths (module docstring) from the rows' lateral positions ``lat``
    (m, left positive, the left edge at 0) and lane ids ``lane`` (1 the leftmost, consecutive)."""
    ids = np.unique(lane)
    if len(ids) < 2 or np.any(np.diff(ids) != 1) or ids[0] != 1:
        raise ReplayError(
            f"'{path}': lane ids {ids.tolist()} are not 1, 2, ... without gaps: not US-101 / I-80 data"
        )
    centres = np.array([np.median(lat[lane == i]) for i in ids])  # leftmost first, decreasing
    if np.any(np.diff(centres) >= 0) or centres[0] >= 0:
        raise ReplayError(
            f"'{path}': the lanes' median Local_X do not grow from lane 1 to lane {ids[-1]}: not US-101 / I-80 data"
        )
    lines = (centres[1:] + centres[:-1]) / 2.0
    right = centres[-1] - (lines[-1] - centres[-1])
    markings = np.r_[right, lines[::-1], 0.0]
    return MarkedRoad.from_markings(markings, length=length, speed_limit=0.0)


def ngsim_logs(
    raw_dir: Path, files: list[str] | None, merged: dict[str, int], default_width_m: float
) -> list[ReplayLog]:
    """Every period of the NGSIM files in ``raw_dir`` (``files``: their names; None: all); ``merged``: the
    converter's merged lane ids per road; ``default_width_m``: the width of vehicles whose file has none
    (the data portal's CSV)."""
    from datagen.ngsim_portal import read_portal

    texts, portals = ngsim.find_files(raw_dir, files)
    parts = [ngsim.read_file(period, path) for period, path in texts]
    for p in portals:
        pf = read_portal(p)
        parts += [pf.period_file(period) for period in pf.periods]
    ft = UNIT_TO_M["ft"]
    logs = []
    for f in parts:
        top = merged.get(f.period.road)
        lane = f.lane if top is None else np.minimum(f.lane, top)
        # the first row of a vehicle at a frame, as the converter keeps it
        key = f.veh * (1 << 32) + f.frame
        _, first = np.unique(key, return_index=True)
        veh, frame = f.veh[first], f.frame[first]
        lon, lat = f.local_y[first] * ft, -f.local_x[first] * ft
        if f.length is None:
            raise ReplayError(f"'{f.path}': no v_Length column: the replay needs each vehicle's length")
        length = f.length[first] * ft
        width = f.width[first] * ft if f.width is not None else np.full(len(first), default_width_m)
        size = {}
        for v, ln, w in zip(veh.tolist(), length.tolist(), width.tolist(), strict=True):
            size.setdefault(v, (ln, w))
        road = ngsim_road(lat, lane[first], float(np.max(lon)) + 1.0, f.path)
        logs.append(
            ReplayLog(
                f"ngsim{f.period.ds_id}-{f.period.key}",
                road,
                _tracks(veh, frame, lon, lat, size, {}),
                "ngsim",
            )
        )
    return logs
