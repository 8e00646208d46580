"""The test split's error analysis (cslstm/analysis.py): which samples are calm."""

import numpy as np

from cslstm.analysis import calm


def test_calm_means_no_acceleration_over_the_window():
    t = np.arange(31) / 10.0  # 3 s of 10 Hz history, the last row is now
    steady = np.stack([np.zeros(31), 25.0 * t], axis=1)
    braking = steady.copy()
    braking[-5:, 1] -= 0.5 * 2.0 * (t[-5:] - t[-6]) ** 2  # 2 m/s^2 of braking over the last 0.4 s
    early = steady.copy()
    early[:15, 1] -= 0.5 * 2.0 * (t[15] - t[:15]) ** 2  # braking 1.5 s ago, steady since
    hist = np.stack([steady, braking, early])
    assert list(calm(hist, 10.0, window_frames=10, accel_tol=0.5)) == [True, False, True]
    assert list(calm(hist, 10.0, window_frames=30, accel_tol=0.5)) == [True, False, False]
