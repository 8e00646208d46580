"""From a flow's recording to the NGSIM-style ``traj`` / ``tracks`` tables (:mod:`datagen.dataset`):
tracks, maneuver labels, anchor rows with their social grids, and the train/val/test split by time.

The split (:func:`split_by_entry`) cuts each flow's vehicles, in the order they entered the recorded
road, into contiguous blocks of 70/10/20 % (the reference preprocessing's vehicle-id thresholds: NGSIM's
ids grow with entry time): a test vehicle shares no platoon or slow-down with training vehicles except
at the two block boundaries, where a random permutation of vehicles would mix them throughout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.dataset import N_TRAJ_META, SplitData, Tracks
from datagen.grid import GridSpec, social_grid
from datagen.labels import LabelSpec, lateral_labels, longitudinal_labels
from datagen.road import LEFT, Road
from datagen.simulate import FlowRecording


@dataclass(frozen=True)
class SampleSpec:
    """Which anchor rows become samples; the defaults are conf/record.yaml's ``samples``."""

    history_frames: int = 30
    """t_h: frames of history every sample has before its anchor frame (paper: the most recent 30 frames)."""
    min_future_frames: int = 1
    """Frames of future every sample has at least."""
    anchor_stride: int = 10
    """Anchor rows only at frames divisible by this (10: one per vehicle and second)."""
    split: tuple[float, float, float] = (0.7, 0.1, 0.2)
    """Train, val and test fractions of each flow's vehicles, in the order of their entry (by time)."""


@dataclass
class FlowTables:
    """All anchor rows and tracks of one flow (dataset ``ds_id``), before the split."""

    ds_id: int
    traj: np.ndarray
    tracks: dict[tuple[int, int], np.ndarray]
    n_vehicles: int
    dropped_vehicles: int


def flow_tables(
    rec: FlowRecording, ds_id: int, road: Road, grid: GridSpec, labels: LabelSpec, samples: SampleSpec
) -> FlowTables:
    """Tracks, maneuver labels, anchor rows and their social grids of one recorded flow."""
    lane = road.lane_of(rec.lat)
    # Track boundaries (rows are sorted by vehicle, then frame).
    change = np.flatnonzero(np.diff(rec.veh)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(rec.veh)]])
    lat_lab = np.empty(len(rec.veh), dtype=np.int64)
    lon_lab = np.empty(len(rec.veh), dtype=np.int64)
    idx_in_track = np.empty(len(rec.veh), dtype=np.int64)
    track_len = np.empty(len(rec.veh), dtype=np.int64)
    valid = np.ones(len(rec.veh), dtype=bool)
    tracks: dict[tuple[int, int], np.ndarray] = {}
    dropped = 0
    for s, e in zip(starts, ends, strict=True):
        fr = rec.frame[s:e]
        if np.any(np.diff(fr) != 1):  # a gap (teleport): the track is not usable as a trajectory
            valid[s:e] = False
            dropped += 1
            continue
        lat_lab[s:e] = lateral_labels(lane[s:e], labels, left_step=LEFT)
        lon_lab[s:e] = longitudinal_labels(rec.lon[s:e], labels)
        idx_in_track[s:e] = np.arange(e - s)
        track_len[s:e] = e - s
        tracks[(ds_id, int(rec.veh[s]))] = np.vstack([fr.astype(np.float64), rec.lat[s:e], rec.lon[s:e]])
    anchor = (
        valid
        & (rec.lon >= road.warmup)
        & (rec.frame % samples.anchor_stride == 0)
        & (idx_in_track >= samples.history_frames)
        & (idx_in_track <= track_len - 1 - samples.min_future_frames)
    )
    # Social grids, frame by frame, among every usable vehicle present in the frame.
    order = np.lexsort((rec.veh, rec.frame))
    order = order[valid[order]]
    fr_sorted = rec.frame[order]
    bounds = np.flatnonzero(np.diff(fr_sorted)) + 1
    f_starts = np.concatenate([[0], bounds])
    f_ends = np.concatenate([bounds, [len(order)]])
    rows = []
    for s, e in zip(f_starts, f_ends, strict=True):
        if fr_sorted[s] % samples.anchor_stride:
            continue
        members = order[s:e]
        targets = np.flatnonzero(anchor[members])
        if len(targets) == 0:
            continue
        g = social_grid(lane[members], rec.lon[members], rec.veh[members], grid, targets)
        t = members[targets]
        meta = np.column_stack(
            [
                np.full(len(t), ds_id),
                rec.veh[t],
                rec.frame[t],
                rec.lat[t],
                rec.lon[t],
                lane[t],
                lat_lab[t],
                lon_lab[t],
            ]
        ).astype(np.float64)
        rows.append(np.hstack([meta, g.astype(np.float64)]))
    traj = np.vstack(rows) if rows else np.zeros((0, N_TRAJ_META + grid.size))
    traj = traj[np.lexsort((traj[:, 2], traj[:, 1]))]
    return FlowTables(ds_id, traj, tracks, n_vehicles=len(starts), dropped_vehicles=dropped)


SPLIT_RULE = (
    "by time: per flow (dsId), the vehicles sorted by their first recorded frame (then vehId) and cut into "
    "contiguous blocks of samples.split (train, val, test); each split's tracks also hold every neighbour its "
    "grids name"
)
"""meta.json's ``split.rule``."""


def split_by_entry(
    veh_ids: np.ndarray, first_frames: np.ndarray, fractions: tuple[float, float, float]
) -> dict[str, np.ndarray]:
    """Disjoint train/val/test sets of vehicle ids: sorted by entry frame (then id), cut at ``fractions``
    (:data:`SPLIT_RULE`). Deterministic: no random draw."""
    veh_ids = np.asarray(veh_ids, dtype=np.int64)
    order = np.lexsort((veh_ids, np.asarray(first_frames, dtype=np.int64)))
    ids = veh_ids[order]
    n_train = int(round(fractions[0] * len(ids)))
    n_val = int(round((fractions[0] + fractions[1]) * len(ids))) - n_train
    return {
        "train": np.sort(ids[:n_train]),
        "val": np.sort(ids[n_train : n_train + n_val]),
        "test": np.sort(ids[n_train + n_val :]),
    }


def flow_split(ft: FlowTables, samples: SampleSpec) -> tuple[dict[str, np.ndarray], dict[str, list[int]]]:
    """One flow's vehicle sets (:func:`split_by_entry`) and each set's range of entry frames
    ``[first, last]`` (meta.json's ``split.entry_frames``)."""
    keys = list(ft.tracks)
    vehicles = np.array([veh for (_, veh) in keys], dtype=np.int64)
    entry = np.array([int(ft.tracks[k][0, 0]) for k in keys], dtype=np.int64)
    sets = split_by_entry(vehicles, entry, samples.split)
    first = dict(zip(vehicles.tolist(), entry.tolist(), strict=True))
    ranges = {
        name: [min(first[int(v)] for v in ids), max(first[int(v)] for v in ids)] if len(ids) else []
        for name, ids in sets.items()
    }
    return sets, ranges


def split_tables(flows: list[FlowTables], samples: SampleSpec) -> dict[str, SplitData]:
    """Split every flow by time (:func:`split_by_entry`) and gather each split's rows and the tracks they
    need: the targets' own and every neighbour its grids name, whatever split that neighbour's own rows
    are in."""
    out = {}
    parts: dict[str, list[tuple[np.ndarray, dict]]] = {"train": [], "val": [], "test": []}
    for ft in flows:
        sets, _ = flow_split(ft, samples)
        for name, ids in sets.items():
            rows = ft.traj[np.isin(ft.traj[:, 1].astype(np.int64), ids)]
            needed = _named_vehicles(rows)
            parts[name].append((rows, {(ft.ds_id, int(v)): ft.tracks[(ft.ds_id, int(v))] for v in needed}))
    for name, items in parts.items():
        traj = np.vstack([r for r, _ in items]) if items else np.zeros((0, N_TRAJ_META))
        tracks: dict = {}
        for _, t in items:
            tracks.update(t)
        out[name] = SplitData(traj, Tracks.from_dict(tracks))
    return out


def _named_vehicles(rows: np.ndarray) -> np.ndarray:
    """The sorted vehicle ids (> 0) that ``traj`` rows name, as targets or in their grids: one pass over a
    presence mask of the flow's (small, dense) vehicle numbers instead of sorting every grid cell."""
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    targets = rows[:, 1].astype(np.int64)
    grid = rows[:, N_TRAJ_META:].astype(np.int64)
    present = np.zeros(max(int(targets.max()), int(grid.max(initial=0))) + 1, dtype=bool)
    present[targets] = True
    present[grid] = True
    present[0] = False  # an empty grid cell
    return np.flatnonzero(present)


def split_meta(flows: list[FlowTables], samples: SampleSpec) -> dict:
    """meta.json's ``split``: the rule, the fractions and per dsId each split's entry frames."""
    return {
        "rule": SPLIT_RULE,
        "fractions": list(samples.split),
        "entry_frames": {str(ft.ds_id): flow_split(ft, samples)[1] for ft in flows},
    }
