"""How early the policy's own prediction announced the lane changes of the vehicles around the ego, inside
the closed loop (docs/evaluation.md, Metrics: lane-change anticipation).

The same trigger as the offline measure (:mod:`cslstm.anticipation`, the footprint trigger of
:func:`cslstm.metrics.anticipation_report`), on what the loop's perception saw: every perceived vehicle's
lateral position at every step gives its lane (:meth:`datagen.road.Road.lane_of`), a lane change is a
step at which that lane differs by one from the step before (its center crossed the lane line: ``t_c``),
and at every step before it the policy's prediction of that vehicle (its most likely path,
``MPCDriver.last_predictions``) scores how deep the path's center gets past that line within
``footprint_s`` (:func:`cslstm.anticipation.footprint_depth`). The lane change is announced from the
first of its steps within ``lookback_s`` before ``t_c`` (after any earlier crossing of the vehicle) from
which that depth stays at or above ``depth_m`` (:func:`cslstm.anticipation.anticipation_s`; a step at
which the policy did not predict the vehicle does not announce it; not announced: 0 s). False alarms: the
share of the predicted lane-keeping vehicle-steps (no crossing of the vehicle within ``lookback_s``
before or after, and the vehicle still perceived ``footprint_s`` later) whose path gets as deep past
either neighbour lane's line. The ``sumo`` policy predicts nothing: NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.params import AnticipationParams
from controller.loop.sumo_env import SumoEpisode
from cslstm import anticipation as an
from datagen.road import Road


@dataclass
class LateralTracks:
    """Every perceived vehicle-step of an episode: step index ``k``, perception id ``vid``, lateral
    position ``lat`` (m) and the policy's predicted lateral path ``path (n, F)`` over the next F frames
    (NaN: not predicted at that step)."""

    k: np.ndarray
    vid: np.ndarray
    lat: np.ndarray
    path: np.ndarray


def lane_change_anticipation(
    tracks: LateralTracks, road: Road, dt: float, params: AnticipationParams
) -> dict:
    """The episode's ``anticipation_*`` figures from its perceived tracks (see the module): per lane change
    the seconds before ``t_c`` it was announced (``anticipation_s``), their median, the false-alarm rate and
    the number of lane changes and of lane-keeping samples."""
    lookback = int(round(params.lookback_s / dt))
    n_fp = int(round(params.footprint_s / dt))
    path = tracks.path[:, :n_fp]
    events, keep_score = [], []
    order = np.lexsort((tracks.k, tracks.vid))
    vid, k = tracks.vid[order], tracks.k[order]
    new_run = np.r_[True, (vid[1:] != vid[:-1]) | (k[1:] != k[:-1] + 1)]  # one run: consecutive steps
    starts = np.flatnonzero(new_run)
    for lo, hi in zip(starts, np.r_[starts[1:], len(order)], strict=True):
        rows = order[lo:hi]
        kk, lane = tracks.k[rows], np.asarray(road.lane_of(tracks.lat[rows]), dtype=np.int64)
        cross = np.flatnonzero(np.abs(np.diff(lane)) == 1) + 1  # the first step in the new lane
        events += _lane_changes(kk, lane, path[rows], cross, road, dt, lookback)
        keep = _lane_keeping(kk, cross, path[rows], lookback, n_fp)
        keep_score.append(_keep_depth(path[rows[keep]], lane[keep], road))
    if events:
        e = np.concatenate([np.full(len(t), i) for i, (t, _, _) in enumerate(events)])
        t = np.concatenate([t for t, _, _ in events])
        score = np.concatenate([sc for _, sc, _ in events])
        antic = an.anticipation_s(e, t, score, np.array([t_c for _, _, t_c in events]), params.depth_m)
    else:
        antic = np.zeros(0)
    keep_all = np.concatenate(keep_score) if keep_score else np.zeros(0)
    return {
        "anticipation_s_median": float(np.median(antic)) if len(antic) else math.nan,
        "anticipation_false_alarm_rate": an.false_alarm_rate(keep_all, params.depth_m),
        "anticipation_samples_lane_changes": len(antic),
        "anticipation_samples_keep": len(keep_all),
        "anticipation_s": [round(float(a), 6) for a in antic],  # s, to the microsecond (t = k dt in floats)
    }


def _lane_changes(
    kk: np.ndarray, lane: np.ndarray, path: np.ndarray, cross: np.ndarray, road: Road, dt: float, lookback: int
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """One run of a vehicle's consecutive steps ``kk`` (its ``lane`` and predicted ``path`` at each): per
    crossing ``c`` (the first step in the new lane) the times (s) of its steps within ``lookback`` before it
    (after the run's previous crossing), their footprint depth past the crossed line (-inf: not predicted)
    and ``t_c`` (s)."""
    out, after = [], 0
    for c in cross:
        before = np.arange(max(after, c - lookback), c)
        after = c
        if not len(before):
            continue
        line = 0.5 * float(road.lane_center(lane[c - 1]) + road.lane_center(lane[c]))
        towards = float(np.sign(road.lane_center(lane[c]) - road.lane_center(lane[c - 1])))
        n = len(before)
        depth = an.footprint_depth(path[before], np.full(n, line), np.full(n, towards))
        out.append((kk[before] * dt, np.where(np.isnan(depth), -np.inf, depth), float(kk[c] * dt)))
    return out


def _lane_keeping(kk: np.ndarray, cross: np.ndarray, path: np.ndarray, lookback: int, n_fp: int) -> np.ndarray:
    """Indices of a run's lane-keeping steps: no crossing within ``lookback`` steps before or after, still
    in the run ``n_fp`` steps later, and predicted."""
    far = np.ones(len(kk), bool)
    for c in cross:
        far &= np.abs(kk - kk[c]) > lookback
    return np.flatnonzero(far & (kk[-1] - kk >= n_fp) & np.all(np.isfinite(path), axis=1))


def _keep_depth(path: np.ndarray, lane: np.ndarray, road: Road) -> np.ndarray:
    """Per lane-keeping sample, how deep its path gets past either neighbour lane's line (-inf: none)."""
    depth = np.full(len(lane), -np.inf)
    centers = np.asarray(road.lane_center(lane), dtype=np.float64)
    for step in (-1, 1):
        nb = lane + step
        ok = (nb >= 0) & (nb < road.n_lanes)
        line = np.where(
            ok, 0.5 * (centers + np.asarray(road.lane_center(np.clip(nb, 0, road.n_lanes - 1)))), np.nan
        )
        towards = np.sign(np.asarray(road.lane_center(np.clip(nb, 0, road.n_lanes - 1))) - centers)
        depth = np.maximum(depth, an.footprint_depth(path, line, np.where(ok, towards, 1.0)))
    return depth


def no_anticipation() -> dict:
    """The figures of a policy without a prediction (``sumo``)."""
    return {
        "anticipation_s_median": math.nan,
        "anticipation_false_alarm_rate": math.nan,
        "anticipation_samples_lane_changes": 0,
        "anticipation_samples_keep": 0,
        "anticipation_s": [],
    }


class LaneChangeAnticipation(EpisodeHook):
    """Records every perceived vehicle's lateral position and the policy's predicted lateral path of it at
    every step; :meth:`summary` is :func:`lane_change_anticipation` (:func:`no_anticipation` without a
    driver)."""

    def __init__(self, road: Road, dt: float, params: AnticipationParams) -> None:
        self.road, self.dt, self.params = road, dt, params
        self.n_fp = int(round(params.footprint_s / dt))
        self.rows: list[tuple[int, int, float, np.ndarray]] = []
        self.predicting = False

    def step(self, env: SumoEpisode, view: StepView) -> None:
        if view.driver is None:
            return
        self.predicting = True
        seen = view.perception.current_positions()
        preds = view.driver.last_predictions
        none = np.full(self.n_fp, np.nan)
        for vid in view.sumo_ids():  # the vehicles around the ego (the ego is not among them)
            if vid in seen:
                p = preds.get(vid)
                path = none if p is None or len(p) < self.n_fp else np.asarray(p[: self.n_fp, 0], dtype=float)
                self.rows.append((view.k, vid, float(seen[vid][0]), path))

    def tracks(self) -> LateralTracks:
        if not self.rows:
            return LateralTracks(
                np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, self.n_fp))
            )
        k, vid, lat, path = zip(*self.rows, strict=True)
        return LateralTracks(np.array(k), np.array(vid), np.array(lat), np.stack(path))

    def summary(self) -> dict:
        if not self.predicting:
            return no_anticipation()
        return lane_change_anticipation(self.tracks(), self.road, self.dt, self.params)
