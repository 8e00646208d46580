"""Benchmark: recording a scenario against plain SUMO stepping of the very same scenario, in one run.

    python tests/bench/bench_record.py [--flow dense] [--duration 300] [--repeats 3] [--no-full]

Prints one JSON object as its last line. Target: recording <= 1.5x plain stepping; the default
4 x 1000 s recording in about a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flow", default="dense")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-full", action="store_true", help="skip timing the default 4 x 1000 s recording")
    args = ap.parse_args()

    from datagen.job import build_meta, parse_job, record
    from datagen.simulate import record_flow
    from datagen.tables import flow_tables, split_tables
    from datagen.writer import write_dataset

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        tmp = Path(tempfile.mkdtemp(prefix="bench-record-"))
        cfg = compose(
            "record",
            [
                f"flows=[{args.flow}]",
                f"duration={args.duration}",
                "workers=1",
                "progress=false",
                f"out_dir={tmp / 'd'}",
            ],
        )
        job = parse_job(cfg)
        flow = job.flows[0]
        kw = dict(
            flow=flow,
            road=job.road,
            seed=job.seed,
            duration=job.duration,
            warmup_time=job.warmup_time,
            min_lon=job.road.warmup - job.grid.half_range,
            opts=job.sumo,
            perturbations=job.perturbations,
        )
        plain, sim, full = [], [], []
        rows = 0
        for _ in range(args.repeats):  # interleaved, so that machine noise hits both alike
            t0 = time.perf_counter()
            record_flow(**kw, plain=True)
            plain.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            rec = record_flow(**kw)
            sim.append(time.perf_counter() - t0)
            tables = flow_tables(rec, 1, job.road, job.grid, job.labels, job.samples)
            splits = split_tables([tables], job.samples)
            write_dataset(job.out_dir, job.fmt, splits, build_meta(job, cfg, [tables], splits, [{"vehicles": 0}]))
            full.append(time.perf_counter() - t0)
            rows = len(tables.traj)
        result = {
            "scenario": f"{args.flow}, {job.warmup_time:.0f} s warm-up + {args.duration:.0f} s recorded",
            "repeats": args.repeats,
            "plain_sumo_s": round(statistics.median(plain), 3),
            "record_sim_s": round(statistics.median(sim), 3),
            "record_total_s": round(statistics.median(full), 3),
            "ratio_sim": round(statistics.median(s / p for s, p in zip(sim, plain, strict=True)), 3),
            "ratio_total": round(statistics.median(f / p for f, p in zip(full, plain, strict=True)), 3),
            "rows": rows,
            "target_ratio": 1.5,
        }
        if not args.no_full:
            cfg_full = compose("record", ["progress=false", f"out_dir={tmp / 'full'}"])
            t0 = time.perf_counter()
            record(cfg_full)
            result["default_4x1000s_wall_s"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(result))


if __name__ == "__main__":
    sys.exit(main())
