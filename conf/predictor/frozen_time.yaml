# Frozen time (paper, Future State Prediction): every vehicle keeps its current velocity.
_target_: controller.loop.predictors.FrozenTimePredictor
horizon: 50            # frames, T (paper, Table I)
velocity_frames: 1     # velocity = (p_now - p_now-1) / 0.1 s: SUMO's positions are exact, so the last step is the current velocity
frame_rate_hz: 10
