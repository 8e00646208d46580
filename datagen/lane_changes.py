"""python -m datagen.lane_changes [root=data/sumo] [out=FILE.json]

How often the recorded vehicles change lanes, per flow and 1000 s, and what they gain by it
(conf/lane_changes.yaml; docs/training.md). The recording does not log SUMO's reason for a change, so the
motive is read off the traffic ``decision_s`` before the crossing:

- a lane change: a track's lateral position entering the neighbour lane (:meth:`datagen.road.Road.lane_of`)
  between two consecutive frames; the tracks of the three splits are taken together, each vehicle once;
- each lane's speed then: that of the nearest vehicle ahead within ``lead_range_m`` in that lane (the
  lane's leader), or the vehicle's own where the lane is free that far;
- ``speed_gain``: the target lane's speed above the old lane's by more than ``gain_mps`` (LC2013's
  speed-gain motive; a straight road without ramps gives no strategic changes, and the flows set
  ``lcKeepRight 0``, so no keep-right ones).

Prints a table row per flow and writes ``out`` (JSON) when given.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from datagen.dataset import SPLITS, DatasetError, Tracks, load_meta, load_split
from datagen.road import LEFT, Road

PER_S = 1000.0
"""s: the counts are per flow and this much recorded traffic (the paper's recording length per flow)."""
_KEY = 1 << 32
"""Packs (dsId, frame) into one int64 key (both below 2^31, datagen.dataset.MAX_ID)."""


@dataclass
class LaneChanges:
    """One flow's lane changes and what they gain (see the module docstring); speeds in m/s."""

    flow: str
    recorded_s: float  # s, first to last frame of the flow's tracks
    vehicles: int
    left: int
    right: int
    per_1000s: float  # lane changes per 1000 s of recorded traffic
    per_vehicle: float
    speed_gain_share: float  # share of the changes to a lane faster by more than gain_mps
    leader_share: float  # share of the changes with a leader within lead_range_m in the old lane
    median_gain_mps: float  # target lane's speed minus the old lane's, median over the changes
    median_leader_deficit_mps: float  # the vehicle's speed minus its old-lane leader's (changes with one)


def all_tracks(root: str) -> Tracks:
    """Every vehicle of the recording once (a vehicle can be in several splits' tracks: the longest copy)."""
    best: dict[tuple[int, int], np.ndarray] = {}
    for split in SPLITS:
        t = load_split(root, split).tracks
        for (ds, veh), s, n in zip(t.keys.tolist(), t.start.tolist(), t.length.tolist(), strict=True):
            if (ds, veh) not in best or n > best[(ds, veh)].shape[1]:
                best[(ds, veh)] = t.data[:, s : s + n]
    return Tracks.from_dict(best)


def speeds(track: np.ndarray, rate_hz: float) -> np.ndarray:
    """Longitudinal speed (length units / s) of a ``[frame; x; y]`` track at each frame (central differences)."""
    if track.shape[1] < 2:
        return np.zeros(track.shape[1])
    return np.gradient(track[2], track[0] / rate_hz)


def lane_leaders(ahead_y: np.ndarray, ahead_v: np.ndarray, lanes: np.ndarray, y: float, reach: float) -> dict:
    """``{lane: speed}`` of each lane's nearest vehicle ahead of ``y`` within ``reach`` (length units), from
    the other vehicles' positions ``ahead_y``, speeds ``ahead_v`` and lanes ``lanes`` at one frame."""
    leaders = {}
    near = (ahead_y > y) & (ahead_y - y <= reach)
    for lane in np.unique(lanes[near]).tolist():
        m = near & (lanes == lane)
        leaders[lane] = float(ahead_v[m][np.argmin(ahead_y[m])])
    return leaders


class Frames:
    """Every tracked vehicle's lateral and longitudinal position and speed, looked up by (dsId, frame)."""

    def __init__(self, tracks: Tracks, rate_hz: float) -> None:
        cols = []
        for (ds, veh), s, n in zip(tracks.keys.tolist(), tracks.start, tracks.length, strict=True):
            d = tracks.data[:, s : s + n]
            cols.append(np.stack([np.full(n, ds), np.full(n, veh), d[0], d[1], d[2], speeds(d, rate_hz)], 1))
        pts = np.concatenate(cols) if cols else np.zeros((0, 6))
        order = np.lexsort((pts[:, 2], pts[:, 0]))
        self.pts = pts[order]
        self.key = self.pts[:, 0].astype(np.int64) * _KEY + self.pts[:, 2].astype(np.int64)

    def at(self, ds: int, frame: int, but: int) -> np.ndarray:
        """Rows ``[dsId, vehId, frame, x, y, v]`` of every vehicle of ``ds`` at ``frame`` except ``but``."""
        lo, hi = np.searchsorted(self.key, [ds * _KEY + frame, ds * _KEY + frame + 1])
        rows = self.pts[lo:hi]
        return rows[rows[:, 1] != but]


def flow_counts(
    ds: int, flow: str, tracks: Tracks, frames: Frames, road: Road, rate_hz: float, cfg: DictConfig
) -> LaneChanges:
    """The lane changes of dataset ``ds`` (one flow) and their motive (see the module docstring)."""
    lag = int(round(float(cfg.decision_s) * rate_hz))
    mine = np.flatnonzero(tracks.keys[:, 0] == ds)
    left = right = with_leader = 0
    gains, deficits = [], []
    first, last = np.inf, -np.inf
    for i in mine.tolist():
        veh, s, n = int(tracks.keys[i, 1]), int(tracks.start[i]), int(tracks.length[i])
        d = tracks.data[:, s : s + n]
        first, last = min(first, d[0, 0]), max(last, d[0, -1])
        lane, v = road.lane_of(d[1]), speeds(d, rate_hz)
        for c in (np.flatnonzero(np.abs(np.diff(lane)) == 1) + 1).tolist():
            step = int(lane[c] - lane[c - 1])
            left, right = left + (step == LEFT), right + (step == -LEFT)
            j = max(0, c - lag)  # the situation decision_s before the crossing
            old, new = int(lane[c - 1]), int(lane[c])
            rows = frames.at(ds, int(d[0, j]), veh)
            leaders = lane_leaders(
                rows[:, 4], rows[:, 5], road.lane_of(rows[:, 3]), d[2, j], cfg.lead_range_m
            )
            gains.append(leaders.get(new, v[j]) - leaders.get(old, v[j]))
            if old in leaders:
                with_leader += 1
                deficits.append(v[j] - leaders[old])
    total = left + right
    span = float(last - first + 1) / rate_hz if len(mine) else 0.0

    def share(k: int) -> float:
        return k / total if total else float("nan")

    def median(x: list) -> float:
        return float(np.median(x)) if x else float("nan")

    return LaneChanges(
        flow=flow,
        recorded_s=span,
        vehicles=len(mine),
        left=left,
        right=right,
        per_1000s=total * PER_S / span if span else float("nan"),
        per_vehicle=total / len(mine) if len(mine) else float("nan"),
        speed_gain_share=share(int(np.sum(np.asarray(gains) > float(cfg.gain_mps)))),
        leader_share=share(with_leader),
        median_gain_mps=median(gains),
        median_leader_deficit_mps=median(deficits),
    )


def count(cfg: DictConfig) -> dict:
    """Every flow's :class:`LaneChanges` of the recording at ``cfg.root`` and the share of lane-change samples
    (the maneuver heads' labels) per split, from its meta.json."""
    root = str(cfg.root)
    meta = load_meta(root)
    if not isinstance(meta, dict) or not {"road", "datasets", "frame_rate_hz"} <= set(meta):
        raise DatasetError(
            f"'{root}' has no recorder meta.json (road, datasets): record it with datagen/record.py"
        )
    road = Road(**{k: v for k, v in meta["road"].items() if k != "_target_"})
    rate = float(meta["frame_rate_hz"])
    tracks = all_tracks(root)
    frames = Frames(tracks, rate)
    flows = [
        flow_counts(int(d["dsId"]), str(d.get("flow", d["dsId"])), tracks, frames, road, rate, cfg)
        for d in meta["datasets"]
    ]
    samples = {}
    for split, c in (meta.get("counts") or {}).items():
        lat = c["maneuvers"]["lat"]
        samples[split] = {k: lat[k] / max(1, sum(lat.values())) for k in ("left", "right")}
    return {
        "root": root,
        "digest": meta.get("digest"),
        "flows": [asdict(f) for f in flows],
        "lane_change_sample_share": samples,
        "rule": {k: cfg[k] for k in ("decision_s", "lead_range_m", "gain_mps")},
    }


def table(report: dict) -> str:
    """The report as a markdown table, one row per flow."""
    head = (
        "| flow | vehicles | left | right | per 1000 s | per vehicle | to a faster lane | leader within range "
        "| median gain m/s | median own - leader m/s |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    rows = [
        f"| {f['flow']} | {f['vehicles']} | {f['left']} | {f['right']} | {f['per_1000s']:.0f} | "
        f"{f['per_vehicle']:.2f} | {f['speed_gain_share']:.2f} | {f['leader_share']:.2f} | "
        f"{f['median_gain_mps']:+.2f} | {f['median_leader_deficit_mps']:+.2f} |"
        for f in report["flows"]
    ]
    return "\n".join([head, *rows])


@hydra.main(config_path="../conf", config_name="lane_changes", version_base=None)
def main(cfg: DictConfig) -> None:
    try:
        report = count(cfg)
    except (DatasetError, OSError) as exc:
        sys.exit(f"error: {exc}")
    print(table(report))
    shares = report["lane_change_sample_share"]
    print(
        "lane-change samples (lateral labels left / right): "
        + ", ".join(f"{s} {v['left']:.2%} / {v['right']:.2%}" for s, v in shares.items())
    )
    if cfg.out:
        Path(str(cfg.out)).write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
