"""Simulate one traffic flow in SUMO (libsumo, subscriptions) and record every vehicle's positions."""

from __future__ import annotations

import gc
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import chain
from operator import itemgetter
from pathlib import Path

import numpy as np
import pandas as pd

from datagen.perturbations import Perturbations
from datagen.road import Road
from datagen.scenario import (
    DEFAULT_LENGTH,
    EDGE_ID,
    Flow,
    SumoOptions,
    build_network,
    routes_xml,
    start_sumo,
    sumo_command,
)


@dataclass
class FlowRecording:
    """Raw per-frame samples of one flow, sorted by (vehicle, frame); vehicle ids are 1..n."""

    name: str
    frame: np.ndarray  # (K,) int64, frame number (step index since the simulation's start)
    veh: np.ndarray  # (K,) int64
    lat: np.ndarray  # (K,) lateral position y (m)
    lon: np.ndarray  # (K,) longitudinal position x of the front bumper (m)
    sumo_ids: list[str]  # sumo_ids[i - 1] is vehicle i
    vtypes: list[str]  # vtype of vehicle i at index i - 1
    lengths: np.ndarray  # (n,) vehicle lengths (m)


@contextmanager
def _no_garbage_collection():
    """Python's cyclic garbage collector off for the block. The recording keeps every frame's
    subscription results (small acyclic dicts and tuples) until the end; each collection would walk all
    of those kept so far, which costs more than the rest of the recorder's Python together."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _step_flow(
    api, n_steps: int, first_frame: int, steps_per_second: int, second_hook, record: bool, context_range: float
):
    """Step SUMO ``n_steps`` times, calling ``second_hook(ids)`` with the vehicles on the road once a
    simulated second; with ``record``, return from ``first_frame`` on the per-step results
    (vehicle -> {VAR_POSITION: (x, y)}) of one context subscription on the highway's edge: every vehicle
    within ``context_range`` of it, sorted by id, in one libsumo call per step."""
    from libsumo import constants as tc

    frames = []
    with _no_garbage_collection():
        for k in range(n_steps):
            if record and k == first_frame:  # SUMO computes nothing for the recording during the warm-up
                api.edge.subscribeContext(EDGE_ID, tc.CMD_GET_VEHICLE_VARIABLE, context_range, [tc.VAR_POSITION])
            api.simulationStep()
            if record and k >= first_frame:
                frames.append(api.edge.getContextSubscriptionResults(EDGE_ID))
            if (k + 1) % steps_per_second == 0:
                second_hook(api.vehicle.getIDList())
    return frames


def _flatten(frames: list[dict], first_frame: int):
    """Frame numbers, SUMO ids and positions of every (step, vehicle) sample, in C-level loops."""
    from libsumo import constants as tc

    counts = np.fromiter((len(f) for f in frames), dtype=np.int64, count=len(frames))
    frame = np.repeat(np.arange(first_frame + 1, first_frame + 1 + len(frames), dtype=np.int64), counts)
    ids = list(chain.from_iterable(frames))
    get_pos = itemgetter(tc.VAR_POSITION)
    pos = np.array(list(map(get_pos, chain.from_iterable(f.values() for f in frames))), dtype=np.float64)
    return frame, ids, pos.reshape(-1, 2)


def record_flow(
    flow: Flow,
    road: Road,
    seed: int,
    duration: float,
    warmup_time: float,
    min_lon: float,
    opts: SumoOptions,
    perturbations: Perturbations,
    gui: bool = False,
    on_second=None,
    plain: bool = False,
) -> FlowRecording | None:
    """Simulate ``warmup_time + duration`` seconds of ``flow``; record the last ``duration`` seconds of
    every vehicle at ``lon >= min_lon``. ``plain=True`` only steps SUMO (the benchmark's baseline)."""
    dt = opts.step_length
    first_frame = int(round(warmup_time / dt))
    n_steps = first_frame + int(round(duration / dt))
    with tempfile.TemporaryDirectory(prefix="lanechange-sumo-") as tmp:
        tmp = Path(tmp)
        net = build_network(road, tmp)
        routes = tmp / "flows.rou.xml"
        routes.write_text(routes_xml([flow], begin=0.0, end=n_steps * dt))
        api = start_sumo(sumo_command(net, routes, seed, n_steps * dt + dt, opts, gui), gui)
        try:
            slowdowns = perturbations.process(seed, road.speed_limit)

            def second_hook(ids):
                slowdowns.apply(api, ids)
                if on_second is not None:
                    on_second()

            frames = _step_flow(
                api,
                n_steps,
                first_frame,
                int(round(1 / dt)),
                second_hook,
                record=not plain,
                context_range=road.n_lanes * road.lane_width,
            )
        finally:
            api.close()
    if plain:
        return None
    frame, ids, pos = _flatten(frames, first_frame)
    codes, uniques = pd.factorize(pd.Series(ids, dtype=object), sort=False)  # 1..n in order of appearance
    veh = codes.astype(np.int64) + 1
    sumo_ids = [str(u) for u in uniques]
    keep = pos[:, 0] >= min_lon
    frame, veh, pos = frame[keep], veh[keep], pos[keep]
    order = np.lexsort((frame, veh))
    vtypes = [vtype_of(flow, s) for s in sumo_ids]
    by_id = {vt.id: vt for vt in flow.vtypes}
    lengths = np.array([float(by_id[t].attributes.get("length", DEFAULT_LENGTH)) for t in vtypes])
    return FlowRecording(
        name=flow.name,
        frame=frame[order],
        veh=veh[order],
        lat=pos[order, 1],
        lon=pos[order, 0],
        sumo_ids=list(sumo_ids),
        vtypes=vtypes,
        lengths=lengths,
    )


def vtype_of(flow: Flow, sumo_id: str) -> str:
    """The flow's vehicle type of a vehicle, from its SUMO id ``<flow>_<vtype>_flow.<n>``."""
    stem = sumo_id.rsplit(".", 1)[0]
    return stem[len(flow.name) + 1 : -len("_flow")]
