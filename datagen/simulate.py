"""Simulate one traffic flow in SUMO (libsumo, in-process) and record every vehicle's positions."""

from __future__ import annotations

import gc
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import chain
from pathlib import Path

import numpy as np
import pandas as pd

from datagen.perturbations import Perturbations
from datagen.road import Road
from datagen.scenario import (
    DEFAULT_LENGTH,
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
    """Python's cyclic garbage collector off for the block. The recording keeps every frame's ids and
    positions (acyclic tuples and lists, freed by reference counting) until the end; the collections their
    creation would trigger walk what was kept so far, a third more time for the Python that keeps them."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _step_flow(api, n_steps: int, first_frame: int, steps_per_second: int, second_hook, record: bool):
    """Step SUMO ``n_steps`` times, calling ``second_hook(ids)`` with the vehicles on the road once a
    simulated second; with ``record``, return from ``first_frame`` on every step's vehicle ids and their
    positions (x, y), as two sequences per step.

    The positions are libsumo's ``vehicle.getPosition`` of every id in ``vehicle.getIDList`` (direct C++
    calls, well under a microsecond a vehicle). A per-vehicle or an edge context subscription of
    ``VAR_POSITION`` gives the same numbers but costs SUMO time in every step and then more to convert its
    results to Python, and SUMO's FCD output at the digits that keep the floats exact costs more to format
    and to read back (``tests/bench/bench_record.py --routes`` times them side by side)."""
    frames = []
    get_position = api.vehicle.getPosition
    with _no_garbage_collection():
        for k in range(n_steps):
            api.simulationStep()
            ids = api.vehicle.getIDList() if record and k >= first_frame else None
            if ids is not None:
                frames.append((ids, list(map(get_position, ids))))
            if (k + 1) % steps_per_second == 0:
                second_hook(ids if ids is not None else api.vehicle.getIDList())
    return frames


def _flatten(frames: list[tuple], first_frame: int):
    """Frame numbers, SUMO ids and positions (K, 2) of every (step, vehicle) sample, in C-level loops."""
    counts = np.fromiter((len(ids) for ids, _ in frames), dtype=np.int64, count=len(frames))
    frame = np.repeat(np.arange(first_frame + 1, first_frame + 1 + len(frames), dtype=np.int64), counts)
    ids = list(chain.from_iterable(ids for ids, _ in frames))
    coords = chain.from_iterable(chain.from_iterable(pos for _, pos in frames))
    pos = np.fromiter(coords, dtype=np.float64, count=2 * len(ids))
    return frame, ids, pos.reshape(-1, 2)


def number_vehicles(frame: np.ndarray, ids: list[str]) -> tuple[np.ndarray, list[str]]:
    """Vehicle numbers 1..n of the samples' SUMO ``ids``: in the order of the vehicles' first frame, those
    first seen in the same frame in the order of their ids. Returns each sample's number and the SUMO id
    of every number (index ``i - 1``)."""
    codes, uniques = pd.factorize(pd.Series(ids, dtype=object), sort=False)  # in order of first sample
    _, first_sample = np.unique(codes, return_index=True)
    entry = frame[first_sample]
    order = sorted(range(len(uniques)), key=lambda j: (entry[j], uniques[j]))
    number = np.empty(len(uniques), dtype=np.int64)
    number[order] = np.arange(1, len(uniques) + 1)
    return number[codes], [str(uniques[j]) for j in order]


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

            frames = _step_flow(api, n_steps, first_frame, int(round(1 / dt)), second_hook, record=not plain)
        finally:
            api.close()
    if plain:
        return None
    frame, ids, pos = _flatten(frames, first_frame)
    veh, sumo_ids = number_vehicles(frame, ids)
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
