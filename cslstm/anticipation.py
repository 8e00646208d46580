"""How early a predictor sees a lane change coming (README, Evaluation: anticipation): pure functions on arrays.

Every lane change of a vehicle has a crossing time ``t_c`` (its center crosses the lane line) and an onset
``t_0`` (its first lateral motion towards the target lane, :func:`onset_index`). A *trigger* is a per-sample
score and a threshold: the CS-LSTM's lateral head's probability of that maneuver, or the depth (m) by which a
predicted path enters the target lane within the footprint horizon (:func:`footprint_depth`; 0: it just
enters). A lane change is announced from the first sample before ``t_c`` from which the score stays at or
above the threshold (:func:`anticipation_s`); the same score on lane-keeping samples (towards either
neighbour lane) gives the false-alarm rate (:func:`false_alarm_rate`), so two predictors are compared at the
same false-alarm rate (:func:`threshold_at_rate`) and by the ROC AUC of their scores (:func:`roc_auc`).
"""

from __future__ import annotations

import math

import numpy as np

TTC_BINS_S = ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0))
"""s: the time-to-crossing bins of the ROC AUC and the maneuver recall."""


def trigger_index(score: np.ndarray, threshold: float) -> int:
    """Index of the first sample (in time order, the last one just before the crossing) from which
    ``score`` stays ``>= threshold``; -1 when the last sample is below it (not announced)."""
    below = np.flatnonzero(np.asarray(score, dtype=np.float64) < threshold)
    n = len(score)
    first = int(below[-1]) + 1 if len(below) else 0
    return first if first < n else -1


def anticipation_s(
    event: np.ndarray, t: np.ndarray, score: np.ndarray, t_c: np.ndarray, threshold: float
) -> np.ndarray:
    """Per lane change ``e`` (``0 .. len(t_c) - 1``): ``t_c[e]`` minus the time of its trigger
    (:func:`trigger_index` over its samples ``event == e`` in time order), 0 where it is not announced
    (or has no sample); seconds. ``t`` (s) and ``score`` per sample."""
    event = np.asarray(event, dtype=np.int64)
    t = np.asarray(t, dtype=np.float64)
    score = np.asarray(score, dtype=np.float64)
    out = np.zeros(len(t_c))
    order = np.lexsort((t, event))
    ev, ts, sc = event[order], t[order], score[order]
    bounds = np.searchsorted(ev, np.arange(len(t_c) + 1))
    for e in range(len(t_c)):
        lo, hi = bounds[e], bounds[e + 1]
        k = trigger_index(sc[lo:hi], threshold) if hi > lo else -1
        if k >= 0:
            out[e] = float(t_c[e]) - ts[lo + k]
    return out


def false_alarm_rate(keep_score: np.ndarray, threshold: float) -> float:
    """Share of lane-keeping samples whose score is ``>= threshold`` (NaN without samples)."""
    s = np.asarray(keep_score, dtype=np.float64)
    return float(np.mean(s >= threshold)) if len(s) else math.nan


def threshold_at_rate(keep_score: np.ndarray, rate: float) -> float:
    """The smallest threshold whose false-alarm rate on ``keep_score`` is at most ``rate``."""
    s = np.sort(np.asarray(keep_score, dtype=np.float64))[::-1]
    if not len(s):
        return math.inf
    allowed = int(math.floor(rate * len(s)))
    if allowed >= len(s):
        return -math.inf
    return float(np.nextafter(s[allowed], math.inf))


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """Probability that a positive sample scores above a negative one, ties counting half (Mann-Whitney);
    NaN when either set is empty."""
    from scipy.stats import rankdata

    pos = np.asarray(positive, dtype=np.float64)
    neg = np.asarray(negative, dtype=np.float64)
    if not len(pos) or not len(neg):
        return math.nan
    ranks = rankdata(np.concatenate([pos, neg]))
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def footprint_depth(lateral: np.ndarray, line: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """How deep (in the lateral unit) predicted paths get past a lane line: ``lateral (B, T)`` the paths'
    lateral positions over the footprint horizon, ``line (B,)`` the line's lateral position, ``towards
    (B,)`` +1 / -1 the side of the target lane; the maximum over the horizon of the signed distance past the
    line (positive: the path's center is in the target lane), -inf where there is no line (NaN)."""
    lat = np.asarray(lateral, dtype=np.float64)
    line = np.asarray(line, dtype=np.float64)
    d = ((lat - line[:, None]) * np.asarray(towards, dtype=np.float64)[:, None]).max(1)
    return np.where(np.isfinite(line), d, -np.inf)


def onset_index(lateral: np.ndarray, center: float, towards: float, onset: float) -> int:
    """Index into ``lateral`` (one track's lateral positions up to and including its crossing) of the onset
    of the lateral motion: the first frame of the last run that is more than ``onset`` from the lane
    ``center`` towards the target lane."""
    off = (np.asarray(lateral, dtype=np.float64) - center) * towards
    inside = np.flatnonzero(off <= onset)
    return int(inside[-1]) + 1 if len(inside) else 0


def crossing_index(lateral: np.ndarray, line: float, towards: float) -> int:
    """Index of the first frame of ``lateral`` whose position is past ``line`` on the ``towards`` side (-1:
    none)."""
    past = np.flatnonzero((np.asarray(lateral, dtype=np.float64) - line) * towards > 0)
    return int(past[0]) if len(past) else -1


def class_report(confusion: np.ndarray) -> dict[str, list[float]]:
    """Per class recall (row-normalised diagonal) and precision (column-normalised), NaN for an empty row
    or column; ``confusion`` rows true, columns predicted."""
    c = np.asarray(confusion, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        recall = np.diag(c) / c.sum(1)
        precision = np.diag(c) / c.sum(0)
    return {"recall": [float(v) for v in recall], "precision": [float(v) for v in precision]}


def summarise(antic: np.ndarray, motion_s: np.ndarray) -> dict:
    """Figures of one trigger at one threshold over the lane changes: ``antic`` (s before the crossing, 0:
    not announced, :func:`anticipation_s`) and ``motion_s`` (``t_c - t_0``: how long the lateral motion
    showed before the crossing); ``median_before_onset_s`` is the median of ``antic - motion_s`` (positive:
    announced before the lateral motion started)."""
    a = np.asarray(antic, dtype=np.float64)
    if not len(a):
        nan = math.nan
        return {
            "median_s": nan,
            "mean_s": nan,
            "announced_share": nan,
            "median_before_onset_s": nan,
            "n_lane_changes": 0,
        }
    return {
        "median_s": float(np.median(a)),
        "mean_s": float(np.mean(a)),
        "announced_share": float(np.mean(a > 0)),
        "median_before_onset_s": float(np.median(a - np.asarray(motion_s, dtype=np.float64))),
        "n_lane_changes": int(len(a)),
    }
