"""Benchmark: recording a scenario against plain SUMO stepping of the very same scenario, in one run.

    python tests/bench/bench_record.py [--flow dense] [--duration 300] [--repeats 5] [--no-full] [--routes]

Prints one JSON object as its last line. Targets: the simulation part of the recording (SUMO with the
positions read out, ``datagen.simulate.record_flow``) <= 1.25 x plain stepping, the whole (plus tables,
split and writing) <= 1.6 x. ``--routes`` also times the ways SUMO can hand the positions over, each on
the same scenario beside plain stepping (``routes``: seconds, ratio to plain, samples, and the largest
difference from the recorder's positions):

- ``get_position``: ``vehicle.getIDList`` + ``vehicle.getPosition`` per vehicle (what the recorder does);
- ``subscriptions``: every departed vehicle subscribed to ``VAR_POSITION``, ``vehicle.getAllSubscriptionResults``;
- ``edge_context``: one context subscription on the highway's edge, ``edge.getContextSubscriptionResults``;
- ``fcd_output``: SUMO's ``--fcd-output`` (CSV, x and y, ``--precision 17`` so that the floats survive),
  read back with pandas.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
ROUTES = ("plain", "get_position", "subscriptions", "edge_context", "fcd_output")
FCD_PRECISION = 17
"""Decimals of SUMO's FCD output: enough that the text parses back to the very double (m)."""


def _read_positions(api, route: str) -> tuple[list, list]:
    """This step's vehicle ids and positions, read the way ``route`` names (TraCI getters, vehicle
    subscriptions or the edge's context subscription)."""
    from libsumo import constants as tc

    from datagen.scenario import EDGE_ID

    if route == "get_position":
        ids = api.vehicle.getIDList()
        return ids, list(map(api.vehicle.getPosition, ids))
    res = (
        api.vehicle.getAllSubscriptionResults()
        if route == "subscriptions"
        else api.edge.getContextSubscriptionResults(EDGE_ID)
    )
    return list(res), [v[tc.VAR_POSITION] for v in res.values()]


def _route_run(job, flow, route: str, tmp: Path):
    """Simulate ``flow`` as the recorder does (same network, routes, seed, slow-downs) and read the positions
    out by ``route``; returns (seconds, {(frame, sumo id): (x, y)} or None for plain)."""
    from libsumo import constants as tc

    from datagen.scenario import EDGE_ID, build_network, routes_xml, start_sumo, sumo_command

    dt = job.sumo.step_length
    first = int(round(job.warmup_time / dt))
    n_steps = first + int(round(job.duration / dt))
    per_second = int(round(1 / dt))
    t0 = time.perf_counter()
    net = build_network(job.road, tmp)
    routes = tmp / "flows.rou.xml"
    routes.write_text(routes_xml([flow], begin=0.0, end=n_steps * dt))
    cmd = sumo_command(net, routes, job.seed, n_steps * dt + dt, job.sumo)
    fcd = tmp / "fcd.csv"
    if route == "fcd_output":
        begin = f"{first * dt:.1f}"  # SUMO labels a step's output with the time the step started
        cmd += ["--fcd-output", str(fcd), "--fcd-output.attributes", "x,y", "--device.fcd.begin", begin]
        cmd += ["--precision", str(FCD_PRECISION)]
    api = start_sumo(cmd)
    slowdowns = job.perturbations.process(job.seed, job.road.speed_limit)
    if route == "subscriptions":
        api.simulation.subscribe([tc.VAR_DEPARTED_VEHICLES_IDS])
    frames = []
    gc.disable()  # as the recorder (datagen.simulate): the kept frames would make each collection longer
    try:
        for k in range(n_steps):
            if route == "edge_context" and k == first:
                road_width = job.road.n_lanes * job.road.lane_width
                api.edge.subscribeContext(EDGE_ID, tc.CMD_GET_VEHICLE_VARIABLE, road_width, [tc.VAR_POSITION])
            api.simulationStep()
            if route == "subscriptions":
                for vid in api.simulation.getSubscriptionResults()[tc.VAR_DEPARTED_VEHICLES_IDS]:
                    api.vehicle.subscribe(vid, [tc.VAR_POSITION])
            if k >= first and route in ("get_position", "subscriptions", "edge_context"):
                frames.append((k + 1, *_read_positions(api, route)))
            if (k + 1) % per_second == 0:
                slowdowns.apply(api, api.vehicle.getIDList())
    finally:
        api.close()
        gc.enable()
    if route == "fcd_output":
        import pandas as pd

        df = pd.read_csv(fcd, sep=";", float_precision="round_trip")
        frame = np.rint(df["timestep_time"].to_numpy() / dt).astype(np.int64) + 1  # the step's end
        positions = df[["vehicle_x", "vehicle_y"]].to_numpy()
        elapsed = time.perf_counter() - t0
        keys = zip(frame.tolist(), df["vehicle_id"].tolist(), strict=True)
        return elapsed, dict(zip(keys, map(tuple, positions), strict=True))
    elapsed = time.perf_counter() - t0
    if route == "plain":
        return elapsed, None
    return elapsed, {(f, vid): p for f, ids, pos in frames for vid, p in zip(ids, pos, strict=True)}


def compare_routes(job, repeats: int) -> dict:
    """Every route of :data:`ROUTES`, interleaved ``repeats`` times (machine noise hits them alike)."""
    times = {r: [] for r in ROUTES}
    samples = {}
    for _ in range(repeats):
        for route in ROUTES:
            with tempfile.TemporaryDirectory(prefix="bench-route-") as tmp:
                t, samples[route] = _route_run(job, job.flows[0], route, Path(tmp))
            times[route].append(t)
    ref = samples["get_position"]
    out = {}
    for route in ROUTES:
        entry = {
            "s": round(statistics.median(times[route]), 3),
            "ratio": round(
                statistics.median(t / p for t, p in zip(times[route], times["plain"], strict=True)), 3
            ),
        }
        got = samples[route]
        if got is not None:
            same_keys = got.keys() == ref.keys()
            diff = max(
                (abs(a - b) for k in ref if k in got for a, b in zip(got[k], ref[k], strict=True)), default=0
            )
            entry.update(samples=len(got), same_samples=same_keys, max_abs_diff_m=float(diff))
        out[route] = entry
    return out


def time_recording(job, cfg, flow, repeats: int) -> dict:
    """Plain SUMO stepping, the recorder's simulation and the recorder with its tables and writing of
    ``flow`` (``job``'s road, seed, duration and output), interleaved ``repeats`` times so that machine
    noise hits all three alike: the medians (s), their ratios to plain SUMO, and the rows and vehicle
    frames recorded."""
    from datagen.job import build_meta
    from datagen.simulate import record_flow
    from datagen.tables import flow_tables, split_tables
    from datagen.writer import write_dataset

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
    for _ in range(repeats):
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
    return {
        "plain_sumo_s": round(statistics.median(plain), 3),
        "record_sim_s": round(statistics.median(sim), 3),
        "record_total_s": round(statistics.median(full), 3),
        "ratio_sim": round(statistics.median(s / p for s, p in zip(sim, plain, strict=True)), 3),
        "ratio_total": round(statistics.median(f / p for f, p in zip(full, plain, strict=True)), 3),
        "vehicle_frames": int(len(rec.frame)),
        "rows": int(len(tables.traj)),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flow", default="dense")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-full", action="store_true", help="skip timing the default 4 x 1000 s recording")
    ap.add_argument("--routes", action="store_true", help="also time SUMO's ways of handing positions over")
    args = ap.parse_args()

    from datagen.job import parse_job, record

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
        timing = time_recording(job, cfg, job.flows[0], args.repeats)
        result = {
            "scenario": f"{args.flow}, {job.warmup_time:.0f} s warm-up + {args.duration:.0f} s recorded",
            "repeats": args.repeats,
            **timing,
            "target_ratio_sim": 1.25,
            "target_ratio_total": 1.6,
        }
        if args.routes:
            result["routes"] = compare_routes(job, args.repeats)
        if not args.no_full:
            cfg_full = compose("record", ["progress=false", f"out_dir={tmp / 'full'}"])
            t0 = time.perf_counter()
            record(cfg_full)
            result["default_4x1000s_wall_s"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(result))


if __name__ == "__main__":
    sys.exit(main())
