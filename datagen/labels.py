"""Maneuver labels of the NGSIM-style dataset (Deo & Trivedi 2018, reference preprocessing).

Lateral: 1 keep lane, 2 left change, 3 right change, if the lane changes within +-``lat_window``
frames of the row (a change between the row and ``lat_window`` frames later, or between
``lat_window`` frames earlier and the row). The direction is the direction of motion: with
``left_step = +1`` (SUMO) a growing lane index is a left change, with ``left_step = -1`` (NGSIM,
ids grow to the right) a shrinking one is.

Longitudinal: 2 braking if the mean speed over the next ``lon_future`` frames is below
``brake_ratio`` x the mean speed over the past ``lon_past`` frames, else 1 (normal). The reference
states this as the ratio test ``v_fut / v_hist < brake_ratio``; the two differ only where the past
speed is not positive (``speed_ratio``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KEEP, LEFT_CHANGE, RIGHT_CHANGE = 1, 2, 3
NORMAL, BRAKING = 1, 2


@dataclass(frozen=True)
class LabelSpec:
    """Labelling windows in frames; the defaults are the reference preprocessing's (conf/record.yaml
    ``labels``)."""

    lat_window: int = 40
    """A lane change within +-this many frames of a row labels it left or right."""
    lon_past: int = 30
    """Frames of past speed."""
    lon_future: int = 50
    """Frames of future speed."""
    brake_ratio: float = 0.8
    """Braking when the future mean speed is below this times the past mean speed."""


def lateral_labels(lane: np.ndarray, spec: LabelSpec, left_step: int = 1) -> np.ndarray:
    """Lateral maneuver class of every frame of one vehicle's track (``lane`` per frame)."""
    lane = np.asarray(lane, dtype=np.int64)
    n = len(lane)
    k = np.arange(n)
    ub = lane[np.minimum(n - 1, k + spec.lat_window)]
    lb = lane[np.maximum(0, k - spec.lat_window)]
    towards_left = ((ub - lane) * left_step > 0) | ((lane - lb) * left_step > 0)
    towards_right = ((ub - lane) * left_step < 0) | ((lane - lb) * left_step < 0)
    out = np.full(n, KEEP, dtype=np.int64)
    # As in the reference, a right change wins when both happen inside the window.
    out[towards_left] = LEFT_CHANGE
    out[towards_right] = RIGHT_CHANGE
    return out


def longitudinal_labels(lon_pos: np.ndarray, spec: LabelSpec, speed_ratio: bool = False) -> np.ndarray:
    """Longitudinal maneuver class of every frame of one track (``lon_pos``: longitudinal position).

    ``speed_ratio=False`` (the recorder): braking needs a positive past speed. ``speed_ratio=True`` (the
    reference NGSIM preprocessing, taken literally in IEEE arithmetic): ``v_fut / v_hist < brake_ratio``,
    which also labels braking where the past speed is negative and the future one above
    ``brake_ratio`` x it (NGSIM's positions jitter backwards at standstill), or the past speed is 0 and the
    future one negative."""
    y = np.asarray(lon_pos, dtype=np.float64)
    n = len(y)
    k = np.arange(n)
    ub = np.minimum(n - 1, k + spec.lon_future)
    lb = np.maximum(0, k - spec.lon_past)
    out = np.full(n, NORMAL, dtype=np.int64)
    ok = (ub > k) & (lb < k)
    v_hist = (y[k[ok]] - y[lb[ok]]) / (k[ok] - lb[ok])
    v_fut = (y[ub[ok]] - y[k[ok]]) / (ub[ok] - k[ok])
    with np.errstate(divide="ignore", invalid="ignore"):
        if speed_ratio:
            braking = v_fut / v_hist < spec.brake_ratio  # 0 / 0 is NaN: not braking, as in the reference
        else:
            braking = (v_hist > 0) & (v_fut < spec.brake_ratio * v_hist)
    out[k[ok][braking]] = BRAKING
    return out
