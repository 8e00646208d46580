# CS-LSTM (paper, Future State Prediction) from the TorchScript + sidecar that cslstm/train.py exports.
# The grid is the perception's (the recorder's, conf/grid/sumo.yaml); the sidecar must match it.
defaults:
  - /grid@grid: sumo
_target_: controller.loop.predictors.CSLSTMPredictor
checkpoint: ${checkpoint}   # the top-level `checkpoint=` of conf/evaluate.yaml (default: the bundled checkpoints/cslstm.pt)
history: ${perception.history_frames}   # frames of history (+ the current one) the perception provides
horizon: ${decision.T}   # frames predicted: the decision's horizon T (paper, Table I)
frame_rate_hz: ${ratio:1,${sumo.step_length}}   # 1 / T_s: one frame per SUMO step
units: m               # the scene's length unit
velocity_frames: ${predictors.frozen_time.velocity_frames}   # of the frozen-time fallback
num_threads: 1         # torch intra-op threads during the call: 1, as the evaluation runs 2 episodes in parallel on 2 cores (null: leave torch's setting)
backend: torchscript   # what runs the model: torchscript (the exported module) | onnxruntime (built from it at the first call; pip install -e .[onnx]); tests/bench/bench_predict.py times both
