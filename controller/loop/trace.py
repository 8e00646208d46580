"""An episode's per-step trace and the figures computed from it (docs/evaluation.md, Metrics).

:class:`TraceRecorder` is the episode hook that writes one row per step (the ego's state, its leader and
follower, time to collision, the braking it imposes, collisions, the decision's costs, fallbacks, the
step's time); :func:`summarize` and :func:`safety_summary` turn the trace into the per-episode keys of
results.json.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pandas as pd

from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.params import LoopParams
from controller.loop.perception import Neighbour
from controller.loop.sumo_env import SumoEpisode, rectangles_overlap
from controller.mpc.decision import FALLBACK_REASONS
from datagen.road import Road


def _cut_in(prev_lanes: dict[int, int], leader: Neighbour | None, ego_lane: int, prev_ego_lane: int) -> bool:
    """A leader that was in another lane a moment ago while the ego stayed in its lane cut in."""
    if leader is None or ego_lane != prev_ego_lane:
        return False
    return prev_lanes.get(leader.vid, ego_lane) != ego_lane


def _time_to_collision(gap: float, closing: float) -> float:
    """s until a gap (m) closing at ``closing`` (m/s) is gone; inf when it is not closing."""
    return gap / closing if closing > 1e-6 and gap > 0 else math.inf


class TraceRecorder(EpisodeHook):
    """The per-step trace of one episode (:meth:`frame`) and its figures (:meth:`summary`)."""

    def __init__(self, loop: LoopParams, dt: float, road: Road, ego_length: float, ego_width: float) -> None:
        self.loop, self.dt, self.road = loop, dt, road
        self.ego_length, self.ego_width = ego_length, ego_width
        self.rows: list[dict] = []
        self._wall0 = time.perf_counter()
        self._wall_s = math.nan

    def start(self, env: SumoEpisode, policy: str) -> None:
        self._prev_lanes: dict[int, int] = {}
        self._prev_ego_lane = int(self.road.lane_of(env.ego_truth().lat))
        self._cut_in_until = -1.0
        self._lane_change_until = -1.0
        self._prev_accel = 0.0

    def step(self, env: SumoEpisode, view: StepView) -> None:
        loop, t, k = self.loop, view.t, view.k
        lead, foll = view.nbrs.leaders.get(0), view.nbrs.followers.get(0)
        if _cut_in(self._prev_lanes, lead, view.lane, self._prev_ego_lane):
            self._cut_in_until = t + loop.cut_in_window_s
        obs = view.obs
        overlap = rectangles_overlap(
            view.x, view.y, self.ego_length, self.ego_width, obs.lon, obs.lat, obs.length, view.widths
        )
        # Behind the ego: its follower in its lane (the new one for a while after a lane change), and
        # the braking of the vehicles SUMO has following the ego.
        if k and view.lane != self._prev_ego_lane:
            self._lane_change_until = t + loop.lane_change_rear_window_s
        info, mpc = view.info, view.driver is not None
        self.rows.append(
            {
                "t": t,
                "x": view.x,
                "y": view.y,
                "yaw": view.yaw,
                "speed": view.speed,
                "accel": view.accel,
                "jerk": (view.accel - self._prev_accel) / self.dt if k else 0.0,
                "delta": info.delta,
                "lane": view.lane,
                "target_lane": info.target_lane if mpc else view.lane,
                "leader_id": lead.vid if lead else -1,
                "leader_gap": lead.gap if lead else math.inf,
                "leader_speed": lead.speed if lead else math.nan,
                "ttc": _time_to_collision(lead.gap, view.speed - lead.speed) if lead else math.inf,
                "cut_in": t <= self._cut_in_until,
                "follower_id": foll.vid if foll else -1,
                "follower_gap": foll.gap if foll else math.inf,
                "rear_ttc": _time_to_collision(foll.gap, foll.speed - view.speed) if foll else math.inf,
                "after_lane_change": t <= self._lane_change_until,
                "imposed_decel": max(env.imposed_decelerations().values(), default=0.0),
                "collision": bool(np.any(overlap)),
                "l_sw": info.l_sw,
                "J_right": info.costs.get(-1, math.nan),
                "J_keep": info.costs.get(0, math.nan),
                "J_left": info.costs.get(1, math.nan),
                "control_fallback": info.control_fallback,
                "decision_fallback": info.decision_fallback,
                "decision_fallback_reason": info.decision_fallback_reason,
                "prediction_fallbacks": info.prediction_fallbacks,
                "step_ms": view.step_ms,
            }
        )
        self._prev_accel = view.accel
        self._prev_ego_lane = view.lane
        ids, lanes, *_ = view.perception.scene_members()
        self._prev_lanes = dict(zip(ids, (int(ln) for ln in lanes), strict=True))

    def stepped(self, env: SumoEpisode, view: StepView) -> None:
        if view.sumo_collision:
            self.rows[-1]["collision"] = True
        self._wall_s = time.perf_counter() - self._wall0

    def frame(self) -> pd.DataFrame:
        """The trace, one row per step."""
        return pd.DataFrame(self.rows)

    def summary(self) -> dict:
        """:func:`summarize` and :func:`safety_summary` of the trace."""
        trace = self.frame()
        return summarize(trace, self.dt, self.loop, self._wall_s) | safety_summary(trace, self.dt, self.loop)


def summarize(trace: pd.DataFrame, dt: float, loop: LoopParams, wall_s: float) -> dict:
    """The episode's figures (the per-episode keys of results.json, docs/evaluation.md, Metrics)."""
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
        **decision_fallbacks(trace),
        "prediction_fallbacks": int(trace["prediction_fallbacks"].sum()),
        "step_ms_median": float(trace["step_ms"].median()) if n else math.nan,
        "step_ms_p99": float(trace["step_ms"].quantile(0.99)) if n else math.nan,
        "realtime_factor": duration / wall_s if wall_s > 0 else math.nan,
        "duration_s": duration,
    }


def decision_fallbacks(trace: pd.DataFrame) -> dict:
    """``decision_fallbacks`` (steps at which the decision fell back: keep the lane, brake) and
    ``decision_fallbacks_<reason>`` per reason of :data:`controller.mpc.decision.FALLBACK_REASONS`
    (the trace's ``decision_fallback_reason``)."""
    if not len(trace):
        return {"decision_fallbacks": 0} | {f"decision_fallbacks_{r}": 0 for r in FALLBACK_REASONS}
    fell = trace["decision_fallback"].to_numpy(bool)
    reason = trace["decision_fallback_reason"].fillna("").astype(str).to_numpy()
    out = {"decision_fallbacks": int(np.count_nonzero(fell))}
    for r in FALLBACK_REASONS:
        out[f"decision_fallbacks_{r}"] = int(np.count_nonzero(fell & (reason == r)))
    return out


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
    """Two-sided safety of one episode (docs/evaluation.md, Metrics): the follower in the ego's lane (and the new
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


def time_headway(leader_gap: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Gap to the leader over the ego's speed (s), at the steps with a leader and a moving ego."""
    leader_gap, speed = np.asarray(leader_gap, float), np.asarray(speed, float)
    ok = np.isfinite(leader_gap) & (speed > 0)
    return leader_gap[ok] / speed[ok]
