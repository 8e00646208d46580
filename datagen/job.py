"""The recording job behind ``datagen/record.py``: every input checked into one :class:`RecordJob` before
SUMO starts, the flows simulated in parallel processes (each into its tables; the workers end with the
recorder, :func:`datagen.workers.watch_parent`), the tables split by time (:mod:`datagen.tables`), and the
dataset written whole with its ``meta.json`` (:mod:`datagen.writer`)."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from datagen.dataset import FORMATS, TRAJ_COLUMNS, SplitData
from datagen.files import clean_stale_stages, output_dir_problem
from datagen.grid import GridSpec
from datagen.labels import BRAKING, KEEP, LEFT_CHANGE, NORMAL, RIGHT_CHANGE, LabelSpec
from datagen.perturbations import Perturbations
from datagen.road import Road
from datagen.scenario import MAX_SEED, Flow, SumoOptions, sumo_version
from datagen.simulate import record_flow
from datagen.tables import FlowTables, SampleSpec, flow_tables, split_meta, split_tables
from datagen.workers import watch_parent
from datagen.writer import ForeignFilesError, foreign_files_problem, write_dataset

RUNTIME_KEYS = ("out_dir", "gui", "workers", "progress", "max_duration")
"""Config keys that do not change the data (left out of meta.json, so output stays byte-identical)."""


class ConfigError(ValueError):
    """Bad recorder input, reported as one line before SUMO starts."""


class RecordError(ValueError):
    """A recording that ran but cannot become a dataset (no samples, the disk full), in one line."""


@dataclass(frozen=True)
class RecordJob:
    """Everything one recording needs, checked (:func:`parse_job`); ``conf/record.yaml`` names each field."""

    road: Road
    grid: GridSpec
    labels: LabelSpec
    samples: SampleSpec
    sumo: SumoOptions
    perturbations: Perturbations
    flows: tuple[Flow, ...]
    duration: float
    warmup_time: float
    seed: int
    out_dir: Path
    fmt: str
    gui: bool
    workers: int
    progress: bool


def parse_job(cfg: DictConfig) -> RecordJob:
    """Check every input before anything runs; raise ConfigError with one line on the first problem."""
    duration, warmup = _times(cfg)
    names, seed = _flows_and_seed(cfg)
    if cfg.format not in FORMATS:
        raise ConfigError(f"unknown format '{cfg.format}': use one of {list(FORMATS)}")
    out_dir = Path(str(cfg.out_dir))
    check_out_dir(out_dir)
    try:
        road = instantiate(cfg.road)
        grid = instantiate(cfg.grid)
        samples = instantiate(cfg.samples, split=tuple(cfg.samples.split))
        flows = tuple(Flow.from_config(n, cfg.flow_defs[n]) for n in names)
        perturbations = Perturbations.from_config(cfg.perturbations)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if abs(sum(samples.split) - 1.0) > 1e-9 or min(samples.split) < 0:
        raise ConfigError(
            f"samples.split must be three non-negative fractions summing to 1, got {list(samples.split)}"
        )
    if samples.anchor_stride < 1:
        raise ConfigError(f"samples.anchor_stride must be >= 1, got {samples.anchor_stride}")
    sumo = instantiate(cfg.sumo, extra_args=tuple(cfg.sumo.extra_args))
    sample_frames = samples.history_frames + samples.min_future_frames + 1
    if round(duration / sumo.step_length) < sample_frames:
        raise ConfigError(
            f"duration={cfg.duration} s is shorter than one sample ({samples.history_frames} frames of "
            f"history + {samples.min_future_frames} of future + the anchor = "
            f"{sample_frames * sumo.step_length:g} s): e.g. duration=1000"
        )
    return RecordJob(
        road=road,
        grid=grid,
        labels=instantiate(cfg.labels),
        samples=samples,
        sumo=sumo,
        perturbations=perturbations,
        flows=flows,
        duration=duration,
        warmup_time=warmup,
        seed=int(seed),
        out_dir=out_dir,
        fmt=str(cfg.format),
        gui=bool(cfg.gui),
        workers=max(1, int(cfg.workers)),
        progress=bool(cfg.progress),
    )


def _times(cfg: DictConfig) -> tuple[float, float]:
    """``duration`` (> 0) and ``warmup_time`` (>= 0), finite seconds, each at most ``max_duration``."""
    try:
        duration = float(cfg.duration)
    except (TypeError, ValueError):
        raise ConfigError(f"duration must be a number of seconds, got '{cfg.duration}'") from None
    if not duration > 0 or not math.isfinite(duration):
        raise ConfigError(
            f"duration must be a positive number of seconds, got {cfg.duration}: e.g. duration=1000"
        )
    try:
        warmup = float(cfg.warmup_time)
    except (TypeError, ValueError):
        raise ConfigError(f"warmup_time must be a number of seconds, got '{cfg.warmup_time}'") from None
    if not warmup >= 0 or not math.isfinite(warmup):
        raise ConfigError(f"warmup_time must be >= 0 and finite, got {cfg.warmup_time}")
    longest = float(cfg.max_duration)
    for key, value in (("duration", duration), ("warmup_time", warmup)):
        if value > longest:
            raise ConfigError(
                f"{key}={value:g} s is longer than max_duration={longest:g} s (conf/record.yaml): record "
                f"less, e.g. duration=1000, or raise max_duration= if you mean it"
            )
    return duration, warmup


def _flows_and_seed(cfg: DictConfig) -> tuple[list[str], int]:
    """The flows (known, each once) and the seed (flow i gets seed + i, all within SUMO's seeds)."""
    names = list(cfg.flows) if not isinstance(cfg.flows, str) else [cfg.flows]
    known = sorted(cfg.flow_defs)
    if not names:
        raise ConfigError(f"flows is empty: choose from {known}, e.g. flows=[light,dense]")
    for n in names:
        if n not in cfg.flow_defs:
            raise ConfigError(f"unknown flow '{n}': choose from {known} (conf/flow/*.yaml)")
    if len(set(names)) != len(names):
        raise ConfigError(f"flows lists a flow twice: {names}")
    seed = cfg.seed
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED - (len(names) - 1):
        raise ConfigError(
            f"seed must be a whole number from 0 to {MAX_SEED - (len(names) - 1)} (flow i gets seed + i), "
            f"got {seed}: e.g. seed=42"
        )
    return names, seed


def check_out_dir(out_dir: Path) -> None:
    """A dataset can replace ``out_dir``: it and the folder above it are writable, and it holds nothing
    but a dataset's files (:func:`datagen.writer.foreign_files_problem`). ConfigError with one line."""
    problem = output_dir_problem(out_dir, "out_dir")
    if problem is None and out_dir.is_dir():
        problem = output_dir_problem(out_dir.absolute().parent, "out_dir's folder") or foreign_files_problem(
            out_dir
        )
    if problem is not None:
        raise ConfigError(problem)


# ------------------------------------------------------------------------------------- the work
def _simulate(args) -> tuple[FlowTables, dict]:
    """One flow, in a worker process: SUMO, then its tables (so that they are built in parallel too)."""
    job, i, queue = args
    flow = job.flows[i]
    tick = (lambda: queue.put(i)) if queue is not None else None
    t0 = time.perf_counter()
    rec = record_flow(
        flow,
        job.road,
        seed=job.seed + i,
        duration=job.duration,
        warmup_time=job.warmup_time,
        min_lon=job.road.warmup - job.grid.half_range,
        opts=job.sumo,
        perturbations=job.perturbations,
        gui=job.gui,
        on_second=tick,
    )
    t1 = time.perf_counter()
    if len(rec.veh) == 0:
        raise RecordError(
            f"flow '{flow.name}' recorded no vehicle on the recorded section in duration={job.duration:g} s "
            f"after warmup_time={job.warmup_time:g} s: record longer (duration=, warmup_time=)"
        )
    tables = flow_tables(rec, i + 1, job.road, job.grid, job.labels, job.samples)
    stats = {
        "vehicles": int(len(np.unique(rec.veh))),
        "vtypes": _vtype_counts([rec.vtypes[v - 1] for v in np.unique(rec.veh)]),
        "rows": int(len(tables.traj)),
        "dropped_vehicles": tables.dropped_vehicles,
        "sim_s": t1 - t0,
        "build_s": time.perf_counter() - t1,
    }
    return tables, stats


def _vtype_counts(vtypes: list[str]) -> dict[str, int]:
    names, counts = np.unique(np.array(vtypes, dtype=str), return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts, strict=True)}


def simulate_flows(job: RecordJob) -> tuple[list[FlowTables], list[dict]]:
    """Run every flow (in ``job.workers`` processes), one progress bar per flow in simulated seconds."""
    from tqdm import tqdm

    total = int(round(job.warmup_time + job.duration))
    n = len(job.flows)
    bars = [
        tqdm(total=total, desc=f"{f.name:>7}", unit="s", position=i, leave=True, disable=not job.progress)
        for i, f in enumerate(job.flows)
    ]
    try:
        if job.workers == 1 or n == 1 or job.gui:
            results = []
            for i in range(n):
                results.append(_simulate_inline(job, i, bars[i]))
        else:
            ctx = mp.get_context("spawn")
            queue = ctx.Queue()
            pool = ProcessPoolExecutor(
                max_workers=min(job.workers, n),
                mp_context=ctx,
                initializer=_init_worker,
                initargs=(queue, os.getpid()),
            )
            try:
                # the workers start with Ctrl-C ignored (the disposition survives their exec), so that
                # only the recorder handles it, also while a worker is still importing
                handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
                try:
                    futures = [pool.submit(_simulate_in_worker, job, i) for i in range(n)]
                finally:
                    signal.signal(signal.SIGINT, handler)
                while not all(f.done() for f in futures):
                    _drain(queue, bars, timeout=0.2)
                _drain(queue, bars, timeout=0)
                results = [f.result() for f in futures]
            except BaseException:  # Ctrl-C or a failed flow: the other flows' workers are not waited for
                for p in list((pool._processes or {}).values()):
                    p.terminate()
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown()
    finally:
        for b in bars:
            b.close()
    return [r[0] for r in results], [r[1] for r in results]


_progress_queue = None
"""A worker's queue of finished simulated seconds (set by :func:`_init_worker`)."""


def _init_worker(queue, parent: int) -> None:
    """A pool worker's start: it ends with the recorder (a killed recorder leaves no worker behind), and
    reports its progress on ``queue``."""
    global _progress_queue
    watch_parent(parent)
    _progress_queue = queue


def _simulate_in_worker(job: RecordJob, i: int) -> tuple[FlowTables, dict]:
    return _simulate((job, i, _progress_queue))


def _simulate_inline(job: RecordJob, i: int, bar) -> tuple[FlowTables, dict]:
    class _Q:
        def put(self, _):
            bar.update(1)

    return _simulate((job, i, _Q()))


def _drain(queue, bars, timeout: float) -> None:
    import queue as q

    try:
        while True:
            i = queue.get(timeout=timeout) if timeout else queue.get_nowait()
            bars[i].update(1)
    except q.Empty:
        pass


def class_counts(traj: np.ndarray) -> dict:
    """Rows per maneuver class (:mod:`datagen.labels`) of a ``traj`` table."""
    lat, lon = traj[:, TRAJ_COLUMNS.index("lat")], traj[:, TRAJ_COLUMNS.index("lon")]
    lat_classes = ((KEEP, "keep"), (LEFT_CHANGE, "left"), (RIGHT_CHANGE, "right"))
    lat_counts = {name: int(np.sum(lat == k)) for k, name in lat_classes}
    lon_counts = {name: int(np.sum(lon == k)) for k, name in ((NORMAL, "normal"), (BRAKING, "braking"))}
    return {"lat": lat_counts, "lon": lon_counts}


def describe_dataset(
    road: Road,
    grid: GridSpec,
    labels: LabelSpec,
    samples: SampleSpec,
    frame_rate_hz: float,
    flows: list[FlowTables],
    splits: dict[str, SplitData],
) -> dict:
    """The part of meta.json every dataset of the recorder's tables has (the recorder's and the closed
    loop's export): units, coordinates, columns, every spec, the split rule and per-split counts."""
    return {
        "units": {"length": "m", "time": "s", "speed": "m/s"},
        "frame_rate_hz": round(frame_rate_hz, 6),
        "coordinates": {
            "localX": "lateral position y (m), left positive; lane centers "
            + ", ".join(f"{road.lane_center(i):.2f}" for i in range(road.n_lanes)),
            "localY": "longitudinal position x of the front bumper (m)",
            "laneId": "SUMO lane index, 0 = rightmost, grows to the left",
        },
        "traj_columns": [*TRAJ_COLUMNS, *(f"grid_{k}" for k in range(grid.size))],
        "grid": asdict(grid),
        "labels": asdict(labels),
        "samples": {**asdict(samples), "split": list(samples.split)},
        "split": split_meta(flows, samples),
        "road": asdict(road),
        "counts": {
            s: {
                "rows": int(len(d.traj)),
                "vehicles": int(len(np.unique(d.traj[:, :2], axis=0))) if len(d.traj) else 0,
                "tracks": len(d.tracks),
                "maneuvers": class_counts(d.traj),
            }
            for s, d in splits.items()
        },
    }


def build_meta(
    job: RecordJob, cfg: DictConfig, flows: list[FlowTables], splits: dict[str, SplitData], stats: list[dict]
) -> dict:
    """meta.json's description of the dataset (the writer adds the file entries): :func:`describe_dataset`,
    the seed, SUMO's version, the perturbations, per-flow counts and the resolved config (less
    :data:`RUNTIME_KEYS`)."""
    config = OmegaConf.to_container(cfg, resolve=True)
    for k in RUNTIME_KEYS:
        config.pop(k, None)
    return {
        "seed": job.seed,
        "sumo_version": sumo_version(),
        **describe_dataset(
            job.road, job.grid, job.labels, job.samples, 1.0 / job.sumo.step_length, flows, splits
        ),
        "perturbations": asdict(job.perturbations),
        "datasets": [
            {"dsId": i + 1, "flow": f.name, **{k: v for k, v in st.items() if not k.endswith("_s")}}
            for i, (f, st) in enumerate(zip(job.flows, stats, strict=True))
        ],
        "config": config,
    }


def summary(meta: dict, out_dir: Path, wall_s: float) -> str:
    """The table the recorder prints at the end: vehicles and rows per flow, rows and classes per split."""
    lines = [f"recorded {len(meta['datasets'])} flow(s) into {out_dir}/ ({meta['format']}) in {wall_s:.1f} s"]
    lines.append(f"  {'dsId':>4} {'flow':>7} {'vehicles':>9} {'rows':>8}")
    for d in meta["datasets"]:
        lines.append(f"  {d['dsId']:>4} {d['flow']:>7} {d['vehicles']:>9} {d['rows']:>8}")
    lines.append(
        f"  {'split':>12} {'rows':>8} {'vehicles':>9} {'keep':>7} {'left':>6} {'right':>6} "
        f"{'normal':>7} {'brake':>6}"
    )
    for s, c in meta["counts"].items():
        m = c["maneuvers"]
        lines.append(
            f"  {s:>12} {c['rows']:>8} {c['vehicles']:>9} {m['lat']['keep']:>7} {m['lat']['left']:>6} "
            f"{m['lat']['right']:>6} {m['lon']['normal']:>7} {m['lon']['braking']:>6}"
        )
    lines.append(f"  digest {meta['digest'][:16]}  SUMO {meta['sumo_version']}")
    return "\n".join(lines)


def record(cfg: DictConfig) -> dict:
    """The whole job; returns meta.json's content."""
    job = parse_job(cfg)
    for line in clean_stale_stages(job.out_dir):  # the staged folders of recorders that were killed
        print(line)
    t0 = time.perf_counter()
    tables, stats = simulate_flows(job)
    splits = split_tables(tables, job.samples)
    if not any(len(d.traj) for d in splits.values()):
        raise RecordError(
            f"the recording has no samples (no vehicle with {job.samples.history_frames} frames of history "
            f"on the recorded section): record longer (duration={job.duration:g})"
        )
    try:
        meta = write_dataset(job.out_dir, job.fmt, splits, build_meta(job, cfg, tables, splits, stats))
    except ForeignFilesError as exc:
        raise RecordError(str(exc)) from None
    except OSError as exc:  # the disk full, the folder made read-only meanwhile: the older dataset stays
        raise RecordError(
            f"writing the dataset into '{job.out_dir}' failed ({exc.strerror or exc}); the folder is as it "
            "was: free some space or choose another out_dir="
        ) from None
    print(summary(meta, job.out_dir, time.perf_counter() - t0))
    return meta
