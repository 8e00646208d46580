"""Scripted events near the ego, on the evaluation's highway among SUMO's own traffic (docs/scenarios.md).

A scenario (``conf/scenario/*.yaml``, ``scenario=`` on the command line) is a typed dataclass of its
parameters; :meth:`Scenario.script` gives a fresh :class:`EventScript` for one episode, which the closed
loop calls once per step (:meth:`EventScript.step`, after the ego has been placed, before SUMO steps) with
the ego's pose. Every event is placed relative to the ego at a fixed time after the policy takes over
(``start_s``), so the same event meets every policy although the ego is elsewhere under each; the
background traffic is the flow's and the seed's under every policy, and the scripted vehicles draw no
random slow-downs. Each script keeps a log of what it did (:attr:`EventScript.log`) and the event's
reference time (:attr:`EventScript.reference_s`) and the onset of the motion the ego has to react to
(:attr:`EventScript.reaction_onset_s`; the reference unless said otherwise), against which the ego's
reaction is measured (:func:`controller.loop.events.reaction_time`):

- :class:`CutIn`: a car inserted just ahead in a neighbour lane, somewhat slower than the ego, changes
  into the ego's lane once its rear is ``trigger_gap_m`` ahead of the ego's front bumper, with SUMO's
  normal lateral motion (``sumo.lanechange_duration``); reference: the step its center crosses the lane line;
  reaction onset: its first lateral motion towards the ego's lane;
- :class:`CutInTraffic`: a car just ahead in a neighbour lane closes on a slower vehicle ahead of it in its
  own lane while the ego's lane beside it has room; SUMO's own lane-change model (LC2013) decides when it
  changes into the ego's lane (no lane change is requested); reference: its center's line crossing,
  reaction onset: its first lateral motion towards the ego's lane;
- :class:`LeaderBrake`: the ego's leader (SUMO's, or one inserted where there is none) eases off for
  ``ease_s``, then brakes at ``brake_decel_mps2`` to ``brake_to_mps``; reference: the brake onset;
- :class:`SlowTruck`: a slow truck inserted ahead in the ego's lane, inside the perception range, with
  cars inserted into both neighbour lanes around the ego; reference: the truck's insertion (it is
  perceived from that step on).

The SUMO side of every action is :class:`controller.loop.sumo_env.SumoEpisode`'s (``add_scripted``,
``change_lane``, ``slow_down``, ...); this module holds no SUMO call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controller.loop.sumo_env import SumoEpisode
    from datagen.road import Road

NO_SCENARIO = "none"
"""The scenario name of today's evaluation: no scripted event (``conf/scenario/none.yaml``)."""
HOLD_LANE_S = 1.0e4
"""s: a TraCI lane-change request holds the vehicle in the target lane for the rest of the episode."""
SUMO_LANE_CHANGE_MODE = 1621
"""SUMO's default lane-change mode: its lane-change model decides every change (strategic, cooperative,
speed gain, keep right), respecting the gaps."""
LATERAL_ONSET_M = 0.05
"""m: a cut-in car whose center has moved this far towards the ego's lane since its lane change was
requested has started its lateral motion (the cut-in's onset, :attr:`EventScript.reaction_onset_s`)."""


@dataclass(frozen=True)
class EgoPose:
    """The ego at one step of the loop, as the policy drives it."""

    t: float  # s since the policy took over
    x: float  # m, front bumper
    lane: int  # lane index of its center (0 = rightmost)
    speed: float  # m/s


@dataclass(frozen=True)
class Actor:
    """A vehicle a scenario inserts (:meth:`SumoEpisode.add_scripted`): it drives at its desired ``speed``
    in its ``lane`` (SUMO's car following, no lane changes of its own, no random slow-downs)."""

    id: str
    depart_x: float  # m, front bumper
    lane: int
    speed: float  # m/s, at insertion and desired
    length: float  # m
    vclass: str = "passenger"  # SUMO vehicle class
    decel: float | None = None  # m/s^2, SUMO's maximum comfortable deceleration (None: SUMO's default)
    lane_change_mode: int = 0  # SUMO's lane-change mode (0: keeps its lane; SUMO_LANE_CHANGE_MODE: its own)
    lane_change_params: tuple = ()  # (name, value) pairs of SUMO's lane-change model (LC2013), e.g. lcSpeedGain


class EventScript:
    """One episode's run of a scenario: called every step, logs what it does."""

    def __init__(self, scenario: Scenario, road: Road) -> None:
        self.scenario, self.road = scenario, road
        self.log: list[dict] = []
        self.reference_s = math.nan  # s since the take-over: the event's reference (docs/scenarios.md)
        self.onset_s = math.nan  # s: the first step at which anything of the event happens

    @property
    def reaction_onset_s(self) -> float:
        """s since the take-over: the onset of the motion the ego has to react to, against which its
        reaction time is measured (docs/scenarios.md): the event's reference unless a script says
        otherwise (the cut-in car's first lateral motion)."""
        return self.reference_s

    @property
    def crossing_s(self) -> float:
        """s: the step a cut-in car's center crosses into the ego's lane (NaN: no such event)."""
        return math.nan

    def step(self, env: SumoEpisode, ego: EgoPose) -> None:
        raise NotImplementedError

    def note(self, t: float, event: str, **detail) -> None:
        self.log.append({"t_s": round(float(t), 3), "event": event, **detail})

    def _neighbour_lane(self, lane: int, side: str) -> int | None:
        """The lane beside ``lane`` on ``side`` (left: +1), else the one on the other side."""
        order = (1, -1) if side == "left" else (-1, 1)
        for d in order:
            if self.road.has_lane(lane + d):
                return lane + d
        return None


class _Insertion:
    """One actor's insertion, retried each step at the same place relative to the ego until SUMO finds
    room (a vehicle SUMO could not insert yet is withdrawn and added again, under a new id)."""

    def __init__(self, base_id: str) -> None:
        self.base_id = base_id
        self.attempt = 0
        self.pending: str | None = None
        self.first_t = math.nan

    def step(self, env: SumoEpisode, t: float, make, retry_s: float) -> str | None:
        """The inserted vehicle's id once it is on the road; None while pending or given up.
        ``make(vid, attempt)`` builds the :class:`Actor` of the ``attempt``-th try (0, 1, ...) at the current
        relative position."""
        if self.pending is not None and env.on_road(self.pending):
            return self.pending
        if self.pending is not None:
            env.cancel(self.pending)
            self.pending = None
        if math.isnan(self.first_t):
            self.first_t = t
        if t - self.first_t > retry_s:
            return None
        vid = self.base_id if self.attempt == 0 else f"{self.base_id}.{self.attempt}"
        self.attempt += 1
        env.add_scripted([make(vid, self.attempt - 1)])
        self.pending = vid
        return None

    def given_up(self, t: float, retry_s: float) -> bool:
        return not math.isnan(self.first_t) and t - self.first_t > retry_s


@dataclass(frozen=True)
class Scenario:
    """A scripted event (``conf/scenario/<name>.yaml``)."""

    name: str
    start_s: float  # s after the policy takes over at which the event's script starts

    def script(self, road: Road) -> EventScript:
        raise NotImplementedError

    def __post_init__(self) -> None:
        bad = [k for k, v in vars(self).items() if isinstance(v, float) and (not math.isfinite(v) or v < 0)]
        if bad:
            value = getattr(self, bad[0])
            raise ValueError(f"scenario {self.name}: {bad[0]} must be a finite number >= 0, got {value}")


class _FromNeighbourLane:
    """A scenario whose car starts in the neighbour lane on ``side`` (left or right) of the ego's."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.side not in ("left", "right"):
            raise ValueError(f"scenario {self.name}: side must be left or right, got {self.side!r}")


@dataclass(frozen=True)
class CutIn(_FromNeighbourLane, Scenario):
    """conf/scenario/cut_in.yaml: a slower car just ahead in a neighbour lane changes into the ego's lane."""

    side: str  # left | right: the neighbour lane it starts in (the other one where there is none)
    ahead_m: float  # m, its front bumper ahead of the ego's at insertion
    slower_mps: float  # m/s below the ego's speed at insertion (its desired speed)
    length: float  # m
    trigger_gap_m: float  # m: it starts the change once its rear is this close ahead of the ego's front
    max_wait_s: float  # s after insertion: it starts the change by then whatever the gap
    retry_s: float  # s: insertion retried this long while SUMO finds no room
    retry_step_m: float  # m further ahead at each retry (both neighbour lanes tried at each position)
    retry_steps: int  # at most this many steps further ahead

    def script(self, road: Road) -> EventScript:
        return _CutInScript(self, road)


class _CarCutsIn(EventScript):
    """A script in which a car changes into the ego's lane: the reaction counts from its first lateral
    motion towards that lane (``drift_s``), the line crossing is the reference."""

    drift_s: float

    @property
    def reaction_onset_s(self) -> float:
        """The car's first lateral motion towards the ego's lane (:data:`LATERAL_ONSET_M`)."""
        return self.drift_s

    @property
    def crossing_s(self) -> float:
        return self.reference_s


class _CutInScript(_CarCutsIn):
    scenario: CutIn

    def __init__(self, scenario: CutIn, road: Road) -> None:
        super().__init__(scenario, road)
        self.insertion = _Insertion("cut_in")
        self.vid: str | None = None
        self.lane = self.target = -1
        self.inserted_t = self.change_t = math.nan
        self.change_y = math.nan  # m: its lateral position when its lane change was requested
        self.drift_s = math.nan  # s: the first step it has moved towards the ego's lane
        self.done = False

    def step(self, env: SumoEpisode, ego: EgoPose) -> None:
        s = self.scenario
        if self.done or ego.t < s.start_s - 1e-9:
            return
        if self.vid is None:
            self._insert(env, ego)
            return
        if not env.on_road(self.vid):
            self.note(ego.t, "left the road", vehicle=self.vid)
            self.done = True
            return
        x, y, speed = env.vehicle_state(self.vid)
        if math.isnan(self.change_t):
            self._change_lane_when_close(env, ego, x, speed)
            self.change_y = y
            return
        towards = math.copysign(1.0, self.target - self.lane)  # lane centers grow with the lane index
        crossed = int(self.road.lane_of(y)) == self.target  # its center is over the line
        if math.isnan(self.drift_s) and ((y - self.change_y) * towards > LATERAL_ONSET_M or crossed):
            self.drift_s = ego.t
            self.note(ego.t, "drift", vehicle=self.vid, after_s=ego.t - self.change_t)
        if crossed:
            self.reference_s = ego.t
            self.note(
                ego.t, "crossed", vehicle=self.vid, gap_m=x - s.length - ego.x, after_s=ego.t - self.change_t
            )
            self.done = True

    def _insert(self, env: SumoEpisode, ego: EgoPose) -> None:
        """Insert the car ahead in the neighbour lane on ``side`` (retried while SUMO finds no room)."""
        s = self.scenario
        if self.lane < 0:
            lane = self._neighbour_lane(ego.lane, s.side)
            if lane is None:
                self.note(ego.t, "skipped", reason="no neighbour lane")
                self.done = True
                return
            self.lane = lane

        other = self._neighbour_lane(ego.lane, "right" if self.lane > ego.lane else "left")
        lanes = [self.lane] if other is None or other == self.lane else [self.lane, other]

        def make(vid: str, attempt: int) -> Actor:
            # where SUMO finds no room (a neighbour too close behind to brake for it), the other
            # neighbour lane, then further ahead: the lane change waits for the gap anyway
            lane = lanes[attempt % len(lanes)]
            ahead = s.ahead_m + s.retry_step_m * min(attempt // len(lanes), s.retry_steps)
            speed = max(ego.speed - s.slower_mps, 0.0)
            return Actor(vid, ego.x + ahead, lane, speed, s.length)

        self.vid = self.insertion.step(env, ego.t, make, s.retry_s)
        if self.vid is not None:
            self.lane = env.vehicle_lane(self.vid)
            self.inserted_t = ego.t
            x, _, speed = env.vehicle_state(self.vid)
            self.onset_s = ego.t
            self.note(ego.t, "inserted", vehicle=self.vid, lane=self.lane, ahead_m=x - ego.x, speed_mps=speed)
        elif self.insertion.given_up(ego.t, s.retry_s):
            self.note(ego.t, "skipped", reason=f"no room in lane {self.lane} within {s.retry_s:g} s")
            self.done = True

    def _change_lane_when_close(self, env: SumoEpisode, ego: EgoPose, x: float, speed: float) -> None:
        """Start the car's change into the ego's lane once its gap to the ego is ``trigger_gap_m`` (or
        ``max_wait_s`` has passed), if the ego is still beside its lane."""
        s = self.scenario
        gap = x - s.length - ego.x
        if gap > s.trigger_gap_m and ego.t - self.inserted_t < s.max_wait_s:
            return
        if abs(ego.lane - self.lane) != 1:
            self.note(ego.t, "skipped", reason=f"the ego is in lane {ego.lane}, not beside lane {self.lane}")
            self.done = True
            return
        self.target = ego.lane
        env.change_lane(self.vid, self.target, HOLD_LANE_S)
        self.change_t = ego.t
        self.note(ego.t, "lane change", vehicle=self.vid, to_lane=self.target, gap_m=gap, speed_mps=speed)


@dataclass(frozen=True)
class CutInTraffic(_FromNeighbourLane, Scenario):
    """conf/scenario/cut_in_traffic.yaml: a car closing on a slower vehicle in a neighbour lane changes into
    the ego's lane when SUMO's lane-change model finds it worth it."""

    side: str  # left | right: the neighbour lane (the other one where the ego's lane has none)
    ahead_m: float  # m, the car's front bumper ahead of the ego's at insertion
    faster_mps: float  # m/s above the ego's speed at insertion: the car's speed and desired speed
    slow_ahead_m: float  # m, the slower vehicle's rear ahead of the car's front bumper at insertion
    slow_slower_mps: float  # m/s: the slower vehicle drives this much below the ego's speed at insertion
    slow_decel_mps2: float  # m/s^2: inserted at the ego's speed, the slower vehicle slows down at this rate
    length: float  # m, each vehicle's length
    lane_change: dict  # the car's LC2013 parameters by SUMO's name (lcSpeedGain, lcOvertakeRight, ...)
    max_wait_s: float  # s after insertion: no change into the ego's lane by then is a missed event
    retry_s: float  # s: insertion retried this long while SUMO finds no room
    retry_step_m: float  # m further ahead at each retry
    retry_steps: int  # at most this many steps further ahead

    def script(self, road: Road) -> EventScript:
        return _CutInTrafficScript(self, road)


class _CutInTrafficScript(_CarCutsIn):
    scenario: CutInTraffic

    def __init__(self, scenario: CutInTraffic, road: Road) -> None:
        super().__init__(scenario, road)
        self.insertion = _Insertion("cut_in_traffic")
        self.slow_insertion = _Insertion("cut_in_traffic_slow")
        self.vid: str | None = None
        self.slow_vid: str | None = None
        self.slow_speed = self.slow_until = math.nan  # m/s it slows to, s: when it has (then held there)
        self.lane = self.target = -1
        self.inserted_t = math.nan
        self.drift_s = math.nan
        self.done = False

    def step(self, env: SumoEpisode, ego: EgoPose) -> None:
        s = self.scenario
        if ego.t >= self.slow_until - 1e-9 and env.on_road(self.slow_vid):
            env.hold_speed(self.slow_vid, self.slow_speed)
            self.slow_until = math.inf
        if self.done or ego.t < s.start_s - 1e-9:
            return
        if self.vid is None or self.slow_vid is None:
            self._insert(env, ego)
            if self.done or self.slow_vid is None:
                return
        if not env.on_road(self.vid):
            self.note(ego.t, "left the road", vehicle=self.vid)
            self.done = True
            return
        x, y, speed = env.vehicle_state(self.vid)
        lane = int(self.road.lane_of(y))
        towards = math.copysign(1.0, self.target - self.lane)
        off = (y - float(self.road.lane_center(self.lane))) * towards
        if math.isnan(self.drift_s) and (off > LATERAL_ONSET_M or lane == self.target):
            self.drift_s = ego.t
            self.note(ego.t, "drift", vehicle=self.vid, after_insertion_s=ego.t - self.inserted_t)
        if lane == self.target:
            gap = x - s.length - ego.x
            if x > ego.x:  # a cut-in ahead of the ego; one behind it is no event for it
                self.reference_s = ego.t
            event = "crossed" if x > ego.x else "crossed behind the ego"
            self.note(ego.t, event, vehicle=self.vid, gap_m=gap, speed_mps=speed, ego_lane=ego.lane)
            self.done = True
        elif lane != self.lane:
            self.note(ego.t, "changed away", vehicle=self.vid, to_lane=lane)
            self.done = True
        elif ego.t - self.inserted_t > s.max_wait_s:
            self.note(ego.t, "no lane change", vehicle=self.vid, within_s=s.max_wait_s)
            self.done = True
        elif not math.isnan(self.drift_s) and off <= LATERAL_ONSET_M:
            self.drift_s = math.nan  # it swayed back: the motion that counts is the one that crosses

    def _insert(self, env: SumoEpisode, ego: EgoPose) -> None:
        """The car with SUMO's lane-change model on, then the slower vehicle ahead of it in the same lane;
        each retried while SUMO finds no room."""
        s = self.scenario
        if self.lane < 0:
            lane = self._neighbour_lane(ego.lane, s.side)
            if lane is None:
                self.note(ego.t, "skipped", reason="no neighbour lane")
                self.done = True
                return
            self.lane = lane
        if self.vid is None:
            self._insert_car(env, ego)
            return
        if self.slow_vid is None:
            self._insert_slow(env, ego)

    def _insert_car(self, env: SumoEpisode, ego: EgoPose) -> None:
        s = self.scenario
        params = tuple((str(k), float(v)) for k, v in s.lane_change.items())

        def make(vid: str, attempt: int) -> Actor:
            x = ego.x + s.ahead_m + s.retry_step_m * min(attempt, s.retry_steps)
            mode = SUMO_LANE_CHANGE_MODE
            return Actor(
                vid,
                x,
                self.lane,
                ego.speed + s.faster_mps,
                s.length,
                lane_change_mode=mode,
                lane_change_params=params,
            )

        vid = self.insertion.step(env, ego.t, make, s.retry_s)
        if vid is not None:
            self.vid, self.target, self.inserted_t = vid, ego.lane, ego.t
            x, _, speed = env.vehicle_state(vid)
            self.note(
                ego.t,
                "inserted",
                vehicle=vid,
                lane=self.lane,
                ahead_m=x - ego.x,
                speed_mps=speed,
                ego_lane=ego.lane,
            )
        elif self.insertion.given_up(ego.t, s.retry_s):
            self.note(
                ego.t, "skipped", reason=f"no room for the car in lane {self.lane} within {s.retry_s:g} s"
            )
            self.done = True

    def _insert_slow(self, env: SumoEpisode, ego: EgoPose) -> None:
        """The slower vehicle ``slow_ahead_m`` ahead of the car (further at each retry), inserted at the car's
        speed and slowing down to its own."""
        s = self.scenario
        cx, _, cspeed = env.vehicle_state(self.vid)

        def make(vid: str, attempt: int) -> Actor:
            x = cx + s.slow_ahead_m + s.length + s.retry_step_m * min(attempt, s.retry_steps)
            return Actor(vid, x, self.lane, cspeed, s.length)

        vid = self.slow_insertion.step(env, ego.t, make, s.retry_s)
        if vid is not None:
            self.slow_vid = vid
            self.onset_s = ego.t
            x, _, speed = env.vehicle_state(vid)
            to = max(ego.speed - s.slow_slower_mps, 0.0)
            env.slow_down(vid, to, max(speed - to, 0.0) / s.slow_decel_mps2)
            self.slow_speed, self.slow_until = to, ego.t + max(speed - to, 0.0) / s.slow_decel_mps2
            self.note(
                ego.t,
                "slower vehicle",
                vehicle=vid,
                lane=self.lane,
                gap_m=x - s.length - cx,
                speed_mps=speed,
                to_mps=to,
            )
        elif self.slow_insertion.given_up(ego.t, s.retry_s):
            self.note(ego.t, "skipped", reason=f"no room for the slower vehicle within {s.retry_s:g} s")
            self.done = True


@dataclass(frozen=True)
class LeaderBrake(Scenario):
    """conf/scenario/leader_brake.yaml: the ego's leader eases off, then brakes hard to a low speed."""

    max_gap_m: float  # m: SUMO's leader of the ego within this gap is the one that brakes
    insert_gap_m: float  # m: else one is inserted this far ahead of the ego, at the ego's speed
    length: float  # m, of an inserted leader
    follow_s: float  # s of ordinary driving before it eases off
    ease_decel_mps2: float  # m/s^2 while it eases off
    ease_s: float  # s it eases off
    brake_decel_mps2: float  # m/s^2 of the hard brake
    brake_to_mps: float  # m/s it brakes to
    hold_s: float  # s it stays at that speed before its own car following takes over again
    retry_s: float  # s: insertion retried this long while SUMO finds no room

    def script(self, road: Road) -> EventScript:
        return _LeaderBrakeScript(self, road)


class _LeaderBrakeScript(EventScript):
    scenario: LeaderBrake

    def __init__(self, scenario: LeaderBrake, road: Road) -> None:
        super().__init__(scenario, road)
        self.insertion = _Insertion("brake_leader")
        self.vid: str | None = None
        self.phase = "start"
        self.phase_t = math.nan
        self.lane = -1
        self.decel_max = 0.0

    def step(self, env: SumoEpisode, ego: EgoPose) -> None:
        s = self.scenario
        if self.phase == "done" or ego.t < s.start_s - 1e-9:
            return
        if self.phase in ("start", "insert"):
            self._find_leader(env, ego)
            return
        if not env.on_road(self.vid):
            self.note(ego.t, "left the road", vehicle=self.vid)
            self.phase = "done"
            return
        self._advance(env, ego)

    def _find_leader(self, env: SumoEpisode, ego: EgoPose) -> None:
        """SUMO's leader of the ego within ``max_gap_m``, else one inserted ``insert_gap_m`` ahead."""
        s = self.scenario
        if self.phase == "start":
            leader = env.ego_leader(s.max_gap_m)
            if leader is not None:
                self.vid, gap = leader
                env.take_over(self.vid)
                self.note(ego.t, "leader", vehicle=self.vid, gap_m=gap, inserted=False)
                self._enter("follow", ego.t)
                return
            self.lane = ego.lane
            self.phase = "insert"

        def make(vid: str, attempt: int) -> Actor:
            return Actor(vid, ego.x + s.insert_gap_m + s.length, self.lane, ego.speed, s.length)

        self.vid = self.insertion.step(env, ego.t, make, s.retry_s)
        if self.vid is not None:
            x, _, _ = env.vehicle_state(self.vid)
            self.note(ego.t, "leader", vehicle=self.vid, gap_m=x - s.length - ego.x, inserted=True)
            self._enter("follow", ego.t)
        elif self.insertion.given_up(ego.t, s.retry_s):
            self.note(ego.t, "skipped", reason=f"no leader and no room within {s.retry_s:g} s")
            self.phase = "done"

    def _advance(self, env: SumoEpisode, ego: EgoPose) -> None:
        """The leader's phases: follow, ease off, brake, hold, released."""
        s = self.scenario
        _, _, speed = env.vehicle_state(self.vid)
        if self.phase in ("brake", "hold"):
            self.decel_max = max(self.decel_max, -env.vehicle_accel(self.vid))
        elapsed = ego.t - self.phase_t
        if self.phase == "follow" and elapsed >= s.follow_s - 1e-9:
            self.onset_s = ego.t
            env.slow_down(self.vid, max(speed - s.ease_decel_mps2 * s.ease_s, 0.0), s.ease_s)
            self.note(ego.t, "ease off", vehicle=self.vid, speed_mps=speed)
            self._enter("ease", ego.t)
        elif self.phase == "ease" and elapsed >= s.ease_s - 1e-9:
            duration = max(speed - s.brake_to_mps, 0.0) / s.brake_decel_mps2
            env.set_decel(self.vid, s.brake_decel_mps2)
            env.slow_down(self.vid, s.brake_to_mps, duration)
            self.reference_s = ego.t
            self.note(
                ego.t, "brake", vehicle=self.vid, speed_mps=speed, to_mps=s.brake_to_mps, duration_s=duration
            )
            self.brake_s = duration
            self._enter("brake", ego.t)
        elif self.phase == "brake" and elapsed >= self.brake_s - 1e-9:
            env.hold_speed(self.vid, s.brake_to_mps)
            self._enter("hold", ego.t)
        elif self.phase == "hold" and elapsed >= s.hold_s - 1e-9:
            env.release_speed(self.vid)
            self.note(ego.t, "released", vehicle=self.vid, speed_mps=speed, decel_max_mps2=self.decel_max)
            self.phase = "done"

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self.phase_t = phase, t


@dataclass(frozen=True)
class SlowTruck(Scenario):
    """conf/scenario/slow_truck.yaml: a slow truck ahead in the ego's lane, cars in both neighbour lanes."""

    ahead_m: float  # m, the truck's rear ahead of the ego's front bumper at insertion
    speed_mps: float  # m/s, the truck's speed
    slow_decel_mps2: float  # m/s^2: inserted at the ego's speed, it slows to speed_mps at this rate
    length: float  # m, the truck's length
    decel_mps2: float  # m/s^2, the truck's maximum deceleration
    neighbour_offsets_m: tuple = ()  # m, front bumpers of the cars put into each neighbour lane, from the ego's
    neighbour_speed_mps: float = 0.0  # m/s, their speed
    neighbour_length: float = 5.0  # m
    retry_s: float = 0.0  # s: the truck's insertion retried this long while SUMO finds no room
    retry_step_m: float = 0.0  # m further ahead at each retry
    retry_steps: int = 0  # at most this many steps further ahead

    def script(self, road: Road) -> EventScript:
        return _SlowTruckScript(self, road)


class _SlowTruckScript(EventScript):
    scenario: SlowTruck

    def __init__(self, scenario: SlowTruck, road: Road) -> None:
        super().__init__(scenario, road)
        self.insertion = _Insertion("slow_truck")
        self.lane = -1
        self.neighbours: list[str] = []
        self.busy: list[str] | None = None
        self.phase = "start"

    def step(self, env: SumoEpisode, ego: EgoPose) -> None:
        s = self.scenario
        if self.phase == "done" or ego.t < s.start_s - 1e-9:
            return
        if self.phase == "start":
            self._add_neighbours(env, ego)
            self.phase = "insert"
        elif self.busy is None:  # a step after they were added: SUMO inserted them or found no room
            self.busy = [v for v in self.neighbours if env.on_road(v)]
            for v in self.neighbours:
                if v not in self.busy:
                    env.cancel(v)  # a background car is in its place: not inserted later elsewhere
        if self.phase == "insert":
            self._insert_truck(env, ego)
        elif self.phase == "slowing" and ego.t - self.phase_t >= self.slow_s - 1e-9:
            if env.on_road(self.vid):
                env.hold_speed(self.vid, s.speed_mps)
                self.note(ego.t, "slow", vehicle=self.vid, speed_mps=env.vehicle_state(self.vid)[2])
            self.phase = "done"

    def _add_neighbours(self, env: SumoEpisode, ego: EgoPose) -> None:
        """The neighbour lanes' cars: one attempt each (a background car may be there)."""
        s = self.scenario
        self.lane = ego.lane
        for d in (-1, 1):
            if self.road.has_lane(ego.lane + d):
                for i, off in enumerate(s.neighbour_offsets_m):
                    vid = f"busy_{ego.lane + d}_{i}"
                    a = Actor(
                        vid, ego.x + float(off), ego.lane + d, s.neighbour_speed_mps, s.neighbour_length
                    )
                    env.add_scripted([a])
                    self.neighbours.append(vid)

    def _insert_truck(self, env: SumoEpisode, ego: EgoPose) -> None:
        """The truck ahead in the ego's lane (retried further ahead while SUMO finds no room), then slowing."""
        s = self.scenario

        def make(vid: str, attempt: int) -> Actor:
            # at the ego's speed, then slowing to its own: inserted at its slow speed, the vehicles
            # between the ego and it could not brake for it and SUMO would find no room
            x = ego.x + s.ahead_m + s.retry_step_m * min(attempt, s.retry_steps) + s.length
            speed = max(ego.speed, s.speed_mps)
            return Actor(vid, x, self.lane, speed, s.length, vclass="truck", decel=s.decel_mps2)

        vid = self.insertion.step(env, ego.t, make, s.retry_s)
        if vid is not None:
            x, _, speed = env.vehicle_state(vid)
            self.onset_s = self.reference_s = ego.t
            busy = self.busy or []
            self.note(
                ego.t,
                "inserted",
                vehicle=vid,
                lane=self.lane,
                gap_m=x - s.length - ego.x,
                speed_mps=speed,
                neighbours=len(busy),
                neighbours_no_room=len(self.neighbours) - len(busy),
            )
            self.vid, self.slow_s = vid, max(speed - s.speed_mps, 0.0) / s.slow_decel_mps2
            env.slow_down(vid, s.speed_mps, self.slow_s)
            self.phase, self.phase_t = "slowing", ego.t
        elif self.insertion.given_up(ego.t, s.retry_s):
            self.note(ego.t, "skipped", reason=f"no room for the truck within {s.retry_s:g} s")
            self.phase = "done"
