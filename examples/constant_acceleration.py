"""A predictor from outside the package: constant acceleration (docs/extending.md, Your own predictor).

Longitudinally every vehicle keeps its current acceleration (its speed stopping at standstill: a braking
vehicle does not reverse), laterally its current velocity. The velocity is frozen time's
(:func:`cslstm.baselines.frozen_time`), the acceleration the change of the velocity over the last
``accel_frames`` frames (zero for a vehicle observed for fewer). The lane envelopes' margins use frozen
time's (its validation RMSE per step, or its equal-risk margins binned by the motion each target's
history shows: the sidecar's ``calibration``), the calibrated model closest to this one.

Run it beside the others: ``python controller/evaluate.py predictor=constant_acceleration``
(conf/predictor/constant_acceleration.yaml).
"""

from __future__ import annotations

import numpy as np

from controller.loop.predictors import FrozenTimePredictor, PredictionResult, Predictor
from cslstm.baselines import frozen_time


class ConstantAccelerationPredictor(Predictor):
    name = "constant_acceleration"

    def __init__(self, horizon: int, frame_rate_hz: float, accel_frames: int, calibration=None) -> None:
        self.horizon, self.dt, self.accel_frames = int(horizon), 1.0 / float(frame_rate_hz), int(accel_frames)
        self._frozen_time = FrozenTimePredictor(horizon, 1, frame_rate_hz, calibration)

    def calibrated(self) -> tuple[np.ndarray, np.ndarray]:
        return self._frozen_time.calibrated()

    def risk_margins(self, risk: float):
        margins = self._frozen_time.risk_margins(risk)
        self.motion_frames = self._frozen_time.motion_frames  # predictions carry the motion they are binned by
        return margins

    def predict(self, scene, targets) -> PredictionResult:
        h = scene.history[scene.rows(targets)]  # (k, T, 2) [lateral, longitudinal], the last row now
        n, dt = self.accel_frames, self.dt
        cv = frozen_time(h, self.horizon)  # constant velocity: the lateral prediction, and the speed now
        v = (cv[:, 0, 1] - h[:, -1, 1]) / dt  # m/s, longitudinal: the last frame's, half a frame ago
        a = (v - (h[:, -1 - n, 1] - h[:, -2 - n, 1]) / dt) / (n * dt)  # m/s^2, NaN where not observed
        a = np.where(np.isfinite(a), a, 0.0)
        v = v + 0.5 * a * dt  # the speed now
        t = dt * np.arange(1, self.horizon + 1)  # s ahead
        # Constant acceleration until standstill (v + a t = 0), then standing.
        t_stop = np.where(a < 0, np.maximum(v, 0.0) / np.maximum(-a, 1e-9), np.inf)
        tt = np.minimum(t[None, :], t_stop[:, None])  # (k, horizon)
        lon = h[:, -1, 1, None] + v[:, None] * tt + 0.5 * a[:, None] * tt**2
        pos = np.stack([cv[..., 0], lon], axis=-1)
        return PredictionResult(pos, 0, np.zeros(len(h), dtype=bool), motion=self.observed(h))
