"""The recorded traffic in SUMO: every recorded vehicle placed at its logged position each 0.1 s frame, one
of them replaced by the ego (docs/replay.md).

:class:`ReplayEpisode` is the closed loop's SUMO side (:class:`controller.loop.sumo_env.SumoEpisode`) on a
network of the log's lanes (:func:`datagen.scenario.build_network` with their widths, from before the
log's first rear bumper to past its end). Each step, before SUMO's, every recorded vehicle whose track
covers the next frame is placed there with ``moveToXY`` (``keepRoute=2``: exactly at its x, y and
heading; SUMO then reports its speed as the distance moved over the step), inserted at its first frame
and removed after its last. The ego replaces the vehicle it takes over: it follows that vehicle's log
until the policy takes it (the perception's history), then the policy drives it (``sumo``: SUMO's IDM +
LC2013, the MPCs: the plant, ``human``: its own log again, :mod:`controller.replay.human`).

Modes (nuPlan's names): ``non_reactive``, the log plays as recorded whatever the ego does;
``reactive``, once the ego has departed from its log by more than ``departure_m``, every recorded vehicle
within ``reactive_behind_m`` behind the ego's front bumper (any lane) is handed to SUMO for the rest of
the episode: it keeps its lane, drives with SUMO's IDM at its last logged speed as its desired speed, and
has every check of SUMO's car following (speed mode 31: it brakes for the ego as for any leader).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

from libsumo import constants as tc

from controller.loop.ego import EgoParams
from controller.loop.sumo_env import COLLISION_ARGS, EGO_ID, LIBSUMO, SumoEpisode, SumoLauncher
from controller.replay.log import ReplayLog
from controller.replay.takeover import TakeOver
from datagen.scenario import EDGE_ID, ROUTE_ID, SumoOptions, build_network, sumo_command

NON_REACTIVE, REACTIVE = "non_reactive", "reactive"
MODES = (NON_REACTIVE, REACTIVE)
REPLAYED_VTYPE = "replayed"
SUMO_CHECKS = 31
"""SUMO's speed mode with every check on (safe speed, maximum acceleration and deceleration, red lights)."""
SUMO_LANE_CHANGES = 1621
"""SUMO's default lane-change mode (its own strategic, cooperative, speed-gain and keep-right changes)."""
KEEP_LANE = 0
"""Lane-change mode 0: no lane change of its own."""
UNBOUNDED_SPEED_FACTOR = 10.0
"""A replayed vehicle's speed factor: its desired speed far above any logged speed, so that SUMO reports
the distance it was moved over a step as its speed (it caps that speed at the desired speed)."""


@dataclass(frozen=True)
class ReplayParams:
    """conf/traffic/replay.yaml: how the log is played."""

    mode: str  # non_reactive | reactive
    departure_m: float  # m: the ego's distance from its logged position that makes the replay react
    reactive_behind_m: float  # m behind the ego's front bumper: the vehicles handed to SUMO (reactive)
    road_margin_m: float  # m of road before the log's first rear bumper and after its last front bumper
    idm: tuple  # (attribute, value) of the vType of a handed-over vehicle (SUMO's IDM parameters)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"traffic.mode={self.mode}: choose from {list(MODES)}")
        if not (self.departure_m > 0 and self.reactive_behind_m > 0 and self.road_margin_m >= 0):
            raise ValueError(
                "traffic: need departure_m > 0, reactive_behind_m > 0 and road_margin_m >= 0, got "
                f"{self.departure_m}, {self.reactive_behind_m}, {self.road_margin_m}"
            )


class ReplayEpisode(SumoEpisode):
    """One take-over of a log in SUMO (module docstring); stepped by :class:`controller.loop.episode.Episode`
    as its SUMO side. ``history_frames``: the perception's, the frames the ego follows its log before the
    take-over; ``end_frame``: the last frame the episode steps to."""

    def __init__(
        self,
        log: ReplayLog,
        take_over: TakeOver,
        opts: SumoOptions,
        ego: EgoParams,
        params: ReplayParams,
        history_frames: int,
        end_frame: int,
        context_range: float,
        launcher: SumoLauncher = LIBSUMO,
    ) -> None:
        self.log, self.take_over_at, self.params = log, take_over, params
        self.road, self.ego, self.opts, self.launcher = log.road, ego, opts, launcher
        self.context_range = context_range
        self.ego_track = log.tracks[take_over.vid]
        self.start_frame = take_over.frame - history_frames - 2  # the ego enters, then fills its history
        self.frame = self.start_frame - 1  # the log frame SUMO's state is at
        self.step_index = 0
        self.scripted: set[str] = set()
        self.on_log: set[str] = set()  # recorded vehicles in SUMO placed from the log
        self.handed: set[str] = set()  # recorded vehicles handed to SUMO (reactive)
        self.following = False  # the ego is placed from its own log (before the take-over)
        self.departed = False  # the ego has left its log by more than departure_m (reactive)
        self._tmp = tempfile.TemporaryDirectory(prefix="lanechange-replay-")
        tmp = Path(self._tmp.name)
        net = build_network(log.road, tmp, start=min(log.start_x, 0.0) - params.road_margin_m)
        attrs = " ".join(f'{k}="{v}"' for k, v in dict(ego.sumo_attributes).items())
        idm = " ".join(f'{k}="{v}"' for k, v in params.idm)
        routes = tmp / "replay.rou.xml"
        routes.write_text(
            "<routes>\n"
            f'  <vType id="ego" length="{ego.length}" width="{ego.width}" {attrs}/>\n'
            f'  <vType id="{REPLAYED_VTYPE}" speedFactor="{UNBOUNDED_SPEED_FACTOR}" speedDev="0" {idm}/>\n'
            f'  <route id="{ROUTE_ID}" edges="{EDGE_ID}"/>\n'
            "</routes>\n"
        )
        end_s = (end_frame - self.start_frame + 2) * opts.step_length
        cmd = sumo_command(net, routes, 0, end_s + 10.0, opts, launcher.gui, launcher.keep_open)
        self.api = launcher.start([*cmd, *COLLISION_ARGS])

    # ------------------------------------------------------------------------------- stepping
    def step(self) -> None:
        """Place every recorded vehicle (and the ego while it follows its log) at the next frame, hand
        vehicles to SUMO where the replay reacts, then step SUMO."""
        nxt = self.frame + 1
        api = self.api
        if self.following:
            lon, lat = self.ego_track.at(nxt)
            self._move(EGO_ID, lon, lat, self.ego_track.yaw(nxt))
            api.vehicle.setSpeed(EGO_ID, self.ego_track.speed(nxt))
        if self.params.mode == REACTIVE and not self.following and EGO_ID in api.vehicle.getIDList():
            self._react()
        for vid in [v for v in self.on_log if not self.log.tracks[v].covers(nxt)]:
            api.vehicle.remove(vid)  # its log has ended
            self.on_log.discard(vid)
        for t in self.log.present(nxt):
            if t.vid == self.ego_track.vid or t.vid in self.handed:
                continue
            if t.vid not in self.on_log:
                api.vehicle.add(t.vid, ROUTE_ID, typeID=REPLAYED_VTYPE, depart="now")
                api.vehicle.setLength(t.vid, t.length)
                api.vehicle.setWidth(t.vid, t.width)
                api.vehicle.setSpeedMode(t.vid, 0)
                api.vehicle.setLaneChangeMode(t.vid, KEEP_LANE)
                self.on_log.add(t.vid)
            lon, lat = t.at(nxt)
            self._move(t.vid, lon, lat, t.yaw(nxt))
        api.simulationStep()
        self.frame = nxt
        self.step_index += 1

    def _move(self, vid: str, lon: float, lat: float, yaw: float) -> None:
        angle = 90.0 - math.degrees(yaw)  # SUMO's angle: degrees clockwise from north
        self.api.vehicle.moveToXY(vid, EDGE_ID, -1, lon, lat, angle, keepRoute=2)

    def _react(self) -> None:
        """Reactive mode: once the ego has departed from its log, hand the vehicles behind it to SUMO."""
        api = self.api
        x, y = api.vehicle.getPosition(EGO_ID)
        if not self.departed and self.ego_track.covers(self.frame):
            lon, lat = self.ego_track.at(self.frame)
            self.departed = math.hypot(x - lon, y - lat) > self.params.departure_m
        if not self.departed:
            return
        for vid in list(self.on_log):
            vx, _ = api.vehicle.getPosition(vid)
            if x - self.params.reactive_behind_m <= vx <= x:
                speed = self.log.tracks[vid].speed(self.frame)
                api.vehicle.setMaxSpeed(vid, max(speed, 0.1))  # its desired speed: its own
                api.vehicle.setSpeed(vid, -1.0)  # its speed from now on: SUMO's IDM's
                api.vehicle.setSpeedMode(vid, SUMO_CHECKS)
                self.on_log.discard(vid)
                self.handed.add(vid)

    def log_driven(self, vid: str) -> bool:
        """Whether ``vid`` is placed from the log now (not the ego, not handed to SUMO)."""
        return vid in self.on_log

    def warm_up(self) -> None:
        """The log's vehicles at the episode's first frame."""
        self.step()

    def insert_ego(self) -> None:
        """The ego replaces the taken-over vehicle, following its log (:meth:`take_over_ego` ends that)."""
        self.api.vehicle.add(EGO_ID, ROUTE_ID, typeID="ego", depart="now")
        self.api.vehicle.setSpeedMode(EGO_ID, 0)
        self.api.vehicle.setLaneChangeMode(EGO_ID, KEEP_LANE)
        self.following = True
        self.step()
        if EGO_ID not in self.api.vehicle.getIDList():
            raise RuntimeError(
                f"SUMO did not place the ego at vehicle {self.ego_track.vid}'s logged position"
            )
        self.subscribe_ego()

    def take_over_ego(self) -> None:
        """The policy places the ego from now on (:meth:`place_ego`)."""
        self.following = False

    def release_ego(self) -> None:
        """The ``sumo`` policy: SUMO's IDM + LC2013 drive the ego from its logged state."""
        self.following = False
        api = self.api
        api.vehicle.setSpeed(EGO_ID, -1.0)
        api.vehicle.setSpeedMode(EGO_ID, SUMO_CHECKS)
        api.vehicle.setLaneChangeMode(EGO_ID, SUMO_LANE_CHANGES)

    def imposed_decelerations(self) -> dict[str, float]:
        """Deceleration (m/s^2) of every vehicle handed to SUMO whose leader is the ego (a vehicle placed
        from the log brakes as it was recorded, not for the ego)."""
        return {
            vid: -float(r[tc.VAR_ACCELERATION])
            for vid, r in getattr(self, "_context", {}).items()
            if vid in self.handed and self._leader_of(vid, r) == EGO_ID
        }
