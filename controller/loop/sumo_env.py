"""The closed loop's SUMO side: the recorder's highway and flows, with one ego vehicle in them.

The ego is a real SUMO vehicle the others react to. Under an MPC policy SUMO's own driving of it is
off (speed mode 0, lane-change mode 0) and it is placed each step from the bicycle-model plant with
``moveToXY`` (``keepRoute=2``: free lateral placement) and ``setSpeed``; under the ``sumo`` policy SUMO's
IDM + LC2013 drive it at the ego's desired speed. Collisions are detected by SUMO
(``getCollidingVehiclesIDList``) and by an own rectangle-overlap check (SUMO only checks vehicles on
the same lane, and a moved ego can straddle two).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from libsumo import constants as tc

from controller.loop.ego import EgoParams
from controller.loop.perception import Observation
from datagen.perturbations import Perturbations
from datagen.road import Road
from datagen.scenario import (
    EDGE_ID,
    ROUTE_ID,
    Flow,
    SumoOptions,
    build_network,
    routes_xml,
    start_sumo,
    sumo_command,
)

EGO_ID = "ego"
COLLISION_ARGS = ("--collision.action", "warn", "--collision.mingap-factor", "0", "--time-to-teleport", "-1")
"""SUMO's collision handling in the closed loop: collisions are reported (the vehicles stay), a gap below
minGap is none, and no vehicle is ever teleported."""


@dataclass(frozen=True)
class SumoLauncher:
    """How an episode starts its simulation: ``start(cmd)`` returns the API module (libsumo, or TraCI
    for sumo-gui, whose context subscriptions carry no variable parameters); ``keep_open``: sumo-gui
    stays open after the simulation's end."""

    start: Callable[[list[str]], Any]
    gui: bool = False
    keep_open: bool = False


LIBSUMO = SumoLauncher(start=start_sumo)
"""SUMO in-process (libsumo), no window."""


class InsertedVehicle(Protocol):
    """A vehicle a scenario inserts beside the ego (:meth:`SumoEpisode.add_scripted`): it drives at its
    desired ``speed`` (m/s) in its ``lane``, never changes lanes on its own and draws no random slow-downs.
    Optional ``vclass`` (SUMO vehicle class), ``decel`` (m/s^2, its maximum comfortable deceleration),
    ``lane_change_mode`` (SUMO's; non-zero: its own lane-change model decides its changes) and
    ``lane_change_params`` (``(name, value)`` pairs of that model's parameters, e.g. ``lcSpeedGain``)."""

    id: str
    depart_x: float  # m, front bumper
    lane: int
    speed: float  # m/s
    length: float  # m


@dataclass
class EgoTruth:
    """The ego as SUMO sees it after a step."""

    lat: float
    lon: float
    speed: float
    accel: float
    angle_deg: float


class SumoEpisode:
    """One flow with one ego, stepped by the closed loop."""

    def __init__(
        self,
        road: Road,
        flow: Flow,
        seed: int,
        opts: SumoOptions,
        perturbations: Perturbations,
        ego: EgoParams,
        warmup_time: float,
        end_time: float,
        context_range: float,
        launcher: SumoLauncher = LIBSUMO,
        eager_insert: bool = False,
    ) -> None:
        """``launcher``: how SUMO is started (:data:`LIBSUMO`; sumo-gui's is
        :meth:`controller.loop.gui.SumoGui.launcher`, which keeps its window for the next episode when
        this one closes). ``eager_insert``: SUMO
        tries every pending vehicle each step (``--eager-insert``), so that a scripted vehicle waiting for
        room never delays the flow's own insertions (by default a vehicle that finds no room holds back
        every later one on its edge, the flow's too); set for scenarios (controller/loop/scenarios.py)."""
        self.road, self.ego, self.opts = road, ego, opts
        self.launcher = launcher
        self.slowdowns = perturbations.process(seed, road.speed_limit)  # per-vehicle generators
        self.warmup_time = warmup_time
        self.context_range = context_range
        self._tmp = tempfile.TemporaryDirectory(prefix="lanechange-loop-")
        tmp = Path(self._tmp.name)
        net = build_network(road, tmp)
        attrs = " ".join(f'{k}="{v}"' for k, v in dict(ego.sumo_attributes).items())
        ego_vtype = f'  <vType id="ego" length="{ego.length}" width="{ego.width}" {attrs}/>'
        routes = tmp / "flows.rou.xml"
        routes.write_text(routes_xml([flow], begin=0.0, end=end_time, extra_vtypes=ego_vtype))
        cmd = sumo_command(net, routes, seed, end_time + 10.0, opts, launcher.gui, launcher.keep_open)
        cmd += COLLISION_ARGS
        if eager_insert:
            cmd += ["--eager-insert", "true"]
        self.api = launcher.start(cmd)
        self.step_index = 0
        self.scripted: set[str] = set()  # vehicles a scenario drives: no random slow-downs
        self.steps_per_second = int(round(1.0 / opts.step_length))

    # ------------------------------------------------------------------------------- stepping
    def step(self) -> None:
        self.api.simulationStep()
        self.step_index += 1
        if self.step_index % self.steps_per_second == 0:
            ids = [v for v in self.api.vehicle.getIDList() if v != EGO_ID and v not in self.scripted]
            self.slowdowns.apply(self.api, ids)

    def warm_up(self) -> None:
        while self.step_index * self.opts.step_length < self.warmup_time - 1e-9:
            self.step()

    def insert_ego(self) -> None:
        """Insert the ego, driven by SUMO (retrying each step until SUMO finds room), and subscribe to
        its surroundings."""
        api, e = self.api, self.ego
        api.vehicle.add(
            EGO_ID,
            ROUTE_ID,
            typeID="ego",
            depart="now",
            departPos=f"{e.depart_x:.2f}",
            departLane=str(e.depart_lane),
            departSpeed=f"{e.depart_speed:.2f}",
        )
        for _ in range(600):
            self.step()
            if EGO_ID in api.vehicle.getIDList():
                break
        else:
            raise RuntimeError("SUMO could not insert the ego within 60 s")
        self.subscribe_ego()

    def subscribe_ego(self) -> None:
        """Subscribe to the ego's state and to the vehicles around it."""
        api = self.api
        api.vehicle.subscribe(EGO_ID, [tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_ANGLE])
        # Each neighbour's acceleration and SUMO leader (looking as far ahead as the context reaches):
        # the decelerations the ego imposes on the vehicles that follow it (imposed_decelerations).
        variables = [tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_LENGTH, tc.VAR_WIDTH, tc.VAR_ACCELERATION]
        if not self.launcher.gui:
            api.vehicle.subscribeContext(
                EGO_ID,
                tc.CMD_GET_VEHICLE_VARIABLE,
                self.context_range,
                [*variables, tc.VAR_LEADER],
                tc.INVALID_DOUBLE_VALUE,  # begin and end: libsumo's defaults, the whole simulation
                tc.INVALID_DOUBLE_VALUE,
                {tc.VAR_LEADER: self.context_range},
            )
        else:  # TraCI's context subscriptions carry no variable parameters: leaders are asked per vehicle
            api.vehicle.subscribeContext(EGO_ID, tc.CMD_GET_VEHICLE_VARIABLE, self.context_range, variables)

    def add_scripted(self, vehicles: Iterable[InsertedVehicle]) -> None:
        """Insert scenario vehicles now (e.g. a slow truck ahead of the ego); SUMO inserts each at the
        next step where it finds room (:meth:`on_road` tells, :meth:`cancel` withdraws one)."""
        api = self.api
        for v in vehicles:
            vtype = f"scripted_{v.id}"
            api.vehicletype.copy("DEFAULT_VEHTYPE", vtype)
            api.vehicletype.setLength(vtype, v.length)
            speed = round(float(v.speed), 2)  # as departSpeed is written: the caps below are its own
            api.vehicletype.setMaxSpeed(vtype, speed)
            api.vehicletype.setSpeedDeviation(vtype, 0.0)  # draws no speed factor from SUMO's generator
            # its desired speed is its speed, above the limit too (SUMO refuses a departure speed above
            # limit x speed factor, e.g. a leader inserted at the ego's 27 m/s on the 25 m/s road)
            api.vehicletype.setSpeedFactor(vtype, max(1.0, speed / self.road.speed_limit))
            if getattr(v, "vclass", None):
                api.vehicletype.setVehicleClass(vtype, v.vclass)
            if getattr(v, "decel", None):
                api.vehicletype.setDecel(vtype, v.decel)
            api.vehicle.add(
                v.id,
                ROUTE_ID,
                typeID=vtype,
                depart="now",
                departPos=f"{v.depart_x:.2f}",
                departLane=str(v.lane),
                departSpeed=f"{speed:.2f}",
            )
            # lane-change mode 0: it keeps its lane; a scenario may leave the changes to SUMO's own model
            api.vehicle.setLaneChangeMode(v.id, int(getattr(v, "lane_change_mode", 0)))
            for key, value in getattr(v, "lane_change_params", ()):
                api.vehicle.setParameter(v.id, f"laneChangeModel.{key}", f"{value:g}")
            self.scripted.add(v.id)

    # ------------------------------------------------------------------ scripted events (scenarios.py)
    def on_road(self, vid: str) -> bool:
        """Whether ``vid`` is driving (inserted and not yet arrived)."""
        return vid in self.api.vehicle.getIDList()

    def cancel(self, vid: str) -> None:
        """Withdraw a scripted vehicle, inserted or still waiting for room."""
        self.api.vehicle.remove(vid)

    def vehicle_state(self, vid: str) -> tuple[float, float, float]:
        """``vid``'s front bumper x (m), lateral position y (m) and speed (m/s) now."""
        x, y = self.api.vehicle.getPosition(vid)
        return float(x), float(y), float(self.api.vehicle.getSpeed(vid))

    def vehicle_lane(self, vid: str) -> int:
        return int(self.api.vehicle.getLaneIndex(vid))

    def vehicle_accel(self, vid: str) -> float:
        """``vid``'s acceleration over the last step (m/s^2, < 0 when braking)."""
        return float(self.api.vehicle.getAcceleration(vid))

    def ego_leader(self, max_gap: float) -> tuple[str, float] | None:
        """SUMO's leader of the ego in its lane within ``max_gap`` (m, bumper to bumper) and the gap."""
        leader = self.api.vehicle.getLeader(EGO_ID, max_gap)
        if not leader or not leader[0]:
            return None
        gap = float(leader[1]) + float(self.api.vehicle.getMinGap(EGO_ID))  # TraCI's distance is past minGap
        return (leader[0], gap) if gap <= max_gap else None

    def take_over(self, vid: str) -> None:
        """A background vehicle becomes a scenario's: it keeps its lane and draws no more slow-downs."""
        self.api.vehicle.setLaneChangeMode(vid, 0)
        self.scripted.add(vid)

    def change_lane(self, vid: str, lane: int, duration: float) -> None:
        """Move ``vid`` into ``lane`` with SUMO's lateral motion (``--lanechange.duration``), regardless
        of the gaps there (lane-change mode 0: a TraCI request is carried out without regard to others),
        and hold it there for ``duration`` s."""
        self.api.vehicle.setLaneChangeMode(vid, 0)
        self.api.vehicle.changeLane(vid, lane, duration)

    def slow_down(self, vid: str, speed: float, duration: float) -> None:
        """Change ``vid``'s speed linearly to ``speed`` (m/s) over ``duration`` s (TraCI ``slowDown``)."""
        self.api.vehicle.slowDown(vid, speed, duration)

    def set_decel(self, vid: str, decel: float) -> None:
        """Let ``vid`` brake at least at ``decel`` (m/s^2; its maximum comfortable deceleration)."""
        self.api.vehicle.setDecel(vid, max(decel, float(self.api.vehicle.getDecel(vid))))

    def hold_speed(self, vid: str, speed: float) -> None:
        self.api.vehicle.setSpeed(vid, speed)

    def release_speed(self, vid: str) -> None:
        """Hand ``vid``'s speed back to its car-following model."""
        self.api.vehicle.setSpeed(vid, -1.0)

    def take_over_ego(self) -> None:
        """Switch SUMO's own driving of the ego off: from now on it is placed by :meth:`place_ego`."""
        self.api.vehicle.setSpeedMode(EGO_ID, 0)
        self.api.vehicle.setLaneChangeMode(EGO_ID, 0)

    def release_ego(self) -> None:
        """The ``sumo`` policy takes the ego over: SUMO has driven it since its insertion, nothing changes
        (a replay's ego follows its log until here, :class:`controller.replay.traffic.ReplayEpisode`)."""

    def ego_truth(self) -> EgoTruth:
        r = self.api.vehicle.getSubscriptionResults(EGO_ID)
        x, y = r[tc.VAR_POSITION]
        return EgoTruth(
            lat=y, lon=x, speed=r[tc.VAR_SPEED], accel=r[tc.VAR_ACCELERATION], angle_deg=r[tc.VAR_ANGLE]
        )

    def surroundings(self) -> tuple[Observation, np.ndarray]:
        """The vehicles within ``context_range`` of the ego (ego excluded) and their widths."""
        res = self.api.vehicle.getContextSubscriptionResults(EGO_ID) or {}
        self._context = res
        ids = [k for k in res if k != EGO_ID]
        pos = np.array([res[k][tc.VAR_POSITION] for k in ids], dtype=float).reshape(-1, 2)
        width = np.array([res[k][tc.VAR_WIDTH] for k in ids], dtype=float)
        obs = Observation(
            ids=ids,
            lat=pos[:, 1],
            lon=pos[:, 0],
            speed=np.array([res[k][tc.VAR_SPEED] for k in ids], dtype=float),
            length=np.array([res[k][tc.VAR_LENGTH] for k in ids], dtype=float),
            width=width,
        )
        return obs, width

    def imposed_decelerations(self) -> dict[str, float]:
        """Deceleration (m/s^2, > 0 when braking) of every vehicle whose SUMO leader is the ego now, from
        the context of the last :meth:`surroundings`; vehicles in one of their own random slow-downs
        (:mod:`datagen.perturbations`) are left out, their braking is not the ego's doing."""
        now = self.api.simulation.getTime()
        return {
            vid: -float(r[tc.VAR_ACCELERATION])
            for vid, r in getattr(self, "_context", {}).items()
            if vid != EGO_ID and self._leader_of(vid, r) == EGO_ID and not self.slowdowns.active(vid, now)
        }

    def _leader_of(self, vid: str, context: dict) -> str:
        """``vid``'s SUMO leader within ``context_range``: from the context subscription, or asked (sumo-gui)."""
        if tc.VAR_LEADER in context:
            return context[tc.VAR_LEADER][0]
        leader = self.api.vehicle.getLeader(vid, self.context_range)
        return leader[0] if leader else ""

    def place_ego(self, lon: float, lat: float, yaw: float, speed: float) -> None:
        """Move the ego to the plant's state for the next step (SUMO's angle: degrees clockwise from
        north)."""
        angle = 90.0 - math.degrees(yaw)
        self.api.vehicle.moveToXY(EGO_ID, EDGE_ID, -1, lon, lat, angle, keepRoute=2)
        self.api.vehicle.setSpeed(EGO_ID, max(0.0, speed))

    def sumo_collision(self) -> bool:
        return EGO_ID in self.api.simulation.getCollidingVehiclesIDList()

    def ego_alive(self) -> bool:
        return EGO_ID in self.api.vehicle.getIDList()

    def close(self) -> None:
        try:
            if not self.launcher.gui:
                self.api.close()
        finally:
            self._tmp.cleanup()


def rectangles_overlap(
    ego_lon: float,
    ego_lat: float,
    ego_length: float,
    ego_width: float,
    lon: np.ndarray,
    lat: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
) -> np.ndarray:
    """Axis-aligned overlap of the ego's footprint with each other vehicle's (front-bumper positions)."""
    lon_overlap = (lon > ego_lon - ego_length) & (lon - length < ego_lon)
    lat_overlap = np.abs(lat - ego_lat) < (width + ego_width) / 2.0
    return lon_overlap & lat_overlap
