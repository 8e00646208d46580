"""Test fixture: small synthetic NGSIM-style datasets (training and loader tests without a SUMO recording).

Three lanes of vehicles at constant speeds with small speed waves, some changing lanes smoothly over
3 s and some braking, entering at different times. ``kind="sumo"``: the recorder's conventions (metres,
lane 0 rightmost at y = -8.0, lane index and y grow to the left, 3 x 49 grid of 4.5 m), built with the
recorder's own table code (:func:`datagen.tables.flow_tables`). ``kind="ngsim"``: the reference NGSIM
preprocessing's (feet, lane ids 1..3 growing to the right with localX, 3 x 13 grid of 15 ft).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from datagen.dataset import UNIT_TO_M, SplitData, meta_bytes, split_path, write_split
from datagen.grid import GridSpec, social_grid
from datagen.labels import LabelSpec, lateral_labels, longitudinal_labels
from datagen.road import Road
from datagen.simulate import FlowRecording
from datagen.tables import FlowTables, SampleSpec, flow_tables, split_tables

FT = UNIT_TO_M["ft"]


def _motion(n_per_lane: int, duration_s: float, seed: int, lane_width: float):
    """Per-vehicle (frames, lateral in lane widths from lane 0's center, longitudinal m) arrays."""
    rng = np.random.default_rng(seed)
    n_frames = int(round(duration_s * 10))
    out = []
    for lane in range(3):
        for k in range(n_per_lane):
            start = int(rng.integers(0, max(1, n_frames // 3))) if k % 3 == 0 else 0
            t = np.arange(start, n_frames)
            tau = (t - start) / 10.0
            v = rng.uniform(20.0, 30.0)
            lon = 400.0 + k * 45.0 + rng.uniform(0, 10) + v * tau + 1.5 * np.sin(tau / rng.uniform(2.0, 5.0))
            if k % 4 == 1 and len(t) > 120:  # braking for a while
                b0 = rng.uniform(2.0, 0.5 * len(t) / 10.0)
                dv = np.clip(tau - b0, 0, 2.5)
                lon = lon - 0.5 * 2.0 * dv**2 - 5.0 * np.clip(tau - b0 - 2.5, 0, None)
            lat = np.full(len(t), float(lane))
            if k % 5 == 2 and len(t) > 100:  # a smooth lane change over 3 s
                c0 = rng.uniform(1.0, len(t) / 10.0 - 4.0)
                d = 1.0 if lane < 2 else -1.0
                s = np.clip((tau - c0) / 3.0, 0, 1)
                lat = lat + d * 0.5 * (1 - np.cos(np.pi * s))
            out.append((t, lat * lane_width, lon))
    return out


def sumo_like(
    n_per_lane: int = 6, duration_s: float = 40.0, seed: int = 0, anchor_stride: int = 5
) -> dict[str, SplitData]:
    road = Road(n_lanes=3, lane_width=3.2, length=3000.0, warmup=0.0)
    veh, frame, lat, lon = [], [], [], []
    for i, (t, y, x) in enumerate(_motion(n_per_lane, duration_s, seed, 3.2), start=1):
        veh.append(np.full(len(t), i))
        frame.append(t)
        lat.append(road.lane_center(0) + y)
        lon.append(x)
    veh, frame, lat, lon = (np.concatenate(a) for a in (veh, frame, lat, lon))
    n = int(veh.max())
    rec = FlowRecording(
        "synthetic",
        frame.astype(np.int64),
        veh.astype(np.int64),
        lat,
        lon,
        [f"v{i}" for i in range(1, n + 1)],
        ["car"] * n,
        np.full(n, 5.0),
    )
    samples = SampleSpec(history_frames=30, min_future_frames=1, anchor_stride=anchor_stride)
    ft = flow_tables(rec, 1, road, GridSpec(), LabelSpec(), samples)
    return split_tables([ft], samples)


def ngsim_like(
    n_per_lane: int = 6, duration_s: float = 40.0, seed: int = 0, anchor_stride: int = 5
) -> dict[str, SplitData]:
    lane_w_ft = 12.0
    grid = GridSpec(cells=13, cell_length=15.0, lanes=3, left_step=-1)
    motion = _motion(n_per_lane, duration_s, seed, lane_w_ft * FT)
    tracks, rows = {}, []
    frames_all: dict[int, list] = {}
    for i, (t, y, x) in enumerate(motion, start=1):
        # NGSIM: localX grows to the right, lane id 1 is the leftmost: SUMO lane 2 (left) -> id 1.
        loc_x = (2.0 * lane_w_ft * FT - y) / FT + lane_w_ft / 2.0
        loc_y = x / FT
        lane_id = np.clip(np.floor(loc_x / lane_w_ft).astype(np.int64) + 1, 1, 3)
        tracks[(1, i)] = np.vstack([t.astype(np.float64), loc_x, loc_y])
        lat_lab = lateral_labels(lane_id, LabelSpec(), left_step=-1)
        lon_lab = longitudinal_labels(loc_y, LabelSpec())
        for j, f in enumerate(t):
            frames_all.setdefault(int(f), []).append(
                (i, lane_id[j], loc_x[j], loc_y[j], lat_lab[j], lon_lab[j], j, len(t))
            )
    for f in sorted(frames_all):
        if f % anchor_stride:
            continue
        m = np.array(frames_all[f], dtype=np.float64)
        targets = np.flatnonzero((m[:, 6] >= 30) & (m[:, 6] <= m[:, 7] - 2))
        if len(targets) == 0:
            continue
        g = social_grid(m[:, 1].astype(np.int64), m[:, 3], m[:, 0].astype(np.int64), grid, targets)
        mt = m[targets]
        meta = np.column_stack(
            [
                np.ones(len(mt)),
                mt[:, 0],
                np.full(len(mt), f),
                mt[:, 2],
                mt[:, 3],
                mt[:, 1],
                mt[:, 4],
                mt[:, 5],
            ]
        )
        rows.append(np.hstack([meta, g]))
    traj = np.vstack(rows)
    traj = traj[np.lexsort((traj[:, 2], traj[:, 1]))]
    ft = FlowTables(1, traj, tracks, n_vehicles=len(tracks), dropped_vehicles=0)
    return split_tables([ft], SampleSpec(anchor_stride=anchor_stride))


def write_dataset(
    root: str | Path, kind: str = "sumo", fmt: str | None = None, meta: bool | None = None, **kw
) -> Path:
    """Write a synthetic dataset (all three splits; meta.json for ``kind="sumo"``) into ``root``."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    splits = sumo_like(**kw) if kind == "sumo" else ngsim_like(**kw)
    fmt = fmt or ("npz" if kind == "sumo" else "mat")
    digests = {}
    for name, data in splits.items():
        p = split_path(root, name, fmt)
        write_split(p, data, fmt)
        digests[name] = hashlib.sha256(p.read_bytes()).hexdigest()
    if meta if meta is not None else kind == "sumo":
        g = GridSpec() if kind == "sumo" else GridSpec(13, 15.0, 3, -1)
        m = {
            "format": fmt,
            "files": {n: split_path(".", n, fmt).name for n in splits},
            "sha256": digests,
            "digest": hashlib.sha256("".join(digests[s] for s in sorted(digests)).encode()).hexdigest(),
            "units": {"length": "m" if kind == "sumo" else "ft", "time": "s"},
            "frame_rate_hz": 10.0,
            "grid": {
                "cells": g.cells,
                "cell_length": g.cell_length,
                "lanes": g.lanes,
                "left_step": g.left_step,
            },
            "synthetic": True,
        }
        (root / "meta.json").write_bytes(meta_bytes(m))
    return root


def read_meta(root: str | Path) -> dict:
    return json.loads((Path(root) / "meta.json").read_text())
