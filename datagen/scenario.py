"""The highway scenario as SUMO runs it: the network (built by SUMO's netconvert), the traffic flows and
their vehicle types (the routes file), SUMO's command line and its start (libsumo in-process, or sumo-gui
through TraCI). The recorder and the closed-loop evaluation both build their simulations here.

Surrounding vehicles (paper, Simulation): IDM car following, LC2013 lane changing with the tendency to
keep right cancelled (``lcKeepRight=0``) and overtaking allowed on every lane (``lcOvertakeRight=1``).
Heterogeneous desired speeds come from each vehicle type's ``speedFactor`` distribution.
"""

from __future__ import annotations

import functools
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from datagen.road import Road

EDGE_ID = "highway"
ROUTE_ID = "highway_route"
DEFAULT_LENGTH = 5.0
"""SUMO's default vehicle length (m), for a vehicle type that sets none (conf/vtype/*.yaml set theirs)."""


def sumo_home() -> str:
    """SUMO's home from the eclipse-sumo wheel (``SUMO_HOME`` is set from it if unset)."""
    import sumo

    os.environ.setdefault("SUMO_HOME", sumo.SUMO_HOME)
    return sumo.SUMO_HOME


def sumo_binary(name: str) -> str:
    """Path of a SUMO executable (``sumo``, ``sumo-gui``, ``netconvert``) of the installed wheel."""
    path = Path(sumo_home()) / "bin" / name
    if not path.exists():
        raise FileNotFoundError(f"SUMO's '{name}' not found under {path.parent}: reinstall eclipse-sumo")
    return str(path)


@functools.cache
def sumo_version() -> str:
    """The installed SUMO's version line (recorded in meta.json); asked once per process (it starts
    SUMO's binary, ~50-90 ms)."""
    out = subprocess.run([sumo_binary("sumo"), "--version"], capture_output=True, text=True, check=True)
    return out.stdout.splitlines()[0].strip()


@dataclass(frozen=True)
class VehicleType:
    """A SUMO ``vType`` and its share of a flow; ``attributes`` go into the XML as they are."""

    id: str
    probability: float
    attributes: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Flow:
    """One traffic flow (conf/flow/*.yaml): Poisson arrivals of ``vehs_per_hour`` over all lanes; the
    depart defaults are the flows' in conf/flow."""

    name: str
    vehs_per_hour: float
    vtypes: tuple[VehicleType, ...]
    depart_speed: str = "desired"
    depart_lane: str = "random"

    @classmethod
    def from_config(cls, name: str, cfg) -> Flow:
        vtypes = tuple(
            VehicleType(str(k), float(v["probability"]), dict(v.get("attributes", {})))
            for k, v in cfg["vtypes"].items()
        )
        if cfg["vehs_per_hour"] <= 0 or not vtypes or any(t.probability <= 0 for t in vtypes):
            raise ValueError(f"flow '{name}': need vehs_per_hour > 0 and vtypes with probability > 0")
        return cls(
            name=name,
            vehs_per_hour=float(cfg["vehs_per_hour"]),
            vtypes=vtypes,
            depart_speed=str(cfg.get("depart_speed", cls.depart_speed)),
            depart_lane=str(cfg.get("depart_lane", cls.depart_lane)),
        )


def network_xml(road: Road, start: float = 0.0) -> tuple[str, str]:
    """Plain node and edge XML of the straight highway from x = ``start`` to ``road.length`` (m), lanes
    spread to the right of y = 0; lanes of unequal widths (``road.lane_widths``, e.g. a recording's
    markings) each get their own."""
    nodes = (
        "<nodes>\n"
        f'  <node id="start" x="{start:.2f}" y="0.00"/>\n'
        f'  <node id="end" x="{road.length:.2f}" y="0.00"/>\n'
        "</nodes>\n"
    )
    widths = road.lane_widths
    lanes = (
        ""
        if len(set(widths)) == 1
        else "".join(f'\n    <lane index="{i}" width="{w:.3f}"/>' for i, w in enumerate(widths)) + "\n  "
    )
    edges = (
        "<edges>\n"
        f'  <edge id="{EDGE_ID}" from="start" to="end" numLanes="{road.n_lanes}" '
        f'speed="{road.speed_limit:.2f}" width="{road.lane_width:.2f}" spreadType="right"'
        + (f">{lanes}</edge>\n" if lanes else "/>\n")
        + "</edges>\n"
    )
    return nodes, edges


def build_network(road: Road, workdir: Path, start: float = 0.0) -> Path:
    """Run SUMO's netconvert on the plain XML (:func:`network_xml`); returns the ``.net.xml`` path. The
    coordinates are kept as given (netconvert would otherwise shift a road starting at x != 0 to 0)."""
    workdir.mkdir(parents=True, exist_ok=True)
    nodes, edges = network_xml(road, start)
    (workdir / "highway.nod.xml").write_text(nodes)
    (workdir / "highway.edg.xml").write_text(edges)
    net = workdir / "highway.net.xml"
    cmd = [
        sumo_binary("netconvert"),
        "--node-files",
        str(workdir / "highway.nod.xml"),
        "--edge-files",
        str(workdir / "highway.edg.xml"),
        "--output-file",
        str(net),
        "--no-turnarounds",
        "true",
        "--no-warnings",
        "true",
        "--offset.disable-normalization",
        "true",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"netconvert failed: {res.stderr.strip().splitlines()[-1:]}")
    return net


def routes_xml(flows: list[Flow], begin: float, end: float, extra_vtypes: str = "") -> str:
    """Routes file: every flow's vTypes and one Poisson flow per vehicle type."""
    lines = ["<routes>"]
    for flow in flows:
        for vt in flow.vtypes:
            attrs = " ".join(f"{k}={quoteattr(str(v))}" for k, v in vt.attributes.items())
            lines.append(f'  <vType id="{flow.name}_{vt.id}" {attrs}/>')
    if extra_vtypes:
        lines.append(extra_vtypes)
    lines.append(f'  <route id="{ROUTE_ID}" edges="{EDGE_ID}"/>')
    for flow in flows:
        total = sum(vt.probability for vt in flow.vtypes)
        for vt in flow.vtypes:
            rate = flow.vehs_per_hour / 3600.0 * vt.probability / total  # vehicles per second
            if rate <= 0:  # an empty scenario (tests place their own vehicles)
                continue
            lines.append(
                f'  <flow id="{flow.name}_{vt.id}_flow" type="{flow.name}_{vt.id}" route="{ROUTE_ID}" '
                f'begin="{begin:.1f}" end="{end:.1f}" period="exp({rate:.6f})" '
                f'departLane="{flow.depart_lane}" departSpeed="{flow.depart_speed}" departPos="base"/>'
            )
    lines.append("</routes>\n")
    return "\n".join(lines)


@dataclass(frozen=True)
class SumoOptions:
    """SUMO run options (conf/sumo/default.yaml)."""

    step_length: float
    """Simulation step (s): T_s, one frame of the recording."""
    lanechange_duration: float
    """Time (s) SUMO takes to move a lane change across, instead of jumping."""
    extra_args: tuple[str, ...]
    """Further SUMO command-line arguments, as they are."""


MAX_SEED = 2**31 - 1
"""The largest seed SUMO's ``--seed`` takes (a 32-bit signed integer); seeds are >= 0."""


def sumo_command(
    net: Path,
    routes: Path,
    seed: int,
    end: float,
    opts: SumoOptions,
    gui: bool = False,
    gui_keep_open: bool = False,
) -> list[str]:
    """SUMO's command line for ``net`` and ``routes``, from time 0 to ``end`` (s). With ``gui``, sumo-gui
    plays at once (``--start``: as a TraCI server it otherwise waits for its play button) without a delay
    of its own (``--delay 0``: whoever steps it paces it) and quits when the client closes the connection
    (``--quit-on-end``), unless ``gui_keep_open``."""
    playback = ["--start", "--delay", "0", *([] if gui_keep_open else ["--quit-on-end"])] if gui else []
    return [
        sumo_binary("sumo-gui" if gui else "sumo"),
        "--net-file",
        str(net),
        "--route-files",
        str(routes),
        "--step-length",
        f"{opts.step_length}",
        "--seed",
        str(int(seed)),
        "--begin",
        "0",
        "--end",
        f"{end:.1f}",
        "--lanechange.duration",
        f"{opts.lanechange_duration}",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--duration-log.disable",
        "true",
        *playback,
        *opts.extra_args,
    ]


def start_sumo(cmd: list[str], gui: bool = False):
    """Start SUMO in-process through libsumo (or sumo-gui through TraCI when ``gui``); returns the API
    module (``libsumo`` or ``traci``, the same functions)."""
    sumo_home()
    if gui:
        if not os.environ.get("DISPLAY"):
            raise RuntimeError("gui=true needs a display (DISPLAY is not set): run without gui=true")
        import traci as api
    else:
        import libsumo as api
    api.start(cmd)
    return api
