"""One closed-loop episode: perceive -> predict -> decide (MPC, Algorithm 1) -> control (NMPC) -> plant
-> move the ego in SUMO -> step SUMO, every 0.1 s (README, Closed loop), or the ``sumo`` baseline where
SUMO's own IDM + LC2013 drive the ego. Produces a per-step trace and the episode's summary metrics.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from controller.loop.driver import StepInfo
from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.perception import Neighbour, Perception, PerceptionParams
from controller.loop.recording import PerceivedTracks
from controller.loop.scenarios import EgoPose, EventScript, Scenario
from controller.loop.sumo_env import EGO_ID, EgoParams, SumoEpisode, rectangles_overlap
from controller.mpc.vehicle import Input, State
from datagen.perturbations import Perturbations
from datagen.road import Road
from datagen.scenario import Flow, SumoOptions

if TYPE_CHECKING:
    from controller.loop.gui import SumoGui

SUMO_POLICY = "sumo"


@dataclass(frozen=True)
class LoopParams:
    """conf/evaluate.yaml ``loop``."""

    settle_tol_y: float  # m: the ego "maintains a straight course" (paper) within this of y_ref
    min_gap: float  # m, 2b: gap violations are counted below this (paper, Constraints)
    cut_in_window_s: float  # s: a leader that entered the ego's lane this recently is a cut-in
    context_range: float  # m, SUMO context subscription around the ego
    score_horizons_frames: tuple  # frames ahead at which the predictor's in-loop error is scored
    hard_brake_mps2: float  # m/s^2: a deceleration beyond this is a hard brake (ego's and imposed)
    lane_change_rear_window_s: float  # s after each ego lane change in which the new follower is watched


@dataclass(frozen=True)
class ReactionParams:
    """conf/evaluate.yaml ``reaction``: when the ego starts reacting to a scripted event (README, Scenarios)."""

    brake_mps2: float  # m/s^2 (< 0): a commanded acceleration below this is a reaction (braking)
    before_s: float  # s before the event's reference from which a reaction is looked for
    after_s: float  # s after it until which a reaction is looked for

    def __post_init__(self) -> None:
        if not self.brake_mps2 < 0 or not self.before_s >= 0 or not self.after_s > 0:
            raise ValueError(
                f"reaction: need brake_mps2 < 0, before_s >= 0 and after_s > 0, got {self.brake_mps2}, "
                f"{self.before_s}, {self.after_s}"
            )


@dataclass
class EpisodeSpec:
    flow: Flow
    seed: int
    duration: float  # s of ego driving
    policy: str
    warmup_time: float  # s of traffic before the ego enters
    traffic_tail_s: float  # s of traffic demand after the episode's end (conf/evaluate.yaml evaluation)
    scripted: tuple = ()  # vehicles inserted with the ego (test scenarios; sumo_env.InsertedVehicle)
    scenario: Scenario | None = None  # a scripted event near the ego (controller/loop/scenarios.py)


class PredictionScore:
    """The predictor's accuracy inside the loop: every predicted target's position ``h`` frames ahead
    against where perception sees it ``h`` frames later (targets that left the perception are skipped),
    per horizon, as a whole and per axis (longitudinal: the decision's and the NMPC's leader and follower
    positions; lateral: where a predicted lane change lands)."""

    def __init__(self, horizons_frames: tuple[int, ...], dt: float) -> None:
        self.horizons = tuple(int(h) for h in horizons_frames)
        self.dt = dt
        self.pending: dict[int, list] = {}
        self.sq: dict[int, list[tuple[float, float]]] = {h: [] for h in self.horizons}

    def add(self, frame: int, predictions: dict[int, np.ndarray]) -> None:
        for vid, traj in predictions.items():
            for h in self.horizons:
                if h <= len(traj):
                    self.pending.setdefault(frame + h, []).append((vid, h, traj[h - 1]))

    def resolve(self, frame: int, positions: dict[int, np.ndarray]) -> None:
        for vid, h, p in self.pending.pop(frame, []):
            if vid in positions:
                d = p - positions[vid]  # [lateral, longitudinal]
                self.sq[h].append((float(d[1] ** 2), float(d[0] ** 2)))

    def summary(self) -> dict:
        """``prediction_rmse_{h}s_m`` (Euclidean), ``prediction_rmse_lon_{h}s_m``,
        ``prediction_rmse_lat_{h}s_m`` and ``prediction_samples_{h}s`` per horizon."""
        out = {}
        for h in self.horizons:
            tag = f"{h * self.dt:g}s"
            sq = np.array(self.sq[h], dtype=float).reshape(-1, 2)
            n = len(sq)
            lon, lat = (float(np.sqrt(np.mean(sq[:, i]))) if n else math.nan for i in (0, 1))
            out[f"prediction_rmse_{tag}_m"] = float(np.sqrt(np.mean(sq.sum(1)))) if n else math.nan
            out[f"prediction_rmse_lon_{tag}_m"] = lon
            out[f"prediction_rmse_lat_{tag}_m"] = lat
            out[f"prediction_samples_{tag}"] = n
        return out


def score_samples_key(rmse_key: str) -> str:
    """The sample count's key of a :class:`PredictionScore` RMSE key (e.g. ``prediction_rmse_lon_1s_m`` ->
    ``prediction_samples_1s``; ``baseline_`` prefixes are kept)."""
    key = rmse_key.removesuffix("_m").replace("prediction_rmse_", "prediction_samples_")
    return key.replace("_lon_", "_").replace("_lat_", "_")


def _cut_in(prev_lanes: dict[int, int], leader: Neighbour | None, ego_lane: int, prev_ego_lane: int) -> bool:
    """A leader that was in another lane a moment ago while the ego stayed in its lane cut in."""
    if leader is None or ego_lane != prev_ego_lane:
        return False
    return prev_lanes.get(leader.vid, ego_lane) != ego_lane


def run_episode(
    spec: EpisodeSpec,
    road: Road,
    opts: SumoOptions,
    perturbations: Perturbations,
    ego: EgoParams,
    loop: LoopParams,
    perception_params: PerceptionParams,
    make_driver=None,
    gui: SumoGui | None = None,
    progress=None,
    hooks: Sequence[EpisodeHook] = (),
    slowdowns: list | None = None,
    tracks: PerceivedTracks | None = None,
    reaction: ReactionParams | None = None,
) -> tuple[dict, pd.DataFrame]:
    """Run one policy on one flow and seed; returns (summary, per-step trace). ``make_driver()`` builds
    the :class:`MPCDriver` (None for the ``sumo`` policy). ``gui``: run in sumo-gui and draw there (a
    hook itself); ``hooks``: further observers of every step (:mod:`controller.loop.hooks`);
    ``slowdowns``, when given, receives the episode's :class:`datagen.perturbations.SlowDowns` (every
    vehicle's random slow-downs and its time on the road); ``tracks`` (optional) gets every step's perceived
    positions, the warm-up's included, frames numbered by SUMO's step (``dataset_out``). With
    ``spec.scenario`` its script runs every step and the summary adds :func:`event_summary` (``reaction``
    says how the ego's reaction is found)."""
    hooks = (*hooks, gui) if gui is not None else tuple(hooks)
    dt = opts.step_length
    n_steps = int(round(spec.duration / dt))
    env = SumoEpisode(
        road,
        spec.flow,
        spec.seed,
        opts,
        perturbations,
        ego,
        warmup_time=spec.warmup_time,
        end_time=spec.warmup_time + spec.duration + spec.traffic_tail_s,
        context_range=loop.context_range,
        gui=gui,
        eager_insert=spec.scenario is not None,
    )
    rows = []
    script: EventScript | None = spec.scenario.script(road) if spec.scenario is not None else None
    wall0 = time.perf_counter()
    try:
        env.warm_up()
        env.add_scripted(spec.scripted)
        env.insert_ego()
        perception = Perception(perception_params, road, ego.length)
        # The ego enters under SUMO's driving for every policy alike, until perception has full histories.
        for k in range(-perception_params.history_frames - 1, 0):
            obs, _ = env.surroundings()
            truth = env.ego_truth()
            perception.observe(k, EGO_ID, truth.lat, truth.lon, obs)
            if tracks is not None:
                tracks.add(env.step_index, perception.vid(EGO_ID), perception.current_positions())
            env.step()
        truth = env.ego_truth()
        driver = None if spec.policy == SUMO_POLICY else make_driver()
        if driver is not None:
            env.take_over_ego()
            yaw = math.radians(90.0 - truth.angle_deg)
            driver.reset(np.array([truth.lon, truth.lat, yaw, truth.speed, 0.0, 0.0]))
        for hook in hooks:
            hook.start(env, spec.policy)
        score = PredictionScore(loop.score_horizons_frames, dt)
        baseline_score = PredictionScore(loop.score_horizons_frames, dt)
        prev_lanes: dict[int, int] = {}
        prev_ego_lane = int(road.lane_of(truth.lat))
        cut_in_until = -1.0
        lane_change_until = -1.0
        prev_accel = 0.0
        for k in range(n_steps):
            t_step = time.perf_counter()
            obs, widths = env.surroundings()
            truth = env.ego_truth()
            if driver is not None:
                X = driver.X
                x, y, yaw, speed = X[State.x], X[State.y], X[State.phi], X[State.u]
                accel = driver.u_prev[Input.a]
            else:
                x, y, speed, accel = truth.lon, truth.lat, truth.speed, truth.accel
                yaw = math.radians(90.0 - truth.angle_deg)
            perception.observe(k, EGO_ID, y, x, obs)
            nbrs = perception.neighbours()
            info = driver.step(perception, nbrs) if driver is not None else StepInfo()
            step_ms = (time.perf_counter() - t_step) * 1e3
            if tracks is not None:  # outside the timed step
                tracks.add(env.step_index, perception.vid(EGO_ID), perception.current_positions())
            if driver is not None:  # scoring is bookkeeping, outside the timed step
                seen = perception.current_positions()
                score.resolve(k, seen)
                score.add(k, driver.last_predictions)
                baseline_score.resolve(k, seen)
                baseline_score.add(k, driver.last_baseline)
            if driver is not None:
                X = driver.X
                env.place_ego(X[State.x], X[State.y], X[State.phi], X[State.u])
            # Safety bookkeeping at this instant.
            ego_lane = int(road.lane_of(y))
            lead = nbrs.leaders.get(0)
            t = k * dt
            if _cut_in(prev_lanes, lead, ego_lane, prev_ego_lane):
                cut_in_until = t + loop.cut_in_window_s
            overlap = rectangles_overlap(x, y, ego.length, ego.width, obs.lon, obs.lat, obs.length, widths)
            collision = bool(np.any(overlap))
            closing = speed - lead.speed if lead is not None else 0.0
            ttc = lead.gap / closing if lead is not None and closing > 1e-6 and lead.gap > 0 else math.inf
            # Behind the ego: its follower in its lane (the new one for a while after a lane change), and
            # the braking of the vehicles SUMO has following the ego.
            if k and ego_lane != prev_ego_lane:
                lane_change_until = t + loop.lane_change_rear_window_s
            foll = nbrs.followers.get(0)
            rear_closing = foll.speed - speed if foll is not None else 0.0
            rear_ttc = math.inf
            if foll is not None and rear_closing > 1e-6 and foll.gap > 0:
                rear_ttc = foll.gap / rear_closing
            imposed = env.imposed_decelerations()
            rows.append(
                {
                    "t": t,
                    "x": x,
                    "y": y,
                    "yaw": yaw,
                    "speed": speed,
                    "accel": accel,
                    "jerk": (accel - prev_accel) / dt if k else 0.0,
                    "delta": info.delta,
                    "lane": ego_lane,
                    "target_lane": info.target_lane if driver is not None else ego_lane,
                    "leader_id": lead.vid if lead else -1,
                    "leader_gap": lead.gap if lead else math.inf,
                    "leader_speed": lead.speed if lead else math.nan,
                    "ttc": ttc,
                    "cut_in": t <= cut_in_until,
                    "follower_id": foll.vid if foll else -1,
                    "follower_gap": foll.gap if foll else math.inf,
                    "rear_ttc": rear_ttc,
                    "after_lane_change": t <= lane_change_until,
                    "imposed_decel": max(imposed.values(), default=0.0),
                    "collision": collision,
                    "l_sw": info.l_sw,
                    "J_right": info.costs.get(-1, math.nan),
                    "J_keep": info.costs.get(0, math.nan),
                    "J_left": info.costs.get(1, math.nan),
                    "control_fallback": info.control_fallback,
                    "decision_fallback": info.decision_fallback,
                    "prediction_fallbacks": info.prediction_fallbacks,
                    "step_ms": step_ms,
                }
            )
            if hooks:
                view = StepView(
                    k, t, spec.policy, x, y, yaw, speed, ego_lane, obs, widths, perception, nbrs, info, driver
                )
                for hook in hooks:
                    hook.step(env, view)
            if script is not None:  # the event acts on SUMO before its step, like the ego's placement
                script.step(env, EgoPose(t, x, ego_lane, speed))
            prev_accel = accel
            prev_ego_lane = ego_lane
            ids, lanes, *_ = perception.scene_members()
            prev_lanes = dict(zip(ids, (int(ln) for ln in lanes), strict=True))
            env.step()
            if env.sumo_collision():
                rows[-1]["collision"] = True
            if not env.ego_alive():
                raise RuntimeError(f"the ego left the simulation at t = {t:.1f} s (road too short?)")
            if progress is not None:
                progress()
        wall = time.perf_counter() - wall0
    finally:
        if slowdowns is not None:
            slowdowns.append(env.slowdowns)
        env.close()
    trace = pd.DataFrame(rows)
    baseline = {
        k.replace("prediction_", "baseline_prediction_"): v for k, v in baseline_score.summary().items()
    }
    safety = safety_summary(trace, dt, loop)
    out = summarize(trace, dt, loop, wall) | safety | score.summary() | baseline
    if script is not None:
        if reaction is None:
            raise ValueError("run_episode: a scenario needs the reaction parameters (conf/evaluate.yaml reaction)")
        out |= event_summary(trace, script, reaction)
    return out, trace


def summarize(trace: pd.DataFrame, dt: float, loop: LoopParams, wall_s: float) -> dict:
    """The episode's figures (the per-episode keys of results.json, README, Closed loop)."""
    n = len(trace)
    duration = n * dt
    distance = float(trace["x"].iloc[-1] - trace["x"].iloc[0]) if n else 0.0
    travel_s = (n - 1) * dt  # the distance covers the n - 1 steps between the first and the last row
    lanes = trace["lane"].to_numpy()
    col = trace["collision"].to_numpy(bool)
    gap = trace["leader_gap"].to_numpy(float)
    viol = gap < loop.min_gap
    cut = trace["cut_in"].to_numpy(bool)
    return {
        "mean_speed_mps": distance / travel_s if travel_s > 0 else math.nan,
        "travel_s": travel_s,
        "distance_m": distance,
        "lane_changes": int(np.count_nonzero(np.diff(lanes))),
        "collisions": int(np.count_nonzero(col & ~np.r_[False, col[:-1]])),
        "min_gap_m": float(np.min(gap)) if n else math.nan,
        "min_ttc_s": float(trace["ttc"].min()) if n else math.nan,
        "rms_jerk_mps3": float(np.sqrt(np.mean(trace["jerk"].to_numpy()[1:] ** 2))) if n > 1 else 0.0,
        "gap_violation_s": float(np.count_nonzero(viol & ~cut) * dt),
        "cut_in_gap_violation_s": float(np.count_nonzero(viol & cut) * dt),
        "solver_fallbacks": int(trace["control_fallback"].sum() + trace["decision_fallback"].sum()),
        "prediction_fallbacks": int(trace["prediction_fallbacks"].sum()),
        "step_ms_median": float(trace["step_ms"].median()) if n else math.nan,
        "step_ms_p99": float(trace["step_ms"].quantile(0.99)) if n else math.nan,
        "realtime_factor": duration / wall_s if wall_s > 0 else math.nan,
        "duration_s": duration,
    }


def spells(flags: np.ndarray) -> int:
    """Contiguous runs of True in ``flags`` (a hard brake held over several steps is one)."""
    flags = np.asarray(flags, dtype=bool)
    return int(np.count_nonzero(flags & ~np.r_[False, flags[:-1]]))


def lane_change_aborts(lane: np.ndarray, target_lane: np.ndarray) -> int:
    """Steps at which the target lane changes before the ego has reached the previous target (a
    manoeuvre given up or redirected half-way; the MPC driver of the paper only decides once settled)."""
    lane, target = np.asarray(lane), np.asarray(target_lane)
    if len(target) < 2:
        return 0
    changed = target[1:] != target[:-1]
    unfinished = lane[:-1] != target[:-1]
    return int(np.count_nonzero(changed & unfinished))


def safety_summary(trace: pd.DataFrame, dt: float, loop: LoopParams) -> dict:
    """Two-sided safety of one episode (README, Closed loop): the follower in the ego's lane (and the new
    one after each lane change), the braking the ego imposes on the vehicles following it, its time
    headway to the leader and its own hard brakes."""
    n = len(trace)
    if not n:
        return {k: math.nan for k in SAFETY_KEYS}
    rear_gap = trace["follower_gap"].to_numpy(float)
    rear_ttc = trace["rear_ttc"].to_numpy(float)
    after = trace["after_lane_change"].to_numpy(bool)
    imposed = trace["imposed_decel"].to_numpy(float)
    speed = trace["speed"].to_numpy(float)
    gap = trace["leader_gap"].to_numpy(float)
    headway = time_headway(gap, speed)
    changes = int(np.count_nonzero(np.diff(trace["lane"].to_numpy())))
    return {
        "rear_min_gap_m": float(np.min(rear_gap)),
        "rear_min_ttc_s": float(np.min(rear_ttc)),
        # nan without a lane change; inf when no follower was there in the windows after them
        "rear_min_gap_after_lc_m": float(np.min(rear_gap[after])) if changes else math.nan,
        "rear_min_ttc_after_lc_s": float(np.min(rear_ttc[after])) if changes else math.nan,
        "imposed_decel_max_mps2": float(np.max(imposed)),
        "imposed_hard_brakes": spells(imposed > loop.hard_brake_mps2),
        "time_headway_s_median": float(np.median(headway)) if len(headway) else math.nan,
        "time_headway_s_p5": float(np.percentile(headway, 5)) if len(headway) else math.nan,
        "hard_brakes": spells(trace["accel"].to_numpy(float) < -loop.hard_brake_mps2),
        "lane_change_aborts": lane_change_aborts(trace["lane"].to_numpy(), trace["target_lane"].to_numpy()),
    }


SAFETY_KEYS = (
    "rear_min_gap_m",
    "rear_min_ttc_s",
    "rear_min_gap_after_lc_m",
    "rear_min_ttc_after_lc_s",
    "imposed_decel_max_mps2",
    "imposed_hard_brakes",
    "time_headway_s_median",
    "time_headway_s_p5",
    "hard_brakes",
    "lane_change_aborts",
)
"""The per-episode keys of :func:`safety_summary`."""


EVENT_KEYS = (
    "hard_brake_max_mps2",
    "reaction_time_s",
    "reaction_counted",
    "reaction_excluded",
    "reaction_none",
    "event_missed",
)
"""The per-episode keys of :func:`event_summary` (with a scenario only), besides its event log."""


def event_summary(trace: pd.DataFrame, script: EventScript, params: ReactionParams) -> dict:
    """The scenario's figures of one episode: the hardest ego braking, and when the ego started reacting
    to the event (:func:`reaction_time`); ``events`` is the script's log, ``event_reference_s`` the
    event's reference time (s since the take-over; NaN: the event did not happen, ``event_missed``)."""
    accel = trace["accel"].to_numpy(float) if len(trace) else np.zeros(0)
    out = {"hard_brake_max_mps2": float(max(0.0, -np.min(accel))) if len(accel) else math.nan}
    ref = script.reference_s
    out["event_reference_s"] = ref
    out["event_missed"] = int(math.isnan(ref))
    status, rt = ("missed", math.nan) if math.isnan(ref) else reaction_time(trace, ref, params)
    out["reaction_time_s"] = rt
    out["reaction_counted"] = int(status == "counted")
    out["reaction_excluded"] = int(status == "excluded")
    out["reaction_none"] = int(status == "none")
    out["events"] = list(script.log)
    return out


def reaction_time(trace: pd.DataFrame, reference_s: float, params: ReactionParams) -> tuple[str, float]:
    """When the ego starts reacting to an event at ``reference_s`` (s, the trace's ``t``): the first step
    from ``before_s`` before it to ``after_s`` after it at which its commanded acceleration drops below
    ``brake_mps2`` or it starts a lane change away (its target lane, or its lane, differs from the lane
    it was in), minus ``reference_s`` (negative: before). Returns (status, seconds): ``counted`` with
    the time; ``excluded`` (NaN) when at the window's start the ego was already braking or changing
    lanes; ``none`` (NaN) when it did neither within the window."""
    t = trace["t"].to_numpy(float)
    win = np.flatnonzero((t >= reference_s - params.before_s - 1e-9) & (t <= reference_s + params.after_s + 1e-9))
    if not len(win):
        return "none", math.nan
    accel = trace["accel"].to_numpy(float)[win]
    lane = trace["lane"].to_numpy(int)[win]
    target = trace["target_lane"].to_numpy(int)[win]
    lane0 = lane[0]
    changing = (target != lane0) | (lane != lane0)
    braking = accel < params.brake_mps2
    if braking[0] or changing[0]:
        return "excluded", math.nan
    react = np.flatnonzero(braking | changing)
    if not len(react):
        return "none", math.nan
    return "counted", float(t[win[react[0]]] - reference_s)


def time_headway(leader_gap: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Gap to the leader over the ego's speed (s), at the steps with a leader and a moving ego."""
    leader_gap, speed = np.asarray(leader_gap, float), np.asarray(speed, float)
    ok = np.isfinite(leader_gap) & (speed > 0)
    return leader_gap[ok] / speed[ok]


def failed_episode(exc: BaseException) -> dict:
    return {
        "failed": True,
        "reason": f"{type(exc).__name__}: {exc}",
        "traceback": traceback.format_exc(limit=5),
    }
