"""The recorder's SUMO route (datagen/simulate.py: libsumo's getIDList + getPosition per step) against the
subscription route it replaced, on real SUMO traffic: the same samples, numbers and tables, bit for bit."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import compose_config

from datagen.job import parse_job
from datagen.scenario import build_network, routes_xml, start_sumo, sumo_command
from datagen.simulate import number_vehicles, record_flow
from datagen.tables import _named_vehicles, flow_tables, split_tables

WARMUP_S = 60.0
DURATION_S = 30.0


def _subscription_recording(job, flow, seed: int, min_lon: float):
    """The same flow recorded the way SUMO's per-vehicle subscriptions give it: every departed vehicle
    subscribed to VAR_POSITION, ``vehicle.getAllSubscriptionResults()`` each frame (sorted by id), the
    vehicles numbered in the order they first appear there. Returns frame, veh, lat, lon (sorted by
    vehicle, then frame) and the SUMO id of each number."""
    from libsumo import constants as tc

    dt = job.sumo.step_length
    first = int(round(WARMUP_S / dt))
    n_steps = first + int(round(DURATION_S / dt))
    with tempfile.TemporaryDirectory() as tmp:
        net = build_network(job.road, Path(tmp))
        routes = Path(tmp) / "flows.rou.xml"
        routes.write_text(routes_xml([flow], begin=0.0, end=n_steps * dt))
        api = start_sumo(sumo_command(net, routes, seed, n_steps * dt + dt, job.sumo))
        try:
            slowdowns = job.perturbations.process(seed, job.road.speed_limit)
            api.simulation.subscribe([tc.VAR_DEPARTED_VEHICLES_IDS])
            samples = []  # (frame, sumo id, x, y) in the order the results list them
            for k in range(n_steps):
                api.simulationStep()
                for vid in api.simulation.getSubscriptionResults()[tc.VAR_DEPARTED_VEHICLES_IDS]:
                    api.vehicle.subscribe(vid, [tc.VAR_POSITION])
                if k >= first:
                    for vid, res in api.vehicle.getAllSubscriptionResults().items():
                        samples.append((k + 1, vid, *res[tc.VAR_POSITION]))
                if (k + 1) % int(round(1 / dt)) == 0:
                    slowdowns.apply(api, api.vehicle.getIDList())
        finally:
            api.close()
    number: dict[str, int] = {}
    for _, vid, _, _ in samples:
        number.setdefault(vid, len(number) + 1)
    frame = np.array([s[0] for s in samples], dtype=np.int64)
    veh = np.array([number[s[1]] for s in samples], dtype=np.int64)
    x = np.array([s[2] for s in samples])
    y = np.array([s[3] for s in samples])
    keep = x >= min_lon
    order = np.lexsort((frame[keep], veh[keep]))
    sumo_ids = sorted(number, key=number.get)
    return frame[keep][order], veh[keep][order], y[keep][order], x[keep][order], sumo_ids


@pytest.mark.parametrize("flow_name", ["dense", "mixed"])
def test_recording_is_the_subscriptions_recording_bit_for_bit(flow_name):
    cfg = compose_config(
        "record",
        [f"flows=[{flow_name}]", f"duration={DURATION_S}", f"warmup_time={WARMUP_S}", "workers=1"],
    )
    job = parse_job(cfg)
    flow, seed = job.flows[0], job.seed
    min_lon = job.road.warmup - job.grid.half_range
    rec = record_flow(flow, job.road, seed, DURATION_S, WARMUP_S, min_lon, job.sumo, job.perturbations)
    frame, veh, lat, lon, sumo_ids = _subscription_recording(job, flow, seed, min_lon)
    assert len(rec.frame) > 1000  # tens of vehicles over 30 s
    np.testing.assert_array_equal(rec.frame, frame)
    np.testing.assert_array_equal(rec.veh, veh)
    assert rec.lat.tobytes() == lat.tobytes() and rec.lon.tobytes() == lon.tobytes()
    assert rec.sumo_ids == sumo_ids

    # The tables built from it: the same bytes as from the subscriptions' samples.
    ref = type(rec)(rec.name, frame, veh, lat, lon, sumo_ids, rec.vtypes, rec.lengths)
    ours = flow_tables(rec, 1, job.road, job.grid, job.labels, job.samples)
    theirs = flow_tables(ref, 1, job.road, job.grid, job.labels, job.samples)
    assert len(ours.traj) > 0 and ours.traj.tobytes() == theirs.traj.tobytes()
    assert ours.tracks.keys() == theirs.tracks.keys()
    assert all(ours.tracks[k].tobytes() == theirs.tracks[k].tobytes() for k in ours.tracks)


def test_vehicles_numbered_by_first_frame_then_id():
    # The numbers follow the ids' order within a frame whatever order the samples come in (SUMO's
    # getIDList lists them sorted, as its subscriptions do; the numbering does not rely on it).
    frame = np.array([5, 5, 6, 6, 6, 7, 7])
    ids = ["f.2", "f.10", "f.9", "f.10", "f.2", "f.3", "f.9"]
    veh, sumo_ids = number_vehicles(frame, ids)
    assert sumo_ids == ["f.10", "f.2", "f.9", "f.3"]  # frame 5 in string order ("f.10" < "f.2"), then 6, 7
    np.testing.assert_array_equal(veh, [2, 1, 3, 1, 2, 4, 3])


def test_named_vehicles_are_the_sorted_union_of_targets_and_grid_ids():
    rng = np.random.default_rng(0)
    rows = np.zeros((200, 8 + 3 * 49))
    rows[:, 1] = rng.integers(1, 300, 200)
    grid = rng.integers(0, 400, (200, 3 * 49))
    grid[rng.random(grid.shape) < 0.9] = 0  # most cells empty
    rows[:, 8:] = grid
    expected = np.union1d(rows[:, 1], rows[:, 8:].ravel()).astype(np.int64)
    np.testing.assert_array_equal(_named_vehicles(rows), expected[expected > 0])
    assert len(_named_vehicles(rows[:0])) == 0


def test_split_tables_of_a_recording_keep_every_named_track():
    cfg = compose_config("record", ["flows=[dense]", "duration=40", "warmup_time=60", "workers=1"])
    job = parse_job(cfg)
    min_lon = job.road.warmup - job.grid.half_range
    rec = record_flow(job.flows[0], job.road, job.seed, 40.0, 60.0, min_lon, job.sumo, job.perturbations)
    tables = flow_tables(rec, 1, job.road, job.grid, job.labels, job.samples)
    for split in split_tables([tables], job.samples).values():
        named = _named_vehicles(split.traj)
        assert len(named) > 0 and all(split.tracks.get(1, int(v)) is not None for v in named)
