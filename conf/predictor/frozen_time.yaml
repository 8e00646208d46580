# Frozen time (paper, Future State Prediction): every vehicle keeps its current velocity.
_target_: controller.loop.predictors.FrozenTimePredictor
horizon: ${decision.T}   # frames: the decision's horizon T (paper, Table I)
velocity_frames: 1     # velocity = (p_now - p_now-1) / 0.1 s: SUMO's positions are exact, so the last step is the current velocity
frame_rate_hz: ${ratio:1,${sumo.step_length}}   # 1 / T_s: one frame per SUMO step
calibration: ${checkpoint}   # its validation RMSE per step (prediction.margin=rmse), stored in the CS-LSTM export's sidecar by cslstm/calibrate.py on the same split as the CS-LSTM's
