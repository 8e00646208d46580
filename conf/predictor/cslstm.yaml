# CS-LSTM (paper, Future State Prediction) from the TorchScript + sidecar that cslstm/train.py exports.
# The grid is the perception's (the recorder's, conf/grid/sumo.yaml); the sidecar must match it.
defaults:
  - /grid@grid: sumo
_target_: controller.loop.predictors.CSLSTMPredictor
checkpoint: ${checkpoint}   # the top-level `checkpoint=` of conf/evaluate.yaml (default: the bundled checkpoints/cslstm.pt)
history: 30            # frames of history (+ the current one) the perception provides (paper: 30)
horizon: 50            # frames predicted, 0.1 s apart (paper: 50)
frame_rate_hz: 10
units: m               # the scene's length unit
velocity_frames: 1     # of the frozen-time fallback (conf/predictor/frozen_time.yaml)
num_threads: 1         # torch intra-op threads during the call: 1, as the evaluation runs 2 episodes in parallel on 2 cores (null: leave torch's setting)
