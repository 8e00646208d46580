# @package _global_
# A predictor from a file outside the package, one more policy beside sumo, frozen_time and cslstm on the
# same traffic (docs/extending.md, Your own predictor): python controller/evaluate.py predictor=constant_acceleration
# The file is imported in every process that builds it (plugins); the policy is named by its key in predictors.
plugins:
  constant_acceleration: examples/constant_acceleration.py   # module name: file (relative to the repo root)
predictors:
  constant_acceleration:
    _target_: constant_acceleration.ConstantAccelerationPredictor
    horizon: ${decision.T}   # frames predicted: the decision's horizon T (paper, Table I)
    frame_rate_hz: ${ratio:1,${sumo.step_length}}   # 1 / T_s: one frame per SUMO step
    accel_frames: 5          # frames (0.5 s) over which the acceleration is the change of the velocity
    calibration: ${checkpoint}   # the margins use frozen time's validation RMSE per step, stored in the CS-LSTM export's sidecar
policies: [sumo, frozen_time, cslstm, constant_acceleration]
report:
  pairs: [[cslstm, frozen_time], [frozen_time, sumo], [constant_acceleration, frozen_time]]
