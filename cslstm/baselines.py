"""The constant-velocity baseline the CS-LSTM is measured against (paper, Future State Prediction:
"frozen time", every vehicle keeps its current velocity), and what its history shows of each vehicle's
motion (:func:`observed_motion`, what frozen time's equal-risk margins are binned by).

:func:`frozen_time` is the one implementation: ``cslstm/evaluate.py`` and the test table of
``cslstm/train.py`` score it on the test split, and the closed loop's ``FrozenTimePredictor`` (and the
CS-LSTM predictor's fallback) call it. :func:`observed_motion` likewise: ``cslstm/calibrate.py`` and
``cslstm/evaluate.py`` bin the validation and test samples by it, the closed loop's predictors its targets.
"""

from __future__ import annotations

import numpy as np


def velocity(history: np.ndarray, velocity_frames: int = 1) -> np.ndarray:
    """``(n, 2)`` velocity per frame of ``history (n, T, 2)`` (oldest first, last = now, one frame apart):
    ``(p_now - p_j) / (now - j)`` with ``j`` the latest observed frame at least ``velocity_frames`` before
    now (0 where there is none)."""
    h = np.asarray(history, dtype=np.float64)
    n, t, _ = h.shape
    k = max(1, int(velocity_frames))
    if t <= k:
        return np.zeros((n, 2))
    fin = np.all(np.isfinite(h[:, : t - k]), axis=2)  # (n, t - k)
    has = fin.any(axis=1)
    j = (t - k - 1) - np.argmax(fin[:, ::-1], axis=1)
    gap = (t - 1 - j).astype(np.float64)
    ref = h[np.arange(n), j]
    return np.where(has[:, None], (h[:, -1] - ref) / gap[:, None], 0.0)


def frozen_time(history: np.ndarray, horizon: int = 50, velocity_frames: int = 1) -> np.ndarray:
    """Constant-velocity prediction (the paper's frozen time) of ``history (n, T, 2)`` (oldest first, last
    = now, one frame apart): ``(n, horizon, 2)`` absolute positions at frames 1..horizon after now, with
    the :func:`velocity` of the history. A NaN current position gives NaN."""
    h = np.asarray(history, dtype=np.float64)
    v = velocity(h, velocity_frames)
    steps = np.arange(1, horizon + 1, dtype=np.float64)
    return h[:, -1][:, None, :] + steps[None, :, None] * v[:, None, :]


def observed_motion(
    history: np.ndarray,
    frame_rate_hz: float,
    *,
    velocity_frames: int = 1,
    accel_frames: int = 5,
    length_to_m: float = 1.0,
) -> np.ndarray:
    """``(n, 2)`` ``[|v_lat| (m/s), |a_lon| (m/s^2)]`` that ``history (n, T, 2)`` (``[lateral,
    longitudinal]``, oldest first, last = now, ``frame_rate_hz`` apart, lengths x ``length_to_m`` in m)
    shows now: the lateral speed frozen time predicts with (:func:`velocity`) and the change of its
    longitudinal velocity over the last ``accel_frames`` frames; 0 where the history is too short or
    not observed."""
    h = np.asarray(history, dtype=np.float64)
    k, vf = max(1, int(accel_frames)), max(1, int(velocity_frames))
    v_now = velocity(h, vf)
    rate = float(frame_rate_hz) * float(length_to_m)  # (length unit / frame) -> m/s
    v_lat = np.where(np.all(np.isfinite(h[:, -1]), axis=1), np.abs(v_now[:, 0]) * rate, 0.0)
    a_lon = np.zeros(len(h))
    if h.shape[1] > k + vf:
        v_then = velocity(h[:, :-k], vf)
        seen = np.all(np.isfinite(h[:, [-1, -1 - k, -1 - k - vf]]), axis=(1, 2))
        a_lon = np.where(seen, np.abs(v_now[:, 1] - v_then[:, 1]) * rate * float(frame_rate_hz) / k, 0.0)
    return np.stack([v_lat, a_lon], axis=1)
