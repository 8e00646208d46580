"""The constant-velocity baseline the CS-LSTM is measured against (paper, Future State Prediction:
"frozen time", every vehicle keeps its current velocity).

:func:`frozen_time` is the one implementation: ``cslstm/evaluate.py`` and the test table of
``cslstm/train.py`` score it on the test split, and the closed loop's ``FrozenTimePredictor`` (and the
CS-LSTM predictor's fallback) call it.
"""

from __future__ import annotations

import numpy as np


def frozen_time(history: np.ndarray, horizon: int = 50, velocity_frames: int = 1) -> np.ndarray:
    """Constant-velocity prediction (the paper's frozen time) of ``history (n, T, 2)`` (oldest first, last
    = now, one frame apart): ``(n, horizon, 2)`` absolute positions at frames 1..horizon after now.

    The velocity is ``(p_now - p_j) / (now - j)`` with ``j`` the latest observed frame at least
    ``velocity_frames`` before now (0 velocity if there is none). A NaN current position gives NaN."""
    h = np.asarray(history, dtype=np.float64)
    n, t, _ = h.shape
    k = max(1, int(velocity_frames))
    now = h[:, -1]
    v = np.zeros((n, 2))
    if t > k:
        fin = np.all(np.isfinite(h[:, : t - k]), axis=2)  # (n, t - k)
        has = fin.any(axis=1)
        j = (t - k - 1) - np.argmax(fin[:, ::-1], axis=1)
        gap = (t - 1 - j).astype(np.float64)
        ref = h[np.arange(n), j]
        v = np.where(has[:, None], (now - ref) / gap[:, None], 0.0)
    steps = np.arange(1, horizon + 1, dtype=np.float64)
    return now[:, None, :] + steps[None, :, None] * v[:, None, :]
