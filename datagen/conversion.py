"""The converter's job: check the config and the raw files, build the tables of one source (raw NGSIM:
:mod:`datagen.ngsim`, highD: :mod:`datagen.highd`), and write the three splits and ``meta.json`` into a
staged folder that replaces ``out_dir`` whole (:func:`datagen.writer.write_dataset`)."""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from datagen import highd, ngsim, ngsim_portal, writer
from datagen.dataset import FORMATS, N_TRAJ_META, SPLITS, TRAJ_COLUMNS, SplitData
from datagen.job import ConfigError, check_out_dir, class_counts
from datagen.spool import TrajSpool
from datagen.tables import SampleSpec

SOURCES = ("ngsim", "highd")
RUNTIME_KEYS = ("raw_dir", "out_dir", "progress")
"""Config keys that do not change the data (left out of meta.json: the same raw files give the same bytes)."""
UNITS = {
    "ngsim": {"length": "ft", "time": "s", "speed": "ft/s"},
    "highd": {"length": "m", "time": "s", "speed": "m/s"},
}
"""The length units of each source's output: NGSIM's own feet (the reference keeps them), highD's metres."""


class ConvertError(ValueError):
    """Bad converter input, reported as one line; nothing is written."""


@dataclass(frozen=True)
class ConvertJob:
    source: str
    raw_dir: Path
    out_dir: Path
    fmt: str
    progress: bool
    rules: ngsim.ReferenceRules | highd.HighdRules
    selection: tuple | None
    """NGSIM: file names in raw_dir; highD: recording ids; None: everything in raw_dir."""


def _fractions(value, name: str, n: int) -> tuple[float, ...]:
    try:
        f = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConvertError(f"{name} must be a list of {n} numbers, got {value}") from None
    if len(f) != n or min(f) < 0:
        raise ConvertError(f"{name} must be a list of {n} non-negative numbers, got {list(f)}")
    return f


def _int(value, name: str, low: int) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        v = None
    if v is None or v != value or v < low:
        raise ConvertError(f"{name} must be a whole number >= {low}, got {value}")
    return v


def parse_job(cfg: DictConfig) -> ConvertJob:
    """Check every input before reading a raw file; ``ConvertError`` with one line on the first problem."""
    src = cfg.source
    name = str(src.get("name", ""))
    if name not in SOURCES:
        raise ConvertError(f"unknown source '{name}': use source=ngsim or source=highd (conf/source/*.yaml)")
    raw_dir, out_dir = _folders(cfg, name)
    if cfg.format not in FORMATS:
        raise ConvertError(f"unknown format '{cfg.format}': use one of {list(FORMATS)}")
    try:
        grid = instantiate(src.grid)
        labels = instantiate(src.labels)
    except ValueError as exc:
        raise ConvertError(str(exc)) from None
    rules, selection = (_ngsim_rules if name == "ngsim" else _highd_rules)(src, grid, labels)
    return ConvertJob(name, raw_dir, out_dir, str(cfg.format), bool(cfg.progress), rules, selection)


def _folders(cfg: DictConfig, name: str) -> tuple[Path, Path]:
    """``raw_dir`` (a folder) and ``out_dir`` (writable, not holding ``raw_dir``)."""
    if cfg.raw_dir in (None, "", "???"):
        raise ConvertError(
            f"raw_dir is not set: python datagen/convert.py source={name} raw_dir=DIR (the raw files' folder)"
        )
    raw_dir = Path(str(cfg.raw_dir))
    if not raw_dir.is_dir():
        raise ConvertError(
            f"raw_dir '{raw_dir}' is not a folder: point raw_dir= at the folder of the raw {name} files"
        )
    out_dir = Path(str(cfg.out_dir))
    try:
        check_out_dir(out_dir)
    except ConfigError as exc:
        raise ConvertError(str(exc)) from None
    if raw_dir.resolve() == out_dir.resolve() or out_dir.resolve() in raw_dir.resolve().parents:
        raise ConvertError(
            f"out_dir '{out_dir}' holds raw_dir '{raw_dir}': replacing it would delete the raw files"
        )
    return raw_dir, out_dir


def _ngsim_rules(src: DictConfig, grid, labels) -> tuple[ngsim.ReferenceRules, tuple | None]:
    """conf/source/ngsim.yaml: the reference's rules and the files chosen (None: every file)."""
    ids = _fractions(src.split_ids, "source.split_ids", 2)
    if not 0 < ids[0] <= ids[1] <= 1:
        raise ConvertError(f"source.split_ids must be 0 < train <= val <= 1, got {list(ids)}")
    rules = ngsim.ReferenceRules(
        grid=grid,
        labels=labels,
        merged_lanes={str(k): int(v) for k, v in src.merged_lanes.items()},
        history_frames=_int(src.edge.history_frames, "source.edge.history_frames", 0),
        future_frames=_int(src.edge.future_frames, "source.edge.future_frames", 0),
        split_ids=ids,
    )
    files = src.files
    return rules, None if files is None else tuple(str(f) for f in ([files] if isinstance(files, str) else files))


def _highd_rules(src: DictConfig, grid, labels) -> tuple[highd.HighdRules, tuple | None]:
    """conf/source/highd.yaml: the sampling and split rules and the recordings chosen (None: all)."""
    split = _fractions(src.split.fractions, "source.split.fractions", 3)
    if abs(sum(split) - 1.0) > 1e-9:
        raise ConvertError(f"source.split.fractions must sum to 1, got {list(split)}")
    if src.split.by not in ("time", "recording"):
        raise ConvertError(f"source.split.by must be time or recording, got '{src.split.by}'")
    s = src.samples
    samples = SampleSpec(
        _int(s.history_frames, "source.samples.history_frames", 0),
        _int(s.min_future_frames, "source.samples.min_future_frames", 0),
        _int(s.anchor_stride, "source.samples.anchor_stride", 1),
        split,
    )
    rate = _int(src.frame_rate_hz, "source.frame_rate_hz", 1)
    rules = highd.HighdRules(
        grid=grid, labels=labels, samples=samples, frame_rate_hz=rate, split_by=str(src.split.by), split=split
    )
    recs = src.recordings
    try:
        selection = None if recs is None else tuple(int(r) for r in ([recs] if isinstance(recs, int | str) else recs))
    except ValueError:
        raise ConvertError(f"source.recordings must be recording ids, e.g. [1,2,3], got {recs}") from None
    return rules, selection


# ------------------------------------------------------------------------------------- the sources
def convert_ngsim(job: ConvertJob, spool_dir: Path) -> tuple[dict[str, SplitData], dict]:
    """The periods one at a time (text files, or the data portal's CSVs read once each): each period's
    rows go to its splits' :class:`datagen.spool.TrajSpool` in ``spool_dir`` before the next is built,
    so memory holds one period's tables, never the whole dataset."""
    rules: ngsim.ReferenceRules = job.rules
    texts, csvs = ngsim.find_files(job.raw_dir, None if job.selection is None else list(job.selection))
    portals = [ngsim_portal.read_portal(path) for path in csvs]
    inputs: dict[int, tuple[ngsim.Period, Path, object]] = {}
    for period, path in texts:
        inputs[period.ds_id] = (period, path, None)
    for portal in portals:
        for period in portal.periods:
            if period.ds_id in inputs:
                raise ConvertError(
                    f"'{portal.path}' and '{inputs[period.ds_id][1]}' both hold period {period.key}: keep one "
                    "(or pick files with source.files=[...])"
                )
            inputs[period.ds_id] = (period, portal.path, portal)
    width = N_TRAJ_META + rules.grid.size
    spools = {name: TrajSpool(spool_dir / f"{name}.traj", width) for name in SPLITS}
    tracks: dict[str, list] = {name: [] for name in SPLITS}
    datasets = []
    for ds_id in sorted(inputs):
        period, path, portal = inputs[ds_id]
        f = ngsim.read_file(period, path) if portal is None else portal.period_file(period)
        t = ngsim.period_tables(f, rules, progress=job.progress)
        sha256 = f.sha256
        del f
        for name, (rows, part) in ngsim.split_period(t, rules).items():
            spools[name].append(t.traj, rows)
            tracks[name].append(part)
        datasets.append(
            {
                "dsId": period.ds_id,
                "period": period.key,
                "road": period.road,
                "file": path.name,
                "sha256": sha256,
                "rows": t.n_rows,
                "vehicles": int(len(t.track_veh)),
                "kept_rows": int(len(t.traj)),
                "max_vehicle_id": t.max_id,
                "split_ids": list(ngsim.split_ids(t.max_id, rules)),
            }
        )
        del t
    splits = {name: SplitData(spools[name], ngsim.concat_tracks(tracks[name])) for name in SPLITS}
    source = {
        "name": "ngsim",
        "reference": "preprocess_data.m of Deo & Trivedi's conv-social-pooling (2018); the rules: "
        "datagen/ngsim.py",
        "rules": {
            "merged_lanes": rules.merged_lanes,
            "lateral": f"lane change within +-{rules.labels.lat_window} rows of the track "
            "(a right change wins)",
            "longitudinal": f"braking if v_fut / v_hist < {rules.labels.brake_ratio}, v over the next "
            f"{rules.labels.lon_future} / past {rules.labels.lon_past} rows",
            "edge_filter": f"track frame {rules.history_frames + 1} <= t and last frame > t + "
            f"{rules.future_frames}",
            "split": f"vehicle id <= round({rules.split_ids[0]} max id) train, <= round({rules.split_ids[1]} "
            "max id) val, the rest test; tracks of the split's own vehicles",
            "grid_collisions": "the later file row wins a shared cell",
        },
    }
    if portals:
        source["portal_files"] = [p.describe() for p in portals]
    coordinates = {
        "localX": "Local_X: lateral position of the front centre (ft) from the section's left edge, growing "
        "to the right",
        "localY": "Local_Y: longitudinal position of the front bumper (ft) from the section's entry",
        "laneId": "Lane_ID: 1 = leftmost, growing to the right (US-101 ids >= 6 merged into 6)",
    }
    return splits, {
        "source": source,
        "coordinates": coordinates,
        "datasets": datasets,
        "frame_rate_hz": ngsim.FRAME_RATE_HZ,
    }


def convert_highd(job: ConvertJob) -> tuple[dict[str, SplitData], dict]:
    from tqdm import tqdm

    rules: highd.HighdRules = job.rules
    found = highd.find_recordings(job.raw_dir, None if job.selection is None else list(job.selection))
    tables, recordings = [], []
    for rid, files in tqdm(found.items(), desc="recordings", unit="rec", disable=not job.progress):
        rec = highd.read_recording(rid, files)
        ways = []
        for cw in highd.carriageways(rec, rules.frame_rate_hz):
            t = highd.carriageway_tables(cw, rules)
            tables.append(t)
            ways.append(
                {
                    "dsId": cw.ds_id,
                    "drivingDirection": cw.direction,
                    "lanes": cw.road.n_lanes,
                    "markings_m": [round(m, 3) for m in cw.road.markings],
                    "vehicles": int(len(t.tracks)),
                    "rows": int(len(t.traj)),
                    "dropped_vehicles": t.dropped_vehicles,
                }
            )
        recordings.append(
            {
                "id": rid,
                "files": {k: {"name": rec.names[k], "sha256": rec.sha256[k]} for k in highd.PUBLISHED},
                "frameRate": rec.frame_rate,
                **rec.info,
                "carriageways": ways,
            }
        )
    splits, split_info = highd.split_tables(tables, rules)
    source = {
        "name": "highd",
        "recordings": recordings,
        "split": split_info,
        "resampling": f"linear interpolation from each recording's frameRate to {rules.frame_rate_hz} Hz",
        "samples": asdict(rules.samples) | {"split": list(rules.samples.split)},
    }
    coordinates = {
        "localX": "lateral position of the box centre (m) from the carriageway's left edge (the median's "
        "marking), left positive",
        "localY": "longitudinal position of the front bumper (m) along the direction of travel, from where "
        "the carriageway enters the image",
        "laneId": "lane from the markings, 0 = rightmost, growing to the left",
        "dsId": "2 (recording - 1) + drivingDirection (1: upper half, 2: lower half)",
    }
    datasets = [w | {"recording": r["id"]} for r in recordings for w in r["carriageways"]]
    return splits, {
        "source": source,
        "coordinates": coordinates,
        "datasets": datasets,
        "frame_rate_hz": float(rules.frame_rate_hz),
    }


# ---------------------------------------------------------------------------------------- writing
def split_counts(d: SplitData) -> dict:
    """Rows, vehicles, tracks and maneuver classes of one split (its traj in memory or spooled)."""
    if isinstance(d.traj, TrajSpool):
        vehicles, maneuvers = d.traj.vehicles, d.traj.counts()
    else:
        vehicles = int(len(np.unique(d.traj[:, :2], axis=0))) if len(d.traj) else 0
        maneuvers = class_counts(d.traj)
    return {"rows": int(len(d.traj)), "vehicles": vehicles, "tracks": len(d.tracks), "maneuvers": maneuvers}


def write_dataset(job: ConvertJob, cfg: DictConfig, splits: dict[str, SplitData], part: dict) -> dict:
    """Write the splits and meta.json into a staged folder that then replaces ``out_dir`` whole (the
    recorder's writer, :func:`datagen.writer.write_dataset`, which adds the file entries)."""
    config = OmegaConf.to_container(cfg, resolve=True)
    for k in RUNTIME_KEYS:
        config.pop(k, None)
    grid = job.rules.grid
    meta = {
        "units": UNITS[job.source],
        "frame_rate_hz": part["frame_rate_hz"],
        "coordinates": part["coordinates"],
        "traj_columns": list(TRAJ_COLUMNS) + [f"grid_{k}" for k in range(grid.size)],
        "grid": asdict(grid),
        "labels": asdict(job.rules.labels),
        "source": part["source"],
        "datasets": part["datasets"],
        "counts": {s: split_counts(d) for s, d in splits.items()},
        "config": config,
    }
    try:
        return writer.write_dataset(job.out_dir, job.fmt, splits, meta)
    except writer.ForeignFilesError as exc:
        raise ConvertError(str(exc)) from None


def summary(meta: dict, out_dir: Path, wall_s: float) -> str:
    src = meta["source"]["name"]
    n = len(meta["datasets"])
    lines = [f"converted {n} {src} dataset(s) into {out_dir}/ ({meta['format']}) in {wall_s:.1f} s"]
    head = ("split", "rows", "vehicles", "keep", "left", "right", "normal", "brake")
    lines.append("  " + " ".join(f"{h:>{w}}" for h, w in zip(head, (6, 9, 9, 8, 7, 7, 8, 7), strict=True)))
    for s, c in meta["counts"].items():
        m = c["maneuvers"]
        lines.append(
            f"  {s:>6} {c['rows']:>9} {c['vehicles']:>9} {m['lat']['keep']:>8} {m['lat']['left']:>7} "
            f"{m['lat']['right']:>7} {m['lon']['normal']:>8} {m['lon']['braking']:>7}"
        )
    for p in meta["source"].get("portal_files", []):
        skipped = ", ".join(f"{k} {v}" for k, v in p["skipped_locations"].items()) or "none"
        lines.append(
            f"  {p['file']}: {p['rows']} rows; skipped (rows): {skipped}; {p['duplicates_dropped']} duplicate "
            f"rows dropped; {p['outside_periods']} rows outside the six periods"
        )
    lines.append(f"  digest {meta['digest'][:16]}")
    return "\n".join(lines)


def convert(cfg: DictConfig) -> dict:
    """The whole job; returns meta.json's content."""
    job = parse_job(cfg)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="convert-spool-") as spool_dir:
        splits, part = convert_ngsim(job, Path(spool_dir)) if job.source == "ngsim" else convert_highd(job)
        meta = _check_and_write(job, cfg, splits, part)
    print(summary(meta, job.out_dir, time.perf_counter() - t0))
    return meta


def _check_and_write(job: ConvertJob, cfg: DictConfig, splits: dict[str, SplitData], part: dict) -> dict:
    for name, data in splits.items():
        if len(data.traj) == 0:
            if job.source == "ngsim":
                inputs = "files " + ", ".join(dict.fromkeys(d["file"] for d in part["datasets"]))
            else:
                inputs = "recordings " + ", ".join(f"{r['id']:02d}" for r in part["source"]["recordings"])
            raise ConvertError(
                f"the {name} split has no samples ({inputs}): convert more data, or change the split "
                f"(source.{'split_ids' if job.source == 'ngsim' else 'split'})"
            )
    return write_dataset(job, cfg, splits, part)
